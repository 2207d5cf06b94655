"""PPO with two value heads: the clipped surrogate on the combined advantage, a value loss per head."""

from __future__ import annotations

import dataclasses

import torch
from torch.distributions import Categorical

from ...config import TrainConfig
from ...errors import NonFiniteError
from ...nets.layers import pass_size
from ...nets.optim import guarded_step
from .policy import PolicyNet
from .storage import Batch

#: samples per forward/backward inside a PPO minibatch, (CPU, GPU); gradients are accumulated
PPO_CHUNK = (256, 1024)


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
    """All PPO terms for one minibatch, as a dict of scalar means; ``loss`` is the one to minimise.
    ``mb.advantages`` are used as given (:func:`ppo_step` normalises them over the whole minibatch)."""
    logits, v_ext, v_int = policy(mb.obs)
    dist = Categorical(logits=logits)
    new_logprob = dist.log_prob(mb.actions)
    log_ratio = new_logprob - mb.logprobs
    ratio = log_ratio.exp()

    adv = mb.advantages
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
        "loss": loss,
        "pg_loss": pg_loss,
        "ext_v_loss": ext_v_loss,
        "int_v_loss": int_v_loss,
        "entropy": entropy,
        "approx_kl": approx_kl,
        "clipfrac": clipfrac,
    }


def ppo_step(
    policy: PolicyNet, optimizer: torch.optim.Optimizer, mb: Batch, cfg: TrainConfig, chunk: int | None = None
) -> dict[str, torch.Tensor]:
    """One gradient step of the policy on a minibatch. Returns the detached loss terms.

    The minibatch's gradient is accumulated over chunks of ``chunk`` samples, each chunk's mean loss
    weighted by its share: the same step as one pass over the whole minibatch, with the activations
    of one chunk in memory at a time (and, on a CPU, faster per sample than one 4,096 pass; see
    ``networks.pass_size``). ``chunk`` None picks :data:`PPO_CHUNK` for the device.
    """
    chunk = chunk or pass_size(mb.actions.device, *PPO_CHUNK)
    adv = mb.advantages
    if cfg.norm_adv:  # over the whole minibatch, before it is cut into chunks
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    mb = dataclasses.replace(mb, advantages=adv)
    size = mb.actions.shape[0]
    optimizer.zero_grad(set_to_none=True)
    totals: dict[str, torch.Tensor] = {}
    for part in torch.arange(size, device=mb.actions.device).split(chunk):
        losses = ppo_losses(policy, mb[part], cfg)
        weight = part.numel() / size
        (losses["loss"] * weight).backward()
        for key, value in losses.items():
            totals[key] = totals.get(key, 0.0) + value.detach() * weight
    totals["grad_norm"] = guarded_step(optimizer, policy.parameters(), {"loss": totals["loss"]}, cfg.max_grad_norm)
    return totals
