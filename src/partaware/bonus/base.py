"""The bonus interface: what the trainer knows of an exploration bonus.

A bonus owns its networks, optimiser and input statistics. The trainer calls, per rollout:

1. :meth:`Bonus.score` once, after the rollout: compute whatever the bonus stores per sample (the code
   z of part-rnd, from the IDM as it was during the rollout), return the raw bonus b_t (T, N) scored
   with the input statistics as they were, and only then fold the rollout into the statistics
   (reference RND's order, ppo_agent.py:484-494).
2. :meth:`Bonus.update` for every PPO minibatch of every epoch, after the PPO step on that same
   minibatch (Algorithm 1), with the flat indices ``t * N + n`` of the minibatch.

Scaling the bonus (dividing by the running std of the intrinsic return) is NOT the bonus's job: the
trainer does it once, so every variant is scaled the same way.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, Protocol

import torch

from ..config import TrainConfig


class Transitions(Protocol):
    """What a bonus reads of the transitions it scores and trains on, time-major: the on-policy
    family's rollout (``agents.ppo.storage.Rollout``) is one. ``obs[t]`` is s_t for t in 0..T.

    Shapes: obs (T+1, N, 4, 84, 84) uint8; rgb (T+1, N, 3, 160, 160) uint8 or None; actions (T, N)
    int64; dones (T, N) float32; positions (T, N, 2) float32 or None; next_frames (T, N, 1, 84, 84),
    the newest frame of each s_{t+1}.
    """

    obs: torch.Tensor
    rgb: torch.Tensor | None
    actions: torch.Tensor
    dones: torch.Tensor
    positions: torch.Tensor | None

    @property
    def num_steps(self) -> int: ...

    @property
    def num_envs(self) -> int: ...

    @property
    def next_frames(self) -> torch.Tensor: ...


class Bonus(ABC):
    #: registry name, e.g. "rnd"
    name: str = ""

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        self.cfg = cfg
        self.num_actions = num_actions
        self.device = device

    #: whether the random-agent phase should feed :meth:`init_stats` (False: skip the phase)
    needs_input_stats: bool = True

    #: whether the bonus reads the agent's true position (the oracle control): the trainer then fills
    #: ``rollout.positions`` and passes ``positions`` to :meth:`init_stats`, and refuses an env that
    #: cannot report them
    uses_positions: bool = False

    @classmethod
    def uses_rgb(cls, cfg: TrainConfig) -> bool:
        """Whether this bonus, so configured, reads ``rollout.rgb`` (the env must then provide RGB)."""
        return False

    def init_stats(
        self, next_frames: torch.Tensor, rgb: torch.Tensor | None, positions: torch.Tensor | None = None
    ) -> None:
        """Random-agent phase: fold frames (B,1,84,84) uint8 (and RGB (B,3,160,160); the agent's
        positions (B, 2) for a bonus that :attr:`uses_positions`) into statistics."""

    @abstractmethod
    def score(self, rollout: Transitions) -> torch.Tensor:
        """The raw bonus (T, N), >= 0, no grad, scored with the statistics as they were; then fold the rollout in."""

    def update(self, rollout: Transitions, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """One optimisation step on the samples ``index`` (flat t*N+n). Returns detached metrics."""
        return {}

    def update_parts(self) -> dict[str, tuple[Callable[[Transitions, torch.Tensor], dict[str, torch.Tensor]], float]]:
        """The optimisation steps :meth:`update` is made of, by name, each with the share of a minibatch
        it trains on: ``{"rnd": (predictor_step, 0.25), ...}``. ``step(rollout, index)`` trains on exactly
        the samples ``index``. For measurements (``partaware bench``); training goes through ``update``."""
        return {}

    # -- frames outside a rollout (studies: novelty, stability) ------------------------------------
    # The same networks, statistics and losses as in training, on batches of transitions that no rollout
    # produced. ``frames`` is the newest gray frame of s_{t+1}, (B, 1, 84, 84) uint8; ``extra`` the
    # bonus's extra input for those states (the code z, alpha or f): from :meth:`extra_input`, or any
    # tensor of the same shape (a study's oracle code). A bonus of transitions (ICM) also needs
    # ``prev_frames``, the newest gray frame of s_t, and ``actions``, a_t (B,); the others ignore them.
    def extra_input(self, idm_frames: torch.Tensor) -> torch.Tensor | None:
        """The extra input for states whose IDM view is ``idm_frames`` (B, C, H, W) uint8, from the
        bonus's current IDM; None for a bonus without one."""
        return None

    def observe_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> None:
        """Fold the states into the input statistics."""

    def score_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> torch.Tensor:
        """The raw bonus of each state (B,), no gradient."""
        return torch.zeros(frames.shape[0], device=frames.device)

    def train_frames(
        self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any
    ) -> dict[str, float]:
        """One optimiser step of the bonus's learner on all of the states; returns its losses, the one it
        minimises under ``"loss"``."""
        return {}

    def diagnostics(self, rollout: Transitions) -> dict[str, float]:
        """Per-update extras for the logs (after all updates of the rollout)."""
        return {}

    def modules(self) -> dict[str, torch.nn.Module]:
        """Networks by name, for checkpoints and parameter counts."""
        return {}

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass


class NoBonus(Bonus):
    """``none``: plain PPO through the same loop; the intrinsic head learns to predict zero."""

    name = "none"
    needs_input_stats = False

    def score(self, rollout: Transitions) -> torch.Tensor:
        return torch.zeros(rollout.actions.shape, device=rollout.actions.device)


#: name -> bonus class; filled by :func:`register` as the bonus modules are imported
REGISTRY: dict[str, type[Bonus]] = {"none": NoBonus}


def register(name: str) -> Callable[[type[Bonus]], type[Bonus]]:
    """Class decorator: make a :class:`Bonus` subclass available to ``--bonus name``.

    A user's own bonus registers the same way (``from partaware.bonus.registry import register``) and
    is then built by the unchanged trainer."""

    def deco(cls: type[Bonus]) -> type[Bonus]:
        if name in REGISTRY:
            raise ValueError(f"bonus {name!r} registered twice")
        cls.name = name
        REGISTRY[name] = cls
        return cls

    return deco
