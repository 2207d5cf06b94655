"""Intrinsic Curiosity Module (Pathak et al., 2017), the Rainbow+ICM row of the paper's Table II, as a
plug-in bonus on the same PPO loop.

An encoder phi maps a frame to features; an inverse model predicts a_t from (phi(s_t), phi(s_{t+1}));
a forward model predicts phi(s_{t+1}) from (phi(s_t), a_t). The bonus is the forward model's error in
phi's space (Pathak's Eq. 6), ``eta / 2 * ||f(phi(s_t), a_t) - phi(s_{t+1})||^2``, and the module is
trained on ``(1 - beta) * L_inverse + beta * L_forward`` (Eq. 7, beta = 0.2), the encoder by both terms.

Our choices, each noted where the original differs:
- the input is the newest 84x84 gray frame of s_t and s_{t+1} (the frame RND sees), not Pathak's four
  stacked 42x42 frames, so the novelty experiment can score ICM on the same frames as RND;
- the encoder is Pathak's (four 3x3 stride-2 convolutions of 32 channels with ELU), here on 84x84 input:
  32 x 6 x 6 = 1,152 features; inverse and forward models have one hidden layer of 256 (ReLU);
- eta is 1: the trainer divides every bonus by the running std of its discounted return, which makes
  the scaled bonus independent of eta;
- like the RND predictor it trains on a random ``update_proportion`` of each minibatch, and never on a
  transition that ended an episode (its s_{t+1} is a reset frame the action did not cause).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..config import TrainConfig
from ..nets.layers import as_conv_input, pass_size, use_channels_last
from ..nets.optim import guarded_step
from ..nets.precision import compute_region
from .base import Bonus, Step, Transitions, register

#: samples per pass (CPU, GPU) when scoring and when training; see agent.networks.pass_size
ICM_CHUNK = (256, 2048)


class ICMNet(nn.Module):
    """Encoder phi, inverse model and forward model of ICM on (B, 1, 84, 84) uint8 frames."""

    def __init__(self, num_actions: int, channels: int = 32, hidden: int = 256):
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 1
        for _ in range(4):  # 84 -> 42 -> 21 -> 11 -> 6
            layers += [nn.Conv2d(c_in, channels, 3, stride=2, padding=1), nn.ELU()]
            c_in = channels
        self.encoder = nn.Sequential(*layers, nn.Flatten())
        self.feature_size = channels * 6 * 6
        self.num_actions = num_actions
        self.inverse = nn.Sequential(
            nn.Linear(2 * self.feature_size, hidden), nn.ReLU(), nn.Linear(hidden, num_actions)
        )
        self.forward_model = nn.Sequential(
            nn.Linear(self.feature_size + num_actions, hidden), nn.ReLU(), nn.Linear(hidden, self.feature_size)
        )
        self.channels_last = False
        #: compute precision of the encoder, inverse and forward models (agent.precision); the errors are
        #: taken on their float32 outputs
        self.precision = "fp32"

    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 1, 84, 84) uint8 -> phi (B, 1152) float32; pixels scaled to [0, 1]."""
        with compute_region(self, frames):
            phi = self.encoder(as_conv_input(frames, self.channels_last, 1.0 / 255.0))
        return phi.float()

    def terms(
        self, prev: torch.Tensor, nxt: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per-sample forward error 0.5 * ||f(phi_t, a) - phi_{t+1}||^2 (B,), inverse cross-entropy (B,),
        and inverse accuracy (B,)."""
        phi_t, phi_next = self.encode(prev), self.encode(nxt)
        with compute_region(self, phi_t):
            logits = self.inverse(torch.cat([phi_t, phi_next], 1))
            predicted = self.forward_model(torch.cat([phi_t, F.one_hot(actions, self.num_actions).float()], 1))
        logits, predicted = logits.float(), predicted.float()
        forward_err = 0.5 * (predicted - phi_next).square().sum(1)
        inverse_ce = F.cross_entropy(logits, actions, reduction="none")
        return forward_err, inverse_ce, (logits.argmax(1) == actions).float()


@register("icm")
class ICMBonus(Bonus):
    """ICM's forward-model error as the bonus (the Rainbow+ICM baseline of Table II, on PPO here)."""

    needs_input_stats = False  # phi sees raw pixels in [0, 1]: no random-agent phase

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        super().__init__(cfg, num_actions, device)
        self.net = use_channels_last(ICMNet(num_actions).to(device), cfg.channels_last)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.bonus_lr)

    # -- inside a rollout ------------------------------------------------------------------------
    @staticmethod
    def _frames(rollout: Transitions) -> tuple[torch.Tensor, torch.Tensor]:
        """(T*N, 1, 84, 84) newest frames of s_t and of s_{t+1}."""
        return rollout.obs[:-1, :, -1:].flatten(0, 1), rollout.obs[1:, :, -1:].flatten(0, 1)

    @torch.no_grad()
    def score(self, rollout: Transitions) -> torch.Tensor:
        prev, nxt = self._frames(rollout)
        out = self.score_frames(nxt, prev_frames=prev, actions=rollout.actions.flatten())
        return out.view(rollout.num_steps, rollout.num_envs)

    def update(self, rollout: Transitions, index: torch.Tensor) -> dict[str, torch.Tensor]:
        keep = torch.rand(index.shape[0], device=self.device) < self.cfg.update_proportion
        index = index[keep]
        return self.icm_step(rollout, index[rollout.dones.flatten()[index] == 0])

    def icm_step(self, rollout: Transitions, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """One Adam step on the transitions ``index`` (flat t*N+n)."""
        if index.numel() == 0:
            return {}
        prev, nxt = self._frames(rollout)
        return self._step(prev[index], nxt[index], rollout.actions.flatten()[index])

    def _step(self, prev: torch.Tensor, nxt: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """(1 - beta) * L_inverse + beta * L_forward (Pathak's Eq. 7), gradients accumulated over passes."""
        beta = self.cfg.icm_beta
        n = actions.shape[0]
        self.optimizer.zero_grad(set_to_none=True)
        totals = {k: torch.zeros((), device=self.device) for k in ("icm_loss", "icm_forward", "icm_inverse", "icm_acc")}
        for part in torch.arange(n, device=actions.device).split(pass_size(self.device, *ICM_CHUNK)):
            fwd, inv, acc = self.net.terms(prev[part], nxt[part], actions[part])
            loss = (1 - beta) * inv.mean() + beta * fwd.mean()
            (loss * (part.numel() / n)).backward()
            for key, value in (("icm_loss", loss), ("icm_forward", fwd.mean()), ("icm_inverse", inv.mean()),
                               ("icm_acc", acc.mean())):  # fmt: skip
                totals[key] += value.detach() * (part.numel() / n)
        guarded_step(self.optimizer, self.net.parameters(), {"icm_loss": totals["icm_loss"]})
        return totals

    def update_parts(self) -> dict[str, tuple[Step, float]]:
        return {"icm": (self.icm_step, self.cfg.update_proportion)}

    # -- frames outside a rollout (partaware.bonus.frames.FrameBonus) --------------------------------
    def extra_input(self, idm_frames: torch.Tensor) -> None:
        return None  # ICM sees the frames alone

    def observe_frames(self, frames, extra=None, **transition: Any) -> None:
        pass  # phi sees raw pixels: no input statistics

    def _transition(self, prev_frames: torch.Tensor | None, actions: torch.Tensor | None) -> None:
        if prev_frames is None or actions is None:
            raise ValueError("icm scores transitions: pass prev_frames (s_t) and actions (a_t) too")

    @torch.no_grad()
    def score_frames(self, frames, extra=None, *, prev_frames=None, actions=None) -> torch.Tensor:
        self._transition(prev_frames, actions)
        out = [
            self.net.terms(prev_frames[idx], frames[idx], actions[idx])[0]
            for idx in torch.arange(frames.shape[0], device=frames.device).split(pass_size(self.device, *ICM_CHUNK))
        ]
        return torch.cat(out) if out else torch.empty(0, device=self.device)

    def train_frames(self, frames, extra=None, *, prev_frames=None, actions=None) -> dict[str, float]:
        self._transition(prev_frames, actions)
        out = {k: v.item() for k, v in self._step(prev_frames, frames, actions).items()}
        return {**out, "loss": out["icm_loss"]}

    # -- checkpoint ----------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        return {"icm": self.net}

    def state_dict(self) -> dict[str, Any]:
        return {"icm": self.net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["icm"])
        self.optimizer.load_state_dict(state["optimizer"])
