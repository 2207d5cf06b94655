"""A few real rollouts of Seaquest through the CLI: run directory, metrics, checkpoint, resume."""

import json

import pytest
import torch

from partaware.checkpoint import checkpoint_paths, load_file
from partaware.cli import main

pytestmark = pytest.mark.ale


@pytest.mark.parametrize("bonus", ["rnd", "none"])
def test_train_then_resume_on_seaquest(tmp_path, bonus):
    run = tmp_path / "run"
    args = ["train", "--game", "Seaquest", "--bonus", bonus, "--num-envs", "4", "--num-steps", "16",
            "--num-minibatches", "2", "--update-epochs", "1", "--obs-norm-init-iters", "1",
            "--checkpoint-every", "1", "--no-progress", "--seed", "0", "--run-dir", str(run)]
    assert main([*args, "--total-steps", "128"]) == 0
    rows = [json.loads(l) for l in open(run / "metrics.jsonl")]
    assert [r["global_step"] for r in rows] == [64, 128]
    assert all(r["sps"] > 0 for r in rows)
    env = json.loads((run / "env.json").read_text())
    assert env["repeat_action_probability"] == 0.25 and env["game"] == "seaquest"
    state = load_file(checkpoint_paths(run)[-1])
    assert state["global_step"] == 128 and state["identity"]["num_actions"] == 18

    assert main(["train", "--resume", str(run), "--total-steps", "256", "--no-progress"]) == 0
    rows = [json.loads(l) for l in open(run / "metrics.jsonl")]
    assert [r["global_step"] for r in rows] == [64, 128, 192, 256]
    assert load_file(checkpoint_paths(run)[-1])["iteration"] == 4
