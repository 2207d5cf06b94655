"""PPO with two value heads: the clipped surrogate on the combined advantage, a value loss per head."""

from __future__ import annotations

import torch
from torch import nn
from torch.distributions import Categorical

from .config import TrainConfig
from .networks import PolicyNet
from .storage import Batch


class NonFiniteError(FloatingPointError):
    """A loss, gradient, bonus or policy output became NaN/inf; the run stops after saving a checkpoint."""


@torch.no_grad()
def act(policy: PolicyNet, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Sample actions for a batch of states. obs (N,4,84,84) uint8 -> action, logprob, v_ext, v_int (N,)."""
    logits, v_ext, v_int = policy(obs)
    if not torch.isfinite(logits).all():
        raise NonFiniteError("policy logits are non-finite")
    dist = Categorical(logits=logits)
    action = dist.sample()
    return action, dist.log_prob(action), v_ext, v_int


def ppo_losses(policy: PolicyNet, mb: Batch, cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """All PPO terms for one minibatch, as a dict of scalar tensors; ``loss`` is the one to minimise."""
    logits, v_ext, v_int = policy(mb.obs)
    dist = Categorical(logits=logits)
    new_logprob = dist.log_prob(mb.actions)
    log_ratio = new_logprob - mb.logprobs
    ratio = log_ratio.exp()

    adv = mb.advantages
    if cfg.norm_adv:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    pg_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()

    def value_loss(new: torch.Tensor, old: torch.Tensor, ret: torch.Tensor) -> torch.Tensor:
        unclipped = (new - ret).square()
        if not cfg.clip_vloss:
            return 0.5 * unclipped.mean()
        clipped = old + (new - old).clamp(-cfg.clip_coef, cfg.clip_coef)
        return 0.5 * torch.max(unclipped, (clipped - ret).square()).mean()

    ext_v_loss = value_loss(v_ext, mb.ext_values, mb.ext_returns)
    int_v_loss = value_loss(v_int, mb.int_values, mb.int_returns)
    entropy = dist.entropy().mean()
    loss = pg_loss - cfg.ent_coef * entropy + cfg.vf_coef * (ext_v_loss + int_v_loss)
    with torch.no_grad():
        approx_kl = ((ratio - 1) - log_ratio).mean()
        clipfrac = ((ratio - 1).abs() > cfg.clip_coef).float().mean()
    return {
        "loss": loss, "pg_loss": pg_loss, "ext_v_loss": ext_v_loss, "int_v_loss": int_v_loss,
        "entropy": entropy, "approx_kl": approx_kl, "clipfrac": clipfrac,
    }


def ppo_step(policy: PolicyNet, optimizer: torch.optim.Optimizer, mb: Batch, cfg: TrainConfig) -> dict[str, torch.Tensor]:
    """One gradient step of the policy on a minibatch. Returns the detached loss terms."""
    losses = ppo_losses(policy, mb, cfg)
    optimizer.zero_grad(set_to_none=True)
    losses["loss"].backward()
    if cfg.max_grad_norm > 0:
        losses["grad_norm"] = nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
    optimizer.step()
    return {k: v.detach() for k, v in losses.items()}
