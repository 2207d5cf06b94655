"""Agent positions from ALE RAM (atari_ram.py): the address table, the screen mapping, the env."""

import json

import numpy as np
import pytest

from conftest import tiny_config
from partaware.config import ConfigError
from partaware.envs.atari_ram import (
    POSITION_CELL_PX,
    RAM_LAYOUTS,
    RamAtariVecEnv,
    find_sprite,
    position_from_ram,
    positions_supported,
    ram_layout,
)
from partaware.envs.ram_positions import sprite_box

# Largest distance, in 84x84 observation pixels, between the RAM-derived position and the centre of
# the sprite found by its colours, measured over thousands of frames (see atari_ram's docstring):
# y up to 1.2 (MontezumaRevenge's crouching/climbing sprite; Seaquest's half-hidden submarine at the
# surface), x up to 0.53.
TOL_Y, TOL_X = 1.3, 0.6

# Scripted inputs (action name, agent steps) from a fixed seed without sticky actions: each moves the
# agent right and then left (and down where the first screen allows it) without dying.
SCRIPTS = {
    # Seaquest's submarine cannot move for the first ~40 steps; then it dives and moves sideways.
    "Seaquest": [("NOOP", 40), ("DOWN", 6), ("RIGHT", 5), ("LEFT", 8)],
    # Panama Joe's platform ends about 3 steps to the right; the ladder below it is in the middle.
    "MontezumaRevenge": [("NOOP", 1), ("RIGHT", 2), ("LEFT", 5), ("RIGHT", 3), ("DOWN", 6)],
    # The hero flies in from the top for the first ~30 steps.
    "Hero": [("NOOP", 30), ("RIGHT", 4), ("LEFT", 6)],
}


def test_table_and_supported_games():
    assert positions_supported("Seaquest") and positions_supported("MontezumaRevenge")
    assert positions_supported("ALE/Hero-v5") and positions_supported("montezuma_revenge")
    assert not positions_supported("Pong")  # a real ROM, but no RAM table
    assert not positions_supported("SpriteMaze") and not positions_supported("Pong3000")
    # AtariARI (Anand et al. 2019) addresses
    sq, mr = ram_layout("Seaquest"), ram_layout("MontezumaRevenge")
    assert (sq.x_addr, sq.y_addr, sq.room_addr) == (70, 97, None)
    assert (mr.x_addr, mr.y_addr, mr.room_addr) == (42, 43, 3)
    assert set(RAM_LAYOUTS) == {"seaquest", "montezuma_revenge", "hero", "qbert", "zaxxon"}
    qb, zx = ram_layout("Qbert"), ram_layout("ALE/Zaxxon-v5")
    assert (qb.x_addr, qb.y_addr, qb.room_addr, qb.lag_frames) == (43, 67, None, 1)  # AtariARI
    assert (zx.x_addr, zx.y_addr, zx.room_addr, zx.lag_frames) == (32, 33, None, 0)  # OC_Atari
    assert not positions_supported("Solaris")  # no public RAM map of its position was found


def test_bad_game_names_raise_clear_errors():
    with pytest.raises(ConfigError, match="unknown game 'Pong3000'"):
        RamAtariVecEnv("Pong3000", 1)
    with pytest.raises(ConfigError, match="no RAM position table for 'Pong'.*seaquest"):
        RamAtariVecEnv("Pong", 1)


