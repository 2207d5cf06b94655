"""Run setup that cannot lose a run: ``--overwrite`` keeps the old run until the new one is complete, every
failure to write is one line that leaves nothing behind, a signal during setup ends it cleanly, and logs
that lost rows are refused on resume."""

from __future__ import annotations

import errno
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import tiny_flags
from partaware.agents.ppo import trainer as trainer_module
from partaware.checkpoint import checkpoint_paths
from partaware.cli import main
from partaware.errors import WriteError
from partaware.fileio import as_write_error
from partaware.run.rundir import aside_path, recover_interrupted_overwrite
from readiness import ready_env, wait_for_stage, wait_until

RUN = tiny_flags(game="SpriteMaze", bonus="rnd", max_episode_steps=40, checkpoint_every=1, torch_threads=1, seed=0)
ONE_UPDATE = ["--total-steps", str(4 * 16)]


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "partaware.cli", *args]


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root``, with a file's bytes (None for a folder): a hidden aside copy shows too."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None) for p in sorted(root.rglob("*"))}


def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A finished one-update run, copied by each test that overwrites or resumes it."""
    run = tmp_path_factory.mktemp("finished") / "run"
    assert main(["train", *RUN, *ONE_UPDATE, "--run-dir", str(run)]) == 0
    return run


def _copy_run(finished_run: Path, tmp_path: Path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    return run


# -- failures injected at each step of a new run's setup ------------------------------------------------
def _fail_opening(module, names: tuple[str, ...], code: int):
    """An ``open`` for ``module`` that fails with ``code`` when it opens a file whose name starts with one of
    ``names`` for writing."""
    real = open

    def fake_open(file, mode="r", *args, **kwargs):
        if any(c in mode for c in "wax+") and Path(file).name.startswith(names):
            raise OSError(code, os.strerror(code), str(file))
        return real(file, mode, *args, **kwargs)

    return fake_open


def _inject(monkeypatch, step: str) -> None:
    """Make the new run's setup fail at ``step``: a failure to write one of its first files (through the
    module that writes it), a bug, or a signal."""
    import partaware.fileio as fileio
    import partaware.metrics as metrics

    writes = {
        "config.json": (fileio, errno.ENOSPC),
        "env.json": (fileio, errno.EROFS),
        "versions.json": (fileio, errno.ENOSPC),
        "metrics.jsonl": (metrics, errno.EACCES),
        "episodes.jsonl": (metrics, errno.ENOSPC),
    }
    if step in writes:
        module, code = writes[step]
        monkeypatch.setattr(module, "open", _fail_opening(module, (step,), code), raising=False)
        return
    if step == "tb":
        import torch.utils.tensorboard as tensorboard

        def no_tb(*args, **kwargs):
            raise OSError(errno.EACCES, "Permission denied", "tb")

        monkeypatch.setattr(tensorboard, "SummaryWriter", no_tb)
        return
    real_to_device = trainer_module.Trainer._to_device

    def first_observation(self, array):  # the last step of setup: the first observation a resume needs
        if step == "bug":
            raise RuntimeError("an injected bug")
        if step == "signal":
            os.kill(os.getpid(), signal.SIGTERM)  # caught by the handlers: the flag is set
        if step == "second signal":
            raise KeyboardInterrupt
        return real_to_device(self, array)

    monkeypatch.setattr(trainer_module.Trainer, "_to_device", first_observation)


WRITE_STEPS = ["config.json", "env.json", "versions.json", "metrics.jsonl", "episodes.jsonl", "tb"]
STEPS = [*WRITE_STEPS, "bug", "signal", "second signal"]


def _check_outcome(step: str, run_main, capsys) -> None:
    """The command ends as the step's failure says: one line (a write, a signal) or the bug's traceback."""
    if step == "bug":
        with pytest.raises(RuntimeError, match="an injected bug"):
            run_main()
        return
    code = run_main()
    line = _one_line(capsys.readouterr().err)
    if step in WRITE_STEPS:
        assert code == 2 and line.startswith("partaware: error: cannot write") and step in line, line
        assert "nothing of the new run was kept" in line, line
    elif step == "signal":
        assert code == 128 + signal.SIGTERM and "stopped by signal 15 during setup" in line, line
    else:
        assert code == 130 and "interrupted" in line, line


@pytest.mark.parametrize("step", STEPS)
def test_overwrite_keeps_the_old_run_byte_identical_when_setup_fails(tmp_path, finished_run, monkeypatch, capsys, step):
    run = _copy_run(finished_run, tmp_path)
    before = _tree(tmp_path)
    _inject(monkeypatch, step)
    capsys.readouterr()
    _check_outcome(step, lambda: main(["train", *RUN, *ONE_UPDATE, "--run-dir", str(run), "--overwrite"]), capsys)
    assert _tree(tmp_path) == before  # the old run as it was, and no aside copy left


@pytest.mark.parametrize("step", STEPS)
def test_a_new_run_whose_setup_fails_leaves_nothing(tmp_path, monkeypatch, capsys, step):
    run = tmp_path / "runs" / "new"  # its parent is created by the run, and must go with it
    (tmp_path / "empty").mkdir()  # an empty directory given as the run directory stays, empty
    _inject(monkeypatch, step)
    for run_dir in (run, tmp_path / "empty"):
        capsys.readouterr()
        argv = ["train", *RUN, *ONE_UPDATE, "--run-dir", str(run_dir)]
        _check_outcome(step, lambda argv=argv: main(argv), capsys)
    assert _tree(tmp_path) == {"empty": None}


def test_overwrite_replaces_the_old_run_and_leaves_no_aside_copy(tmp_path, finished_run):
    run = _copy_run(finished_run, tmp_path)
    (run / "checkpoints" / "ckpt-00000099.pt").write_bytes(b"an old checkpoint")
    assert main(["train", *RUN, *ONE_UPDATE, "--run-dir", str(run), "--overwrite"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert [p.name for p in checkpoint_paths(run)] == ["ckpt-00000001.pt"]


# -- the same from the user's side, with a real failure to write ------------------------------------------
def _file_size_limit(limit: int):
    """A child whose files cannot grow past ``limit`` bytes: writes fail with EFBIG, as on a full disk."""

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # else the kernel kills the writer
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def test_cli_overwrite_on_a_file_size_limit_keeps_the_old_run(tmp_path, finished_run):
    """versions.json (3 kB) is past a 2 kB limit; config.json and env.json are not: the failure comes after
    the old run was moved aside and the new one had begun."""
    run = _copy_run(finished_run, tmp_path)
    before = _tree(tmp_path)
    cmd = _cli("train", *RUN, *ONE_UPDATE, "--run-dir", str(run), "--overwrite")
    done = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=_file_size_limit(2000), timeout=600)
    line = _one_line(done.stderr)
    assert done.returncode == 2 and "cannot write" in line and "versions.json" in line and "File too large" in line
    assert _tree(tmp_path) == before


def test_cli_checkpoint_past_a_file_size_limit_is_one_line_naming_no_checkpoint(tmp_path):
    """torch's zip writer fails mid-checkpoint (48 MB past a 1 MB limit): one line, exit 1, no half file."""
    run = tmp_path / "run"
    cmd = _cli("train", *RUN, *ONE_UPDATE, "--run-dir", str(run))
    done = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=_file_size_limit(1 << 20), timeout=600)
    line = _one_line(done.stderr)
    assert done.returncode == 1 and "cannot write" in line and "ckpt-00000001.pt" in line, line
    assert "no checkpoint was written yet" in line
    assert not list((run / "checkpoints").iterdir())


