"""A trained agent as its checkpoint holds it, rebuilt to be played.

Only the networks that are played are rebuilt, the policy and the IDM (``AttentionIDM(num_actions,
cfg.idm_input)``, as every IDM bonus builds it), and they are built on torch's ``meta`` device and then
take the checkpoint's tensors as they are (``load_state_dict(assign=True)``): the orthogonal
initialisation that training starts from costs seconds of QR decompositions per network on a busy CPU,
all of it thrown away by the load. The RND nets and optimisers of the bonus are not needed to play.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from ..agents.ppo.policy import PolicyNet
from ..bonus.attention import AttentionIDM
from ..bonus.registry import load_plugins
from ..checkpoint import CKPT_DIR, first_line, load_any, load_file, load_weights
from ..config import TrainConfig
from ..errors import CheckpointError, ConfigError
from ..nets.layers import use_channels_last
from ..nets.precision import resolve_precision, use_precision


@dataclass
class Agent:
    """A trained agent as its checkpoint holds it."""

    cfg: TrainConfig
    policy: PolicyNet
    num_actions: int
    checkpoint: Path
    global_step: int
    iteration: int
    device: torch.device
    #: the bonus's trained attention IDM (bonus/attention.py), when :func:`load_agent` was asked for it
    idm: AttentionIDM | None = None

    @property
    def run_dir(self) -> Path | None:
        """The run directory the checkpoint belongs to (None for a file outside one)."""
        return run_dir_of(self.checkpoint)


def run_dir_of(checkpoint: Path) -> Path | None:
    checkpoint = Path(checkpoint)
    return checkpoint.parent.parent if checkpoint.parent.name == CKPT_DIR else None


def _assigned(factory: Any, weights: Any, ckpt: Path, what: str) -> torch.nn.Module:
    """``factory()`` built on the meta device (no initialisation, no memory), then given the checkpoint's
    tensors; a mismatch (another architecture, a tampered file) is one :class:`CheckpointError` line."""
    try:
        with torch.device("meta"):
            module = factory()
    except (RuntimeError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise CheckpointError(f"{ckpt}: its {what} does not fit: {first_line(exc)}") from None
    load_weights(module, weights, ckpt, what, assign=True)
    if any(t.is_meta for t in (*module.parameters(), *module.buffers())):
        raise CheckpointError(f"{ckpt}: its {what} lacks some weights")
    return module.eval()


def agent_from_state(state: dict[str, Any], ckpt: Path, device: str | torch.device = "cpu", idm: bool = False) -> Agent:
    """An :class:`Agent` from a checkpoint dict loaded onto ``device``; ``idm`` also rebuilds the bonus's
    attention IDM and requires that there is one (part-rnd, soft-rnd, feature-rnd, fixed-feature-rnd)."""
    device = torch.device(device)
    if not isinstance(state.get("policy"), dict) or not isinstance(state.get("config"), dict):
        raise CheckpointError(f"{ckpt}: not a training checkpoint (it holds no policy; a pretrained IDM?)")
    try:
        cfg = TrainConfig.from_dict(state["config"])
    except ConfigError as exc:
        raise CheckpointError(f"{ckpt}: its config does not read: {exc}") from None
    # The run's own bonus plugins, as a resume re-imports them: what the bonus reads (RGB frames or not)
    # decides how the env makes the frames the policy sees.
    load_plugins(cfg.plugins)
    num_actions = state.get("identity", {}).get("num_actions")
    if not isinstance(num_actions, int) or num_actions < 1:
        raise CheckpointError(f"{ckpt}: its identity names no action count")
    policy = _assigned(lambda: PolicyNet(num_actions), state["policy"], ckpt, "policy").to(device)
    # A bf16 run plays in bf16 where this device has it natively, else in fp32 (emulated bf16 would be ~17x
    # slower on an AVX2 CPU, and the float32 weights are the same either way).
    precision = "fp32" if cfg.precision == "fp32" else resolve_precision("auto", device)
    agent = Agent(
        cfg=cfg,
        policy=use_precision(use_channels_last(policy, cfg.channels_last), precision),
        num_actions=num_actions,
        checkpoint=Path(ckpt),
        global_step=int(state.get("global_step", 0)),
        iteration=int(state.get("iteration", 0)),
        device=device,
    )
    if idm:
        bonus = state.get("bonus")
        if not isinstance(bonus, dict) or "idm" not in bonus:
            raise CheckpointError(
                f"{ckpt}: bonus {cfg.bonus!r} has no attention IDM (part-rnd, soft-rnd and feature-rnd runs have one)"
            )
        net = _assigned(lambda: AttentionIDM(num_actions, cfg.idm_input), bonus["idm"], ckpt, "attention IDM")
        agent.idm = use_precision(use_channels_last(net.to(device), cfg.channels_last), precision)
    return agent


def load_agent(path: str | Path, device: str | torch.device = "cpu", idm: bool = False) -> Agent:
    """The agent of a run directory (its newest good checkpoint) or of one checkpoint file."""
    state, ckpt = load_any(Path(path), map_location=torch.device(device))
    return agent_from_state(state, ckpt, device, idm)


def load_checkpoint_agent(path: str | Path, device: str | torch.device = "cpu", idm: bool = False) -> Agent:
    """:func:`load_agent` for one checkpoint file exactly (no fallback to an older one)."""
    return agent_from_state(load_file(Path(path), map_location=torch.device(device)), Path(path), device, idm)