def test_position_from_ram_applies_the_calibration():
    ram = np.zeros(128, dtype=np.uint8)
    ram[70], ram[97] = 76, 13  # Seaquest's submarine at the start: columns 76..91, rows 46..56
    y, x, room = position_from_ram("Seaquest", ram)
    assert (y, x, room) == pytest.approx((51.5 * 84 / 210, 84 * 84 / 160, 0))
    ram[:] = 0
    ram[3], ram[42], ram[43] = 1, 77, 235  # Joe at the start: columns 76..83, rows 73..92 (feet)
    y, x, room = position_from_ram("MontezumaRevenge", ram)
    assert (y, x, room) == pytest.approx((83 * 84 / 210, 80 * 84 / 160, 1))
    ram[43] = 0  # a glitch value far below the screen: clipped so the 10x10 cell stays in 0..9
    y, _, _ = position_from_ram("MontezumaRevenge", ram)
    assert 83.9 < y < 84 and int(y // POSITION_CELL_PX) == 9


@pytest.mark.ale
@pytest.mark.parametrize("game", list(SCRIPTS))
def test_ram_positions_match_the_rendered_sprite(game):
    env = RamAtariVecEnv(game, 1, sticky_action_prob=0.0)
    env.reset(seed=0)
    names = env.action_meanings
    found = steps = 0
    lives = None
    moved: dict[str, list[float]] = {}  # per scripted phase: change of x (RIGHT/LEFT) or y (DOWN)
    for name, k in SCRIPTS[game]:
        start, _ = env.positions()
        for _ in range(k):
            _, _, term, trunc, info = env.step(np.array([names.index(name)]))
            lives = info["lives"][0] if lives is None else lives
            assert not term[0] and not trunc[0] and info["lives"][0] == lives  # the script never dies
            steps += 1
            seen = find_sprite(env.layout, env.screen(0))  # the newest frame, not max-pooled
            if seen is None:
                continue  # e.g. the hero is still above the top of the screen
            found += 1
            y, x = info["position"][0]
            assert abs(y - seen[0]) <= TOL_Y and abs(x - seen[1]) <= TOL_X, (name, (y, x), seen)
        end, _ = env.positions()
        if name != "NOOP":
            axis = 0 if name == "DOWN" else 1
            moved.setdefault(name, []).append(end[0, axis] - start[0, axis])
    assert found >= steps - 10
    assert all(d > 2 for d in moved["RIGHT"]), moved  # RIGHT increases x
    assert all(d < -2 for d in moved["LEFT"]), moved  # LEFT decreases it
    assert all(d > 2 for d in moved.get("DOWN", [])), moved  # DOWN increases y (the row)
    env.close()


@pytest.mark.ale
def test_montezuma_starts_in_room_1_and_seaquest_has_no_rooms():
    env = RamAtariVecEnv("MontezumaRevenge", 2)
    assert env.has_rooms
    env.reset(seed=1)
    pos, room = env.positions()
    # RAM byte 3 (AtariARI room_number) is 1 at the start: level 1 begins in room 1, the middle room of
    # the pyramid's top row (rooms 0..23).
    assert room.tolist() == [1, 1]
    _, _, _, _, info = env.step(np.zeros(2, dtype=np.int64))
    assert info["room"].tolist() == [1, 1] and info["room"].dtype == np.int64
    env.close()
    sq = RamAtariVecEnv("Seaquest", 1)
    sq.reset(seed=1)
    assert not sq.has_rooms and sq.positions()[1].tolist() == [0]
    sq.close()


@pytest.mark.ale
def test_shapes_dtypes_settings_and_rgb():
    env = RamAtariVecEnv("Seaquest", 3, with_rgb=True)
    assert env.num_actions == 18 and env.provides_rgb and env.position_cell_px == pytest.approx(8.4)
    assert pytest.approx(84) == POSITION_CELL_PX * 10
    obs = env.reset(seed=0)
    assert obs.shape == (3, 4, 84, 84) and obs.dtype == np.uint8 and (obs[:, :3] == 0).all()
    rgb = env.rgb()
    assert rgb.shape == (3, 3, 160, 160) and rgb.dtype == np.uint8
    obs, rew, term, trunc, info = env.step(np.array([0, 3, 4]))
    assert obs.shape == (3, 4, 84, 84) and obs.dtype == np.uint8
    assert rew.shape == (3,) and rew.dtype == np.float32
    assert term.dtype == bool and trunc.dtype == bool and term.shape == trunc.shape == (3,)
    for key, shape, dtype in [
        ("position", (3, 2), np.float32),
        ("final_position", (3, 2), np.float32),
        ("room", (3,), np.int64),
        ("final_room", (3,), np.int64),
        ("final_obs", (3, 4, 84, 84), np.uint8),
        ("lives", (3,), np.int64),
    ]:
        assert info[key].shape == shape and info[key].dtype == dtype, key
    assert ((info["position"] >= 0) & (info["position"] < 84)).all()
    assert env.with_rgb is True
    s = env.settings()
    assert s["backend"] == "ram" and s["game"] == "seaquest" and s["full_action_space"] is False
    assert s["repeat_action_probability"] == 0.25 and s["frameskip"] == 4 and s["max_episode_steps"] == 4500
    json.dumps(s)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match=r"\[0, 18\)"):
        env.step(np.array([0, 0, 18]))
    env.close()
    plain = RamAtariVecEnv("Seaquest", 1)
    assert not plain.provides_rgb
    plain.reset(seed=0)
    with pytest.raises(RuntimeError, match="with_rgb=False"):
        plain.rgb()
    plain.close()


