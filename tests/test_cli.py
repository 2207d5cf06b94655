"""Bad input: one clear line, exit status 2, no traceback, nothing created or overwritten."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import tiny_flags
from partaware.cli import main

TINY = tiny_flags(num_envs=2, num_steps=8, update_epochs=None, total_steps=16, obs_norm_init_iters=0)


def _snapshot(root: Path) -> dict[str, float]:
    return {str(p): p.stat().st_mtime_ns for p in root.rglob("*")}


BAD = [
    (["--game", "NotAGame"], "unknown game"),
    (["--num-envs", "3", "--num-steps", "5", "--num-minibatches", "4"], "does not divide"),
    (["--learning-rate", "-1e-4"], "--learning-rate must be > 0"),
    (["--idm-lr", "0"], "--idm-lr must be > 0"),
    (["--num-envs", "0"], "--num-envs must be >= 1"),
    (["--bonus", "magic"], "unknown bonus 'magic'; registered:"),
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


def test_resume_takes_its_own_run_dir_and_refuses_another(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["train", "--run-dir", str(run_dir), *TINY, "--no-progress"]) == 0
    code = main(["train", "--resume", str(run_dir), "--run-dir", str(tmp_path / "elsewhere")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "drop --run-dir" in err[0]
    assert not (tmp_path / "elsewhere").exists()
    # the same directory named twice is no conflict: the run continues to a larger budget
    code = main(["train", "--resume", str(run_dir), "--run-dir", str(run_dir), "--total-steps", "32", "--no-progress"])
    assert code == 0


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


# -- the CLI package ----------------------------------------------------------------------------------------
def _commands() -> list[str]:
    import argparse

    from partaware.cli import build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return sorted(sub.choices)


def test_every_command_is_there_and_its_help_runs(capsys):
    commands = _commands()
    assert set(commands) >= {"train", "eval", "idm-accuracy", "heatmap", "report", "attention", "pretrain-idm"}
    assert set(commands) >= {"novelty", "stability", "compare", "sweep", "bench"}
    for command in commands:
        with pytest.raises(SystemExit) as info:
            main([command, "--help"])
        out = capsys.readouterr().out
        assert info.value.code == 0, command
        assert out.startswith(f"usage: partaware {command}"), (command, out[:200])


def test_the_cli_is_a_package_that_nothing_else_imports():
    import ast

    import partaware
    import partaware.cli

    assert hasattr(partaware.cli, "__path__")  # a package: one module per group of commands
    root = Path(partaware.__file__).parent
    importers = []
    for path in root.rglob("*.py"):
        if path.is_relative_to(root / "cli"):
            continue
        package = ".".join(("partaware", *path.relative_to(root).parent.parts))
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package.rsplit(".", node.level - 1)[0] if node.level else ""
                module = ".".join(p for p in (base, node.module or "") if p)
                names = [module, *(f"{module}.{alias.name}" for alias in node.names)]
            else:
                continue
            if any(n == "partaware.cli" or n.startswith("partaware.cli.") for n in names):
                importers.append(str(path.relative_to(root)))
    assert importers == []


def test_plugin_is_repeatable_and_fills_the_config_field():
    from partaware.cli import build_parser
    from partaware.cli.parsing import given_fields

    args = build_parser().parse_args(["train", "--plugin", "my_bonuses", "--plugin", "extra/count.py"])
    assert given_fields(args) == {"plugins": ["my_bonuses", "extra/count.py"]}
    assert "plugins" not in given_fields(build_parser().parse_args(["train"]))  # not given: the config's default
