"""What a study calls on a bonus outside a rollout: the optional second interface of a bonus.

The trainer never calls these (it drives a bonus through :class:`partaware.bonus.base.Bonus`). The
off-policy studies (``partaware novelty``, ``partaware stability``) do: they build a bonus by name, then feed
it batches of transitions that no rollout produced, through the same networks, statistics and losses as in
training. A bonus offers them by having these four methods; :class:`~partaware.bonus.rnd.RNDBonus` (and so
every RND variant) and :class:`~partaware.bonus.icm.ICMBonus` do.

The arguments, shared by all four:

- ``frames``: the newest gray frame of each s_{t+1}, (B, 1, 84, 84) uint8;
- ``extra``: the bonus's extra input for those states (the code z, the soft map alpha, the IDM features f):
  from :meth:`FrameBonus.extra_input`, or any tensor of the same shape (a study's oracle code); None for a
  bonus without one;
- ``prev_frames`` and ``actions`` (keywords): the newest gray frame of s_t and a_t (B,), for a bonus of
  transitions (ICM); the others ignore them.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import torch

from ..config import TrainConfig
from ..errors import ConfigError
from .registry import make_bonus


@runtime_checkable
class FrameBonus(Protocol):
    """A bonus that can be fed, scored and trained on frames outside a rollout."""

    name: str

    def extra_input(self, idm_frames: torch.Tensor) -> torch.Tensor | None:
        """The extra input for states whose IDM view is ``idm_frames`` (B, C, H, W) uint8, from the bonus's
        current IDM; None for a bonus that computes none itself."""
        ...

    def observe_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> None:
        """Fold the states into the input statistics."""
        ...

    def score_frames(self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any) -> torch.Tensor:
        """The raw bonus of each state (B,), no gradient."""
        ...

    def train_frames(
        self, frames: torch.Tensor, extra: torch.Tensor | None = None, **transition: Any
    ) -> dict[str, float]:
        """One optimiser step of the bonus's learner on all of the states; returns its losses, the one it
        minimises under ``"loss"``."""
        ...


def make_frame_bonus(cfg: TrainConfig, num_actions: int, device: torch.device | str) -> FrameBonus:
    """The bonus ``cfg.bonus`` (built as :func:`~partaware.bonus.registry.make_bonus` builds it), refused in one
    line if it cannot be fed frames outside a rollout."""
    bonus = make_bonus(cfg, num_actions, torch.device(device))
    if not isinstance(bonus, FrameBonus):
        raise ConfigError(
            f"bonus {cfg.bonus!r} has no frame interface (extra_input, observe_frames, score_frames, "
            "train_frames; see partaware.bonus.frames), so this study cannot measure it"
        )
    return bonus
