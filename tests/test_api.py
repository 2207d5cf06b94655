"""The Python API is a first entry: the same preparation as the CLI, an existing run directory refused unless
asked, and the documented example script, run as it stands."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from partaware import api
from partaware.config import TrainConfig
from partaware.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "train_resume_read.py"


def _maze(run_dir: Path, **changes) -> TrainConfig:
    """A tiny SpriteMaze config as a user writes it: no preset values filled in."""
    base = TrainConfig(
        game="SpriteMaze", num_envs=4, num_steps=16, num_minibatches=2, update_epochs=1, obs_norm_init_iters=1,
        total_steps=64, run_dir=str(run_dir), progress=False, torch_threads=1,
    )  # fmt: skip
    return dataclasses.replace(base, **changes)


def test_the_example_script_trains_resumes_and_reads_the_metrics_back(tmp_path):
    run = tmp_path / "run"
    done = subprocess.run([sys.executable, str(EXAMPLE), str(run)], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert lines[:2] == ["trained: step 128, update 2", "resumed: step 256, update 4"]
    table = [line.split() for line in lines[2:]]
    assert table[0] == ["global_step", "bonus/raw_mean", "loss/rnd_loss", "coverage/cells"]
    assert [int(row[0]) for row in table[1:]] == [64, 128, 192, 256]  # no gap, no duplicate after the resume
    assert all(float(row[1]) > 0 and float(row[2]) > 0 for row in table[1:])
    saved = json.loads((run / "config.json").read_text())
    assert saved["total_steps"] == 256  # config.json records the budget the run was resumed with
    assert saved["gamma"] == 0.99 and saved["preset"] == "dense"


def test_the_presets_are_filled_in_on_the_python_path(tmp_path):
    # gamma, int_gamma and ent_coef are None in a TrainConfig: a Trainer used to crash on them after the
    # random-agent phase; now it prepares the config as the CLI does.
    cfg = _maze(tmp_path / "run")
    assert cfg.gamma is None and cfg.ent_coef is None
    trainer = api.Trainer(cfg)
    assert (trainer.cfg.gamma, trainer.cfg.int_gamma, trainer.cfg.ent_coef) == (0.99, 0.99, 0.01)
    trainer.init_observation_stats()
    row = trainer.iterate()
    assert row["global_step"] == 64 and row["iteration"] == 1
    assert set(row["seconds"]) == {"rollout", "bonus", "advantages", "optimise", "record"}
    trainer.logger.close()
    assert json.loads((tmp_path / "run" / "config.json").read_text())["gamma"] == 0.99
    sparse = api.prepare_config(TrainConfig(game="MontezumaRevenge"))
    assert (sparse.preset, sparse.gamma, sparse.ent_coef) == ("sparse", 0.999, 0.001)
    assert api.prepare_config(sparse) == sparse


def test_a_bad_value_is_refused_before_anything_is_written(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(ConfigError, match="does not divide"):
        api.train(_maze(run, num_minibatches=3))
    with pytest.raises(ConfigError, match="--gae-lambda must be in"):
        api.Trainer(_maze(run, gae_lambda=1.5))
    assert not run.exists()


def test_an_existing_run_directory_is_refused_unless_resumed_or_overwritten(tmp_path):
    run = tmp_path / "run"
    cfg = _maze(run)
    api.train(cfg)
    before = (run / "metrics.jsonl").read_text()
    with pytest.raises(ConfigError, match="already exists.*resume=True or overwrite=True"):
        api.train(cfg)
    with pytest.raises(ConfigError, match="pass one"):
        api.train(cfg, resume=True, overwrite=True)
    assert (run / "metrics.jsonl").read_text() == before  # refused: nothing touched
    (run / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="notes.txt"):  # overwrite deletes a run directory, nothing else
        api.train(cfg, overwrite=True)
    (run / "notes.txt").unlink()
    row = api.train(dataclasses.replace(cfg, total_steps=128), overwrite=True)
    rows = [json.loads(line) for line in open(run / "metrics.jsonl")]
    assert row["global_step"] == 128 and [r["global_step"] for r in rows] == [64, 128]  # a new run
