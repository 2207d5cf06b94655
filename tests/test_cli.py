"""Bad input: one clear line, exit status 2, no traceback, nothing created or overwritten."""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import snapshot, tiny_flags
from partaware.cli import main

TINY = tiny_flags(num_envs=2, num_steps=8, update_epochs=None, total_steps=16, obs_norm_init_iters=0)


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
    before = snapshot(tmp_path)
    code = main(["train", "--run-dir", str(run_dir), *TINY])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--resume" in err[0] and "--overwrite" in err[0]
    assert snapshot(tmp_path) == before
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
        if path.is_relative_to(root / "cli") or path == root / "__main__.py":  # `python -m partaware` runs it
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


# -- --help: every default said once, and so that it reads right ---------------------------------------------
def _options(help_text: str) -> dict[str, str]:
    """An option's whole --help entry (its wrapped lines joined), by its first option string."""
    entries: dict[str, str] = {}
    name = None
    for line in help_text.splitlines():
        if line.startswith("  -"):
            name = line.split()[0].rstrip(",")
            entries[name] = line.strip()
        elif name is not None and line.startswith("   ") and line.strip():
            entries[name] += " " + line.strip()
        else:
            name = None
    return entries


def _help(command: str, capsys) -> str:
    with pytest.raises(SystemExit):
        main([command, "--help"])
    return capsys.readouterr().out


def test_every_commands_help_says_each_default_once_and_right(capsys):
    from partaware.cli import build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    switches = (argparse._StoreTrueAction, argparse._StoreFalseAction)
    for command, parser in sub.choices.items():
        options = _options(_help(command, capsys))
        assert len(options) > 1, command
        for name, text in options.items():
            where = f"{command} {name}: {text}"
            assert text.count("(default:") <= 1 and text.lower().count("default: ") <= 1, where
            for wrong in ("(default: None)", "(default: True)", "(default: False)", "(default: [])"):
                assert wrong not in text, where
        for action in parser._actions:  # a switch (--overwrite, --no-progress) says what it changes, no default
            if isinstance(action, switches):
                assert "(default:" not in options[action.option_strings[0]], (command, action.option_strings)


def test_train_help_shows_the_defaults_it_used_to_miss(capsys):
    options = _options(_help("train", capsys))
    assert "(default: ppo 1e-08, rainbow 0.00015)" in options["--adam-eps"]  # each family's, from config's tables
    assert "(default: ppo 0.0001, rainbow 6.25e-05)" in options["--learning-rate"]
    assert "(default: ppo 128, rainbow 1)" in options["--num-envs"]
    assert "(default: ppo rnd, rainbow dopamine)" in options["--protocol"]
    assert "(default: per --protocol: rnd 4500, dopamine 27000)" in options["--max-episode-steps"]
    assert "ppo per --preset: dense 0.99, sparse 0.999; rainbow 0.99" in options["--gamma"]
    assert options["--learning-starts"].endswith("(default: 20000)")
    assert "(default: 0)" in options["--torch-threads"]
    assert "dense 0.01, sparse 0.001" in options["--ent-coef"]
    assert "dense 0.99, sparse 0.999" in options["--gamma"]
    assert "dense 0.99, sparse 0.99" in options["--int-gamma"]
    assert "on top of --total-steps" in options["--obs-norm-init-iters"]
    assert options["--progress"].endswith("(default: on)")
    assert options["--channels-last"].endswith("(default: on)")
    assert options["--norm-adv"].endswith("(default: off)")
    assert "(default:" not in options["--overwrite"] and "(default:" not in options["--resume"]
    assert options["--run-dir"].count("default") == 1  # its own words, "runs/<game>-<bonus>-s<seed>"


# -- what train says before it starts ------------------------------------------------------------------------
def test_the_plan_of_a_bare_train_on_a_cpu_names_the_papers_budget_and_a_small_run():
    from partaware.cli.plan import SMALL_RUN, plan_lines
    from partaware.config import TrainConfig, resolve

    what, budget = plan_lines(resolve(TrainConfig()), "cpu")
    for part in ("rnd", "Seaquest", "50,000,000 steps", "128 envs", "on cpu", "runs/Seaquest-rnd-s1"):
        assert part in what, (part, what)
    assert "the paper's budget" in budget and SMALL_RUN in budget
    assert "--num-envs 8 --total-steps 50000" in budget  # the README's quickstart
    assert len(plan_lines(resolve(TrainConfig()), "cuda")) == 1  # a GPU runs it in hours: nothing to warn of
    assert len(plan_lines(resolve(TrainConfig(total_steps=50_000)), "cpu")) == 1