@pytest.mark.ale
def test_seeded_runs_are_identical_and_env_i_gets_seed_plus_i():
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 18, (40, 2))
    a, b = RamAtariVecEnv("MontezumaRevenge", 2), RamAtariVecEnv("MontezumaRevenge", 2)
    single = RamAtariVecEnv("MontezumaRevenge", 1)  # seeded 4 = 3 + 1: env 1 of the others
    oa, ob, os_ = a.reset(seed=3), b.reset(seed=3), single.reset(seed=4)
    assert np.array_equal(oa, ob) and np.array_equal(oa[1:], os_)
    first = []
    for act in actions:
        ra, rb, rs = a.step(act), b.step(act), single.step(act[1:])
        first.append(ra[0])
        assert np.array_equal(ra[0], rb[0]) and np.array_equal(ra[1], rb[1])
        assert np.array_equal(ra[4]["position"], rb[4]["position"])
        assert np.array_equal(ra[0][1:], rs[0]) and np.array_equal(ra[4]["position"][1:], rs[4]["position"])
    # Resetting the same env with the same seed replays the run.
    assert np.array_equal(b.reset(seed=3), oa)
    for act, obs in zip(actions[:10], first):
        assert np.array_equal(b.step(act)[0], obs)
    # A sticky-action run from another seed diverges from this one (same actions).
    c = RamAtariVecEnv("MontezumaRevenge", 2)
    c.reset(seed=11)
    for act in actions:
        rc = c.step(act)
    assert not np.array_equal(rc[0], ra[0])
    for env in (a, b, single, c):
        env.close()


@pytest.mark.ale
def test_autoreset_gives_final_obs_and_new_episode_position():
    env = RamAtariVecEnv("MontezumaRevenge", 2, sticky_action_prob=0.0, max_episode_steps=3)
    obs = env.reset(seed=0)
    start, _ = env.positions()
    right = env.action_meanings.index("RIGHT")
    for t in range(3):
        prev = obs
        obs, _, term, trunc, info = env.step(np.full(2, right))
        assert trunc.tolist() == ([True, True] if t == 2 else [False, False]) and not term.any()
    final = info["final_obs"]
    assert np.array_equal(final[:, :3], prev[:, 1:])  # the older frames shifted on
    assert not np.array_equal(final[:, 3], obs[:, 3])  # the ended episode's last frame
    assert (obs[:, :3] == 0).all()  # the new episode's stack starts cleared
    # Joe walked right in the ended episodes and is back at the start in the new ones.
    assert (info["final_position"][:, 1] > start[:, 1] + 2).all()
    assert np.array_equal(info["position"], start) and info["final_room"].tolist() == [1, 1]
    # The new episode's position is where its first frame shows Joe.
    for i in range(2):
        seen = find_sprite(env.layout, env.screen(i))
        y, x = info["position"][i]
        assert abs(seen[0] - y) <= TOL_Y and abs(seen[1] - x) <= TOL_X
    env.close()


@pytest.mark.ale
def test_same_observations_as_the_ale_vector_env_rgb_path(tmp_path):
    """Bit for bit the frames, rewards and episode ends of ``AtariVecEnv(with_rgb=True)`` (sticky 0.25)."""
    from partaware.envs.atari import AtariVecEnv

    ref = AtariVecEnv(tiny_config(tmp_path, num_envs=2, max_episode_steps=30, env_threads=1), with_rgb=True)
    env = RamAtariVecEnv("Seaquest", 2, with_rgb=True, max_episode_steps=30)
    assert env.action_meanings == ref.action_meanings  # ALE's minimal action set
    # seed 0: env 0 keeps the constructor's ROM load, env 1 reloads; both must match ALE's
    assert np.array_equal(ref.reset(seed=0), env.reset(seed=0))
    actions = np.random.default_rng(1).integers(0, 18, (40, 2))
    for act in actions:
        r1, r2 = ref.step(act), env.step(act)
        for k in range(4):
            assert np.array_equal(r1[k], r2[k]), k
        assert np.array_equal(ref.rgb(), env.rgb())
    ref.close()
    env.close()


def test_position_from_ram_for_qbert_and_zaxxon():
    ram = np.zeros(128, dtype=np.uint8)
    ram[43], ram[67] = 77, 25  # Qbert on the top cube: columns 74..81, rows 17..35 (centre 26.5)
    y, x, room = position_from_ram("Qbert", ram)
    assert (y, x, room) == pytest.approx(((1.03 * 25 + 1) * 84 / 210, 78 * 84 / 160, 0))
    assert abs(y - 26.5 * 84 / 210) < 0.2
    ram[:] = 0
    ram[32], ram[33] = 40, 40  # Zaxxon's ship at the start: columns 31..44, rows 111..122
    y, x, room = position_from_ram("Zaxxon", ram)
    assert (y, x, room) == pytest.approx((117 * 84 / 210, 37.75 * 84 / 160, 0))
    ram[32] = 41  # x // 2 + 11 is still 31: the linear map is a quarter pixel off either way
    assert position_from_ram("Zaxxon", ram)[1] == pytest.approx(38.25 * 84 / 160)


