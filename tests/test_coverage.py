"""Exploration coverage: distinct position cells (and rooms) visited, logged by the trainer, resumed."""

import json

import numpy as np
import pytest

from partaware.envs.maze import SpriteMazeVecEnv
from partaware.metrics import Coverage
from partaware.train import Trainer


def test_coverage_counts_distinct_cells_and_rooms():
    cov = Coverage(cell_size=10.0)
    cov.update({})  # an env without positions: nothing, and no metrics
    assert cov.metrics() == {}
    cov.update({"position": np.array([[0.0, 0.0], [9.9, 9.9], [10.0, 0.0]]), "room": np.array([1, 1, 1])})
    assert cov.metrics() == {"coverage/cells": 2, "coverage/rooms": 1}
    # the same cell in another room is another cell; final_position (before autoreset) counts too
    cov.update(
        {
            "position": np.array([[0.0, 0.0]]),
            "room": np.array([2]),
            "final_position": np.array([[55.0, 71.0]]),
            "final_room": np.array([1]),
        }
    )
    assert cov.metrics() == {"coverage/cells": 4, "coverage/rooms": 2}
    restored = Coverage()
    restored.load_state_dict(cov.state_dict())
    assert restored.cells == cov.cells and restored.metrics() == cov.metrics()


def test_trainer_logs_maze_coverage_and_resume_keeps_it(tiny_cfg):
    cfg = tiny_cfg(game="SpriteMaze", total_steps=4 * 16 * 2)
    tr = Trainer(cfg, env=SpriteMazeVecEnv(cfg.num_envs))
    tr.train()
    rows = [json.loads(line) for line in open(f"{cfg.run_dir}/metrics.jsonl")]
    cells = [row["coverage/cells"] for row in rows]
    assert "coverage/rooms" not in rows[0]  # the maze has no rooms
    assert 1 <= cells[0] <= cells[-1] <= 49 and cells == sorted(cells)
    # every visited cell is a real maze cell, and the start cell is among them
    assert (0, 0, 0) in tr.coverage.cells
    assert all(0 <= r < 7 and 0 <= c < 7 for _, r, c in tr.coverage.cells)

    cfg2 = tiny_cfg(game="SpriteMaze", total_steps=4 * 16 * 3)
    resumed = Trainer(cfg2, env=SpriteMazeVecEnv(cfg2.num_envs), resume=True)
    assert resumed.coverage.cells == tr.coverage.cells


def test_an_env_that_says_it_has_no_rooms_logs_no_rooms():
    cov = Coverage(cell_size=8.4, has_rooms=False)
    cov.update({"position": np.array([[3.0, 4.0]]), "room": np.array([0])})
    assert cov.metrics() == {"coverage/cells": 1}


def test_bad_cell_size():
    with pytest.raises(ValueError, match="cell_size"):
        Coverage(0)


def test_reset_after_obs_init_starts_the_learner_at_the_start(tiny_cfg):
    # Without the reset the learner continues the random agent's episodes, wherever they got to.
    cfg = tiny_cfg(game="SpriteMaze", bonus="rnd", reset_after_obs_init=True, obs_norm_init_iters=2)
    tr = Trainer(cfg, env=SpriteMazeVecEnv(cfg.num_envs))
    tr.init_observation_stats()
    assert (tr.env.positions() == 0).all() and (tr.episodes.lengths == 0).all()
    cfg = tiny_cfg(game="SpriteMaze", bonus="rnd", reset_after_obs_init=False, obs_norm_init_iters=2)
    tr = Trainer(cfg, env=SpriteMazeVecEnv(cfg.num_envs))
    tr.init_observation_stats()
    assert (tr.env.positions() != 0).any()
