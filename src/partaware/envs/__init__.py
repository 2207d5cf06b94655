"""Environments. Every environment the trainer sees follows :class:`VecEnv`: a batch of ``N``
environments stepped together, same-step autoreset (the observation returned on the step that ends an
episode is already the first of the next one; the last one is in ``info["final_obs"]``), observations
as a uint8 stack of four 84x84 gray frames, and, when the attention IDM asks for it, a uint8 160x160 RGB
frame of the newest step. Raw game scores come back as rewards; the learner clips them (docs/protocol.md).

- :mod:`.atari`: ale-py's C++ vector env with the paper's protocol (the default);
- :mod:`.atari_ram`: one ALE per env in Python, reporting the agent's position and room from RAM;
- :mod:`.maze`: SpriteMaze, a synthetic maze with a small sprite and distractors;
- :mod:`.gym_adapter`: a user's gymnasium env (an id or a ``module:factory`` spec) with image observations.

:mod:`.registry` maps a config to its kind of env (and the facts about it, such as whether it reports
positions); :mod:`.protocols` declares what an env may offer beyond :class:`VecEnv` (positions, state for
an exact resume, geometry for figures), which code above this layer checks with ``isinstance``.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ..config import TrainConfig
from ..games import PAPER_GAMES, SYNTHETIC_GAMES, canonical, check_game, resolve_game
from .protocols import PIXELS, Geometry, HasGeometry, Positions, ReportsPositions, SavesState, geometry_of
from .registry import KINDS, EnvKind, env_kind

__all__ = [
    "VecEnv",
    "make_env",
    "check_env",
    "reports_positions",
    "has_rooms",
    "env_kind",
    "EnvKind",
    "KINDS",
    "Positions",
    "Geometry",
    "PIXELS",
    "ReportsPositions",
    "SavesState",
    "HasGeometry",
    "geometry_of",
    "canonical",
    "check_game",
    "resolve_game",
    "PAPER_GAMES",
    "SYNTHETIC_GAMES",
]


class VecEnv(Protocol):
    """The vector-environment interface of the trainer (ALE, SpriteMaze and the tests' fake env)."""

    num_envs: int
    num_actions: int
    provides_rgb: bool

    def reset(self, seed: int) -> np.ndarray:
        """Reset every env, seeded from ``seed`` (ALE: env ``i`` gets ``seed + i``).

        Returns obs uint8 (N, 4, 84, 84)."""
        ...

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Returns obs (N,4,84,84) uint8, raw reward (N,) float32, terminated (N,), truncated (N,), info."""
        ...

    def rgb(self) -> np.ndarray:
        """The newest frame as uint8 (N, 3, 160, 160) RGB; only when ``provides_rgb``."""
        ...

    def settings(self) -> dict[str, Any]:
        """Every setting that decides the environment's behaviour, resolved, JSON-serialisable."""
        ...

    def close(self) -> None: ...


def make_env(cfg: TrainConfig, with_rgb: bool = False) -> VecEnv:
    """Build the vector env a config asks for (its kind in :data:`KINDS`)."""
    return env_kind(cfg).build(cfg, with_rgb)


def check_env(cfg: TrainConfig) -> None:
    """Refuse, before a run directory exists and without building anything, a config whose env cannot be
    made: an unknown game, the RAM backend for a game without a known position address or for a user's
    env, a user's module that does not import or an unregistered gymnasium id (one line,
    :class:`~partaware.errors.ConfigError`)."""
    env_kind(cfg).check(cfg)


def reports_positions(cfg: TrainConfig) -> bool:
    """Whether the env of this config reports the agent's position (SpriteMaze and the RAM backend do, ALE's
    C++ vector env and a user's gymnasium env do not), asked before the env exists."""
    return env_kind(cfg).reports_positions(cfg)


def has_rooms(cfg: TrainConfig) -> bool:
    """Whether the env of this config reports rooms with its positions (MontezumaRevenge and Hero on the RAM
    backend; ``envs.ram_positions``)."""
    return env_kind(cfg).has_rooms(cfg)
