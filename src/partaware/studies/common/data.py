"""Transitions with the agent's position, and their split into familiar and novel states.

The data of the studies that measure a bonus without RL (``partaware novelty``, ``partaware stability``):
transitions (s_t, a_t, s_{t+1}) from SpriteMaze or from an ALE game whose agent position is read from
RAM, the 7x7 code cell of that position (and the oracle code built on it), and the split by the agent's
x into familiar and novel states. It lives in the studies' shared room so that they share it without
importing each other.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from ...bonus.attention import FRAME_PX as FRAME
from ...bonus.attention import MAP_SIDE as GRID
from ...bonus.attention import code_cell, oracle_code
from ...config import TrainConfig, resolve
from ...nets.precision import resolve_precision

# FRAME, GRID, code_cell and oracle_code are the bonus layer's (the oracle-rnd bonus uses them too);
# the studies take them from here with the data they describe.
__all__ = [
    "FRAME",
    "GRID",
    "MAZE_GAME",
    "MAZE_SPLIT_X",
    "Split",
    "Transitions",
    "code_cell",
    "collect",
    "collect_atari",
    "collect_maze",
    "oracle_code",
    "split_by_position",
    "study_config",
]


#: the game of the "maze" source (:func:`collect_maze` builds it with its own layout and placements)
MAZE_GAME = "SpriteMaze"
#: the maze's split: the frame's middle, between maze columns 4 and 5 of the 10x10 maze
MAZE_SPLIT_X = 42.0


@dataclass
class Transitions:
    """B transitions; the frame/position entries describe s_{t+1}, the state the bonus scores."""

    frames: torch.Tensor  # uint8 (B, 1, 84, 84): newest gray frame of s_{t+1}, RND's input
    prev_frames: torch.Tensor  # uint8 (B, 1, 84, 84): newest gray frame of s_t (ICM's other input)
    idm_prev: torch.Tensor  # uint8 (B, C, H, W): IDM view of s_t
    idm_next: torch.Tensor  # uint8 (B, C, H, W): IDM view of s_{t+1}
    actions: torch.Tensor  # int64 (B,)
    position: torch.Tensor  # float32 (B, 2): agent centre (y, x) in 84x84 frame pixels
    room: torch.Tensor  # int64 (B,): 0 where the game has no rooms

    def __len__(self) -> int:
        return self.actions.shape[0]

    def __getitem__(self, index: torch.Tensor) -> Transitions:
        return Transitions(**{k: v[index] for k, v in self.__dict__.items()})

    @staticmethod
    def cat(parts: list[Transitions]) -> Transitions:
        return Transitions(**{k: torch.cat([getattr(p, k) for p in parts]) for k in parts[0].__dict__})


def _idm_view(stack: np.ndarray, rgb: np.ndarray | None) -> np.ndarray:
    return rgb if rgb is not None else stack[:, -1:]


def _kept(
    obs: np.ndarray,
    view: np.ndarray,
    next_view: np.ndarray,
    actions: np.ndarray,
    done: np.ndarray,
    position: np.ndarray,
    room: np.ndarray,
) -> Transitions:
    """One step of N envs as transitions, without those that ended an episode (their s_{t+1} is a
    reset frame the action did not cause)."""
    keep = ~done
    return Transitions(
        frames=torch.from_numpy(obs[keep, -1:].copy()),
        prev_frames=torch.from_numpy(obs[keep, -2:-1].copy()),  # the stack shifted: s_t's newest frame
        idm_prev=torch.from_numpy(view[keep].copy()),
        idm_next=torch.from_numpy(next_view[keep].copy()),
        actions=torch.from_numpy(actions[keep].astype(np.int64)),
        position=torch.from_numpy(np.asarray(position, dtype=np.float32)[keep]),
        room=torch.from_numpy(np.asarray(room, dtype=np.int64)[keep]),
    )


def collect_maze(
    seed: int, num: int, idm_input: str, num_envs: int = 32, walk: int = 16, maze_size: int = 10
) -> tuple[Transitions, int]:
    """SpriteMaze transitions covering every cell: every ``walk`` steps all agents are put on uniformly
    random cells (through the env's saved state), then take uniformly random actions. Transitions
    that end an episode (the goal, or the step cap) are dropped: their s_{t+1} is a reset frame.

    ``maze_size`` 10 gives 8-pixel maze cells, finer than the 12-pixel code cells, so some novel
    positions share a code cell with familiar ones (the split the report needs); the default
    training maze (7x7) has cells that coincide with the code grid.
    """
    from ...envs.maze import SpriteMazeVecEnv

    env = SpriteMazeVecEnv(num_envs, maze_size=maze_size, max_episode_steps=10**6, layout_seed=seed)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    with_rgb = idm_input == "rgb160"
    parts: list[Transitions] = []
    collected = 0
    while collected < num:
        state = env.get_state()
        state["pos"] = rng.integers(0, maze_size, (num_envs, 2))
        state["t"] = np.zeros(num_envs, dtype=np.int64)
        env.set_state(state)
        obs, *_ = env.step(np.zeros(num_envs, dtype=np.int64))  # draws the new positions
        view = _idm_view(obs, env.rgb() if with_rgb else None)
        for _ in range(walk):
            actions = rng.integers(0, env.num_actions, num_envs)
            obs, _, terminated, truncated, info = env.step(actions)
            next_view = _idm_view(obs, env.rgb() if with_rgb else None)
            position = env.frame_positions(info["position"])  # (row, col) maze cell -> its centre pixel
            parts.append(
                _kept(
                    obs, view, next_view, actions, terminated | truncated, position, np.zeros(num_envs, dtype=np.int64)
                )
            )
            collected += len(parts[-1])
            view = next_view
    env.close()
    return Transitions.cat(parts)[torch.arange(num)], env.num_actions


def collect_atari(game: str, seed: int, num: int, idm_input: str, num_envs: int = 8) -> tuple[Transitions, int]:
    """Random-policy transitions of an ALE game, the agent's position read from RAM (atari_ram.py), and
    the game's number of actions."""
    from ...envs.atari_ram import RamAtariVecEnv

    env = RamAtariVecEnv(game, num_envs, with_rgb=idm_input == "rgb160")
    rng = np.random.default_rng(seed)
    obs = env.reset(seed=seed)
    view = _idm_view(obs, env.rgb() if env.with_rgb else None)
    parts: list[Transitions] = []
    collected = 0
    while collected < num:
        actions = rng.integers(0, env.num_actions, num_envs)
        obs, _, terminated, truncated, info = env.step(actions)
        next_view = _idm_view(obs, env.rgb() if env.with_rgb else None)
        parts.append(_kept(obs, view, next_view, actions, terminated | truncated, info["position"], info["room"]))
        collected += len(parts[-1])
        view = next_view
    env.close()
    return Transitions.cat(parts)[torch.arange(num)], env.num_actions


@dataclass
class Split:
    train: Transitions  # familiar, the IDM and the predictors learn from these
    familiar: Transitions  # familiar, held out
    novel: Transitions  # novel, held out
    split_x: float
    #: per novel state: True where its (room, code cell) never holds a familiar training state
    never_seen: torch.Tensor
    #: the novel states not held out (``stability``'s widening stream reaches into them; novelty ignores them)
    novel_rest: Transitions


def split_by_position(data: Transitions, split_x: float | None, held_out: int, seed: int) -> Split:
    """Familiar = agent centre x <= split_x (default: the median x, so both sides are populated; ties
    go to the familiar side, so a start position the agent keeps returning to is familiar)."""
    x = data.position[:, 1]
    if split_x is None:
        split_x = float(x.median())
    familiar = torch.nonzero(x <= split_x).flatten()
    novel = torch.nonzero(x > split_x).flatten()
    gen = torch.Generator().manual_seed(seed)
    familiar = familiar[torch.randperm(familiar.numel(), generator=gen)]
    novel = novel[torch.randperm(novel.numel(), generator=gen)]
    held_out = min(held_out, familiar.numel() // 3, novel.numel())
    if held_out < 10:
        raise ValueError(
            f"split at x={split_x:.1f} leaves too few familiar ({familiar.numel()}) or novel ({novel.numel()}) states"
        )
    train, fam = data[familiar[held_out:]], data[familiar[:held_out]]
    nov = data[novel[:held_out]]
    seen = set(zip(train.room.tolist(), code_cell(train.position).tolist()))
    never = torch.tensor([(r, c) not in seen for r, c in zip(nov.room.tolist(), code_cell(nov.position).tolist())])
    return Split(
        train=train, familiar=fam, novel=nov, split_x=split_x, never_seen=never, novel_rest=data[novel[held_out:]]
    )


def study_config(source: str, game: str, idm_input: str, precision: str, bonus_lr: float | None) -> TrainConfig:
    """The training config whose nets, learning rates and statistics an off-policy study (novelty,
    stability) uses: the game's (SpriteMaze for ``source="maze"``), on the CPU, in ``precision``."""
    cfg = resolve(
        TrainConfig(
            game=game if source == "atari" else MAZE_GAME,
            idm_input=idm_input,
            progress=False,
            device="cpu",
            precision=resolve_precision(precision, "cpu"),
        )
    )
    return cfg if bonus_lr is None else dataclasses.replace(cfg, bonus_lr=bonus_lr)


def collect(source: str, game: str, seed: int, num: int, idm_input: str) -> tuple[Transitions, int]:
    """``num`` transitions of ``source`` ("maze": :func:`collect_maze`; "atari": :func:`collect_atari` of
    ``game``) and the env's number of actions."""
    if source == "maze":
        return collect_maze(seed, num, idm_input)
    return collect_atari(game, seed, num, idm_input)
