"""Checkpoints: written atomically, the last K kept, loaded with ``weights_only=True``.

A checkpoint is a dict of tensors and plain Python values only, so ``torch.load(weights_only=True)``
reads it and a crafted file that would run code when unpickled is refused. Writes go to a temporary
file that is fsynced and then renamed, so a crash mid-write leaves the previous checkpoint intact; a
truncated or corrupt file is skipped on load, with a warning, in favour of the previous good one.
"""

from __future__ import annotations

import os
import pickle
import re
import sys
import zipfile
from pathlib import Path
from typing import Any

import torch

from .errors import CheckpointError, UntrustedCheckpointError
from .fileio import fsync_dir, write_text_atomic

__all__ = [
    "CheckpointError",
    "UntrustedCheckpointError",
    "write_text_atomic",
    "checkpoint_paths",
    "save_checkpoint",
    "load_file",
    "load_latest",
    "load_any",
    "pack_numpy",
    "unpack_numpy",
]

CKPT_DIR = "checkpoints"
DEBUG_PREFIX = "debug-"
_NAME = re.compile(r"^ckpt-(\d{8})\.pt$")


def pack_numpy(obj: Any) -> Any:
    """Turn NumPy arrays and scalars inside dicts/lists/tuples into tensors and Python numbers, so an
    environment's state can go into a weights_only checkpoint; :func:`unpack_numpy` undoes it."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return {"__ndarray__": torch.from_numpy(np.ascontiguousarray(obj))}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: pack_numpy(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(pack_numpy(v) for v in obj)
    return obj


def unpack_numpy(obj: Any) -> Any:
    if isinstance(obj, dict):
        if set(obj) == {"__ndarray__"}:
            return obj["__ndarray__"].numpy().copy()
        return {k: unpack_numpy(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(unpack_numpy(v) for v in obj)
    return obj


def checkpoint_paths(run_dir: Path) -> list[Path]:
    """Checkpoints of a run, oldest first."""
    folder = Path(run_dir) / CKPT_DIR
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if _NAME.match(p.name))


def save_checkpoint(run_dir: Path, iteration: int, state: dict[str, Any], keep: int, debug: bool = False) -> Path:
    """Write ``ckpt-<iteration>.pt`` atomically and keep the newest ``keep`` of them.

    ``debug`` writes ``debug-<iteration>.pt`` instead: the state at a failure, for inspection. It never
    replaces a good checkpoint, is never picked by ``--resume`` and does not count towards ``keep``.
    """
    folder = Path(run_dir) / CKPT_DIR
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / f"{DEBUG_PREFIX if debug else 'ckpt-'}{iteration:08d}.pt"
    tmp = final.with_suffix(".pt.tmp")
    try:
        with open(tmp, "wb") as fh:
            torch.save(state, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a full disk leaves no half-written file behind
        raise
    fsync_dir(folder)
    if not debug:
        for old in checkpoint_paths(run_dir)[:-keep]:
            old.unlink(missing_ok=True)
    return final


def first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else type(exc).__name__


def load_file(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load one checkpoint file safely. Raises :class:`CheckpointError` with the reason.

    A file that is not a torch zip archive (empty, random bytes, a text file) or whose archive is broken
    is *corrupt* (:class:`CheckpointError`, so :func:`load_latest` falls back to an older one); an intact
    archive that the weights-only unpickler refuses holds code or foreign objects and is *untrusted*
    (:class:`UntrustedCheckpointError`, never loaded and never skipped silently).
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            magic = fh.read(4)
    except OSError as exc:
        raise CheckpointError(f"{path}: unreadable: {first_line(exc)}") from None
    if magic != b"PK\x03\x04":  # torch.save writes a zip archive
        what = "empty" if not magic else "not a torch checkpoint file"
        raise CheckpointError(f"{path}: unreadable (truncated or corrupt): {what}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        raise UntrustedCheckpointError(
            f"{path}: refused, it holds objects other than tensors and plain values "
            f"(weights_only load): {first_line(exc)}"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError, IndexError) as exc:
        raise CheckpointError(f"{path}: unreadable (truncated or corrupt): {first_line(exc)}") from None
    if not isinstance(state, dict) or "format" not in state:
        raise CheckpointError(f"{path}: not a partaware checkpoint")
    return state


def load_latest(run_dir: Path, map_location: str | torch.device = "cpu") -> tuple[dict[str, Any], Path]:
    """The newest checkpoint that loads; older ones are tried when a newer one is corrupt."""
    paths = checkpoint_paths(run_dir)
    if not paths:
        raise CheckpointError(f"no checkpoint in {Path(run_dir) / CKPT_DIR}")
    errors = []
    for path in reversed(paths):
        try:
            return load_file(path, map_location), path
        except UntrustedCheckpointError:
            raise  # never fall back silently past a crafted file
        except CheckpointError as exc:
            errors.append(str(exc))
            print(f"partaware: warning: {exc}; trying an older checkpoint", file=sys.stderr)
    raise CheckpointError("no loadable checkpoint: " + "; ".join(errors))


def load_any(path: Path, map_location: str | torch.device = "cpu") -> tuple[dict[str, Any], Path]:
    """A run directory (its newest good checkpoint) or one checkpoint file."""
    path = Path(path)
    if path.is_dir():
        return load_latest(path, map_location)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such run directory or checkpoint file")
    return load_file(path, map_location), path


def load_weights(module: torch.nn.Module, weights: Any, source: Path | str, what: str, assign: bool = False) -> None:
    """``module.load_state_dict(weights, assign=assign)``, with a mismatch (another architecture, a tampered
    file) reported as one :class:`CheckpointError` line instead of torch's page of missing and unexpected keys.
    ``assign`` takes the checkpoint's tensors as the parameters (for a module built on the meta device)."""
    try:
        module.load_state_dict(weights, assign=assign)
    except (RuntimeError, KeyError, TypeError, AttributeError, ValueError) as exc:
        raise CheckpointError(f"{source}: its {what} does not fit: {first_line(exc)}") from None
