"""The paper's method and its ablations: RND whose target and predictor also see an IDM output.

- ``part-rnd`` (Eq. 13-14): the binary code z_{t+1} = top-n cells of the attention map m_{t+1}.
- ``soft-rnd`` (Fig. 7d): the soft map alpha_{t+1} = softmax(m_{t+1}) instead of z.
- ``feature-rnd`` (Fig. 8): the learnable encoder features f_{t+1} themselves.
- ``fixed-feature-rnd`` (Fig. 2): f_{t+1} from an encoder pretrained on a trained agent's data and
  then frozen (``partaware pretrain-idm`` makes it).

How the extra input enters RND is our choice, since the paper's figure is lost (protocol.md): scale
decides whether it matters at all. ``--code-fusion channel`` (default) upsamples the 7x7 map to
84x84 (nearest) as a second input channel of both target and predictor, whitened per cell with its
own running mean/std and clipped like the frame; ``concat`` whitens it per cell and joins it to the
flattened conv features before the first linear layer. The features of the feature ablations have
C=64 channels, so they always take the ``concat`` route (whitened per feature).

Algorithm 1's order holds: ``score`` computes z_{t+1} with the IDM as it was during the rollout and
stores it; the predictor trains on that stored code; the IDM trains on the same minibatch after the
PPO step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from ..config import TrainConfig
from ..errors import CheckpointError, ConfigError
from ..nets.layers import pass_size, use_channels_last
from ..nets.normalize import ObsNormalizer
from ..nets.optim import guarded_step
from .attention import MAP_SIDE, AttentionIDM, code_change_fraction, soft_code, top_n_code
from .base import Transitions, register
from .pretrained import load_pretrained_idm
from .rnd import RNDBonus

#: IDM inputs per no-grad forward pass when computing codes, (CPU, GPU) per input (see
#: networks.pass_size; on a GPU the float copy of 1,024 RGB frames and the first conv's output alone are
#: ~0.5 GB, so RGB goes 256 at a time there)
IDM_CHUNK = {"gray84": (256, 1024), "rgb160": (64, 256)}
#: IDM transitions per forward/backward of a training step, (CPU, GPU); gradients are accumulated
IDM_TRAIN_CHUNK = (64, 256)
#: frames kept aside (from the first rollout) to measure how much the code changes per update
HELD_OUT = 256


class IDMInputs:
    """Where the IDM's o_t and o_{t+1} come from in a rollout: RGB 160x160 or the newest gray frame."""

    def __init__(self, kind: str):
        self.kind = kind

    def frames(self, rollout: Transitions) -> torch.Tensor:
        """(T+1, N, C, H, W) uint8, the IDM view of s_0..s_T."""
        if self.kind == "rgb160":
            if rollout.rgb is None:
                raise ValueError("the rgb160 IDM needs RGB frames: the env must provide them")
            return rollout.rgb
        return rollout.obs[:, :, -1:]

    def next_states(self, rollout: Transitions, index: torch.Tensor) -> torch.Tensor:
        return self.frames(rollout)[1:].flatten(0, 1)[index]

    def states(self, rollout: Transitions, index: torch.Tensor) -> torch.Tensor:
        return self.frames(rollout)[:-1].flatten(0, 1)[index]


