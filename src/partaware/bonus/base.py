"""The bonus interface: what the trainer knows of an exploration bonus.

A bonus owns its networks, optimiser and input statistics. The trainer calls, per rollout:

1. :meth:`Bonus.score` once, after the rollout: update the input statistics with this rollout's
   s_{t+1} (reference RND order), compute whatever the bonus stores per sample (the code z of
   part-rnd, from the IDM as it was during the rollout), and return the raw bonus b_t (T, N).
2. :meth:`Bonus.update` for every PPO minibatch of every epoch, after the PPO step on that same
   minibatch (Algorithm 1), with the flat indices ``t * N + n`` of the minibatch.

Scaling the bonus (dividing by the running std of the intrinsic return) is NOT the bonus's job: the
trainer does it once, so every variant is scaled the same way.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import torch

from ..config import TrainConfig
from ..storage import Rollout


class Bonus(ABC):
    #: registry name, e.g. "rnd"
    name: str = ""

    def __init__(self, cfg: TrainConfig, num_actions: int, device: torch.device):
        self.cfg = cfg
        self.num_actions = num_actions
        self.device = device

    #: whether the random-agent phase should feed :meth:`init_stats` (False: skip the phase)
    needs_input_stats: bool = True

    @classmethod
    def uses_rgb(cls, cfg: TrainConfig) -> bool:
        """Whether this bonus, so configured, reads ``rollout.rgb`` (the env must then provide RGB)."""
        return False

    def init_stats(self, next_frames: torch.Tensor, rgb: torch.Tensor | None) -> None:
        """Random-agent phase: fold frames (B,1,84,84) uint8 (and RGB (B,3,160,160)) into statistics."""

    @abstractmethod
    def score(self, rollout: Rollout) -> torch.Tensor:
        """Update statistics with the rollout, then return the raw bonus (T, N), >= 0, no grad."""

    def update(self, rollout: Rollout, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """One optimisation step on the samples ``index`` (flat t*N+n). Returns detached metrics."""
        return {}

    def diagnostics(self, rollout: Rollout) -> dict[str, float]:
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

    def score(self, rollout: Rollout) -> torch.Tensor:
        return torch.zeros_like(rollout.ext_rewards)
