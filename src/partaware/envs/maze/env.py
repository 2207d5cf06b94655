"""SpriteMaze's dynamics: N mazes stepped together with numpy (the trainer's vector-env protocol), and
a gymnasium single env over a 1-env batch (registered as ``partaware/SpriteMaze-v0``)."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np

from ..protocols import Geometry, Positions
from .layout import DELTAS, ascii_layout, check_float, check_int, make_layout, shortest_path
from .render import AGENT_LEVEL, OBS_SIZE, MazeRenderer

ENV_ID = "partaware/SpriteMaze-v0"
FRAME_STACK = 4


class SpriteMazeVecEnv:
    """N independent SpriteMazes stepped together with numpy.

    Protocol (shared with the ALE vector env used by the trainer):

    * ``reset(seed) -> obs`` uint8 (N, 4, 84, 84): a 4-frame stack of 84x84 gray
      pictures, index -1 is the newest; on reset the stack is filled with the first
      frame.
    * ``step(actions) -> (obs, reward, terminated, truncated, info)`` with ``actions``
      int (N,) in [0, 5): 0 noop, 1 up, 2 down, 3 left, 4 right; ``reward`` float32
      (N,), ``terminated``/``truncated`` bool (N,). Same-step autoreset: the obs row of
      an env whose episode just ended is already the first obs of its next episode.
      ``info`` keys (all arrays have leading dim N):

      - ``"final_obs"`` uint8 (N, 4, 84, 84): the last obs of ended episodes (rows of
        envs that did not end hold their current obs). On steps where no env ended it
        *is* the returned ``obs`` array (same object, no copy); otherwise a separate
        array,
      - ``"position"`` int64 (N, 2): the agent's (row, col) cell after the step (of the
        new episode if reset),
      - ``"final_position"`` int64 (N, 2): the cell before any autoreset,
      - ``"distractor_positions"`` int64 (N, K, 2): top-left (y, x) pixel of each
        distractor in the 84x84 picture,
      - ``"episode_return"`` float32 (N,), ``"episode_length"`` int64 (N,): of the
        ended episodes (0 for rows that did not end).
    * ``rgb() -> uint8 (N, 3, 160, 160)``: colour render of the latest frame.
    * ``positions()``, ``frame_positions(position)``, ``geometry()``: the agent's cells and how they lie
      on the picture (``envs.protocols.ReportsPositions``, ``HasGeometry``).
    * ``settings()``: the constructor kwargs (``SpriteMazeVecEnv(**env.settings())``
      rebuilds an identical env).
    * ``get_state()``/``set_state(state)``: everything needed to continue bit-for-bit
      (``envs.protocols.SavesState``).

    Randomness: the layout comes from ``layout_seed``, the background texture from
    ``seed_texture`` (both fixed for the env's life), and the distractor motion from
    one ``np.random.Generator`` seeded by ``reset(seed)``. Distractors consume the same
    number of draws every step for every env and are *not* re-sampled on autoreset,
    so their motion is exactly independent of the actions (and of episode ends). A
    consequence worth knowing: env i's distractor trajectory depends on ``num_envs``
    (the generator draws (N, K) arrays).

    Parameters
    ----------
    num_envs : number of mazes in the batch (>= 1).
    maze_size : cells per side (>= 2); the picture must leave ``84 // maze_size - 2 >=
        sprite_size`` pixels of cell interior for the sprite.
    max_episode_steps : episodes truncate after this many steps (>= 1).
    num_distractors : moving blobs per env (>= 0).
    sprite_size : side in pixels (84x84 picture) of the agent sprite and distractors.
    seed_texture : seed of the fixed background texture.
    layout_seed : seed of the maze layout.
    loop_fraction : probability of removing each remaining interior wall after the
        perfect maze is carved (0 = perfect maze, a unique path to the goal).
    layout_candidates : the layout is the candidate with the longest shortest
        start->goal path among this many mazes drawn from ``layout_seed`` (1 = the
        first random maze). Default 8 gives a long winding path.
    distractor_speed : max pixels per step per axis of a distractor (1 .. 84-sprite).
    distractor_turn_prob : per step probability that a distractor picks a new random
        velocity (otherwise it keeps going and bounces off the picture border).
    distractor_brightness : gray level of distractors (< 255, so the agent stays
        uniquely identifiable; default 235 is close to the agent's 255).
    texture_noise : half-range of the floor noise around gray 112 (0 .. 60).
    """

    provides_rgb: bool = True
    num_actions: int = 5

    def __init__(
        self,
        num_envs: int,
        maze_size: int = 7,
        max_episode_steps: int = 500,
        num_distractors: int = 3,
        sprite_size: int = 3,
        seed_texture: int = 0,
        layout_seed: int = 0,
        loop_fraction: float = 0.0,
        layout_candidates: int = 8,
        distractor_speed: int = 2,
        distractor_turn_prob: float = 0.1,
        distractor_brightness: int = 235,
        texture_noise: int = 24,
    ) -> None:
        self.num_envs = check_int("num_envs", num_envs, low=1)
        self.maze_size = check_int("maze_size", maze_size, low=2, high=OBS_SIZE // 3)
        self.max_episode_steps = check_int("max_episode_steps", max_episode_steps, low=1)
        self.num_distractors = check_int("num_distractors", num_distractors, low=0)
        self.sprite_size = check_int("sprite_size", sprite_size, low=1)
        self.seed_texture = check_int("seed_texture", seed_texture, low=0)
        self.layout_seed = check_int("layout_seed", layout_seed, low=0)
        self.loop_fraction = check_float("loop_fraction", loop_fraction, 0.0, 1.0)
        self.layout_candidates = check_int("layout_candidates", layout_candidates, low=1, high=1000)
        self.cell_px = OBS_SIZE // self.maze_size
        # The sprite sits inside the cell's 1-px wall border, so it never overlaps a
        # wall and its cell is unambiguous from its pixels.
        if self.cell_px - 2 < self.sprite_size:
            raise ValueError(
                f"sprite_size={self.sprite_size} does not fit in a cell of {self.cell_px} px "
                f"(84 // maze_size={self.maze_size}; need cell_px - 2 >= sprite_size): "
                f"use a smaller maze_size or sprite_size"
            )
        self._dis_hi = OBS_SIZE - self.sprite_size  # max top-left pixel of a distractor
        self.distractor_speed = check_int("distractor_speed", distractor_speed, low=1, high=self._dis_hi)
        self.distractor_turn_prob = check_float("distractor_turn_prob", distractor_turn_prob, 0.0, 1.0)
        self.distractor_brightness = check_int(
            "distractor_brightness", distractor_brightness, low=0, high=AGENT_LEVEL - 1
        )
        self.texture_noise = check_int("texture_noise", texture_noise, low=0, high=60)

        m = self.maze_size
        self.margin_px = (OBS_SIZE - m * self.cell_px) // 2
        self.start = (0, 0)
        self.goal = (m - 1, m - 1)
        self._open = make_layout(m, self.layout_seed, self.loop_fraction, self.layout_candidates)
        self._goal_arr = np.array(self.goal, dtype=np.int64)
        self._start_arr = np.array(self.start, dtype=np.int64)
        self.renderer = MazeRenderer(
            self._open,
            self.goal,
            self.sprite_size,
            self.num_distractors,
            self.distractor_brightness,
            self.seed_texture,
            self.texture_noise,
        )
        n, k = self.num_envs, self.num_distractors
        # Velocity choices: nonzero on both axes so a distractor never stands still
        # (a still blob would be part of the background for the bonus).
        v = self.distractor_speed
        self._vel_choices = np.array([x for x in range(-v, v + 1) if x != 0], dtype=np.int64)

        # Dynamic state (set by reset / set_state).
        self._rng: np.random.Generator | None = None
        self._pos = np.zeros((n, 2), dtype=np.int64)
        self._t = np.zeros(n, dtype=np.int64)
        self._ep_return = np.zeros(n, dtype=np.float32)
        self._dis_pos = np.zeros((n, k, 2), dtype=np.int64)
        self._dis_vel = np.zeros((n, k, 2), dtype=np.int64)
        self._stack = np.zeros((n, FRAME_STACK, OBS_SIZE, OBS_SIZE), dtype=np.uint8)
        self._closed = False

    # ------------------------------------------------------------------ geometry
    @property
    def open_moves(self) -> np.ndarray:
        """bool (maze_size, maze_size, 5): whether action a moves the agent from (r, c)."""
        return self._open.copy()

    def cell_bounds(self, row: int, col: int) -> tuple[int, int, int, int]:
        """Pixel box ``(y0, y1, x0, x1)`` (half-open) of a cell in the 84x84 picture."""
        return self.renderer.cell_bounds(row, col)

    def geometry(self) -> Geometry:
        """Positions are (row, col) cells of ``cell_px`` pixels, the maze centred with ``margin_px`` of wall;
        coverage and visit counts count single cells; no rooms."""
        return Geometry(
            extent=float(self.maze_size),
            offset=float(self.margin_px),
            span=float(self.maze_size * self.cell_px),
            cells=True,
            coverage_cell=1.0,
            visit_bin=1.0,
            has_rooms=False,
        )

    def frame_positions(self, position: np.ndarray) -> np.ndarray:
        """``info["position"]`` (N, 2) (row, col) cells -> float32 (N, 2) (y, x) of the cells' centres
        in 84x84 frame pixels, where the sprite is drawn (the positions the oracle code reads)."""
        return (self.margin_px + np.asarray(position) * self.cell_px + self.cell_px / 2).astype(np.float32)

    def shortest_path_actions(
        self, start: tuple[int, int] | None = None, goal: tuple[int, int] | None = None
    ) -> list[int]:
        """Breadth-first search: a shortest action sequence from ``start`` to ``goal``."""
        start = tuple(int(x) for x in (self.start if start is None else start))
        goal = tuple(int(x) for x in (self.goal if goal is None else goal))
        path = shortest_path(self._open, start, goal)  # type: ignore[arg-type]
        if path is None:  # cannot happen for a generated maze; guard anyway
            raise RuntimeError(f"goal {goal} unreachable from {start}")
        return path

    def ascii_layout(self) -> str:
        """Text drawing of the maze: ``S`` start, ``G`` goal, ``#`` walls."""
        return ascii_layout(self._open, self.start, self.goal)

    # ------------------------------------------------------------------ dynamics
    def _move_distractors(self) -> None:
        """Bouncing random walk; always draws the same amount of randomness.

        A fixed draw count per step (independent of which envs ended or which actions
        were taken) keeps the generator -- hence distractor motion -- identical for
        any action sequence.
        """
        n, k = self.num_envs, self.num_distractors
        if k == 0:
            return
        assert self._rng is not None
        turn = self._rng.random((n, k)) < self.distractor_turn_prob
        new_vel = self._vel_choices[self._rng.integers(0, len(self._vel_choices), size=(n, k, 2))]
        vel = np.where(turn[:, :, None], new_vel, self._dis_vel)
        p = self._dis_pos + vel
        hi = self._dis_hi
        # Reflect off the picture border (|vel| <= hi, so one reflection suffices).
        low_hit = p < 0
        high_hit = p > hi
        p = np.where(low_hit, -p, np.where(high_hit, 2 * hi - p, p))
        vel = np.where(low_hit | high_hit, -vel, vel)
        self._dis_pos = p
        self._dis_vel = vel

    def _init_distractors(self) -> None:
        n, k = self.num_envs, self.num_distractors
        assert self._rng is not None
        self._dis_pos = self._rng.integers(0, self._dis_hi + 1, size=(n, k, 2)).astype(np.int64)
        self._dis_vel = self._vel_choices[self._rng.integers(0, len(self._vel_choices), size=(n, k, 2))]

    # ------------------------------------------------------------------ protocol
    def reset(self, seed: int) -> np.ndarray:
        """Reset all envs; returns uint8 (N, 4, 84, 84), the stack filled with frame 0."""
        self._check_open()
        seed = check_int("seed", seed, low=0)
        self._rng = np.random.default_rng(seed)
        self._pos = np.broadcast_to(self._start_arr, (self.num_envs, 2)).copy()
        self._t = np.zeros(self.num_envs, dtype=np.int64)
        self._ep_return = np.zeros(self.num_envs, dtype=np.float32)
        self._init_distractors()
        self.renderer.draw_gray(self._stack[:, -1], self._pos, self._dis_pos)
        self._stack[:, :-1] = self._stack[:, -1:]
        return self._stack.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step all envs with ``actions`` int (N,) in [0, 5). See the class docstring."""
        self._check_open()
        if self._rng is None:
            raise RuntimeError("call reset(seed) before step()")
        a = np.asarray(actions)
        if a.shape != (self.num_envs,):
            a = a.reshape(-1) if a.size == self.num_envs else a
            if a.shape != (self.num_envs,):
                raise ValueError(f"actions must have shape ({self.num_envs},), got {np.shape(actions)}")
        if not np.issubdtype(a.dtype, np.integer):
            if np.issubdtype(a.dtype, np.floating) and np.all(a == np.round(a)):
                a = a.astype(np.int64)  # tolerate integral floats (e.g. from a torch tensor)
            else:
                raise ValueError(f"actions must be integers, got dtype {a.dtype}")
        a = a.astype(np.int64, copy=False)
        if a.size and (a.min() < 0 or a.max() >= self.num_actions):
            raise ValueError(f"actions must be in [0, {self.num_actions}), got {a}")

        # Agent: move one cell where the side is open (walls block; outer border is a wall).
        can = self._open[self._pos[:, 0], self._pos[:, 1], a]
        self._pos = self._pos + DELTAS[a] * can[:, None]
        self._move_distractors()
        self._t += 1

        terminated = np.all(self._pos == self._goal_arr, axis=1)
        reward = terminated.astype(np.float32)
        # Truncation only where the episode did not terminate on this same step: a
        # terminal transition must not be bootstrapped, whatever the step count.
        truncated = (self._t >= self.max_episode_steps) & ~terminated
        done = terminated | truncated
        self._ep_return += reward

        # New frame into the stack (oldest dropped; numpy handles the overlap).
        self._stack[:, :-1] = self._stack[:, 1:]
        self.renderer.draw_gray(self._stack[:, -1], self._pos, self._dis_pos)
        obs = self._stack.copy()
        final_position = self._pos.copy()
        episode_return = np.where(done, self._ep_return, 0.0).astype(np.float32)
        episode_length = np.where(done, self._t, 0)

        if done.any():
            # Same-step autoreset of the ended envs only. Distractors keep moving
            # (not re-sampled) so their motion does not depend on episode ends.
            final_obs = obs  # holds the terminal stacks; obs gets its own copy below
            idx = np.flatnonzero(done)
            self._pos[idx] = self._start_arr
            self._t[idx] = 0
            self._ep_return[idx] = 0.0
            first = np.empty((idx.size, OBS_SIZE, OBS_SIZE), dtype=np.uint8)
            self.renderer.draw_gray(first, self._pos[idx], self._dis_pos[idx])
            self._stack[idx] = first[:, None]
            obs = final_obs.copy()
            obs[idx] = self._stack[idx]
        else:
            # Nothing ended: every row of final_obs "may be anything", so hand out the
            # obs array itself instead of copying 4*84*84*N bytes each step (this copy
            # was a third of the step time).
            final_obs = obs

        info = {
            "final_obs": final_obs,
            "position": self._pos.copy(),
            "final_position": final_position,
            "distractor_positions": self._dis_pos.copy(),
            "episode_return": episode_return,
            "episode_length": episode_length,
        }
        return obs, reward, terminated, truncated, info

    def rgb(self) -> np.ndarray:
        """uint8 (N, 3, 160, 160): colour render of the latest frame (= obs[:, -1])."""
        self._check_open()
        return self.renderer.render_rgb(self._pos, self._dis_pos)

    def distractor_positions(self) -> np.ndarray:
        """int64 (N, K, 2): top-left (y, x) pixel of each distractor in the 84x84 picture."""
        return self._dis_pos.copy()

    def positions(self) -> Positions:
        """int64 (N, 2) current (row, col) cell of each agent; room 0 (a maze has one room)."""
        return Positions(self._pos.copy(), np.zeros(self.num_envs, dtype=np.int64))

    def settings(self) -> dict[str, Any]:
        """Every constructor parameter (JSON-serialisable); ``cls(**settings)`` rebuilds."""
        return {
            "num_envs": self.num_envs,
            "maze_size": self.maze_size,
            "max_episode_steps": self.max_episode_steps,
            "num_distractors": self.num_distractors,
            "sprite_size": self.sprite_size,
            "seed_texture": self.seed_texture,
            "layout_seed": self.layout_seed,
            "loop_fraction": self.loop_fraction,
            "layout_candidates": self.layout_candidates,
            "distractor_speed": self.distractor_speed,
            "distractor_turn_prob": self.distractor_turn_prob,
            "distractor_brightness": self.distractor_brightness,
            "texture_noise": self.texture_noise,
        }

    def get_state(self) -> dict[str, Any]:
        """Copies of all dynamic state + RNG state; ``set_state`` continues bit-for-bit.

        Static things (layout, texture) are rebuilt from ``settings`` rather than saved;
        ``settings`` is included so that ``set_state`` can refuse a mismatching env.
        """
        self._check_open()
        if self._rng is None:
            raise RuntimeError("call reset(seed) before get_state()")
        return {
            "settings": self.settings(),
            "pos": self._pos.copy(),
            "t": self._t.copy(),
            "ep_return": self._ep_return.copy(),
            "dis_pos": self._dis_pos.copy(),
            "dis_vel": self._dis_vel.copy(),
            "stack": self._stack.copy(),
            # bit_generator.state is a plain dict of python ints/strings.
            "rng_state": self._rng.bit_generator.state,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a ``get_state()`` dict (from an env with identical settings)."""
        self._check_open()
        mine = self.settings()
        theirs = state.get("settings")
        if theirs != mine:
            diff = sorted(key for key in set(mine) | set(theirs or {}) if (theirs or {}).get(key) != mine.get(key))
            raise ValueError(f"state was saved from an env with different settings: {diff}")
        n, k = self.num_envs, self.num_distractors
        expected = {
            "pos": ((n, 2), np.int64),
            "t": ((n,), np.int64),
            "ep_return": ((n,), np.float32),
            "dis_pos": ((n, k, 2), np.int64),
            "dis_vel": ((n, k, 2), np.int64),
            "stack": ((n, FRAME_STACK, OBS_SIZE, OBS_SIZE), np.uint8),
        }
        arrays = {}
        for key, (shape, dtype) in expected.items():
            arr = np.asarray(state[key])
            if arr.shape != shape:
                raise ValueError(f"state[{key!r}] has shape {arr.shape}, expected {shape}")
            arrays[key] = arr.astype(dtype, copy=True)
        rng_state = state["rng_state"]
        bitgen_cls = getattr(np.random, rng_state["bit_generator"])
        rng = np.random.Generator(bitgen_cls())
        rng.bit_generator.state = rng_state
        self._rng = rng
        self._pos = arrays["pos"]
        self._t = arrays["t"]
        self._ep_return = arrays["ep_return"]
        self._dis_pos = arrays["dis_pos"]
        self._dis_vel = arrays["dis_vel"]
        self._stack = arrays["stack"]

    def close(self) -> None:
        """Nothing to release (pure numpy); later calls raise."""
        self._closed = True

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("env is closed")


class SpriteMazeEnv(gymnasium.Env):
    """Gymnasium single env: a thin wrapper around a 1-env ``SpriteMazeVecEnv``.

    observation_space Box uint8 (4, 84, 84) (4-frame gray stack, last = newest),
    action_space Discrete(5), render_mode "rgb_array" -> uint8 (160, 160, 3).
    Standard gymnasium episode semantics (no autoreset): a step that ends the episode
    returns the terminal obs; call ``reset()`` next. ``reset(seed=None)`` draws the
    inner env's seed from ``self.np_random`` so that a seeded reset followed by
    unseeded ones is reproducible. ``info`` has ``"position"`` int64 (2,) and
    ``"distractor_positions"`` int64 (K, 2).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if "num_envs" in kwargs:
            raise ValueError("SpriteMazeEnv is a single env; num_envs is fixed to 1")
        self.render_mode = render_mode
        self.vec = SpriteMazeVecEnv(num_envs=1, **kwargs)
        self.observation_space = gymnasium.spaces.Box(
            low=0, high=255, shape=(FRAME_STACK, OBS_SIZE, OBS_SIZE), dtype=np.uint8
        )
        self.action_space = gymnasium.spaces.Discrete(self.vec.num_actions)
        # (pos, dis_pos) of the terminal state, for render() after an episode ended
        # (the inner vec env has already autoreset).
        self._terminal_view: tuple[np.ndarray, np.ndarray] | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        inner_seed = seed if seed is not None else int(self.np_random.integers(0, 2**62))
        obs = self.vec.reset(inner_seed)
        self._terminal_view = None
        return obs[0], self._info(self.vec.positions().position[0], self.vec.distractor_positions()[0])

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, rew, term, trunc, info = self.vec.step(np.array([int(action)], dtype=np.int64))
        done = bool(term[0] or trunc[0])
        if done:
            obs = info["final_obs"]
            self._terminal_view = (info["final_position"].copy(), info["distractor_positions"].copy())
        else:
            self._terminal_view = None
        out_info = self._info(info["final_position"][0], info["distractor_positions"][0])
        return obs[0], float(rew[0]), bool(term[0]), bool(trunc[0]), out_info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            return None
        if self._terminal_view is not None:
            img = self.vec.renderer.render_rgb(*self._terminal_view)
        else:
            img = self.vec.rgb()
        return np.ascontiguousarray(img[0].transpose(1, 2, 0))

    def close(self) -> None:
        self.vec.close()
        super().close()

    @staticmethod
    def _info(pos: np.ndarray, dis_pos: np.ndarray) -> dict[str, Any]:
        return {"position": pos.copy(), "distractor_positions": dis_pos.copy()}


def register_sprite_maze() -> None:
    """Register ``"partaware/SpriteMaze-v0"`` with gymnasium (idempotent).

    No ``max_episode_steps`` in the registration: the env truncates itself at its own
    ``max_episode_steps`` kwarg, and a second TimeLimit would only disagree with it.
    """
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(id=ENV_ID, entry_point="partaware.envs.maze:SpriteMazeEnv")