def test_torch_and_os_failures_to_write_are_write_errors(tmp_path):
    path = tmp_path / "ckpt.pt"
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as exc:
            raise RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 4480 vs 4368") from exc
    except RuntimeError as chained:
        error = as_write_error(chained, path)
    assert isinstance(error, WriteError) and str(error) == f"cannot write {path}: No space left on device"
    assert error.errno == errno.ENOSPC and isinstance(error, OSError)
    bare = as_write_error(RuntimeError("[enforce fail at inline_container.cc:603] . unexpected pos 1 vs 0"), path)
    assert isinstance(bare, WriteError) and "could not be written in full" in str(bare)
    assert as_write_error(RuntimeError("a bug"), path) is None  # not a write: it keeps its traceback
    assert as_write_error(KeyboardInterrupt(), path) is None


# -- resume: a read-only run, logs that lost rows ---------------------------------------------------------
def test_resume_of_a_read_only_run_is_one_line_naming_the_last_good_checkpoint(
    tmp_path, finished_run, monkeypatch, capsys
):
    import partaware.fileio as fileio
    import partaware.metrics as metrics

    run = _copy_run(finished_run, tmp_path)
    before = _tree(tmp_path)
    everything = ("",)  # every name starts with ""
    for module in (fileio, metrics):
        monkeypatch.setattr(module, "open", _fail_opening(module, everything, errno.EROFS), raising=False)
    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--total-steps", str(4 * 16 * 2)]) == 2
    line = _one_line(capsys.readouterr().err)
    assert "cannot write" in line and "Read-only file system" in line, line
    assert f"last good checkpoint {checkpoint_paths(run)[-1]}" in line, line
    assert _tree(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through any file mode")
def test_cli_resume_of_a_run_without_write_permission_is_one_line(tmp_path, finished_run):
    run = _copy_run(finished_run, tmp_path)
    for path in [run, *run.rglob("*")]:
        path.chmod(path.stat().st_mode & ~0o222)
    try:
        done = subprocess.run(
            _cli("train", "--resume", str(run), "--total-steps", "128"), capture_output=True, text=True
        )
    finally:
        for path in [run, *run.rglob("*")]:
            path.chmod(path.stat().st_mode | 0o200)
    line = _one_line(done.stderr)
    assert done.returncode == 2 and "cannot write" in line and "last good checkpoint" in line, line


def test_cli_resume_with_fewer_metrics_rows_than_the_checkpoint_is_refused(tmp_path):
    run = tmp_path / "run"
    assert main(["train", *RUN, "--total-steps", str(4 * 16 * 2), "--run-dir", str(run)]) == 0
    metrics = run / "metrics.jsonl"
    metrics.write_text(metrics.read_text().splitlines(keepends=True)[0])
    before = _tree(tmp_path)
    done = subprocess.run(_cli("train", "--resume", str(run), "--total-steps", "192"), capture_output=True, text=True)
    line = _one_line(done.stderr)
    assert done.returncode == 2 and str(metrics) in line and "has 1 rows" in line and "recorded 2" in line, line
    assert _tree(tmp_path) == before


# -- a crash while the old run is aside -------------------------------------------------------------------
_BLOCK_IN_SETUP = """
import signal, sys
from pathlib import Path
import partaware.run.lifecycle as trainer
from partaware.cli import main

real = trainer.write_run_files

def write_then_wait(run_dir, *args):
    real(run_dir, *args)
    Path(sys.argv[1]).write_text("the new run's first files are written")
    signal.pause()  # until the parent kills this process

trainer.write_run_files = write_then_wait
sys.exit(main(sys.argv[2:]))
"""


def test_sigkill_while_the_old_run_is_aside_is_put_back_by_the_next_command(tmp_path, finished_run, capsys):
    run = _copy_run(finished_run, tmp_path)
    old = _tree(run)
    marker = tmp_path.parent / f"{tmp_path.name}-written"
    argv = ["train", *RUN, *ONE_UPDATE, "--run-dir", str(run), "--overwrite"]
    proc = subprocess.Popen([sys.executable, "-c", _BLOCK_IN_SETUP, str(marker), *argv], stderr=subprocess.PIPE)
    wait_until(marker.exists, proc, "the new run's first files")
    proc.kill()  # SIGKILL: nothing can clean up
    proc.communicate()
    assert _tree(aside_path(run)) == old and (run / "config.json").is_file() and not checkpoint_paths(run)

    capsys.readouterr()
    assert main(["train", "--resume", str(run), "--total-steps", str(4 * 16 * 2)]) == 0
    assert "put back the run" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    assert [p.name for p in checkpoint_paths(run)] == ["ckpt-00000001.pt", "ckpt-00000002.pt"]


def test_a_new_run_in_the_way_of_an_aside_copy_with_checkpoints_is_not_deleted(tmp_path, finished_run):
    run = _copy_run(finished_run, tmp_path)
    shutil.copytree(run, aside_path(run))
    before = _tree(tmp_path)
    with pytest.raises(Exception, match="look at both"):
        recover_interrupted_overwrite(run)
    assert _tree(tmp_path) == before


# -- signals during setup ----------------------------------------------------------------------------------
_SIGNAL_IN_SETUP = """
import os, signal, sys
import partaware.run.lifecycle as trainer
from partaware.cli import main

real = trainer.write_run_files

def write_then_signal(*args):
    real(*args)
    os.kill(os.getpid(), signal.SIGTERM)

trainer.write_run_files = write_then_signal
sys.exit(main(sys.argv[1:]))
"""


def test_cli_sigterm_during_setup_keeps_the_old_run_and_says_so(tmp_path, finished_run):
    run = _copy_run(finished_run, tmp_path)
    before = _tree(tmp_path)
    argv = ["train", *RUN, *ONE_UPDATE, "--run-dir", str(run), "--overwrite"]
    done = subprocess.run([sys.executable, "-c", _SIGNAL_IN_SETUP, *argv], capture_output=True, text=True)
    line = _one_line(done.stderr)
    assert done.returncode == 128 + signal.SIGTERM and "during setup; nothing was written" in line, line
    assert _tree(tmp_path) == before


def test_cli_sigterm_as_soon_as_handlers_are_ready_ends_cleanly(tmp_path):
    """Wherever the signal lands after the handlers are in place (setup, the random-agent phase, an update),
    the process ends in one line with 128+15, leaving nothing or a run that resumes. The budget is far more
    than the run can reach before the signal comes."""
    run, ready = tmp_path / "run", tmp_path / "ready"
    cmd = _cli("train", *RUN, "--total-steps", str(4 * 16 * 10_000), "--run-dir", str(run))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ready_env(ready))
    wait_for_stage(ready, "signals", proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=600)
    line = _one_line(err)
    assert proc.returncode == 128 + signal.SIGTERM and "stopped by signal 15" in line, line
    if not run.exists():
        assert "nothing was written" in line and sorted(p.name for p in tmp_path.iterdir()) == ["ready"]
        return
    updates = len((run / "metrics.jsonl").read_text().splitlines())  # the signal came after setup
    assert main(["train", "--resume", str(run), "--total-steps", str(4 * 16 * (updates + 1))]) == 0


def test_a_trainer_made_in_python_passes_a_setup_signal_on_to_the_callers_handler(tiny_cfg, fake_env_cls, monkeypatch):
    """Without a stop request of the caller's, the setup is undone and the caller's own handler gets the
    signal (the default one would end the process, as a SIGTERM did before the Trainer existed)."""
    from partaware.run.signals import StoppedDuringSetup

    cfg = tiny_cfg()
    got: list[int] = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: got.append(signum))
    try:
        _inject(monkeypatch, "signal")
        with pytest.raises(StoppedDuringSetup):
            trainer_module.Trainer(cfg, env=fake_env_cls(cfg.num_envs))
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert got == [signal.SIGTERM] and not Path(cfg.run_dir).exists()