def test_largest_blob_ignores_smaller_objects_of_the_agents_colour():
    layout = ram_layout("Qbert")  # min_blob_pixels=30: Qbert's flashing discs have his colour
    screen = np.zeros((210, 160, 3), dtype=np.uint8)
    colour = np.array(layout.sprite_colours[0], dtype=np.uint8)
    screen[60:78, 50:58] = colour  # Qbert: rows 60..77, columns 50..57
    screen[138:140, 12:20] = colour  # the two discs, 16 px each
    screen[138:140, 140:148] = colour
    assert sprite_box(layout, screen) == (60, 77, 50, 57)
    assert find_sprite(layout, screen) == pytest.approx((69 * 84 / 210, 54 * 84 / 160))
    screen[60:78, 50:58] = 0  # only the discs: too small to be Qbert
    assert sprite_box(layout, screen) is None and find_sprite(layout, screen) is None
    # Without a blob threshold (Seaquest) every pixel of the colour counts, as before.
    sub = np.zeros_like(screen)
    sub[50:61, 70:86] = ram_layout("Seaquest").sprite_colours[0]
    sub[55:56, 100:108] = ram_layout("Seaquest").sprite_colours[0]  # a torpedo
    assert sprite_box(ram_layout("Seaquest"), sub) == (50, 60, 70, 107)


# Scripted inputs (action, agent steps, expected sign of the change of (y, x) over the phase, 0 for
# unchecked) from a fixed seed without sticky actions; none of them loses a life.
NEW_GAME_SCRIPTS = {
    # Qbert appears on the top cube after ~37 steps. His joystick is diagonal: RIGHT hops down-right,
    # LEFT up-left, DOWN down-left, UP up-right; a hop takes ~7 steps, finished by the NOOPs.
    "Qbert": [
        ("NOOP", 40, (0, 0)),
        ("RIGHT", 14, (1, 1)),
        ("NOOP", 6, (0, 0)),
        ("LEFT", 7, (-1, -1)),
        ("NOOP", 6, (0, 0)),
        ("DOWN", 7, (1, -1)),
        ("NOOP", 6, (0, 0)),
        ("UP", 7, (-1, 1)),
    ],
    # Zaxxon's ship flies from the start; UP dives (down the screen), DOWN climbs.
    "Zaxxon": [
        ("NOOP", 5, (0, 0)),
        ("RIGHT", 15, (0, 1)),
        ("LEFT", 25, (0, -1)),
        ("UP", 10, (1, 0)),
        ("DOWN", 10, (-1, 0)),
    ],
}


# (y, x) tolerances in observation pixels, tighter than TOL_Y, TOL_X so that a wrong lag fails: on
# these scripts the largest errors are 0.56 and 0 (Qbert; with no lag x would be 0.53 off) and 0.8
# (the banking ship, 2 native rows) and 0.13 (Zaxxon).
NEW_GAME_TOL = {"Qbert": (0.9, 0.3), "Zaxxon": (1.0, 0.3)}


@pytest.mark.ale
@pytest.mark.parametrize("game", list(NEW_GAME_SCRIPTS))
def test_qbert_and_zaxxon_ram_positions_match_the_rendered_sprite(game):
    tol_y, tol_x = NEW_GAME_TOL[game]
    env = RamAtariVecEnv(game, 1, sticky_action_prob=0.0)
    assert not env.has_rooms
    env.reset(seed=0)
    names = env.action_meanings
    found = steps = 0
    lives = None
    for name, k, signs in NEW_GAME_SCRIPTS[game]:
        start, _ = env.positions()
        for _ in range(k):
            _, _, term, trunc, info = env.step(np.array([names.index(name)]))
            lives = info["lives"][0] if lives is None else lives
            assert not term[0] and not trunc[0] and info["lives"][0] == lives  # the script never dies
            steps += 1
            seen = find_sprite(env.layout, env.screen(0))  # the newest frame, not max-pooled
            if seen is None:
                continue  # Qbert has not arrived yet
            found += 1
            y, x = info["position"][0]
            assert abs(y - seen[0]) <= tol_y and abs(x - seen[1]) <= tol_x, (name, (y, x), seen)
        end, _ = env.positions()
        for axis, sign in enumerate(signs):
            if sign:
                assert sign * (end[0, axis] - start[0, axis]) > 2, (name, axis, start, end)
    assert found >= steps - (40 if game == "Qbert" else 0)
    env.close()