class ExtraInputRND(RNDBonus):
    """RND whose target and predictor also see an extra input per state: a map over the 7x7 grid (a
    code z, the soft map alpha, the oracle's true cell) or the IDM features f. Subclasses say where
    the input comes from (:meth:`prepare` fills :attr:`codes` for a rollout); this class fuses it
    with the frame and keeps its running statistics."""

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        self.extra_shape = self.code_shape(cfg)
        if self.fusion(cfg) == "channel":
            self.extra_channels, self.extra_features = 1, 0
        else:
            self.extra_channels, self.extra_features = 0, int(torch.Size(self.extra_shape).numel())
        super().__init__(cfg, num_actions, device)
        self.code_norm = ObsNormalizer(self.extra_shape, clip=cfg.obs_clip, device=device)
        self.codes: torch.Tensor | None = None  # (T*N, *extra_shape), the input as the bonus saw it

    # -- what the subclasses choose -----------------------------------------------------------
    def code_shape(self, cfg: TrainConfig) -> tuple[int, ...]:
        return (1, MAP_SIDE, MAP_SIDE)

    def fusion(self, cfg: TrainConfig) -> str:
        return cfg.code_fusion

    # -- inputs --------------------------------------------------------------------------------
    def inputs(self, rollout: Transitions, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        return self.net_input(rollout.next_frames.flatten(0, 1)[index], self.codes[index])

    def net_input(self, frames: torch.Tensor, code: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        frame, _ = super().net_input(frames, None)
        code = self.code_norm.normalize(code)
        if self.extra_channels:  # channel fusion: 7x7 -> 84x84, nearest (each cell is 12x12 pixels)
            # Written straight into the layout the convs want (no cat, then no second copy).
            fmt = torch.channels_last if self.cfg.channels_last else torch.contiguous_format
            x = torch.empty((frame.shape[0], 2, *frame.shape[-2:]), device=frame.device, memory_format=fmt)
            x[:, :1] = frame
            x[:, 1:] = F.interpolate(code, size=frame.shape[-2:], mode="nearest")
            return x, None
        return frame, code.flatten(1)

    def observe(self, rollout: Transitions) -> None:
        # After scoring, like the frame statistics: the code's statistics absorb the codes the bonus saw.
        super().observe(rollout)
        self.code_norm.update(self.codes)

    # -- frames outside a rollout ------------------------------------------------------------------
    def observe_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> None:
        super().observe_frames(frames)
        self.code_norm.update(self._need_extra(extra))

    def score_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> torch.Tensor:
        return super().score_frames(frames, self._need_extra(extra))

    def train_frames(
        self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any
    ) -> dict[str, float]:
        return super().train_frames(frames, self._need_extra(extra))

    def _need_extra(self, extra: torch.Tensor | None) -> torch.Tensor:
        if extra is None:
            raise ValueError(f"bonus {self.name} needs its extra input: pass extra_input(idm_frames)")
        return extra

    # -- diagnostics ---------------------------------------------------------------------------
    @torch.no_grad()
    def diagnostics(self, rollout: Transitions) -> dict[str, float]:
        return {"code/target_share": self.target_share(rollout)}

    @torch.no_grad()
    def target_share(self, rollout: Transitions, samples: int = 256) -> float:
        """Share of the target's output due to the extra input: with d_x = |T(x,c) - T(0,c)| and
        d_c = |T(x,c) - T(x,0)| (0 = the whitened mean input), the mean of d_c / (d_x + d_c)."""
        index = torch.arange(min(samples, rollout.num_steps * rollout.num_envs), device=self.device)
        x, extra = self.inputs(rollout, index)
        full = self.target(x, extra)
        if self.extra_channels:
            no_code = self.target(torch.cat([x[:, :1], torch.zeros_like(x[:, 1:])], 1), None)
            no_frame = self.target(torch.cat([torch.zeros_like(x[:, :1]), x[:, 1:]], 1), None)
        else:
            no_code = self.target(x, torch.zeros_like(extra))
            no_frame = self.target(torch.zeros_like(x), extra)
        d_c = (full - no_code).norm(dim=1)
        d_x = (full - no_frame).norm(dim=1)
        return (d_c / (d_c + d_x).clamp_min(1e-12)).mean().item()

    # -- checkpoint ----------------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "code_norm": self.code_norm.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.code_norm.load_state_dict(state["code_norm"])


class _IDMBonus(ExtraInputRND):
    """RND with an extra input derived from the attention IDM of s_{t+1}."""

    #: whether the IDM is trained during the run (False for fixed-feature-rnd)
    train_idm = True

    @classmethod
    def uses_rgb(cls, cfg: TrainConfig) -> bool:
        return cfg.idm_input == "rgb160"

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        self.idm = use_channels_last(AttentionIDM(num_actions, cfg.idm_input).to(device), cfg.channels_last)
        super().__init__(cfg, num_actions, device)
        self.idm_inputs = IDMInputs(cfg.idm_input)
        self.idm_optimizer = torch.optim.Adam(self.idm.parameters(), lr=cfg.idm_lr)
        self.held_out: torch.Tensor | None = None
        self._held_before: dict[str, torch.Tensor] = {}

    # -- what the subclasses choose -----------------------------------------------------------
    def make_code(self, idm_obs: torch.Tensor) -> torch.Tensor:
        """IDM view of s_{t+1} (B, C, H, W) uint8 -> the extra input (B, *extra_shape), unnormalised."""
        raise NotImplementedError

    # -- inputs --------------------------------------------------------------------------------
    @torch.no_grad()
    def compute_codes(self, idm_obs: torch.Tensor) -> torch.Tensor:
        chunk = pass_size(self.device, *IDM_CHUNK[self.cfg.idm_input])
        out = [self.make_code(part) for part in idm_obs.split(chunk)]
        return torch.cat(out) if out else torch.empty(0, *self.extra_shape, device=self.device)

    def init_stats(
        self, next_frames: torch.Tensor, rgb: torch.Tensor | None, positions: torch.Tensor | None = None
    ) -> None:
        super().init_stats(next_frames, rgb)
        idm_obs = rgb if self.cfg.idm_input == "rgb160" else next_frames
        self.code_norm.update(self.compute_codes(idm_obs))

    def prepare(self, rollout: Transitions) -> None:
        # z_{t+1} from the current IDM (Algorithm 1); it is stored and reused by every update.
        T, N = rollout.num_steps, rollout.num_envs
        # A view, not an index: gathering all T*N RGB frames would copy 1.3 GB at 128 x 128.
        self.codes = self.compute_codes(self.idm_inputs.frames(rollout)[1:].flatten(0, 1))
        if self.held_out is None:
            pick = torch.randperm(T * N, device=self.device)[:HELD_OUT]
            self.held_out = self.idm_inputs.next_states(rollout, pick).clone()
        self._held_before = self._held_out_views()

    # -- training ------------------------------------------------------------------------------
    def update(self, rollout: Transitions, index: torch.Tensor) -> dict[str, torch.Tensor]:
        metrics = super().update(rollout, index)  # the RND predictor, on the stored codes
        if not self.train_idm:
            return metrics
        # The IDM learns from (s_t, a_t, s_{t+1}); a step that ended an episode has a reset frame as
        # s_{t+1}, which the action did not cause, so it is masked out.
        index = index[torch.rand(index.shape[0], device=self.device) < self.cfg.idm_update_proportion]
        index = index[rollout.dones.flatten()[index] == 0]
        if index.numel() == 0:
            return metrics
        metrics.update(self.idm_step(rollout, index))
        return metrics

    def update_parts(self):
        parts = super().update_parts()
        if self.train_idm:
            parts["idm"] = (self.idm_step, self.cfg.idm_update_proportion)
        return parts

    # -- frames outside a rollout ------------------------------------------------------------------
    def extra_input(self, idm_frames: torch.Tensor) -> torch.Tensor:
        return self.compute_codes(idm_frames)

    def idm_step(self, rollout: Transitions, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """One Adam step of the IDM on the transitions ``index`` (flat t*N+n, none crossing an episode
        end): the mean cross-entropy over all of them, its gradient accumulated over chunks of
        IDM_TRAIN_CHUNK samples, the same step for a fraction of the memory (the RGB activations of
        1,024 samples alone take ~1.5 GB) and, on a CPU, faster per sample."""
        self.idm_optimizer.zero_grad(set_to_none=True)
        total_loss = torch.zeros((), device=self.device)
        total_acc = torch.zeros((), device=self.device)
        for part in index.split(pass_size(self.device, *IDM_TRAIN_CHUNK)):
            loss, acc = self.idm.loss(
                self.idm_inputs.states(rollout, part),
                self.idm_inputs.next_states(rollout, part),
                rollout.actions.flatten()[part],
            )
            weight = part.numel() / index.numel()
            (loss * weight).backward()
            total_loss += loss.detach() * weight
            total_acc += acc * weight
        guarded_step(self.idm_optimizer, self.idm.parameters(), {"idm_loss": total_loss})
        return {"idm_loss": total_loss, "idm_acc": total_acc}

    # -- diagnostics ---------------------------------------------------------------------------
    @torch.no_grad()
    def _held_out_views(self) -> dict[str, torch.Tensor]:
        f = self.idm.encode(self.held_out)
        m = self.idm.attention_logits(f)
        return {"z": top_n_code(m, self.cfg.code_n), "alpha": soft_code(m), "f": f}

    @torch.no_grad()
    def diagnostics(self, rollout: Transitions) -> dict[str, float]:
        """How much z, alpha and f of the same held-out frames changed over this update's IDM steps,
        and how much of the target's output the extra input accounts for."""
        after = self._held_out_views()
        before = self._held_before
        out = {
            # z: the share of cells that flipped. alpha and f are continuous: relative L1 change.
            "code/z_change": code_change_fraction(before["z"], after["z"]),
            "code/alpha_change": ((after["alpha"] - before["alpha"]).abs().sum() / before["alpha"].abs().sum()).item(),
            "code/f_change": ((after["f"] - before["f"]).abs().sum() / before["f"].abs().sum().clamp_min(1e-12)).item(),
            "code/ones_per_map": after["z"].flatten(1).sum(1).mean().item(),
            **super().diagnostics(rollout),
        }
        return out

    # -- checkpoint ----------------------------------------------------------------------------
    def modules(self) -> dict[str, torch.nn.Module]:
        return {**super().modules(), "idm": self.idm}

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "idm": self.idm.state_dict(),
            "idm_optimizer": self.idm_optimizer.state_dict(),
            "held_out": self.held_out,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.idm.load_state_dict(state["idm"])
        self.idm_optimizer.load_state_dict(state["idm_optimizer"])
        self.held_out = None if state["held_out"] is None else state["held_out"].to(self.device)


@register("part-rnd")
class PartRNDBonus(_IDMBonus):
    """The paper's method: z = top-n cells of the attention map of s_{t+1} (Eq. 13), b = Eq. 14."""

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        super().__init__(cfg, num_actions, device)
        if not 1 <= cfg.code_n <= self.idm.num_cells:
            raise ConfigError(
                f"--code-n {cfg.code_n} must be between 1 and the {self.idm.num_cells} cells of the attention map"
            )

    def make_code(self, idm_obs: torch.Tensor) -> torch.Tensor:
        return top_n_code(self.idm.attention_map(idm_obs), self.cfg.code_n).unsqueeze(1)


@register("soft-rnd")
class SoftRNDBonus(_IDMBonus):
    """Ablation (Fig. 7d): the soft attention alpha = softmax(m) enters RND where z would."""

    def make_code(self, idm_obs: torch.Tensor) -> torch.Tensor:
        return soft_code(self.idm.attention_map(idm_obs)).unsqueeze(1)


@register("feature-rnd")
class FeatureRNDBonus(_IDMBonus):
    """Ablation (Fig. 8): the learnable IDM features f_{t+1} (C, 7, 7) enter RND, whitened and joined
    to the conv features; the paper reports this hurts because f keeps moving."""

    def code_shape(self, cfg: TrainConfig) -> tuple[int, ...]:
        return tuple(
            self.idm.encode(torch.zeros(1, *self.idm.input_shape, device=next(self.idm.parameters()).device)).shape[1:]
        )

    def fusion(self, cfg: TrainConfig) -> str:
        return "concat"

    def make_code(self, idm_obs: torch.Tensor) -> torch.Tensor:
        return self.idm.encode(idm_obs)


@register("fixed-feature-rnd")
class FixedFeatureRNDBonus(FeatureRNDBonus):
    """Ablation (Fig. 2): features of an IDM pretrained on a trained agent's transitions, frozen.

    The encoder comes from ``--fixed-encoder`` when a run starts and from the checkpoint when it resumes,
    so a resumed run does not need the file any more (it may have been moved)."""

    train_idm = False

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        super().__init__(cfg, num_actions, device)
        self.idm.requires_grad_(False)
        self.idm.eval()
        self._encoder_loaded = False
        if cfg.fixed_encoder is not None and Path(cfg.fixed_encoder).is_file():
            load_pretrained_idm(self.idm, cfg.fixed_encoder, num_actions)
            self._encoder_loaded = True

    def _require_encoder(self) -> None:
        if not self._encoder_loaded:
            raise CheckpointError(
                f"--fixed-encoder {self.cfg.fixed_encoder}: no such file, and no checkpoint holds the encoder yet"
            )

    def init_stats(
        self, next_frames: torch.Tensor, rgb: torch.Tensor | None, positions: torch.Tensor | None = None
    ) -> None:
        self._require_encoder()
        super().init_stats(next_frames, rgb)

    def score(self, rollout: Transitions) -> torch.Tensor:
        self._require_encoder()
        return super().score(rollout)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)  # the frozen encoder is part of the checkpoint
        self._encoder_loaded = True
