"""What a run directory is, how a run claims one, and the only way one is ever deleted (``overwrite``).

A directory is recognised as a partaware run directory when it holds a ``config.json`` that reads as a
training config and nothing but the entries a run writes (:data:`RUN_ENTRIES`, plus their temporary
``*.tmp`` siblings). A new run starts only in a missing or empty directory, or, asked to overwrite
(``train --overwrite``, ``overwrite=True`` in Python), in a run directory it replaces. ``overwrite`` removes
only such a directory, and never the current directory, one of its parents, the home directory or a
filesystem root: a folder with anything else in it (a user's notes, other runs) is refused, and nothing is
touched.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from .. import checks
from ..config import TrainConfig, save_json
from ..errors import ConfigError
from ..fileio import write_text_atomic

#: Everything a training run (and the commands that read it) writes into its directory.
RUN_ENTRIES = frozenset(
    {"config.json", "env.json", "versions.json", "metrics.jsonl", "episodes.jsonl", "tb", "checkpoints", "visits.json"}
)


def foreign_entries(run_dir: Path) -> list[str]:
    """Names in ``run_dir`` that no run writes (sorted)."""
    out = []
    for entry in Path(run_dir).iterdir():
        name = entry.name
        if name in RUN_ENTRIES or (name.endswith(".tmp") and name[:-4] in RUN_ENTRIES):
            continue
        out.append(name)
    return sorted(out)


def is_run_dir(path: Path) -> bool:
    """Whether ``path`` is a directory with a readable ``config.json`` of a training run."""
    config = Path(path) / "config.json"
    if not config.is_file():
        return False
    try:
        data = json.loads(config.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and {"game", "bonus", "seed"} <= set(data)


def _protected(path: Path) -> str | None:
    """Why ``path`` must never be deleted, or None."""
    resolved = path.resolve()
    cwd = Path.cwd().resolve()
    if resolved == cwd:
        return "it is the current directory"
    if resolved in cwd.parents:
        return "it holds the current directory"
    if resolved == Path.home().resolve():
        return "it is the home directory"
    if resolved.parent == resolved:
        return "it is a filesystem root"
    return None


def check_replaceable(run_dir: Path) -> None:
    """Raise :class:`ConfigError` unless ``run_dir`` may be deleted by ``--overwrite`` (or does not exist,
    or is empty). Reads only; deletes nothing."""
    run_dir = Path(run_dir)
    if not run_dir.exists():
        return
    if run_dir.is_symlink() or not run_dir.is_dir():
        raise ConfigError(f"--overwrite: {run_dir} is not a directory; nothing was touched")
    why = _protected(run_dir)
    if why:
        raise ConfigError(f"--overwrite refuses to delete {run_dir}: {why}; choose another --run-dir")
    if not any(run_dir.iterdir()):
        return
    if not is_run_dir(run_dir):
        raise ConfigError(
            f"--overwrite refuses to delete {run_dir}: it is not a partaware run directory (no "
            "readable config.json); nothing was touched"
        )
    foreign = foreign_entries(run_dir)
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise ConfigError(
            f"--overwrite refuses to delete {run_dir}: it holds files no run writes ({shown}); "
            "move them away first; nothing was touched"
        )


def remove_run_dir(run_dir: Path) -> None:
    """Delete a run directory after :func:`check_replaceable` (checked again here, so no caller can skip it)."""
    check_replaceable(run_dir)
    if Path(run_dir).exists():
        shutil.rmtree(run_dir)


def check_new_run_dir(run_dir: Path, overwrite: bool) -> None:
    """A run directory that ``train`` may start in: missing, empty, or (with ``overwrite``) replaceable."""
    run_dir = Path(run_dir)
    checks.check_output_dir("run_dir", run_dir)  # not a file, under no file, writable
    if run_dir.is_dir() and any(run_dir.iterdir()):
        if not overwrite:
            raise ConfigError(
                f"run directory {run_dir} already exists; pass --resume {run_dir} to continue it "
                "or --overwrite to replace it (in Python: resume=True or overwrite=True)"
            )
        check_replaceable(run_dir)


def start_run_dir(run_dir: Path, overwrite: bool, *, restart: bool = False) -> None:
    """Claim ``run_dir`` for a new run: checked as :func:`check_new_run_dir` does (again, so no caller can
    skip it), the old run deleted when ``overwrite``, the directory created. ``restart``: the run in
    ``run_dir`` was stopped before its first checkpoint and starts again where it is (its files are
    rewritten, nothing else is touched)."""
    run_dir = Path(run_dir)
    if not restart:
        check_new_run_dir(run_dir, overwrite)
        if overwrite:
            remove_run_dir(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)


def write_run_files(run_dir: Path, cfg: TrainConfig, env_settings: dict[str, Any], versions: dict[str, Any]) -> None:
    """The three files a new run writes first: ``config.json`` (the resolved config), ``env.json`` (the
    environment's own settings) and ``versions.json`` (what made the run)."""
    run_dir = Path(run_dir)
    save_json(cfg, run_dir / "config.json")
    write_text_atomic(run_dir / "env.json", json.dumps(env_settings, indent=2, default=str) + "\n")
    write_text_atomic(run_dir / "versions.json", json.dumps(versions, indent=2) + "\n")
