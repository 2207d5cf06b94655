"""oracle-rnd: the code of an IDM whose attention were perfect, for RL (bonus/oracle.py)."""

import numpy as np
import pytest
import torch

from partaware.agents.ppo.trainer import Trainer
from partaware.bonus.attention import code_cell, oracle_code
from partaware.config import ConfigError, validate
from partaware.envs.maze import SpriteMazeVecEnv


def _agent_pixels(frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from partaware.envs.maze.render import AGENT_LEVEL

    return np.nonzero(frame == AGENT_LEVEL)


def test_maze_frame_positions_are_the_sprites_centre():
    """The position the oracle reads is where the sprite is drawn, so its code cell holds the sprite."""
    for maze_size in (7, 10):
        env = SpriteMazeVecEnv(8, maze_size=maze_size, num_distractors=0)
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for _ in range(20):
            obs, *_, info = env.step(rng.integers(0, env.num_actions, 8))
            px = env.frame_positions(info["position"])
            assert px.dtype == np.float32 and px.shape == (8, 2)
            for i in range(8):
                rows, cols = _agent_pixels(obs[i, -1])
                assert abs(px[i, 0] - (rows.min() + rows.max() + 1) / 2) <= 0.5
                assert abs(px[i, 1] - (cols.min() + cols.max() + 1) / 2) <= 0.5
                cells = code_cell(torch.tensor(np.stack([rows, cols], 1), dtype=torch.float32) + 0.5)
                assert code_cell(torch.from_numpy(px[i : i + 1])).item() in cells.tolist()


def test_the_trainer_feeds_the_bonus_the_true_positions(tiny_cfg):
    """The rollout's positions are those of s_{t+1} (the next episode's start after an end), and the
    code the predictor trains on is the oracle code of exactly those."""
    # episodes of 20 steps end inside the 32-step rollout, so the positions after resets are checked too
    cfg = tiny_cfg(game="SpriteMaze", bonus="oracle-rnd", max_episode_steps=20, num_steps=32, seed=2)
    validate(cfg)
    trainer = Trainer(cfg)
    steps = []
    step = trainer.env.step

    def recording_step(actions):
        out = step(actions)
        steps.append(out[-1]["position"].copy())
        return out

    trainer.env.step = recording_step
    trainer.init_observation_stats()
    steps.clear()
    trainer.collect_rollout()
    ro = trainer.rollout
    expected = torch.from_numpy(np.stack([trainer.env.frame_positions(p) for p in steps]))
    assert ro.dones.sum() > 0
    torch.testing.assert_close(ro.positions, expected)
    trainer.bonus.score(ro)
    torch.testing.assert_close(trainer.bonus.codes, oracle_code(expected.flatten(0, 1)))
    assert torch.equal(trainer.bonus.codes.flatten(1).sum(1), torch.ones(ro.num_steps * ro.num_envs))
    # the code statistics saw the random agent's positions as well as this rollout's
    assert trainer.bonus.code_norm.rms.count > ro.num_steps * ro.num_envs


def test_a_new_cell_raises_the_oracle_bonus_on_the_same_frame(tiny_cfg):
    """Eq. 14 with the oracle's z*: the frame fixed, a cell the predictor never saw scores higher."""
    from partaware.agents.ppo.storage import Rollout
    from partaware.bonus.registry import make_bonus

    torch.manual_seed(0)
    cfg = tiny_cfg(bonus="oracle-rnd", game="SpriteMaze", update_proportion=1.0, bonus_lr=1e-3)
    bonus = make_bonus(cfg, 5, torch.device("cpu"))
    frames = torch.randint(0, 256, (64, 1, 84, 84), generator=torch.Generator().manual_seed(0), dtype=torch.uint8)
    near = torch.rand(64, 2) * 30  # cells in the top-left corner
    far = 54 + torch.rand(64, 2) * 30  # the bottom-right corner
    bonus.init_stats(frames, None, positions=torch.cat([near, far]).view(128, 2)[:64])
    bonus.code_norm.update(oracle_code(far))
    ro = Rollout.allocate(64, 1, with_rgb=False, device=torch.device("cpu"), with_positions=True)
    ro.obs[1:, 0, -1:] = frames
    ro.positions[:, 0] = near
    bonus.score(ro)
    for _ in range(150):
        bonus.update(ro, torch.arange(64))
    familiar = bonus.score(ro)
    ro.positions[:, 0] = far
    novel = bonus.score(ro)
    assert novel.mean() > 2 * familiar.mean(), (familiar.mean().item(), novel.mean().item())


def test_oracle_needs_an_env_that_knows_the_position(tiny_cfg, fake_env_cls):
    from partaware.bonus.registry import check_config  # the bonus's own checks (validate's are generic)

    with pytest.raises(ConfigError, match="--env-backend ram"):
        check_config(tiny_cfg(bonus="oracle-rnd", game="Seaquest", env_backend="vector"))
    check_config(tiny_cfg(bonus="oracle-rnd", game="Seaquest", env_backend="ram"))
    check_config(tiny_cfg(bonus="oracle-rnd", game="SpriteMaze"))
    cfg = tiny_cfg(bonus="oracle-rnd", game="SpriteMaze")
    with pytest.raises(ConfigError, match="does not report"):
        Trainer(cfg, env=fake_env_cls(cfg.num_envs))  # the fake env reports no positions


def test_oracle_run_resumes_exactly(tiny_cfg, tmp_path):
    """A resumed oracle-rnd run continues as if never stopped (its code statistics are checkpointed)."""

    def cfg(run, rollouts):
        return tiny_cfg(
            game="SpriteMaze", bonus="oracle-rnd", total_steps=4 * 16 * rollouts, run_dir=str(tmp_path / run)
        )

    whole = Trainer(cfg("whole", 4))
    whole.train()
    first = Trainer(cfg("split", 2))
    first.train()
    second = Trainer(cfg("split", 4), resume=True)
    second.train()
    for a, b in zip(whole.bonus.predictor.parameters(), second.bonus.predictor.parameters()):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(whole.bonus.code_norm.rms.mean, second.bonus.code_norm.rms.mean)
