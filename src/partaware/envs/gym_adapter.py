"""A user's gymnasium environment as the trainer's :class:`~partaware.envs.VecEnv`.

``spec`` is a gymnasium id (``CartPole-v1``-style, ``ns/Name-v0``, or gymnasium's own ``module:Name-v0``,
which imports ``module`` first so that it registers the id) or a ``module:factory`` spec whose factory,
called without arguments, returns a ``gymnasium.Env`` (called once per env) or a
``gymnasium.vector.VectorEnv`` (called once; its ``num_envs`` must be the config's, and it must autoreset on
the same step, ``autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP``). A factory that takes a
``num_envs`` parameter is called once with it.

What it is given is checked, and anything it cannot take is refused in one line (:class:`ConfigError`):

- the action space must be ``Discrete`` (its ``n``, a numpy integer in gymnasium, becomes a Python ``int``,
  so checkpoints hold no numpy objects; a ``start`` offset is added to the policy's action);
- an observation must be an image, ``(H, W)`` or ``(H, W, C)`` with ``C`` 1 or 3, and either uint8 or
  float. A float image is accepted only when its space declares its range: ``[0, 1]`` is scaled by 255,
  ``[0, 255]`` taken as it is, both rounded to uint8; any other range is refused, never cast silently (a
  0..1 image cast to uint8 is a blank frame). A frame outside its declared range is refused when seen.

The protocol is the ALE path's (``envs.atari``): gray by 0.299 R + 0.587 G + 0.114 B, OpenCV area resize to
84x84, a stack of four in which a reset clears the three older frames to zero, raw rewards, same-step
autoreset (the ended episode's last stack in ``info["final_obs"]``), ``max_episode_steps`` agent steps
truncating an episode (on top of the env's own time limit; a vector env keeps only its own, as it cannot
reset one env), and env ``i`` reset with ``seed + i``. The
RGB frame the attention IDM reads is the image resized to 160x160 (a gray image repeated in 3 channels).
"""

from __future__ import annotations

import importlib
import inspect
import re
from typing import Any

import cv2
import gymnasium
import numpy as np

from ..errors import ConfigError

OBS_SIZE = 84
RGB_SIZE = 160
_GYM_MODULE_ID = re.compile(r"^[\w.]+:[\w./-]+-v\d+$")  # gymnasium's own "module:Name-v0" form


def _describe(space: Any) -> str:
    return " ".join(str(space).split())


def _check_actions(space: Any, spec: str) -> tuple[int, int]:
    """``(n, start)`` of a Discrete action space, as Python ints; anything else is refused."""
    if not isinstance(space, gymnasium.spaces.Discrete):
        raise ConfigError(
            f"--game {spec}: action space {_describe(space)} is not Discrete; the policy picks one of n actions"
        )
    return int(space.n), int(space.start)


def obs_scale(space: Any, spec: str) -> float | None:
    """What a frame is multiplied by to become uint8: None for a uint8 image, 255 for a float image in [0, 1],
    1 for one in [0, 255]; refuses every other observation space in one line."""
    if not isinstance(space, gymnasium.spaces.Box):
        raise ConfigError(f"--game {spec}: observation space {_describe(space)} is not an image (a Box)")
    shape = space.shape
    if not (len(shape) == 2 or (len(shape) == 3 and shape[2] in (1, 3))):
        raise ConfigError(f"--game {spec}: observation shape {shape} is not an image (H, W) or (H, W, C) with C 1 or 3")
    if min(shape[:2]) < 1:
        raise ConfigError(f"--game {spec}: observation shape {shape} has no pixels")
    if space.dtype == np.uint8:
        return None
    if not np.issubdtype(space.dtype, np.floating):
        raise ConfigError(f"--game {spec}: observation dtype {space.dtype} is neither uint8 nor a float image")
    low, high = float(np.min(space.low)), float(np.max(space.high))
    if low >= 0.0 and high <= 1.0:
        return 255.0
    if low >= 0.0 and high <= 255.0 and np.isfinite(high):
        return 1.0
    raise ConfigError(
        f"--game {spec}: a float image must declare its range as [0, 1] or [0, 255] in its observation space, "
        f"got [{low}, {high}]"
    )


def _make_envs(spec: str, num_envs: int) -> list[Any] | Any:
    """A list of ``num_envs`` gymnasium envs, or one vector env, from a spec."""
    if ":" not in spec or _GYM_MODULE_ID.match(spec):
        try:
            return [gymnasium.make(spec) for _ in range(num_envs)]
        except gymnasium.error.Error as exc:
            raise ConfigError(f"--game {spec}: {exc}") from None
    factory = load_factory(spec)
    if "num_envs" in _parameters(factory):
        return factory(num_envs=num_envs)
    first = factory()
    if isinstance(first, gymnasium.vector.VectorEnv):
        return first
    return [first, *(factory() for _ in range(num_envs - 1))]


