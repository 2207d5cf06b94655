"""Random Network Distillation (Burda et al., 2019), as in the paper's Section V-C and Fig. 6.

The bonus of a transition is the squared error between a frozen random target and a trained
predictor on the whitened newest frame of s_{t+1} (Eq. 14 without z). Subclasses add an extra input
(the code z, the soft map alpha, the IDM features) through :meth:`RNDBonus.inputs`.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from ..config import TrainConfig
from ..nets.layers import NATURE_FEATURES, as_conv_input, layer_init, nature_convs, pass_size, use_channels_last
from ..nets.normalize import ObsNormalizer
from ..nets.optim import guarded_step
from ..nets.precision import compute_region
from .base import Bonus, Transitions, register

#: samples per pass, (CPU, GPU), when scoring a whole rollout without gradients and when training
#: the predictor (gradients accumulated over the chunks: the same step); see networks.pass_size
SCORE_CHUNK = (256, 2048)
TRAIN_CHUNK = (128, 4096)


#: TensorFlow's leaky_relu slope, which reference RND's target and predictor use (torch's default is 0.01)
LEAKY_SLOPE = 0.2


class RNDNet(nn.Module):
    """Target (``predictor=False``) or predictor network of RND (cnn_policy_param_matched.py:141-163).

    Convs: 32 8x8/4, 64 4x4/2, 64 3x3/1 with leaky ReLU (slope 0.2, TensorFlow's default); then the
    target has one linear layer to 512, the predictor 512 ReLU, 512 ReLU, linear 512. ``extra_features``
    > 0 joins a vector to the flattened conv output before the first linear layer (the ``concat`` fusion
    of a code).
    """

    def __init__(self, in_channels: int = 1, extra_features: int = 0, predictor: bool = False, out: int = 512):
        super().__init__()
        self.convs = nature_convs(in_channels, activation=lambda: nn.LeakyReLU(LEAKY_SLOPE))
        width = NATURE_FEATURES + extra_features
        if predictor:
            self.head = nn.Sequential(
                layer_init(nn.Linear(width, 512)),
                nn.ReLU(),
                layer_init(nn.Linear(512, 512)),
                nn.ReLU(),
                layer_init(nn.Linear(512, out)),
            )
        else:
            self.head = layer_init(nn.Linear(width, out))
        self.channels_last = False
        self.precision = "fp32"  # of the whole net (agent.precision); the output is float32 either way

    def forward(self, x: torch.Tensor, extra: torch.Tensor | None = None) -> torch.Tensor:
        """x (B,C,84,84) float whitened; extra (B,E) or None -> (B, 512) float32."""
        with compute_region(self, x):
            h = self.convs(as_conv_input(x, self.channels_last))
            if extra is not None:
                h = torch.cat([h, extra.to(h.dtype)], 1)
            out = self.head(h)
        # float32 out, so the bonus (predictor - target)^2 is a float32 difference (see README, Mixed precision)
        return out.float()


@register("rnd")
class RNDBonus(Bonus):
    """Plain RND on the newest frame of s_{t+1}."""

    #: input channels of target/predictor beyond the frame (the ``channel`` fusion of a code)
    extra_channels: int = 0
    #: width of a vector joined to the conv features (the ``concat`` fusion)
    extra_features: int = 0

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        super().__init__(cfg, num_actions, device)
        in_ch = 1 + self.extra_channels
        self.target = RNDNet(in_ch, self.extra_features, predictor=False).to(device)
        self.predictor = RNDNet(in_ch, self.extra_features, predictor=True).to(device)
        use_channels_last(self.target, cfg.channels_last)
        use_channels_last(self.predictor, cfg.channels_last)
        self.target.requires_grad_(False)  # the target is a fixed random function
        self.target.eval()
        self.optimizer = torch.optim.Adam(self.predictor.parameters(), lr=cfg.bonus_lr)
        self.obs_norm = ObsNormalizer((1, 84, 84), clip=cfg.obs_clip, device=device)

    # -- inputs ------------------------------------------------------------------------------
    def inputs(self, rollout: Transitions, index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The RND input of the samples ``index`` (flat t*N+n) of a scored rollout."""
        return self.net_input(rollout.next_frames.flatten(0, 1)[index], None)

    def net_input(self, frames: torch.Tensor, code: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Target/predictor input from raw frames (B, 1, 84, 84) uint8 (and, in subclasses, the raw extra
        input, e.g. the code z): the whitened frame, and the extra vector of the ``concat`` fusion."""
        return self.obs_norm.normalize(frames), None

    def prepare(self, rollout: Transitions) -> None:
        """Compute what scoring needs beyond the frames (subclasses: the code z), before :meth:`score`."""

    def observe(self, rollout: Transitions) -> None:
        """Fold this rollout into the input statistics, *after* it was scored (reference RND scores with the
        old statistics, ppo_agent.py:484-489, then updates them with the rollout's frames s_0..s_{T-1},
        the newest of each stack, lines 491-494; the predictor then trains with the updated ones)."""
        self.obs_norm.update(rollout.obs[:-1, :, -1:].flatten(0, 1))

    def init_stats(
        self, next_frames: torch.Tensor, rgb: torch.Tensor | None, positions: torch.Tensor | None = None
    ) -> None:
        self.obs_norm.update(next_frames)

    # -- bonus ---------------------------------------------------------------------------------
    def errors(self, x: torch.Tensor, extra: torch.Tensor | None) -> torch.Tensor:
        """Per-sample squared error between target and predictor, mean over the 512 features (B,)."""
        with torch.no_grad():
            target = self.target(x, extra)
        return (self.predictor(x, extra) - target).square().mean(1)

    @torch.no_grad()
    def score(self, rollout: Transitions) -> torch.Tensor:
        self.prepare(rollout)
        T, N = rollout.num_steps, rollout.num_envs
        out = torch.empty(T * N, device=self.device)
        for idx in torch.arange(T * N, device=self.device).split(pass_size(self.device, *SCORE_CHUNK)):
            out[idx] = self.errors(*self.inputs(rollout, idx))
        self.observe(rollout)  # after scoring: the reference order
        return out.view(T, N)

    def update(self, rollout: Transitions, index: torch.Tensor) -> dict[str, torch.Tensor]:
        # Train on a random share of the minibatch (update_proportion), on the very frames the bonus
        # scored: s_{t+1}, not s_t (cleanrl's RND script trained on s_t).
        keep = torch.rand(index.shape[0], device=self.device) < self.cfg.update_proportion
        return self.predictor_step(rollout, index[keep])

    def predictor_step(self, rollout: Transitions, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """One Adam step of the predictor on the samples ``index`` of a scored rollout."""
        if index.numel() == 0:
            return {}
        return {"rnd_loss": self._predictor_step(lambda part: self.inputs(rollout, part), index)}

    def _predictor_step(self, inputs, index: torch.Tensor) -> torch.Tensor:
        """Mean error over ``index``, its gradient accumulated over passes of TRAIN_CHUNK samples (the
        same step as one pass), then one optimiser step. ``inputs(part)`` gives the nets' input."""
        self.optimizer.zero_grad(set_to_none=True)
        total = torch.zeros((), device=self.device)
        for part in index.split(pass_size(self.device, *TRAIN_CHUNK)):
            loss = self.errors(*inputs(part)).mean() * (part.numel() / index.numel())
            loss.backward()
            total += loss.detach()
        guarded_step(self.optimizer, self.predictor.parameters(), {"rnd_loss": total})
        return total

    def update_parts(self):
        return {"rnd": (self.predictor_step, self.cfg.update_proportion)}

    # -- frames outside a rollout ------------------------------------------------------------------
    def observe_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> None:
        self.obs_norm.update(frames)

    @torch.no_grad()
    def score_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> torch.Tensor:
        out = [
            self.errors(*self.net_input(frames[idx], None if extra is None else extra[idx]))
            for idx in torch.arange(frames.shape[0], device=frames.device).split(pass_size(self.device, *SCORE_CHUNK))
        ]
        return torch.cat(out) if out else torch.empty(0, device=self.device)

    def train_frames(
        self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any
    ) -> dict[str, float]:
        index = torch.arange(frames.shape[0], device=frames.device)
        loss = self._predictor_step(
            lambda part: self.net_input(frames[part], None if extra is None else extra[part]), index
        )
        return {"rnd_loss": loss.item(), "loss": loss.item()}

    # -- checkpoint ----------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        return {"target": self.target, "predictor": self.predictor}

    def state_dict(self) -> dict[str, Any]:
        return {
            "target": self.target.state_dict(),
            "predictor": self.predictor.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "obs_norm": self.obs_norm.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.target.load_state_dict(state["target"])
        self.predictor.load_state_dict(state["predictor"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.obs_norm.load_state_dict(state["obs_norm"])
