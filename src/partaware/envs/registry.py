"""The registry of environment kinds: which factory builds a config's env, and the facts about it that
code above the env layer asks before anything is built (does it report positions, has it rooms, how
many actions).

A config's kind follows from its game (``games.kind``) and, for an ALE game, ``env_backend``:

- each synthetic game has its own entry, under its canonical name (``SpriteMaze``);
- ``ale``: ale-py's C++ vector env (``envs.atari``), the paper's protocol;
- ``ale-ram``: one ALE per env in Python, positions and rooms read from RAM (``envs.atari_ram``);
- ``gymnasium``: a user's gymnasium id or ``module:factory`` spec through ``envs.gym_adapter``.

Adding an environment is its own package plus one entry here (and, for a synthetic game, its name in
``games.SYNTHETIC_GAMES``, which resolves spellings below this layer). Factories import their module only
when called, so asking a fact costs no emulator and no user import.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import TYPE_CHECKING

from .. import games
from ..config import TrainConfig
from ..errors import ConfigError

if TYPE_CHECKING:
    from . import VecEnv


@dataclasses.dataclass(frozen=True)
class EnvKind:
    """One kind of environment: how to build it from a config, and what it offers."""

    name: str
    #: ``build(cfg, with_rgb)``: the vector env
    build: Callable[[TrainConfig, bool], VecEnv]
    #: whether its step infos carry the agent's position (``protocols.ReportsPositions``)
    reports_positions: Callable[[TrainConfig], bool] = lambda cfg: False
    #: whether its positions come with rooms (``protocols.Geometry.has_rooms``)
    has_rooms: Callable[[TrainConfig], bool] = lambda cfg: False
    #: refuses, in one line (:class:`ConfigError`), a config this kind cannot build, without building it
    check: Callable[[TrainConfig], None] = lambda cfg: None
    #: follows the config's ALE settings (sticky actions, frame skip); False for envs that have none
    uses_ale_settings: bool = False
    #: how many actions its envs will have, known without building them; None when only the env can say
    num_actions: Callable[[TrainConfig], int | None] = lambda cfg: None


def _maze(cfg: TrainConfig, with_rgb: bool) -> VecEnv:
    from .maze import SpriteMazeVecEnv

    return SpriteMazeVecEnv(num_envs=cfg.num_envs, maze_size=cfg.maze_size, max_episode_steps=cfg.max_episode_steps)


def _maze_actions(cfg: TrainConfig) -> int:
    from .maze import SpriteMazeVecEnv

    return SpriteMazeVecEnv.num_actions


def _ale(cfg: TrainConfig, with_rgb: bool) -> VecEnv:
    from .atari import AtariVecEnv

    return AtariVecEnv(cfg, with_rgb=with_rgb)


def _ale_ram(cfg: TrainConfig, with_rgb: bool) -> VecEnv:
    from .atari_ram import RamAtariVecEnv

    return RamAtariVecEnv(
        cfg.game,
        cfg.num_envs,
        with_rgb=with_rgb,
        sticky_action_prob=cfg.sticky_action_prob,
        frame_skip=cfg.frame_skip,
        max_episode_steps=cfg.max_episode_steps,
        protocol=cfg.protocol,
    )


def _gymnasium(cfg: TrainConfig, with_rgb: bool) -> VecEnv:
    from .gym_adapter import GymVecEnv

    return GymVecEnv(
        cfg.game, cfg.num_envs, with_rgb=with_rgb, max_episode_steps=cfg.max_episode_steps, protocol=cfg.protocol
    )


def _ram_has_rooms(cfg: TrainConfig) -> bool:
    from .ram_positions import ram_layout

    return ram_layout(cfg.game).room_addr is not None


@functools.cache
def _minimal_actions(rom: str) -> int:
    """The size of a ROM's minimal action set, the one both ALE backends use (``full_action_space=False``):
    one emulator with the ROM loaded, no env around it."""
    import ale_py
    from ale_py import roms

    ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # as ALE's C++ vector env does
    ale = ale_py.ALEInterface()
    ale.loadROM(roms.get_rom_path(rom))
    return len(ale.getMinimalActionSet())


def _ale_actions(cfg: TrainConfig) -> int:
    return _minimal_actions(games.resolve_game(cfg.game))


def _check_ale(cfg: TrainConfig) -> None:
    games.resolve_game(cfg.game)


def _check_ram(cfg: TrainConfig) -> None:
    from .ram_positions import positions_supported

    _check_ale(cfg)
    if not positions_supported(cfg.game):
        raise ConfigError(
            f"--env-backend ram: no RAM address of the agent's position is known for {cfg.game} "
            "(see partaware.envs.ram_positions); use --env-backend vector"
        )


def _check_gymnasium(cfg: TrainConfig) -> None:
    from .gym_adapter import check_spec

    if cfg.env_backend == "ram":
        raise ConfigError(f"--env-backend ram reads ALE's RAM: {cfg.game} is no ALE game; use --env-backend vector")
    check_spec(cfg.game)


KINDS: dict[str, EnvKind] = {
    "SpriteMaze": EnvKind("SpriteMaze", _maze, reports_positions=lambda cfg: True, num_actions=_maze_actions),
    "ale": EnvKind("ale", _ale, check=_check_ale, uses_ale_settings=True, num_actions=_ale_actions),
    "ale-ram": EnvKind(
        "ale-ram",
        _ale_ram,
        reports_positions=lambda cfg: True,
        has_rooms=_ram_has_rooms,
        check=_check_ram,
        uses_ale_settings=True,
        num_actions=_ale_actions,
    ),
    "gymnasium": EnvKind("gymnasium", _gymnasium, check=_check_gymnasium),
}


def env_kind(cfg: TrainConfig) -> EnvKind:
    """The kind of env a config asks for (raises :class:`ConfigError` for a game no kind claims)."""
    game_kind = games.kind(cfg.game)
    if game_kind == "synthetic":
        return KINDS[games.canonical(cfg.game)]
    if game_kind == "user":
        return KINDS["gymnasium"]
    return KINDS["ale-ram" if cfg.env_backend == "ram" else "ale"]
