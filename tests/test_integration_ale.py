"""A few real rollouts of Seaquest through the CLI: run directory, metrics, checkpoint, resume."""

import json

import pytest
import torch

from conftest import tiny_flags
from partaware.checkpoint import checkpoint_paths, load_file
from partaware.cli import main

pytestmark = pytest.mark.ale


#: four envs, two 64-step updates of Seaquest
TINY = tiny_flags(game="Seaquest", seed=0, total_steps=128)


@pytest.mark.parametrize("bonus", ["rnd", "none", "icm"])
def test_train_then_resume_on_seaquest(tmp_path, bonus):
    run = tmp_path / "run"
    args = ["train", *TINY, "--bonus", bonus, "--checkpoint-every", "1", "--run-dir", str(run)]
    assert main(args) == 0  # TINY's budget: 128 steps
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


DIAGNOSTICS = (
    "loss/idm_loss",
    "loss/rnd_loss",
    "code/z_change",
    "code/alpha_change",
    "code/f_change",
    "code/target_share",
    "bonus/raw_mean",
)


@pytest.fixture(scope="module")
def part_rnd_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("part") / "run"
    assert main(["train", *TINY, "--bonus", "part-rnd", "--idm-input", "rgb160", "--run-dir", str(run)]) == 0
    return run


def _check_diagnostics(run, idm_trained=True):
    row = [json.loads(l) for l in open(run / "metrics.jsonl")][-1]
    for key in DIAGNOSTICS:
        if key == "loss/idm_loss" and not idm_trained:
            continue
        assert key in row and row[key] is not None, key
    return row


def test_part_rnd_rgb160_writes_diagnostics_and_attention_figure(part_rnd_run, tmp_path):
    row = _check_diagnostics(part_rnd_run)
    # n = 1; more ones only where the map ties at its top value (Eq. 13 taken literally): the held-out
    # frames come from the first rollout, which starts at the reset screen, whose uniform water gives
    # equal attention logits in several cells
    assert 1.0 <= row["code/ones_per_map"] < 49.0
    out = tmp_path / "att.png"
    assert main(["attention", str(part_rnd_run), "--out", str(out), "--frames", "2"]) == 0
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "bonus,extra",
    [
        ("part-rnd", ["--idm-input", "gray84", "--code-n", "20"]),
        ("soft-rnd", ["--idm-input", "gray84"]),
        ("feature-rnd", ["--idm-input", "gray84"]),
    ],
)
def test_ablations_run_on_seaquest(tmp_path, bonus, extra):
    run = tmp_path / "run"
    assert main(["train", *TINY, "--bonus", bonus, *extra, "--run-dir", str(run)]) == 0
    row = _check_diagnostics(run)
    if bonus == "part-rnd":
        assert 20.0 <= row["code/ones_per_map"] < 49.0  # ties at the 20th value add ones (Eq. 13 literally)


def test_fixed_feature_rnd_from_a_pretrained_encoder(part_rnd_run, tmp_path):
    encoder = tmp_path / "idm.pt"
    assert (
        main(
            [
                "pretrain-idm",
                str(part_rnd_run),
                "--out",
                str(encoder),
                "--transitions",
                "256",
                "--num-envs",
                "4",
                "--epochs",
                "1",
                "--batch-size",
                "64",
                "--no-progress",
            ]
        )
        == 0
    )
    run = tmp_path / "run"
    assert (
        main(
            [
                "train",
                *TINY,
                "--bonus",
                "fixed-feature-rnd",
                "--fixed-encoder",
                str(encoder),
                "--idm-input",
                "rgb160",
                "--run-dir",
                str(run),
            ]
        )
        == 0
    )
    _check_diagnostics(run, idm_trained=False)
    # the frozen encoder did not move
    from partaware.checkpoint import load_file as load

    trained = load(checkpoint_paths(run)[-1])["bonus"]["idm"]
    original = torch.load(encoder, weights_only=True)["idm"]
    assert all(torch.equal(trained[k], original[k]) for k in original)
