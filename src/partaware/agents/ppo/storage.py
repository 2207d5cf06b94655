"""Rollout storage: uint8 frames, one rollout of T steps for N envs, and the minibatch iterator."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import torch


@dataclass
class Rollout:
    """One rollout, time-major. ``obs[t]`` is s_t for t in 0..T, so ``obs[1:]`` are the s_{t+1} the
    bonus scores (after an episode end, s_{t+1} is the first state of the next episode, as in
    reference RND; ``dones`` says where).

    Shapes: obs (T+1, N, 4, 84, 84) uint8; rgb (T+1, N, 3, 160, 160) uint8 or None; actions (T, N)
    int64; positions (T, N, 2) float32 or None; the rest (T, N) float32.
    """

    obs: torch.Tensor
    rgb: torch.Tensor | None
    actions: torch.Tensor
    logprobs: torch.Tensor
    ext_rewards: torch.Tensor  # clipped to [-1, 1]
    dones: torch.Tensor  # 1 where step t ended the episode (terminated or truncated)
    ext_values: torch.Tensor
    int_values: torch.Tensor
    int_rewards: torch.Tensor  # scaled bonus, filled after the rollout
    #: the agent's centre (y, x) in 84x84 frame pixels in s_{t+1}, from the env; only for a bonus that
    #: reads it (``Bonus.uses_positions``: the oracle control), else None
    positions: torch.Tensor | None = None

    @property
    def num_steps(self) -> int:
        return self.actions.shape[0]

    @property
    def num_envs(self) -> int:
        return self.actions.shape[1]

    @property
    def next_frames(self) -> torch.Tensor:
        """(T, N, 1, 84, 84) uint8: the newest frame of s_{t+1}, the RND input."""
        return self.obs[1:, :, -1:]

    @classmethod
    def allocate(
        cls, num_steps: int, num_envs: int, with_rgb: bool, device: torch.device, with_positions: bool = False
    ) -> Rollout:
        def zeros(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.zeros(shape, dtype=dtype, device=device)

        T, N = num_steps, num_envs
        return cls(
            obs=zeros(T + 1, N, 4, 84, 84, dtype=torch.uint8),
            rgb=zeros(T + 1, N, 3, 160, 160, dtype=torch.uint8) if with_rgb else None,
            actions=zeros(T, N, dtype=torch.int64),
            logprobs=zeros(T, N),
            ext_rewards=zeros(T, N),
            dones=zeros(T, N),
            ext_values=zeros(T, N),
            int_values=zeros(T, N),
            int_rewards=zeros(T, N),
            positions=zeros(T, N, 2) if with_positions else None,
        )


@dataclass
class Batch:
    """A flat (B = T*N) view of a rollout with its advantages, what PPO and the bonuses train on.

    ``index`` is the flat position ``t * N + n`` of each sample, so a bonus can look up what it stored
    for that sample during the rollout (e.g. the code z).
    """

    obs: torch.Tensor  # (B, 4, 84, 84) uint8, s_t
    actions: torch.Tensor
    logprobs: torch.Tensor
    advantages: torch.Tensor  # combined: ext_coef * A_ext + int_coef * A_int
    ext_returns: torch.Tensor
    int_returns: torch.Tensor
    ext_values: torch.Tensor
    int_values: torch.Tensor
    index: torch.Tensor

    def __getitem__(self, idx: torch.Tensor) -> Batch:
        return Batch(**{k: v[idx] for k, v in self.__dict__.items()})


def minibatches(
    batch_size: int,
    num_minibatches: int,
    device: torch.device,
    generator: torch.Generator | None = None,
    order: str = "shuffle",
    num_envs: int | None = None,
) -> Iterator[torch.Tensor]:
    """Flat sample indices (``t * N + n``) of each minibatch of one epoch.

    ``order="shuffle"``: a random permutation of range(batch_size) in ``num_minibatches`` equal chunks.
    ``order="envs"`` (reference RND, ppo_agent.py:366-395): minibatch k holds the whole trajectories of the
    k-th contiguous block of ``num_envs / num_minibatches`` envs, in the same order every epoch.
    """
    if order == "envs":
        if num_envs is None or num_envs % num_minibatches:
            raise ValueError(
                f"order='envs' needs num_envs ({num_envs}) divisible by num_minibatches ({num_minibatches})"
            )
        steps = batch_size // num_envs
        flat = torch.arange(batch_size, device=device).view(steps, num_envs)
        yield from (block.reshape(-1) for block in flat.chunk(num_minibatches, dim=1))
        return
    perm = torch.randperm(batch_size, generator=generator).to(device)
    yield from perm.chunk(num_minibatches)
