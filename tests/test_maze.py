"""Tests for the SpriteMaze synthetic pixel environment (partaware.envs.maze)."""

from __future__ import annotations

import json
import warnings

import gymnasium
import numpy as np
import pytest

from partaware.envs.maze import (
    AGENT_LEVEL,
    ENV_ID,
    SpriteMazeEnv,
    SpriteMazeVecEnv,
    register_sprite_maze,
)

DELTAS = {1: (-1, 0), 2: (1, 0), 3: (0, -1), 4: (0, 1)}


def rollout(env: SpriteMazeVecEnv, seed: int, actions: np.ndarray):
    """Reset with ``seed``, step through ``actions`` (T, N); return stacked results."""
    obs0 = env.reset(seed)
    obs, rews, terms, truncs, pos, dpos = [obs0], [], [], [], [], []
    for a in actions:
        o, r, te, tr, info = env.step(a)
        obs.append(o)
        rews.append(r)
        terms.append(te)
        truncs.append(tr)
        pos.append(info["position"])
        dpos.append(info["distractor_positions"])
    return tuple(np.stack(x) for x in (obs, rews, terms, truncs, pos, dpos))


def agent_pixels(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the agent sprite in one 84x84 gray frame (unique 255 level)."""
    return np.nonzero(frame == AGENT_LEVEL)


# --------------------------------------------------------------------- shapes
def test_shapes_and_dtypes():
    n = 3
    env = SpriteMazeVecEnv(n)
    assert env.num_envs == n and env.num_actions == 5 and env.provides_rgb is True
    obs = env.reset(0)
    assert obs.shape == (n, 4, 84, 84) and obs.dtype == np.uint8
    # on reset the whole stack is the first frame
    assert all(np.array_equal(obs[:, i], obs[:, -1]) for i in range(4))
    o, r, te, tr, info = env.step(np.zeros(n, dtype=np.int64))
    assert o.shape == (n, 4, 84, 84) and o.dtype == np.uint8
    assert r.shape == (n,) and r.dtype == np.float32
    assert te.shape == (n,) and te.dtype == np.bool_
    assert tr.shape == (n,) and tr.dtype == np.bool_
    assert info["position"].shape == (n, 2) and info["position"].dtype == np.int64
    assert info["final_obs"].shape == (n, 4, 84, 84) and info["final_obs"].dtype == np.uint8
    assert info["distractor_positions"].shape == (n, 3, 2)
    img = env.rgb()
    assert img.shape == (n, 3, 160, 160) and img.dtype == np.uint8
    # the settings are JSON-serialisable and rebuild an identical env
    s = env.settings()
    assert json.loads(json.dumps(s)) == s
    clone = SpriteMazeVecEnv(**s)
    assert np.array_equal(clone.reset(0), env.reset(0))
    env.close()


def test_frame_stack_shifts():
    env = SpriteMazeVecEnv(2)
    prev = env.reset(1)
    for _ in range(6):
        o, *_ = env.step(np.array([0, 0]))
        # oldest frame dropped, newest appended at index -1
        assert np.array_equal(o[:, :3], prev[:, 1:])
        prev = o


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(num_envs=0),
        dict(num_envs=2.5),
        dict(num_envs=True),
        dict(num_envs=1, maze_size=1),
        dict(num_envs=1, maze_size=20),  # 4-px cells cannot hold a 3-px sprite
        dict(num_envs=1, sprite_size=0),
        dict(num_envs=1, max_episode_steps=0),
        dict(num_envs=1, num_distractors=-1),
        dict(num_envs=1, loop_fraction=1.5),
        dict(num_envs=1, distractor_turn_prob=float("nan")),
        dict(num_envs=1, distractor_speed=0),
        dict(num_envs=1, distractor_brightness=255),
        dict(num_envs=1, layout_candidates=0),
    ],
)
def test_bad_params_raise(kwargs):
    with pytest.raises(ValueError):
        SpriteMazeVecEnv(**kwargs)


def test_bad_actions_and_order():
    env = SpriteMazeVecEnv(2)
    with pytest.raises(RuntimeError):
        env.step(np.array([0, 0]))
    env.reset(0)
    with pytest.raises(ValueError):
        env.step(np.array([0, 5]))
    with pytest.raises(ValueError):
        env.step(np.array([0, 0, 0]))


# --------------------------------------------------------------------- determinism
def test_determinism_same_seed():
    n, t = 4, 200
    acts = np.random.default_rng(7).integers(0, 5, size=(t, n))
    a = rollout(SpriteMazeVecEnv(n), 123, acts)
    b = rollout(SpriteMazeVecEnv(n), 123, acts)
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_different_seeds_differ():
    n, t = 2, 50
    acts = np.zeros((t, n), dtype=np.int64)
    *_, d1 = rollout(SpriteMazeVecEnv(n), 1, acts)
    *_, d2 = rollout(SpriteMazeVecEnv(n), 2, acts)
    assert not np.array_equal(d1, d2)
    # and the distractors actually move
    assert np.any(d1[1:] != d1[:-1])


def test_distractors_ignore_actions():
    n, t = 3, 300
    rng = np.random.default_rng(0)
    # short episodes so that autoresets happen at action-dependent times too
    kw = dict(num_envs=n, max_episode_steps=37)
    *_, pa, da = rollout(SpriteMazeVecEnv(**kw), 5, rng.integers(0, 5, size=(t, n)))
    *_, pb, db = rollout(SpriteMazeVecEnv(**kw), 5, rng.integers(0, 5, size=(t, n)))
    assert not np.array_equal(pa, pb)  # the agents did different things ...
    assert np.array_equal(da, db)  # ... the distractors did not care


# --------------------------------------------------------------------- movement
def test_moves_follow_actions_and_walls():
    env = SpriteMazeVecEnv(1)
    open_ = env.open_moves
    start = np.array(env.start)
    # outer border: up and left of (0, 0) are walls
    assert not open_[0, 0, 1] and not open_[0, 0, 3]
    for a in (1, 2, 3, 4):
        env.reset(0)
        _, _, _, _, info = env.step(np.array([a]))
        pos = info["position"][0]
        if open_[0, 0, a]:
            assert np.array_equal(pos - start, DELTAS[a])
        else:
            assert np.array_equal(pos, start)
    # at least one way out of the start (the maze is connected)
    assert open_[0, 0, 2] or open_[0, 0, 4]
    env.reset(0)
    _, _, _, _, info = env.step(np.array([0]))
    assert np.array_equal(info["position"][0], start)  # noop stays


def test_random_walk_respects_walls_and_sprite_in_cell():
    env = SpriteMazeVecEnv(4)
    open_ = env.open_moves
    rng = np.random.default_rng(3)
    env.reset(9)
    pos = env.positions().position
    s = env.sprite_size
    for _ in range(300):
        a = rng.integers(0, 5, size=4)
        obs, _, te, tr, info = env.step(a)
        new = info["final_position"]
        for i in range(4):
            expected = pos[i] + (np.array(DELTAS[a[i]]) if a[i] and open_[pos[i][0], pos[i][1], a[i]] else 0)
            assert np.array_equal(new[i], expected)
            # the gray sprite (exactly s*s pixels at 255) lies in the cell of info["position"]
            rows, cols = agent_pixels(obs[i, -1])
            assert rows.size == s * s
            y0, y1, x0, x1 = env.cell_bounds(*info["position"][i])
            assert rows.min() >= y0 and rows.max() < y1 and cols.min() >= x0 and cols.max() < x1
        pos = info["position"]


def test_sprite_centred_in_cell():
    env = SpriteMazeVecEnv(1)
    obs = env.reset(0)
    rows, cols = agent_pixels(obs[0, -1])
    y0, y1, x0, x1 = env.cell_bounds(0, 0)
    assert env.cell_px == 12 and rows.size == 9
    assert abs((rows.min() + rows.max()) / 2 - (y0 + y1 - 1) / 2) <= 0.5
    assert abs((cols.min() + cols.max()) / 2 - (x0 + x1 - 1) / 2) <= 0.5
    # the RGB render shows the agent in red at the same place (scaled 84 -> 160)
    img = env.rgb()[0]
    red = (img[0] == 255) & (img[1] == 40) & (img[2] == 40)
    ry, rx = np.nonzero(red)
    assert ry.size > 0
    scale = 160 / 84
    assert abs(ry.mean() - rows.mean() * scale) < 2 and abs(rx.mean() - cols.mean() * scale) < 2


# --------------------------------------------------------------------- episodes
def test_goal_reward_terminates_with_autoreset():
    env = SpriteMazeVecEnv(2)
    path = env.shortest_path_actions()
    assert len(path) >= 2 * (env.maze_size - 1)
    env.reset(4)
    for k, a in enumerate(path):
        # env 0 follows the path, env 1 idles
        obs, r, te, tr, info = env.step(np.array([a, 0]))
        if k < len(path) - 1:
            assert r[0] == 0 and not te[0]
    assert r[0] == 1.0 and te[0] and not tr[0]
    assert r[1] == 0.0 and not te[1] and not tr[1]
    # same-step autoreset: new episode's position and a fresh stack
    assert np.array_equal(info["position"][0], env.start)
    assert np.array_equal(info["final_position"][0], env.goal)
    assert all(np.array_equal(obs[0, i], obs[0, -1]) for i in range(4))
    rows, _ = agent_pixels(obs[0, -1])
    y0, y1, _, _ = env.cell_bounds(*env.start)
    assert y0 <= rows.min() and rows.max() < y1
    # final_obs holds the terminal picture: the agent at the goal
    rows, cols = agent_pixels(info["final_obs"][0, -1])
    y0, y1, x0, x1 = env.cell_bounds(*env.goal)
    assert rows.min() >= y0 and rows.max() < y1 and cols.min() >= x0 and cols.max() < x1
    assert info["episode_return"][0] == 1.0 and info["episode_length"][0] == len(path)
    # the non-ended env's final_obs row is its current obs
    assert np.array_equal(info["final_obs"][1], obs[1])


def test_truncation_at_max_steps():
    env = SpriteMazeVecEnv(2, max_episode_steps=5)
    env.reset(0)
    for k in range(1, 12):
        _, r, te, tr, info = env.step(np.array([0, 0]))
        assert not te.any() and (r == 0).all()
        assert tr.all() == (k % 5 == 0)
        if k % 5 == 0:
            assert (info["episode_length"] == 5).all()
            assert (info["position"] == np.array(env.start)).all()


def test_goal_on_last_step_is_terminated_not_truncated():
    env = SpriteMazeVecEnv(1)
    path = env.shortest_path_actions()
    env = SpriteMazeVecEnv(1, max_episode_steps=len(path))
    env.reset(0)
    for a in path:
        _, r, te, tr, _ = env.step(np.array([a]))
    assert r[0] == 1.0 and te[0] and not tr[0]


# --------------------------------------------------------------------- state
def test_get_set_state_round_trip():
    n, k, m = 3, 40, 60
    kw = dict(num_envs=n, max_episode_steps=25)
    rng = np.random.default_rng(11)
    acts = rng.integers(0, 5, size=(k + m, n))
    env = SpriteMazeVecEnv(**kw)
    env.reset(77)
    for a in acts[:k]:
        env.step(a)
    state = env.get_state()
    ref = [env.step(a) for a in acts[k:]]
    ref_rgb = env.rgb()

    fresh = SpriteMazeVecEnv(**kw)  # never reset: set_state alone must suffice
    fresh.set_state(state)
    got = [fresh.step(a) for a in acts[k:]]
    for (o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2) in zip(ref, got):
        assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
        assert np.array_equal(te1, te2) and np.array_equal(tr1, tr2)
        for key in ("position", "distractor_positions", "final_obs"):
            assert np.array_equal(i1[key], i2[key])
    assert np.array_equal(ref_rgb, fresh.rgb())

    # the state is a snapshot: stepping the original after get_state did not alter it
    again = SpriteMazeVecEnv(**kw)
    again.set_state(state)
    assert np.array_equal(again.step(acts[k])[0], ref[0][0])

    with pytest.raises(ValueError):
        SpriteMazeVecEnv(num_envs=n, max_episode_steps=26).set_state(state)


# --------------------------------------------------------------------- gymnasium
def test_gymnasium_make_and_check_env():
    from gymnasium.utils.env_checker import check_env

    register_sprite_maze()  # idempotent
    register_sprite_maze()
    env = gymnasium.make(ENV_ID)
    assert env.observation_space.shape == (4, 84, 84)
    assert env.action_space == gymnasium.spaces.Discrete(5)
    # check the raw env (check_env only warns that make()'s wrappers are present);
    # any checker warning on the raw env is a failure
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
        check_env(gymnasium.make(ENV_ID, render_mode="rgb_array").unwrapped)
    obs, info = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    assert info["position"].tolist() == [0, 0]
    env.close()


def test_gymnasium_render_and_episode_end():
    env = gymnasium.make(ENV_ID, render_mode="rgb_array")
    inner = env.unwrapped
    assert isinstance(inner, SpriteMazeEnv)
    obs, _ = env.reset(seed=3)
    frame = env.render()
    assert frame.shape == (160, 160, 3) and frame.dtype == np.uint8
    for a in inner.vec.shortest_path_actions():
        obs, r, te, tr, info = env.step(a)
    assert r == 1.0 and te is True and tr is False
    # no autoreset in the single env: terminal obs and position
    assert info["position"].tolist() == list(inner.vec.goal)
    rows, _ = agent_pixels(obs[-1])
    y0, y1, _, _ = inner.vec.cell_bounds(*inner.vec.goal)
    assert rows.min() >= y0 and rows.max() < y1
    assert env.render().shape == (160, 160, 3)
    env.close()
