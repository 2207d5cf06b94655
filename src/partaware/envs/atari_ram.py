"""A vector env that reports the agent's position and room, read from ALE's RAM after every step.

Coverage measurements (how much of a game's screen, and which rooms, the agent has visited) need the
agent's position, which ALE's C++ vector env cannot give: it hides the emulators' RAM.
:class:`RamAtariVecEnv` runs the project's vector-env protocol (``envs.VecEnv``) as ``N`` plain
``ale_py.ALEInterface`` emulators in a Python loop; :mod:`.ram_positions` says where each game keeps
the position and how it was checked.

The same check through :class:`RamAtariVecEnv` (frame skip 4, random actions, 4 envs x 1,500
steps, positions against the sprite found in the newest frame): largest error 1.0 px (y) and
0.0 px (x) of the 84x84 observation for Seaquest, 1.2 and 0.26 for MontezumaRevenge, 1.0 and
0.53 for Hero. :class:`RamAtariVecEnv` reads the RAM with each game's lag, so the positions it
reports are those of the sprite in the newest frame of the observation (the later frame of the
max-pooled pair).

Speed (8 envs, frame skip 4, random actions, Seaquest, on the shared 2-core machine this was
written on, load average about 2.5): about 290 batch steps/s, i.e. about 2,300 env steps/s, with
or without ``with_rgb`` as long as ``rgb()`` is not called (its 160x160 frames are made on
demand); about 1,700 env steps/s when ``rgb()`` is read every step. MontezumaRevenge is within 5%
of that, Hero about 25% slower; under heavier load all of these halve. About 70% of the time is
the emulator's ``act``: on one core this is as fast as ALE's C++ vector env
with one thread (measured side by side under load: 1,370 vs 1,160 env steps/s gray, 1,020 vs 780
with RGB); unlike it, this env does not use more than one core.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .atari import AtariVecEnv
from .protocols import Geometry, Positions
from .ram_positions import (
    POSITION_CELL_PX,
    RAM_LAYOUTS,
    SCREEN_HEIGHT,
    SCREEN_WIDTH,
    RamLayout,
    find_sprite,
    position_from_ram,
    positions_into,
    positions_supported,
    ram_layout,
    screen_to_obs,
)

__all__ = [
    "RamAtariVecEnv",
    "RAM_LAYOUTS",
    "RamLayout",
    "POSITION_CELL_PX",
    "find_sprite",
    "position_from_ram",
    "positions_supported",
    "ram_layout",
    "screen_to_obs",
]

OBS_SIZE = 84


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


class RamAtariVecEnv:
    """``N`` ALE emulators stepped in a Python loop, with the agent's position from RAM.

    The protocol of ``envs.AtariVecEnv``'s RGB path (docs/protocol.md, Environment protocol):
    ALE's per-frame sticky actions (``repeat_action_probability``), ``frame_skip`` frames per
    agent step with the observation max-pooled over the last two frames' RGB screens, the 84x84
    gray frame made by ``AtariVecEnv._gray84`` from the pooled 210x160 RGB frame, a stack of four
    (a reset clears the older three to zero, as ALE's stack does), no no-op starts, no FIRE at
    reset, game over (not a lost life) ends an episode, ``max_episode_steps`` agent steps truncate
    it, raw rewards, and same-step autoreset. The action set is ALE's *minimal* action set, as
    ``AtariVecEnv`` uses (``full_action_space=False``); for Seaquest, MontezumaRevenge and Hero
    that is all 18 actions in ALE's order (NOOP, FIRE, UP, RIGHT, LEFT, DOWN, UPRIGHT, UPLEFT,
    DOWNRIGHT, DOWNLEFT, then the same ten with FIRE); ``action_meanings`` lists them.

    ``step`` returns ``info`` with

    * ``"final_obs"`` uint8 (N, 4, 84, 84): the last observation of the episodes that ended
      (rows of envs that did not end hold their current observation);
    * ``"position"`` float32 (N, 2): the agent's ``(y, x)`` in 84x84 observation pixels in the
      newest frame of the returned observation (of the new episode where one reset), clipped to
      ``[0, 84)``; bin it with ``position_cell_px`` (8.4: a 10x10 grid over the screen);
    * ``"room"`` int64 (N,): the room (MontezumaRevenge; Hero: the screen within the level), else
      0 (``has_rooms`` says which);
    * ``"final_position"`` float32 (N, 2), ``"final_room"`` int64 (N,): the same for the last
      frame before an autoreset (equal to ``position``/``room`` for rows that did not end);
    * ``"lives"`` int64 (N,): ALE's life counter after the step.

    Observations, rewards, episode ends and ``rgb()`` are bit for bit those of
    ``AtariVecEnv(with_rgb=True)`` for the same seed and actions (tested, sticky actions on). One
    known difference, in ``final_obs`` only: when an episode ends (game over or the step cap),
    ALE's C++ env leaves its frame loop before it captures the last frame, so the newest frame of
    its final observation is stale (the previous step's pooled frame, or that pooled with this
    step's second-to-last frame). Here it is the true last frame, max-pooled with the one before
    it when both belong to the step.

    ``reset(seed)`` seeds emulator ``i`` with ``seed + i`` and reloads its ROM (as ALE's C++ env
    does for a seeded reset), so equal seeds and actions give identical observations. Autoresets
    continue each emulator's random stream without reseeding.
    """

    def __init__(
        self,
        game: str,
        num_envs: int,
        with_rgb: bool = False,
        sticky_action_prob: float = 0.25,
        frame_skip: int = 4,
        max_episode_steps: int = 4500,
        protocol: str = "rnd",
    ) -> None:
        import ale_py
        from ale_py import roms

        self.layout = ram_layout(game)  # raises ConfigError for unknown or unsupported games
        self.game = game
        self.rom = self.layout.rom
        self.num_envs = _check_int("num_envs", num_envs, 1)
        self.frame_skip = _check_int("frame_skip", frame_skip, 1)
        self.max_episode_steps = _check_int("max_episode_steps", max_episode_steps, 1)
        self.protocol = protocol  # the run's environment protocol (TrainConfig.protocol), recorded in settings()
        if not 0.0 <= float(sticky_action_prob) <= 1.0:
            raise ValueError(f"sticky_action_prob must be in [0, 1], got {sticky_action_prob!r}")
        self.sticky_action_prob = float(sticky_action_prob)
        self.provides_rgb = bool(with_rgb)
        self.with_rgb = self.provides_rgb  # the constructor's name for it
        self.has_rooms = self.layout.room_addr is not None
        self.position_cell_px = POSITION_CELL_PX

        ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # as ALE's C++ vector env does
        self._rom_path = roms.get_rom_path(self.rom)
        self._ales = []
        for _ in range(self.num_envs):
            ale = ale_py.ALEInterface()
            ale.setFloat("repeat_action_probability", self.sticky_action_prob)
            self._ales.append(ale)
        # Loading a ROM takes about 0.2 s and reset(seed) loads every ROM again (that is how a seed
        # reaches ALE), so only emulator 0 is loaded here, for the action set; a reset with seed 0
        # keeps that untouched load.
        self._ales[0].setInt("random_seed", 0)
        self._ales[0].loadROM(self._rom_path)
        self._fresh_seed: list[int | None] = [0] + [None] * (self.num_envs - 1)
        self._action_set = list(self._ales[0].getMinimalActionSet())
        self.num_actions = len(self._action_set)
        self.action_meanings = [a.name for a in self._action_set]

        n = self.num_envs
        self._stack = np.zeros((n, 4, OBS_SIZE, OBS_SIZE), dtype=np.uint8)
        self._rgb_hwc = np.zeros((n, 160, 160, 3), dtype=np.uint8)
        self._native = np.zeros((n if with_rgb else 0, SCREEN_HEIGHT, SCREEN_WIDTH, 3), dtype=np.uint8)
        self._rgb_stale = np.zeros(n, dtype=bool)
        self._screens = np.zeros((2, SCREEN_HEIGHT, SCREEN_WIDTH, 3), dtype=np.uint8)
        self._pooled = np.zeros((SCREEN_HEIGHT, SCREEN_WIDTH, 3), dtype=np.uint8)
        self._rams = np.zeros((n, 128), dtype=np.uint8)  # the RAM the positions are read from
        self._position = np.zeros((n, 2), dtype=np.float32)
        self._room = np.zeros(n, dtype=np.int64)
        self._t = np.zeros(n, dtype=np.int64)
        self._seeded = False
        self._closed = False

    # -- helpers --------------------------------------------------------------------------------
    def _ingest(self, i: int, frame: np.ndarray) -> None:
        """A pooled native RGB frame becomes env ``i``'s newest stacked frame (and its RGB view).

        The 160x160 RGB view costs twice the gray frame, so it is made only when ``rgb()`` asks.
        """
        self._stack[i, -1] = AtariVecEnv._gray84(frame)
        if self.provides_rgb:
            self._native[i] = frame
            self._rgb_stale[i] = True

    def _reset_one(self, i: int) -> None:
        ale = self._ales[i]
        ale.reset_game()
        ale.getScreenRGB(self._screens[1])
        self._stack[i] = 0
        self._ingest(i, self._screens[1])
        ale.getRAM(self._rams[i])  # nothing moves during a reset: no lag to account for
        self._t[i] = 0

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("this env is closed")

    # -- protocol -------------------------------------------------------------------------------
    def reset(self, seed: int) -> np.ndarray:
        """Reseed and reset every env (env ``i`` gets ``seed + i``); returns uint8 (N, 4, 84, 84)."""
        self._check_open()
        seed = _check_int("seed", seed, 0)
        for i, ale in enumerate(self._ales):
            if self._fresh_seed[i] != seed + i:
                ale.setInt("random_seed", seed + i)
                ale.loadROM(self._rom_path)  # applies the seed, as ALE's C++ env does on a seeded reset
            self._fresh_seed[i] = None
            self._reset_one(i)
        positions_into(self.layout, self._rams, self._position, self._room)
        self._seeded = True
        return self._stack.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every env with ``actions`` int (N,) in ``[0, num_actions)``; see the class docstring."""
        self._check_open()
        if not self._seeded:
            raise RuntimeError("call reset(seed) before step()")
        a = np.asarray(actions).reshape(-1)
        if a.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},), got {np.shape(actions)}")
        if not np.issubdtype(a.dtype, np.integer):
            if np.issubdtype(a.dtype, np.floating) and np.all(a == np.round(a)):
                a = a.astype(np.int64)
            else:
                raise ValueError(f"actions must be integers, got dtype {a.dtype}")
        if a.min() < 0 or a.max() >= self.num_actions:
            raise ValueError(f"actions must be in [0, {self.num_actions}), got {a}")

        n, skip, lag = self.num_envs, self.frame_skip, self.layout.lag_frames
        reward = np.zeros(n, dtype=np.float32)
        terminated = np.zeros(n, dtype=bool)
        lives = np.zeros(n, dtype=np.int64)
        screens, pooled = self._screens, self._pooled
        # Shift every stack; rows that end are rebuilt below.
        self._stack[:, :-1] = self._stack[:, 1:]
        ended: list[int] = []
        for i, ale in enumerate(self._ales):
            action = self._action_set[int(a[i])]
            total = 0
            pooled_two = False
            for f in range(skip):
                if lag:
                    ale.getRAM(self._rams[i])  # the RAM whose position the next frame displays
                total += ale.act(action)
                if ale.game_over():
                    ale.getScreenRGB(screens[1])  # the frame that ended the game
                    pooled_two = f == skip - 1 and skip >= 2  # pooled only if it was the last
                    terminated[i] = True
                    break
                if f >= skip - 2:
                    ale.getScreenRGB(screens[f - skip + 2])
                    pooled_two = f == skip - 1 and skip >= 2
            if not lag:
                ale.getRAM(self._rams[i])
            reward[i] = total
            lives[i] = ale.lives()
            if pooled_two:
                np.maximum(screens[0], screens[1], out=pooled)
                self._ingest(i, pooled)
            else:
                self._ingest(i, screens[1])
            self._t[i] += 1
            if terminated[i] or self._t[i] >= self.max_episode_steps:
                ended.append(i)
        truncated = (self._t >= self.max_episode_steps) & ~terminated
        positions_into(self.layout, self._rams, self._position, self._room)
        final_position, final_room = self._position.copy(), self._room.copy()
        obs = self._stack.copy()
        if ended:
            final_obs = obs.copy()
            for i in ended:
                self._reset_one(i)
                lives[i] = self._ales[i].lives()
            positions_into(self.layout, self._rams, self._position, self._room)
            obs[ended] = self._stack[ended]
        else:
            final_obs = obs
        info = {
            "final_obs": final_obs,
            "position": self._position.copy(),
            "room": self._room.copy(),
            "final_position": final_position,
            "final_room": final_room,
            "lives": lives,
        }
        return obs, reward, terminated, truncated, info

    def frame_positions(self, position: np.ndarray) -> np.ndarray:
        """``info["position"]`` -> float32 (N, 2) (y, x) in 84x84 frame pixels: it already is."""
        return np.asarray(position, dtype=np.float32)

    def rgb(self) -> np.ndarray:
        """The newest frame as uint8 (N, 3, 160, 160) RGB (OpenCV area resize of the pooled frame)."""
        if not self.provides_rgb:
            raise RuntimeError("this env was built without RGB frames (with_rgb=False)")
        self._check_open()
        for i in np.flatnonzero(self._rgb_stale):  # as envs.py makes it: area resize of the pooled frame
            cv2.resize(self._native[i], (160, 160), dst=self._rgb_hwc[i], interpolation=cv2.INTER_AREA)
        self._rgb_stale[:] = False
        return self._rgb_hwc.transpose(0, 3, 1, 2)

    def screen(self, i: int) -> np.ndarray:
        """Env ``i``'s newest native frame, uint8 (210, 160, 3) RGB, not max-pooled (for checks)."""
        self._check_open()
        return self._ales[i].getScreenRGB()

    def positions(self) -> Positions:
        """The current ``(position float32 (N, 2), room int64 (N,))`` (as in the last info)."""
        return Positions(self._position.copy(), self._room.copy())

    def geometry(self) -> Geometry:
        """Positions are 84x84 observation pixels; coverage bins them on a 10x10 grid of the screen
        (``position_cell_px``), visit counts in 2x2 pixels; rooms where the RAM has them."""
        return Geometry(coverage_cell=self.position_cell_px, visit_bin=2.0, has_rooms=self.has_rooms)

    def settings(self) -> dict[str, Any]:
        """Every setting that decides the environment's behaviour, resolved, JSON-serialisable."""
        import ale_py

        lay = self.layout
        return dict(
            backend="ram",
            protocol=self.protocol,
            game=self.rom,
            num_envs=self.num_envs,
            with_rgb=self.provides_rgb,
            repeat_action_probability=self.sticky_action_prob,
            sticky_variant="ALE per-frame repeat_action_probability",
            frameskip=self.frame_skip,
            maxpool=True,
            noop_max=0,
            use_fire_reset=False,
            episodic_life=False,
            reward_clipping=False,
            max_episode_steps=self.max_episode_steps,
            max_num_frames_per_episode=self.max_episode_steps * self.frame_skip,
            full_action_space=False,
            autoreset_mode="SameStep",
            action_meanings=self.action_meanings,
            ale_py_version=ale_py.__version__,
            observation="4x84x84 gray uint8",
            rgb_for_idm=self.provides_rgb,
            gray_from_rgb="0.299R+0.587G+0.114B, OpenCV area resize 210x160->84x84",
            position_units="84x84 observation pixels, (y, x) of the sprite centre",
            position_cell_px=self.position_cell_px,
            has_rooms=self.has_rooms,
            ram_addresses=dict(x=lay.x_addr, y=lay.y_addr, room=lay.room_addr),
            ram_lag_frames=lay.lag_frames,
            ram_source=lay.source,
        )

    def close(self) -> None:
        self._ales = []
        self._closed = True
