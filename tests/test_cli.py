"""Bad input: one clear line, exit status 2, no traceback, nothing created or overwritten."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from partaware.cli import main

TINY = [
    "--num-envs",
    "2",
    "--num-steps",
    "8",
    "--num-minibatches",
    "2",
    "--total-steps",
    "16",
    "--obs-norm-init-iters",
    "0",
    "--no-progress",
]


def _snapshot(root: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime_ns for p in root.rglob("*")}


BAD = [
    (["--game", "NotAGame"], "unknown game"),
    (["--num-envs", "3", "--num-steps", "5", "--num-minibatches", "4"], "does not divide"),
    (["--learning-rate", "-1e-4"], "--learning-rate must be > 0"),
    (["--idm-lr", "0"], "--idm-lr must be > 0"),
    (["--num-envs", "0"], "--num-envs must be >= 1"),
    (["--bonus", "magic"], "invalid choice"),
    (["--code-n", "0"], "--code-n must be >= 1"),
    (["--sticky-action-prob", "1.5"], "--sticky-action-prob"),
    (["--total-steps", "many"], "invalid int value"),
    (["--no-such-flag"], "unrecognized arguments"),
    (["--game", "SpriteMaze", "--maze-size", "17"], "--maze-size must be between 2 and 16"),
    (["--env-backend", "ram", "--game", "Solaris"], "no RAM address"),
]


@pytest.mark.parametrize("extra,message", BAD, ids=[m for _, m in BAD])
def test_bad_flags_one_line_exit_2_nothing_created(tmp_path, capsys, extra, message):
    run_dir = tmp_path / "run"
    code = main(["train", "--run-dir", str(run_dir), *TINY, *extra])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("partaware: error:"), err
    assert message in lines[0]
    assert "Traceback" not in err
    assert not run_dir.exists()


def test_existing_run_dir_is_refused_and_untouched(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.jsonl").write_text("precious\n")
    before = _snapshot(tmp_path)
    code = main(["train", "--run-dir", str(run_dir), *TINY])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--resume" in err[0] and "--overwrite" in err[0]
    assert _snapshot(tmp_path) == before
    assert (run_dir / "metrics.jsonl").read_text() == "precious\n"


def test_resume_of_a_non_run_dir_and_changed_flags_are_refused(tmp_path, capsys):
    code = main(["train", "--resume", str(tmp_path)])
    assert code == 2 and "no config.json" in capsys.readouterr().err
    (tmp_path / "config.json").write_text("{}")
    code = main(["train", "--resume", str(tmp_path), "--learning-rate", "0.1"])
    err = capsys.readouterr().err
    assert code == 2 and "--learning-rate" in err


def test_unwritable_parent_is_refused(tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root can write anywhere")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    code = main(["train", "--run-dir", str(locked / "run"), *TINY])
    assert code == 2 and "not writable" in capsys.readouterr().err


def test_help_explains_every_flag():
    out = subprocess.run(
        [sys.executable, "-m", "partaware.cli", "train", "--help"], capture_output=True, text=True, check=True
    ).stdout
    for flag in (
        "--game",
        "--bonus",
        "--total-steps",
        "--num-envs",
        "--num-steps",
        "--seed",
        "--run-dir",
        "--resume",
        "--int-coef",
        "--update-proportion",
        "--code-n",
        "--idm-lr",
        "--idm-input",
    ):
        assert flag in out, flag
    assert "gamma_E" in out and "default" in out
