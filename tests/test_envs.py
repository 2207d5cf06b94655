"""The ALE layer: game names, the resolved protocol, both observation paths."""

import numpy as np
import pytest

from conftest import tiny_config
from partaware.config import ConfigError
from partaware.envs import resolve_game
from partaware.envs.atari import AtariVecEnv


@pytest.mark.parametrize(
    "name,rom",
    [
        ("Seaquest", "seaquest"),
        ("MontezumaRevenge", "montezuma_revenge"),
        ("ALE/Qbert-v5", "qbert"),
        ("ALE/MsPacman-v5", "ms_pacman"),
        ("hero", "hero"),
    ],
)
def test_resolve_game(name, rom):
    assert resolve_game(name) == rom


def test_unknown_game_names_the_choices():
    with pytest.raises(ConfigError, match="Seaquest"):
        resolve_game("Pong3000")


@pytest.mark.ale
def test_protocol_settings_are_explicit(tmp_path):
    env = AtariVecEnv(tiny_config(tmp_path, num_envs=2))
    s = env.settings()
    assert s["repeat_action_probability"] == 0.25
    assert s["frameskip"] == 4 and s["maxpool"] is True
    assert s["noop_max"] == 0 and s["use_fire_reset"] is False
    assert s["episodic_life"] is False and s["reward_clipping"] is False
    assert s["max_num_frames_per_episode"] == 18000
    obs = env.reset(seed=0)
    assert obs.shape == (2, 4, 84, 84) and obs.dtype == np.uint8
    env.close()


@pytest.mark.ale
def test_rgb_path_gives_both_views_close_to_ale_gray(tmp_path):
    cfg = tiny_config(tmp_path, num_envs=2)
    gray_env, rgb_env = AtariVecEnv(cfg), AtariVecEnv(cfg, with_rgb=True)
    g, r = gray_env.reset(seed=5), rgb_env.reset(seed=5)
    assert r.shape == (2, 4, 84, 84) and rgb_env.rgb().shape == (2, 3, 160, 160)
    assert (r[:, :3] == 0).all()  # a reset clears the older frames, as ALE's own stack does
    actions = np.zeros(2, dtype=np.int64)
    for _ in range(20):
        g, *_ = gray_env.step(actions)
        r, *_ = rgb_env.step(actions)
    # Same emulator, same seed: our gray frame is ALE's within a few gray levels on average.
    assert np.abs(g.astype(float) - r.astype(float)).mean() < 4.0
    gray_env.close()
    rgb_env.close()


@pytest.mark.ale
@pytest.mark.parametrize("with_rgb", [False, True])
def test_episode_cap_truncates_with_final_obs(tmp_path, with_rgb):
    env = AtariVecEnv(tiny_config(tmp_path, num_envs=2, max_episode_steps=25), with_rgb=with_rgb)
    obs = env.reset(seed=0)
    for _ in range(25):
        prev = obs
        obs, _, term, trunc, info = env.step(np.zeros(2, dtype=np.int64))
    assert trunc.all() and not term.any()
    final = info["final_obs"]
    if with_rgb:  # our stack: the older frames shifted on, the last one from ALE's final frame
        assert final.shape == (2, 4, 84, 84) and np.array_equal(final[:, :3], prev[:, 1:])
        assert (obs[:, :3] == 0).all()  # the new episode's stack starts cleared
    env.close()
