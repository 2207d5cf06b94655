"""The agent's position in ALE's RAM: which bytes hold x, y and the room, and how they map to
the screen.

Positions are ``(y, x)`` floats in the pixels of the 84x84 observation: continuous coordinates in which
pixel row ``r`` covers ``[r, r + 1)``, so a sprite whose native (210x160) rows are ``r0..r1`` has its
centre at ``(r0 + r1 + 1) / 2 * 84 / 210`` (columns likewise with ``84 / 160``); values lie in
``[0, 84)`` (clipped, which only RAM glitches would need).

Where the addresses come from
-----------------------------
The byte numbers are those annotated by Anand et al. (2019), "Unsupervised State Representation
Learning in Atari" (AtariARI), in ``atariari/benchmark/ram_annotations.py`` of the repository
mila-iqia/atari-representation-learning:

* Seaquest: player x is byte 70, player y is byte 97.
* MontezumaRevenge: room number is byte 3, player x is byte 42, player y is byte 43.
* Hero: player x is byte 27, player y is byte 31, room (screen within the level) is byte 28.
* Qbert: player x is byte 43, player y is byte 67 (AtariARI also names byte 35 ``player_column``,
  the cube column; it is not used: bytes 43 and 67 are pixel positions that follow Qbert through
  his hops).

Zaxxon and Solaris are not in AtariARI. For Zaxxon the bytes come from the RAM extraction of
OC_Atari (Delfosse et al. 2023, "OCAtari: Object-Centric Atari 2600 Reinforcement Learning
Environments", repository k4ntz/OC_Atari, ``ocatari/ram/zaxxon.py``): the ship's x is byte 32 and
its altitude byte 33. For Solaris no public map of the player's position was found (searched:
AtariARI's ``ram_annotations.py``, every stored version of OC_Atari's ``ocatari/ram`` and
``ocatari/vision``, code and web search for Solaris RAM maps; ALE's own Solaris settings read only
score and lives), so Solaris has no entry and no position.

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

Qbert and Zaxxon were checked the same way with ``tools/calibrate_ram_positions.py`` (which also
reproduces the Seaquest mapping above); other objects share the agent's colour in both games, so
the sprite is the largest 8-connected blob of its colour (``RamLayout.min_blob_pixels``), and the
agreement is given for the frames more than 90 frames from a lost life (a dying sprite need not
follow the RAM) as well as for all frames:

* Qbert (``--game Qbert --frames 20000 --explore``: 20,000 frames of level 1, round 1, from the
  Go-Explore-like search restarting from cells where Qbert was at rest; sprite found on 15,201, of
  which 8,977 away from a lost life, with x 16..141, y 10..175, the whole pyramid): Qbert (colour
  (181, 83, 40), 8 px wide, 17..20 px tall as the hop animates) occupies columns ``x-3 .. x+4`` of
  the frame *after* the RAM was read (one frame of lag, as in MontezumaRevenge); centre column
  ``x + 1``: exact on 99.6% of those frames, largest error 1.5 px. Rows are linear in y but not
  one to one: cubes 28 RAM units apart are drawn 28..30 rows apart, so the fitted centre row is
  ``1.03 y + 1``: within 1 px on 92.6%, within 2 px on 99.4%, largest error 4.5 px (his sprite is
  clipped at the top edge, row 10, as he arrives, and on the bottom row). Near a lost life the
  errors are large (up to 51 px of y, 160 px of x): when Qbert jumps off the pyramid the sprite
  falls faster than byte 67, and off the left edge byte 43 wraps to 162. So the position is the
  sprite's pixel position, not the cube; a cube lookup table is not needed. Caveats for visit
  counts: before Qbert first appears in a game (the first ~150 frames) bytes 43 and 67 read 0
  (the top-left cell), and after a fall byte 67 keeps the value it fell to (153..207 seen) while he
  is off screen. The flying discs flash through Qbert's colour (16 px each, so the blob threshold
  is 30 px); while he rides one the blob includes the disc. Later rounds, whose cubes have other
  colours, were not checked.
* Zaxxon (``--game Zaxxon --frames 20000``: 20,000 frames of a random agent, space and fortress;
  sprite found on 16,305, not found on the 3,492 frames of explosions (byte 102, the ship's
  sprite, = 216); x 16..126, y 10..41, and the ship stops at x 16 and at y 10 and 41): the ship
  (colour (213, 130, 74), 14 px wide, 10 or 12 px tall by its banking sprite) occupies columns
  ``x//2+11 .. x//2+24`` and its bottom row is ``202 - 2y`` on the same frame (no lag). Linear
  with scale 1/2: centre column ``x/2 + 17.75`` is within 0.25 px on 99.4% of the frames (the
  half pixel of ``x//2``). Centre row ``197 - 2y``: exact on 70.9%, within 1 px on 87.1%, within
  2 px on 96.7%: the sprite drawn while banking (byte 102 = 184) is 2 px higher, and a shot
  touching the ship makes the blob 17..20 px tall. The largest errors (69.5 px of y, 108 px of x,
  36 frames, 0.2%) are frames where the ship is over a fortress wall of the same colour, whose
  blob is then taken. The position is the ship's place on the screen: its lateral position and
  altitude (joystick UP dives, i.e. moves it down the screen); how far it has flown into the
  level is not part of it. No rooms.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ConfigError
from ..games import resolve_game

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
    #: ``None``: the sprite is every pixel with its colours. A number: the sprite is the largest
    #: 8-connected blob of them, and is not found when that blob has fewer pixels (for games where
    #: other objects share the agent's colour, e.g. Qbert's flashing discs, Zaxxon's shots).
    min_blob_pixels: int | None = None


# Addresses: AtariARI (Anand et al. 2019, mila-iqia/atari-representation-learning,
# atariari/benchmark/ram_annotations.py). Offsets, scales and lags: fitted on ale-py 0.12.1 against
# the sprite's pixels in getScreenRGB(); the numbers are in the module docstring.
RAM_LAYOUTS: dict[str, RamLayout] = {
    # AtariARI seaquest: player_x 70, player_y 97. Sprite cols x..x+15, rows y+33..y+43, no lag.
    "seaquest": RamLayout(
        rom="seaquest",
        x_addr=70,
        y_addr=97,
        room_addr=None,
        x_scale=1.0,
        x_offset=8.0,
        y_scale=1.0,
        y_offset=38.5,
        lag_frames=0,
        sprite_colours=((187, 187, 53),),
        play_rows=(40, 160),
        source="AtariARI ram_annotations.py (Anand et al. 2019): seaquest player_x=70, player_y=97",
    ),
    # AtariARI hero: player_x 27, player_y 31, room_number 28. Torso cols x+1..x+6, rows
    # 143-y..148-y, no lag.
    "hero": RamLayout(
        rom="hero",
        x_addr=27,
        y_addr=31,
        room_addr=28,
        x_scale=1.0,
        x_offset=4.0,
        y_scale=-1.0,
        y_offset=146.0,
        lag_frames=0,
        sprite_colours=((84, 138, 210),),
        play_rows=(22, 142),
        source="AtariARI ram_annotations.py (Anand et al. 2019): hero player_x=27, player_y=31, "
        "room_number=28 (level_number=117 is not part of the room)",
    ),
    # AtariARI montezumarevenge: room_number 3, player_x 42, player_y 43. Sprite cols x-1..x+6,
    # feet on row 327-y, drawn one frame after the RAM.
    "montezuma_revenge": RamLayout(
        rom="montezuma_revenge",
        x_addr=42,
        y_addr=43,
        room_addr=3,
        x_scale=1.0,
        x_offset=3.0,
        y_scale=-1.0,
        y_offset=318.0,
        lag_frames=1,
        sprite_colours=((200, 72, 72), (210, 182, 86)),
        play_rows=(40, 210),
        source="AtariARI ram_annotations.py (Anand et al. 2019): montezumarevenge room_number=3, "
        "player_x=42, player_y=43",
    ),
    # AtariARI qbert: player_x 43, player_y 67 (pixel positions; player_column 35 is the cube
    # column, not used). Sprite cols x-3..x+4, drawn one frame after the RAM; rows scale 1.03.
    "qbert": RamLayout(
        rom="qbert",
        x_addr=43,
        y_addr=67,
        room_addr=None,
        x_scale=1.0,
        x_offset=1.0,
        y_scale=1.03,
        y_offset=1.0,
        lag_frames=1,
        sprite_colours=((181, 83, 40),),
        play_rows=(10, 210),
        source="AtariARI ram_annotations.py (Anand et al. 2019): qbert player_x=43, player_y=67",
        min_blob_pixels=30,  # the two flying discs flash in Qbert's colour (16 px each)
    ),
    # Not in AtariARI. OC_Atari (Delfosse et al. 2023, k4ntz/OC_Atari, ocatari/ram/zaxxon.py): the
    # player's x is byte 32 and its altitude byte 33. Ship cols x//2+11 .. x//2+24, bottom row
    # 202-2y, no lag.
    "zaxxon": RamLayout(
        rom="zaxxon",
        x_addr=32,
        y_addr=33,
        room_addr=None,
        x_scale=0.5,
        x_offset=17.75,
        y_scale=-2.0,
        y_offset=197.0,
        lag_frames=0,
        sprite_colours=((213, 130, 74),),
        play_rows=(20, 195),
        source="OC_Atari ocatari/ram/zaxxon.py (Delfosse et al. 2023): player x=32, altitude=33 "
        "(not annotated in AtariARI)",
        min_blob_pixels=30,  # the ship's shots and some enemies share its colour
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


def positions_into(layout: RamLayout, rams: np.ndarray, out: np.ndarray, rooms: np.ndarray) -> None:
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
    positions_into(layout, ram, out, rooms)
    return float(out[0, 0]), float(out[0, 1]), int(rooms[0])


def sprite_box(layout: RamLayout, screen: np.ndarray) -> tuple[int, int, int, int] | None:
    """The agent's bounding box ``(top, bottom, left, right)`` (inclusive native rows and columns)
    in a native RGB screen (210, 160, 3), found by its palette colours in the playfield rows, or
    ``None`` when it is not there (see ``RamLayout.min_blob_pixels``)."""
    mask = np.zeros(screen.shape[:2], dtype=bool)
    for colour in layout.sprite_colours:
        mask |= (screen == np.asarray(colour, dtype=np.uint8)).all(-1)
    lo, hi = layout.play_rows
    mask[:lo] = False
    mask[hi:] = False
    if not mask.any():
        return None
    if layout.min_blob_pixels is not None:
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        best = 1 + int(np.argmax(stats[1:count, cv2.CC_STAT_AREA]))
        if stats[best, cv2.CC_STAT_AREA] < layout.min_blob_pixels:
            return None
        left, top, width, height = (int(v) for v in stats[best, :4])
        return top, top + height - 1, left, left + width - 1
    rows, cols = np.nonzero(mask)
    return int(rows.min()), int(rows.max()), int(cols.min()), int(cols.max())


def find_sprite(game: str | RamLayout, screen: np.ndarray) -> tuple[float, float] | None:
    """Locate the agent in a native RGB screen (210, 160, 3) by its palette colours.

    Returns the centre of the sprite's bounding box (:func:`sprite_box`) as ``(y, x)`` in 84x84
    observation pixels, or ``None`` when it is not found. This is the measurement the calibration
    used; it is only reliable where nothing else on the screen has the agent's colours (true in
    Seaquest and in MontezumaRevenge's first room) or, with ``min_blob_pixels``, where what else
    has them is smaller than the agent and does not touch it.
    """
    layout = game if isinstance(game, RamLayout) else ram_layout(game)
    box = sprite_box(layout, screen)
    if box is None:
        return None
    top, bottom, left, right = box
    return screen_to_obs((top + bottom + 1) / 2, (left + right + 1) / 2)
