"""Generalised advantage estimation (Schulman et al., 2016), pure and batched over envs."""

from __future__ import annotations

import torch


@torch.no_grad()
def gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_value: torch.Tensor,
    dones: torch.Tensor | None,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Advantages and returns of one rollout.

    Args:
        rewards: (T, N) reward of step t.
        values: (T, N) V(s_t).
        next_value: (N,) V(s_T), the state after the last step.
        dones: (T, N) 1 where step t ended the episode (terminated or truncated), so s_{t+1} is the
            first state of a new episode and must not be bootstrapped. ``None`` gives the
            non-episodic estimate RND uses for the intrinsic head: returns flow across episode ends.
        gamma, lam: discount and GAE lambda.

    Returns:
        (advantages, returns), both (T, N); returns = advantages + values.
    """
    T = rewards.shape[0]
    next_values = torch.cat([values[1:], next_value.unsqueeze(0)], 0)
    not_done = torch.ones_like(rewards) if dones is None else 1.0 - dones.to(rewards.dtype)
    deltas = rewards + gamma * next_values * not_done - values
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value, dtype=rewards.dtype)
    for t in reversed(range(T)):
        last = deltas[t] + gamma * lam * not_done[t] * last
        advantages[t] = last
    return advantages, advantages + values
