"""The agent's position read from ALE's RAM, and a vector env that reports it.

Coverage measurements (how much of a game's screen, and which rooms, the agent has visited) need
the agent's position, which ALE's C++ vector env cannot give: it hides the emulators' RAM. This
module has two parts.

* A table (:data:`RAM_LAYOUTS`) of the RAM bytes that hold the agent's x, y and, for
  MontezumaRevenge and Hero, the room, with the mapping of those bytes to the sprite's centre on
  the screen, and :func:`position_from_ram` which applies it. Positions are ``(y, x)`` floats in the pixels of
  the 84x84 observation: continuous coordinates in which pixel row ``r`` covers ``[r, r + 1)``, so
  a sprite whose native (210x160) rows are ``r0..r1`` has its centre at
  ``(r0 + r1 + 1) / 2 * 84 / 210`` (columns likewise with ``84 / 160``); values lie in ``[0, 84)``
  (clipped, which only RAM glitches would need).
* :class:`RamAtariVecEnv`, the project's vector-env protocol (``envs.VecEnv``) run as ``N`` plain
  ``ale_py.ALEInterface`` emulators in a Python loop, so that it can read RAM after every step.

Where the addresses come from
-----------------------------
The byte numbers are those annotated by Anand et al. (2019), "Unsupervised State Representation
Learning in Atari" (AtariARI), in ``atariari/benchmark/ram_annotations.py`` of the repository
mila-iqia/atari-representation-learning:

* Seaquest: player x is byte 70, player y is byte 97.
* MontezumaRevenge: room number is byte 3, player x is byte 42, player y is byte 43.
* Hero: player x is byte 27, player y is byte 31, room (screen within the level) is byte 28.

Each was then checked, and the screen mapping fitted, on ale-py 0.12.1 by locating the agent's
sprite by its exact palette colour in ``ALEInterface.getScreenRGB()`` (frame skip 1, no sticky
actions) and comparing it with the RAM (in native 210x160 screen pixels):

* Seaquest (2,408 frames of a random agent, x 21..134, y 13..108, the whole reachable range): the
  submarine (colour (187, 187, 53), 16x11 px) occupies columns ``x .. x+15`` and rows
  ``y+33 .. y+43`` of the screen of the frame after which the RAM was read (no lag). Centre: column ``x + 8``, row
  ``y + 38.5``. Columns were exact on 2,392 of the 2,408 frames (else 1 px off) and the top row on
  2,335; the only larger error is at the surface (y = 13), where the lower part of the submarine
  is hidden and the visible part's centre is 2 px higher. Largest error 2.5 px native.
* MontezumaRevenge (45,136 frames of room 1 from a Go-Explore-like random search, which covered
  the room: x 9..145, y 148..252): Panama Joe (colours (200, 72, 72) and (210, 182, 86), 8 px
  wide, 20 px tall when standing) has his feet on row ``327 - y`` and occupies columns
  ``x-1 .. x+6``, where x, y are read one frame *before* the frame drawn: the sprite is drawn where
  the RAM said one frame earlier (with the same frame's RAM the error reaches 9.5 px when he jumps
  or falls). Centre: column ``x + 3``, row ``318 - y`` (the standing sprite's; the crouching or
  jumping sprite is 14 px tall and its centre is 3 px lower). With the one-frame lag the feet
  row was exact on all 45,136 frames and the column within 0.5 px. Byte 3 reads 1 at the start
  of every game: the start room, numbered 1 in the usual 0..23 numbering of the pyramid. The
  search never left room 1, so a change of the room byte was not observed here.
* Hero (49,168 frames of screens 0 and 1 of level 1, same search, x 15..137, y 7..128): the
  hero's blue torso (colour (84, 138, 210), 6x6 px; the whole sprite, propeller to boots, spans
  rows from 8 above to 15 below the torso's top row) occupies columns ``x+1 .. x+6`` and rows
  ``143-y .. 148-y`` of the same frame's screen (no lag): exactly on 47,571 frames (97%), within
  1 px on 48,323 (98%); all the rest (up to 5 px) have y 120..129, the hero at the top edge of the
  playfield, partly hidden, as he enters a screen from above. The reference point is the torso's centre: column
  ``x + 4``, row ``146 - y``. The room byte read 0 on the first screen and 1 on the second; it
  counts screens within a level, so rooms of different levels (byte 117) share numbers.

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

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .config import ConfigError
from .envs import AtariVecEnv, resolve_game

OBS_SIZE = 84
SCREEN_HEIGHT, SCREEN_WIDTH = 210, 160
#: The side, in 84x84 observation pixels, of a coverage cell: the screen is a 10x10 grid.
POSITION_CELL_PX = OBS_SIZE / 10
#: Positions are clipped to [0, _POS_MAX] so that floor(position / POSITION_CELL_PX) is 0..9.
_POS_MAX = float(np.nextafter(np.float32(OBS_SIZE), np.float32(0)))


@dataclass(frozen=True)
class RamLayout:
    """Where one game keeps the agent's position in RAM, and how it maps to the screen.

    The sprite's centre in native screen pixels (continuous coordinates, row ``r`` covers
    ``[r, r+1)``) is ``row = y_scale * ram[y_addr] + y_offset``, ``col = x_scale * ram[x_addr] +
    x_offset``, measured on the frame displayed ``lag_frames`` frames after the RAM was read.
    """

    rom: str
    x_addr: int
    y_addr: int
    room_addr: int | None
    x_scale: float
    x_offset: float
    y_scale: float
    y_offset: float
    lag_frames: int
    #: Exact RGB palette colours of the agent's sprite (what the calibration looked for).
    sprite_colours: tuple[tuple[int, int, int], ...]
    #: Native screen rows that hold the playfield (the sprite is searched there only).
    play_rows: tuple[int, int]
    source: str


# Addresses: AtariARI (Anand et al. 2019, mila-iqia/atari-representation-learning,
# atariari/benchmark/ram_annotations.py). Offsets, scales and lags: fitted on ale-py 0.12.1 against
# the sprite's pixels in getScreenRGB(); the numbers are in the module docstring.
RAM_LAYOUTS: dict[str, RamLayout] = {
    # AtariARI seaquest: player_x 70, player_y 97. Sprite cols x..x+15, rows y+33..y+43, no lag.
    "seaquest": RamLayout(
        rom="seaquest", x_addr=70, y_addr=97, room_addr=None,
        x_scale=1.0, x_offset=8.0, y_scale=1.0, y_offset=38.5, lag_frames=0,
        sprite_colours=((187, 187, 53),), play_rows=(40, 160),
        source="AtariARI ram_annotations.py (Anand et al. 2019): seaquest player_x=70, player_y=97",
    ),
    # AtariARI hero: player_x 27, player_y 31, room_number 28. Torso cols x+1..x+6, rows
    # 143-y..148-y, no lag.
    "hero": RamLayout(
        rom="hero", x_addr=27, y_addr=31, room_addr=28,
        x_scale=1.0, x_offset=4.0, y_scale=-1.0, y_offset=146.0, lag_frames=0,
        sprite_colours=((84, 138, 210),), play_rows=(22, 142),
        source="AtariARI ram_annotations.py (Anand et al. 2019): hero player_x=27, player_y=31, "
               "room_number=28 (level_number=117 is not part of the room)",
    ),
    # AtariARI montezumarevenge: room_number 3, player_x 42, player_y 43. Sprite cols x-1..x+6,
    # feet on row 327-y, drawn one frame after the RAM.
    "montezuma_revenge": RamLayout(
        rom="montezuma_revenge", x_addr=42, y_addr=43, room_addr=3,
        x_scale=1.0, x_offset=3.0, y_scale=-1.0, y_offset=318.0, lag_frames=1,
        sprite_colours=((200, 72, 72), (210, 182, 86)), play_rows=(40, 210),
        source="AtariARI ram_annotations.py (Anand et al. 2019): montezumarevenge room_number=3, "
               "player_x=42, player_y=43",
    ),
}


def ram_layout(game: str) -> RamLayout:
    """The :class:`RamLayout` of a game (any name ``envs.resolve_game`` takes).

    Raises :class:`ConfigError` for an unknown game or one whose RAM layout is not in the table.
    """
    rom = resolve_game(game)
    if rom not in RAM_LAYOUTS:
        raise ConfigError(
            f"no RAM position table for {game!r} (ROM {rom!r}): positions are known for "
            f"{', '.join(sorted(RAM_LAYOUTS))}"
        )
    return RAM_LAYOUTS[rom]


def positions_supported(game: str) -> bool:
    """Whether :class:`RamAtariVecEnv` can report positions for ``game`` (False for unknown names)."""
    try:
        ram_layout(game)
    except ConfigError:
        return False
    return True


def screen_to_obs(row: float, col: float) -> tuple[float, float]:
    """Native (210x160) continuous screen coordinates -> 84x84 observation coordinates."""
    return row * OBS_SIZE / SCREEN_HEIGHT, col * OBS_SIZE / SCREEN_WIDTH


def _positions(layout: RamLayout, rams: np.ndarray, out: np.ndarray, rooms: np.ndarray) -> None:
    """rams uint8 (N, 128) -> out float32 (N, 2) (y, x) in obs pixels, rooms int64 (N,)."""
    rams = rams.astype(np.float64)
    row = layout.y_scale * rams[:, layout.y_addr] + layout.y_offset
    col = layout.x_scale * rams[:, layout.x_addr] + layout.x_offset
    out[:, 0] = np.clip(row * (OBS_SIZE / SCREEN_HEIGHT), 0.0, _POS_MAX)
    out[:, 1] = np.clip(col * (OBS_SIZE / SCREEN_WIDTH), 0.0, _POS_MAX)
    rooms[:] = 0 if layout.room_addr is None else rams[:, layout.room_addr].astype(np.int64)


def position_from_ram(game: str | RamLayout, ram: np.ndarray) -> tuple[float, float, int]:
    """One RAM (uint8 (128,)) -> ``(y, x, room)``: the sprite centre in 84x84 obs pixels, room.

    ``room`` is 0 for games without rooms. The position is where the sprite is drawn
    ``layout.lag_frames`` frames after this RAM (1 for MontezumaRevenge, else 0); clipped
    to ``[0, 84)``.
    """
    layout = game if isinstance(game, RamLayout) else ram_layout(game)
    ram = np.asarray(ram, dtype=np.uint8).reshape(1, -1)
    out, rooms = np.zeros((1, 2), np.float32), np.zeros(1, np.int64)
    _positions(layout, ram, out, rooms)
    return float(out[0, 0]), float(out[0, 1]), int(rooms[0])


def find_sprite(game: str | RamLayout, screen: np.ndarray) -> tuple[float, float] | None:
    """Locate the agent in a native RGB screen (210, 160, 3) by its palette colours.

    Returns the centre of the bounding box of the sprite's pixels in the playfield as ``(y, x)``
    in 84x84 observation pixels, or ``None`` when no pixel has the colours. This is the
    measurement the calibration used; it is only reliable where nothing else on the screen has
    the agent's colours (true in Seaquest and in MontezumaRevenge's first room).
    """
    layout = game if isinstance(game, RamLayout) else ram_layout(game)
    mask = np.zeros(screen.shape[:2], dtype=bool)
    for colour in layout.sprite_colours:
        mask |= (screen == np.asarray(colour, dtype=np.uint8)).all(-1)
    lo, hi = layout.play_rows
    mask[:lo] = False
    mask[hi:] = False
    if not mask.any():
        return None
    rows, cols = np.nonzero(mask)
    return screen_to_obs((rows.min() + rows.max() + 1) / 2, (cols.min() + cols.max() + 1) / 2)


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


class RamAtariVecEnv:
    """``N`` ALE emulators stepped in a Python loop, with the agent's position from RAM.

    The protocol of ``envs.AtariVecEnv``'s RGB path (protocol.md, Environment protocol):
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

    def __init__(self, game: str, num_envs: int, with_rgb: bool = False, sticky_action_prob: float = 0.25,
                 frame_skip: int = 4, max_episode_steps: int = 4500) -> None:
        import ale_py
        from ale_py import roms

        self.layout = ram_layout(game)  # raises ConfigError for unknown or unsupported games
        self.game = game
        self.rom = self.layout.rom
        self.num_envs = _check_int("num_envs", num_envs, 1)
        self.frame_skip = _check_int("frame_skip", frame_skip, 1)
        self.max_episode_steps = _check_int("max_episode_steps", max_episode_steps, 1)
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
        _positions(self.layout, self._rams, self._position, self._room)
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
        _positions(self.layout, self._rams, self._position, self._room)
        final_position, final_room = self._position.copy(), self._room.copy()
        obs = self._stack.copy()
        if ended:
            final_obs = obs.copy()
            for i in ended:
                self._reset_one(i)
                lives[i] = self._ales[i].lives()
            _positions(self.layout, self._rams, self._position, self._room)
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

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """The current ``(position float32 (N, 2), room int64 (N,))`` (as in the last info)."""
        return self._position.copy(), self._room.copy()

    def settings(self) -> dict[str, Any]:
        """Every setting that decides the environment's behaviour, resolved, JSON-serialisable."""
        import ale_py

        lay = self.layout
        return dict(
            backend="ram", game=self.rom, num_envs=self.num_envs, with_rgb=self.provides_rgb,
            repeat_action_probability=self.sticky_action_prob,
            sticky_variant="ALE per-frame repeat_action_probability",
            frameskip=self.frame_skip, maxpool=True, noop_max=0, use_fire_reset=False,
            episodic_life=False, reward_clipping=False, max_episode_steps=self.max_episode_steps,
            max_num_frames_per_episode=self.max_episode_steps * self.frame_skip,
            full_action_space=False, autoreset_mode="SameStep", action_meanings=self.action_meanings,
            ale_py_version=ale_py.__version__, observation="4x84x84 gray uint8",
            rgb_for_idm=self.provides_rgb,
            gray_from_rgb="0.299R+0.587G+0.114B, OpenCV area resize 210x160->84x84",
            position_units="84x84 observation pixels, (y, x) of the sprite centre",
            position_cell_px=self.position_cell_px, has_rooms=self.has_rooms,
            ram_addresses=dict(x=lay.x_addr, y=lay.y_addr, room=lay.room_addr),
            ram_lag_frames=lay.lag_frames, ram_source=lay.source,
        )

    def close(self) -> None:
        self._ales = []
        self._closed = True