def _parameters(factory: Any) -> set[str]:
    try:
        return set(inspect.signature(factory).parameters)
    except (TypeError, ValueError):  # a builtin or C callable: called without arguments
        return set()


def load_factory(spec: str) -> Any:
    """The callable a ``module:factory`` spec names (the module is imported; nothing is called)."""
    module_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"--game {spec}: cannot import {module_name!r} ({exc}); is it on PYTHONPATH?") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise ConfigError(f"--game {spec}: module {module_name!r} has no callable {attr!r}")
    return factory


def check_spec(spec: str) -> None:
    """Refuse, without building an env, a spec that cannot name one: an unimportable module or a missing
    factory, or a gymnasium id that is not registered."""
    if ":" in spec and not _GYM_MODULE_ID.match(spec):
        load_factory(spec)
        return
    module, _, env_id = spec.rpartition(":") if _GYM_MODULE_ID.match(spec) else ("", "", spec)
    if module:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise ConfigError(f"--game {spec}: cannot import {module!r} ({exc})") from None
    if env_id not in gymnasium.registry:
        raise ConfigError(
            f"--game {spec}: no gymnasium env {env_id!r} is registered (name its module as module:{env_id}, "
            "or pass a module:factory spec)"
        )


class GymVecEnv:
    """``N`` gymnasium envs (or one gymnasium vector env) behind the trainer's vector-env protocol."""

    def __init__(
        self, spec: str, num_envs: int, with_rgb: bool = False, max_episode_steps: int = 4500, protocol: str = "rnd"
    ) -> None:
        self.spec = spec
        self.protocol = protocol  # the run's environment protocol (TrainConfig.protocol), recorded in settings()
        self.num_envs = int(num_envs)
        self.provides_rgb = bool(with_rgb)
        self.max_episode_steps = int(max_episode_steps)
        made = _make_envs(spec, self.num_envs)
        try:
            self._setup(made)
        except ConfigError:
            for env in made if isinstance(made, list) else [made]:
                env.close()
            raise

    def _setup(self, made: list[Any] | Any) -> None:
        spec = self.spec
        if isinstance(made, list):
            kinds = {type(env).__name__ for env in made if not isinstance(env, gymnasium.Env)}
            if kinds:
                raise ConfigError(f"--game {spec}: the factory returned {kinds.pop()}, not a gymnasium Env")
            self._envs, self._vector = made, None
            action_space, obs_space = made[0].action_space, made[0].observation_space
        else:
            if not isinstance(made, gymnasium.vector.VectorEnv):
                raise ConfigError(f"--game {spec}: the factory returned {type(made).__name__}, not a gymnasium env")
            if made.num_envs != self.num_envs:
                raise ConfigError(
                    f"--game {spec}: the vector env has {made.num_envs} envs, --num-envs is {self.num_envs}"
                )
            mode = made.metadata.get("autoreset_mode")
            if mode != gymnasium.vector.AutoresetMode.SAME_STEP:
                raise ConfigError(
                    f"--game {spec}: the vector env autoresets {mode}; build it with "
                    "autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP"
                )
            self._envs, self._vector = [], made
            action_space, obs_space = made.single_action_space, made.single_observation_space
        self.num_actions, self._action_start = _check_actions(action_space, spec)
        self._scale = obs_scale(obs_space, spec)
        self._obs_space = obs_space
        self._spaces = {"action_space": _describe(action_space), "observation_space": _describe(obs_space)}
        n = self.num_envs
        self._stack = np.zeros((n, 4, OBS_SIZE, OBS_SIZE), dtype=np.uint8)
        self._rgb_hwc = np.zeros((n, RGB_SIZE, RGB_SIZE, 3), dtype=np.uint8)
        self._t = np.zeros(n, dtype=np.int64)

    # -- frames -------------------------------------------------------------------------------------
    def _to_uint8(self, frame: np.ndarray) -> np.ndarray:
        """A frame as uint8, checked against the declared space (shape, dtype, range)."""
        frame = np.asarray(frame)
        if frame.shape != self._obs_space.shape:
            raise ConfigError(
                f"--game {self.spec}: an observation of shape {frame.shape}, not the declared {self._obs_space.shape}"
            )
        if self._scale is None:
            if frame.dtype != np.uint8:  # a float frame in a uint8 space would otherwise be cast silently
                raise ConfigError(f"--game {self.spec}: an observation of dtype {frame.dtype}, not the declared uint8")
            return frame
        high = 1.0 if self._scale == 255.0 else 255.0
        if not (np.all(frame >= 0.0) and np.all(frame <= high)):  # NaN fails both
            raise ConfigError(
                f"--game {self.spec}: a float observation outside its declared range [0, {high:g}] "
                f"(min {np.nanmin(frame)}, max {np.nanmax(frame)})"
            )
        return np.rint(frame * self._scale).astype(np.uint8)

    def _ingest(self, i: int, frame: np.ndarray) -> None:
        """Env ``i``'s new frame becomes its stack's newest gray frame and its RGB view."""
        image = self._to_uint8(frame)
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        gray = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
        self._stack[i, -1] = cv2.resize(gray, (OBS_SIZE, OBS_SIZE), interpolation=cv2.INTER_AREA)
        if self.provides_rgb:
            rgb = image if image.ndim == 3 else np.repeat(image[:, :, None], 3, axis=2)
            self._rgb_hwc[i] = cv2.resize(np.ascontiguousarray(rgb), (RGB_SIZE, RGB_SIZE), interpolation=cv2.INTER_AREA)

    def _start_episode(self, i: int, frame: np.ndarray) -> None:
        self._stack[i] = 0  # as ALE's own stack: a reset clears the older frames
        self._ingest(i, frame)
        self._t[i] = 0

    # -- protocol -----------------------------------------------------------------------------------
    def reset(self, seed: int) -> np.ndarray:
        """Reset every env, env ``i`` with ``seed + i``; returns uint8 (N, 4, 84, 84)."""
        if self._vector is not None:
            frames, _ = self._vector.reset(seed=[int(seed) + i for i in range(self.num_envs)])
        else:
            frames = [env.reset(seed=int(seed) + i)[0] for i, env in enumerate(self._envs)]
        for i in range(self.num_envs):
            self._start_episode(i, frames[i])
        return self._stack.copy()

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Step every env; see the module docstring for the protocol."""
        a = np.asarray(actions).reshape(-1).astype(np.int64) + self._action_start
        if a.shape != (self.num_envs,):
            raise ValueError(f"actions must have shape ({self.num_envs},), got {np.shape(actions)}")
        n = self.num_envs
        reward = np.zeros(n, dtype=np.float32)
        terminated, truncated = np.zeros(n, dtype=bool), np.zeros(n, dtype=bool)
        finals: dict[int, Any] = {}
        if self._vector is not None:
            frames, rew, term, trunc, info = self._vector.step(a)
            reward[:], terminated[:], truncated[:] = rew, term, trunc
            for i in np.flatnonzero(terminated | truncated):
                finals[int(i)] = info["final_obs"][i]
        else:
            frames = []
            for i, env in enumerate(self._envs):
                frame, rew, term, trunc, _ = env.step(int(a[i]))
                reward[i], terminated[i], truncated[i] = float(rew), bool(term), bool(trunc)
                frames.append(frame)
        self._t += 1
        if self._vector is None:  # a vector env cannot reset one env: its own time limit rules
            truncated |= (self._t >= self.max_episode_steps) & ~terminated
        done = terminated | truncated
        self._stack[:, :-1] = self._stack[:, 1:]
        for i in range(n):
            self._ingest(i, finals.get(i, frames[i]))
        obs = self._stack.copy()
        final_obs = obs
        if done.any():
            final_obs = obs.copy()
            for i in np.flatnonzero(done):
                fresh = frames[i] if self._vector is not None else self._envs[i].reset()[0]
                self._start_episode(int(i), fresh)  # an autoreset continues the env's random stream
            obs[done] = self._stack[done]
        return obs, reward, terminated, truncated, {"final_obs": final_obs}

    def rgb(self) -> np.ndarray:
        """The newest frames as uint8 (N, 3, 160, 160) RGB."""
        if not self.provides_rgb:
            raise RuntimeError("this env was built without RGB frames (with_rgb=False)")
        return self._rgb_hwc.transpose(0, 3, 1, 2)

    def settings(self) -> dict[str, Any]:
        """Every setting that decides the environment's behaviour, resolved, JSON-serialisable."""
        scale = {None: "uint8 as given", 255.0: "float [0, 1] x 255, rounded", 1.0: "float [0, 255], rounded"}
        return dict(
            backend="gymnasium",
            protocol=self.protocol,
            game=self.spec,
            gymnasium_version=gymnasium.__version__,
            num_envs=self.num_envs,
            vector_env=self._vector is not None,
            **self._spaces,
            num_actions=self.num_actions,
            action_start=self._action_start,
            observation="4x84x84 gray uint8",
            observation_to_uint8=scale[self._scale],
            gray="0.299R+0.587G+0.114B, OpenCV area resize to 84x84",
            rgb_for_idm=self.provides_rgb,
            max_episode_steps=None if self._vector is not None else self.max_episode_steps,
            reward_clipping=False,
            autoreset_mode="SameStep",
        )

    def close(self) -> None:
        for env in self._envs:
            env.close()
        if self._vector is not None:
            self._vector.close()
