"""The ``dopamine`` environment protocol: the same ALE vector env as ``rnd`` with Dopamine's 27,000-step cap (ALE's
frame cap set so that it is exactly that cap), Dopamine's own preprocessing (ALE's grayscale, the max of the last
two frames, an area resize to 84x84), and ``protocol`` recorded in env.json by every kind of env."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest

from conftest import tiny_config
from partaware.config import TrainConfig, resolve
from partaware.envs import make_env
from partaware.run.rundir import write_run_files


def _dopamine_cfg(tmp_path, **changes) -> TrainConfig:
    return tiny_config(tmp_path, protocol="dopamine", max_episode_steps=None, **changes)


@pytest.mark.ale
def test_the_dopamine_protocol_is_the_same_ale_env_with_a_27000_step_cap(tmp_path):
    dopamine = make_env(_dopamine_cfg(tmp_path, num_envs=1))
    rnd = make_env(tiny_config(tmp_path, num_envs=1))
    try:
        d, r = dopamine.settings(), rnd.settings()
        assert (d["protocol"], r["protocol"]) == ("dopamine", "rnd")
        # 27,000 agent steps of 4 frames (run_experiment.py): ALE's own cap is that, not Dopamine HEAD's 100,000
        assert d["max_num_frames_per_episode"] == 27_000 * 4 == 108_000
        assert r["max_num_frames_per_episode"] == 4500 * 4
        same = {k for k in d if k not in ("protocol", "max_num_frames_per_episode")}
        assert {k: d[k] for k in same} == {k: r[k] for k in same}  # nothing else differs
    finally:
        dopamine.close()
        rnd.close()


@pytest.mark.ale
@pytest.mark.parametrize("game", ["MsPacman", "Seaquest"])
def test_ale_vector_frames_are_dopamines_preprocessing(tmp_path, game):
    """Dopamine's AtariPreprocessing (atari_lib.py, D-HEAD :305-370): each action repeated 4 frames, ALE's
    ``getScreenGrayscale`` of frames 3 and 4, their elementwise max, then ``cv2.resize(..., (84, 84),
    INTER_AREA)``. ale-py's C++ vector env gives the same bytes: checked here on an emulator stepped by hand
    beside it, sticky actions off on both so that both play the same frames (stickiness is ALE's, per frame,
    and the same on both paths)."""
    import ale_py
    import cv2
    from ale_py import roms

    from partaware.games import resolve_game

    env = make_env(_dopamine_cfg(tmp_path, num_envs=1, game=game, sticky_action_prob=0.0))
    ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)
    ale = ale_py.ALEInterface()
    ale.setInt("random_seed", 7)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.setInt("frame_skip", 1)
    ale.loadROM(roms.get_rom_path(resolve_game(game)))
    actions = ale.getMinimalActionSet()
    assert len(actions) == env.num_actions

    def resized(screen: np.ndarray) -> np.ndarray:
        return cv2.resize(screen, (84, 84), interpolation=cv2.INTER_AREA)

    try:
        obs = env.reset(seed=7)
        ale.reset_game()
        assert np.array_equal(obs[0, -1], resized(ale.getScreenGrayscale()))  # reset: max(frame, zeros)
        rng = np.random.default_rng(0)
        for step in range(60):
            a = int(rng.integers(len(actions)))
            obs, _, terminated, truncated, _ = env.step(np.array([a]))
            last_two = []
            for frame in range(4):
                ale.act(actions[a])
                if frame >= 2:
                    last_two.append(ale.getScreenGrayscale())
            assert not (terminated.any() or truncated.any() or ale.game_over())
            assert np.array_equal(obs[0, -1], resized(np.maximum(*last_two))), f"{game} step {step}"
    finally:
        env.close()


@pytest.mark.ale
def test_the_ram_backend_records_its_protocol(tmp_path):
    env = make_env(_dopamine_cfg(tmp_path, num_envs=1, game="MontezumaRevenge", env_backend="ram"))
    try:
        assert env.settings()["protocol"] == "dopamine"
        assert env.settings()["max_num_frames_per_episode"] == 108_000
    finally:
        env.close()


class _Picture(gymnasium.Env):
    """The smallest image env a user might bring: one gray picture, two actions, never ending."""

    observation_space = gymnasium.spaces.Box(0, 255, (84, 84, 3), np.uint8)
    action_space = gymnasium.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros((84, 84, 3), np.uint8), {}

    def step(self, action):
        return np.full((84, 84, 3), 9, np.uint8), 0.0, False, False, {}


def picture_env() -> gymnasium.Env:
    return _Picture()


def test_a_gymnasium_env_records_its_protocol():
    env = make_env(resolve(TrainConfig(game="test_dopamine_protocol:picture_env", agent="rainbow", num_envs=2)))
    try:
        assert env.settings()["protocol"] == "dopamine"
        assert env.settings()["max_episode_steps"] == 27_000
    finally:
        env.close()


def test_env_json_says_the_protocol_of_an_env_that_has_none(tmp_path):
    """SpriteMaze's settings are its constructor's arguments; the run's env.json adds the config's protocol."""
    cfg = resolve(TrainConfig(game="SpriteMaze", agent="rainbow", num_envs=1, run_dir=str(tmp_path / "run")))
    env = make_env(cfg)
    try:
        assert "protocol" not in env.settings()
        (tmp_path / "run").mkdir()
        write_run_files(tmp_path / "run", cfg, env.settings(), {})
    finally:
        env.close()
    recorded = json.loads((tmp_path / "run" / "env.json").read_text())
    assert recorded["protocol"] == "dopamine" and recorded["max_episode_steps"] == 27_000
    assert json.loads((tmp_path / "run" / "config.json").read_text())["protocol"] == "dopamine"
