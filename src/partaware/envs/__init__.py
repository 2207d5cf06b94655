"""Environments. Every environment the trainer sees follows :class:`VecEnv`: a batch of ``N``
environments stepped together, same-step autoreset (the observation returned on the step that ends an
episode is already the first of the next one; the last one is in ``info["final_obs"]``), observations
as a uint8 stack of four 84x84 gray frames, and, when the attention IDM asks for it, a uint8 160x160 RGB
frame of the newest step. Raw game scores come back as rewards; the learner clips them (protocol.md).

- :mod:`.atari`: ale-py's C++ vector env with the paper's protocol (the default);
- :mod:`.atari_ram`: one ALE per env in Python, reporting the agent's position and room from RAM;
- :mod:`.maze`: SpriteMaze, a synthetic maze with a small sprite and distractors.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from ..config import TrainConfig
from ..games import PAPER_GAMES, SYNTHETIC_GAMES, check_game, resolve_game

__all__ = ["VecEnv", "make_env", "check_game", "resolve_game", "PAPER_GAMES", "SYNTHETIC_GAMES"]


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
    """Build the vector env a config asks for."""
    if cfg.game == "SpriteMaze":
        from .maze import SpriteMazeVecEnv

        return SpriteMazeVecEnv(num_envs=cfg.num_envs, maze_size=cfg.maze_size, max_episode_steps=cfg.max_episode_steps)
    if cfg.env_backend == "ram":
        from .atari_ram import RamAtariVecEnv

        return RamAtariVecEnv(
            cfg.game,
            cfg.num_envs,
            with_rgb=with_rgb,
            sticky_action_prob=cfg.sticky_action_prob,
            frame_skip=cfg.frame_skip,
            max_episode_steps=cfg.max_episode_steps,
        )
    from .atari import AtariVecEnv

    return AtariVecEnv(cfg, with_rgb=with_rgb)
