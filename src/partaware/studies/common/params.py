"""The typed parameters of the off-policy studies and the sizes they share.

Every off-policy study (``novelty``, ``stability``) measures bonuses on transitions of one source without
RL. What they share is declared once here: where the transitions come from and how they are split
(:class:`StudyParams`, which each study extends with its own sizes and rows), and the rules that fit the
sizes to the seeds and transitions asked for (:func:`fit_settings`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from ...checks import check_seed
from ...config import TrainConfig
from ...errors import ConfigError
from .data import MAZE_GAME

SOURCES = ("maze", "atari")


class Sizes(Protocol):
    """What every study's sizes hold (each study's ``Settings`` dataclass has more)."""

    transitions: int  # collected per seed
    held_out: int  # held-out states per side (familiar, novel)
    seeds: tuple[int, ...]


S = TypeVar("S", bound=Sizes)


@dataclass(frozen=True, kw_only=True)
class StudyParams:
    """Where an off-policy study's transitions come from and how its nets run."""

    #: "maze" (SpriteMaze frames) or "atari" (ALE frames, the agent's position read from RAM)
    source: str = "maze"
    #: the ALE game for ``source="atari"``
    game: str = "Seaquest"
    #: the IDM's input, "gray84" or "rgb160" (as ``train --idm-input``)
    idm_input: str = "gray84"
    #: familiar = agent centre x <= this (84x84 frame pixels); None: the study's default
    split_x: float | None = None
    #: the predictors' learning rate; None: the trainer's ``bonus_lr``
    bonus_lr: float | None = None
    #: compute precision of the IDM and the variants' nets: fp32, bf16 or auto (as ``train --precision``)
    precision: str = "fp32"
    progress: bool = True

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ConfigError(f"source must be one of {', '.join(SOURCES)}, got {self.source!r}")

    @property
    def game_label(self) -> str:
        """The game as the study's report names it."""
        return self.game if self.source == "atari" else f"{MAZE_GAME} (10x10)"

    def header(self, cfg: TrainConfig, settings: Any, **extra: Any) -> dict[str, Any]:
        """The head of a study's result: its source, its sizes (``settings``), the study's ``extra`` entries,
        and the learning rates of the training config ``cfg`` its nets were built from."""
        return {
            "source": self.source,
            "game": self.game_label,
            "idm_input": self.idm_input,
            "precision": cfg.precision,
            "settings": dataclasses.asdict(settings),
            **extra,
            "bonus_lr": cfg.bonus_lr,
            "idm_lr": cfg.idm_lr,
        }


def fit_settings(settings: S, first_seed: int, num_seeds: int | None = None, **overrides: Any) -> S:
    """``settings`` (a study's sizes: a dataclass with ``transitions``, ``held_out`` and ``seeds``) with the
    ``overrides`` that are not None, the seeds ``first_seed``, ``first_seed + 1``, ... (``num_seeds`` of them;
    default: as many as ``settings`` has), and a held-out set that fits the transitions (at most a third
    of the familiar half)."""
    changes = {name: value for name, value in overrides.items() if value is not None}
    num_seeds = num_seeds if num_seeds is not None else len(settings.seeds)
    check_seed("seed", first_seed, num_seeds)
    changes["seeds"] = tuple(range(first_seed, first_seed + num_seeds))
    settings = dataclasses.replace(settings, **changes)
    if settings.transitions < 10 * settings.held_out // 3:
        settings = dataclasses.replace(settings, held_out=max(10, settings.transitions // 10))
    return settings


def check_source(source: str, game: str) -> None:
    """Refuse (one :class:`ConfigError` line) an ALE game whose agent position the RAM table does not hold."""
    if source != "atari":
        return
    from ...envs.atari_ram import positions_supported
    from ...games import check_game

    check_game(game)
    if not positions_supported(game):
        raise ConfigError(
            f"--game {game}: no RAM address of the agent's position is known for it (see partaware.envs.ram_positions)"
        )
