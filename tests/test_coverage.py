"""Exploration coverage: distinct position cells (and rooms) visited, logged by the trainer, resumed."""

import dataclasses
import json

import numpy as np
import pytest

from partaware.agents.ppo.trainer import Trainer
from partaware.envs.maze import SpriteMazeVecEnv
from partaware.metrics import Coverage, VisitCounts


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
    assert (tr.env.positions().position == 0).all() and (tr.episodes.lengths == 0).all()
    cfg = tiny_cfg(game="SpriteMaze", bonus="rnd", reset_after_obs_init=False, obs_norm_init_iters=2)
    tr = Trainer(dataclasses.replace(cfg, run_dir=cfg.run_dir + "-continued"), env=SpriteMazeVecEnv(cfg.num_envs))
    tr.init_observation_stats()
    assert (tr.env.positions().position != 0).any()


def test_visit_counts_count_each_reached_state_once_and_new_episode_starts():
    visits = VisitCounts(bin_size=2.0, extent=8.0)
    visits.update({}, np.zeros(2, bool))  # no positions: nothing
    assert visits.total == 0
    # env 0 moved within one bin; env 1 ended at (7, 7) and reset to (0, 0)
    info = {
        "position": np.array([[1.0, 1.5], [0.0, 0.0]]),
        "final_position": np.array([[1.0, 1.5], [7.0, 7.9]]),
    }
    visits.update(info, np.array([False, True]))
    assert visits.total == 3
    grid = visits.grid()
    assert grid.shape == (4, 4)
    assert grid[0, 0] == 2 and grid[3, 3] == 1 and grid.sum() == 3
    # rooms keep their own grids
    visits.update({"position": np.array([[5.0, 1.0]]), "room": np.array([3])}, np.array([False]))
    assert visits.rooms() == [0, 3] and visits.grid(3)[2, 0] == 1 and visits.grid(0).sum() == 3
    again = VisitCounts.from_state(json.loads(json.dumps(visits.state_dict())))
    assert again.counts == visits.counts and again.extent == 8.0


def test_trainer_counts_every_learner_step_in_visits_json_and_resume_keeps_them(tiny_cfg):
    cfg = tiny_cfg(game="SpriteMaze", total_steps=4 * 16 * 2)
    tr = Trainer(cfg, env=SpriteMazeVecEnv(cfg.num_envs))
    tr.train()
    saved = json.load(open(f"{cfg.run_dir}/visits.json"))
    visits = VisitCounts.from_state(saved)
    episodes = sum(1 for _ in open(f"{cfg.run_dir}/episodes.jsonl"))
    # one count per env and step, plus the first state of every episode that began in the run
    assert visits.total == tr.global_step + episodes
    assert saved["global_step"] == tr.global_step and visits.extent == tr.env.maze_size
    resumed = Trainer(cfg, env=SpriteMazeVecEnv(cfg.num_envs), resume=True)
    assert resumed.visits.counts == tr.visits.counts