def _read_lines_until(proc: subprocess.Popen, needle: str, timeout: float) -> list[str]:
    """stdout lines of ``proc`` up to the one holding ``needle``, waiting at most ``timeout`` seconds for it. The pipe
    is read raw (``os.read``): a buffered ``readline`` may pull two lines at once, and the selector would then wait
    for data that already arrived."""
    import os
    import selectors

    lines: list[str] = []
    pending = b""
    fd = proc.stdout.fileno()
    with selectors.DefaultSelector() as sel:
        sel.register(fd, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and sel.select(timeout=deadline - time.monotonic()):
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            pending += chunk
            *complete, pending = pending.split(b"\n")
            for raw in complete:
                lines.append(raw.decode() + "\n")
                if needle in lines[-1]:
                    return lines
    return lines


@pytest.mark.slow
def test_a_bare_train_says_what_it_runs_before_it_starts_and_runs_it(tmp_path):
    """The budget and the envs left at their defaults (the paper's 50M steps on 128 envs) on the CPU; SpriteMaze
    and short rollouts only so that setting up does not take minutes."""
    cmd = [
        sys.executable,
        "-m",
        "partaware.cli",
        "train",
        "--game",
        "SpriteMaze",
        "--device",
        "cpu",
        "--num-steps",
        "8",
    ]
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = _read_lines_until(proc, "small run", timeout=300)
        assert proc.poll() is None, proc.communicate()  # a legal run: it is not refused
    finally:
        proc.kill()
        proc.communicate()
    assert len(lines) == 2, lines
    assert "SpriteMaze" in lines[0] and "50,000,000 steps with 128 envs on cpu" in lines[0]
    assert "the paper's budget" in lines[1] and "--num-envs 8 --total-steps 50000" in lines[1]


# -- a resumed run's config records the budget it runs to -----------------------------------------------------
def test_a_resumed_run_records_its_new_budget_and_reports_beside_a_straight_run(tmp_path):
    tiny = tiny_flags(game="SpriteMaze", max_episode_steps=8, obs_norm_init_iters=0, torch_threads=1)
    runs = tmp_path / "runs"
    assert main(["train", *tiny, "--total-steps", "128", "--seed", "1", "--run-dir", str(runs / "straight")]) == 0
    assert main(["train", *tiny, "--total-steps", "64", "--seed", "2", "--run-dir", str(runs / "resumed")]) == 0
    cli = [sys.executable, "-m", "partaware.cli"]
    done = subprocess.run([*cli, "train", "--resume", str(runs / "resumed"), "--total-steps", "128"],
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "continuing from step 64 to 128 steps" in done.stdout
    saved = json.loads((runs / "resumed" / "config.json").read_text())
    assert saved["total_steps"] == 128
    report = subprocess.run([*cli, "report", str(runs), "--reps", "100", "--no-progress"],
                            capture_output=True, text=True, timeout=600)  # fmt: skip
    assert report.returncode == 0, report.stderr
    assert "mixed" not in report.stderr and "2 seeds; 128 steps" in report.stdout, report.stdout


def test_the_studies_help_gives_the_sizes_quick_picks(capsys):
    from partaware.studies import novelty, stability

    for command, study, flags in (
        ("novelty", novelty, {"--transitions": "transitions", "--idm-steps": "idm_steps"}),
        (
            "stability",
            stability,
            {"--steps": "steps", "--evals": "evals", "--idm-pretrain-steps": "idm_pretrain_steps"},
        ),
    ):
        options = _options(_help(command, capsys))
        for flag, name in flags.items():
            quick, full = getattr(study.QUICK, name), getattr(study.FULL, name)
            assert f"(default: {quick:,} quick, {full:,} full)" in options[flag], (command, flag)
        assert f"(default: {len(study.QUICK.seeds)} quick" in options["--num-seeds"]
