"""Checks of user input that every command shares: numbers in the ranges the libraries accept, devices
that exist, output paths that can be written, seeds numpy and ALE take.

Each raises :class:`~partaware.errors.ConfigError` with a message that says how to fix the value; the
CLI uses them as argparse types (so a bad flag is refused while parsing, before any work) and
:func:`partaware.config.validate` uses them for a whole training config.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from .errors import ConfigError

#: ALE seeds env i with seed + i as a C int, numpy takes up to 2**32 - 1: the smaller bound wins.
MAX_SEED = 2**31 - 2
#: torch.set_num_threads and ALE's thread pool take any positive count, but more threads than this
#: are a typing error, not a machine
MAX_THREADS = 1024


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def check_int(name: str, value: int, low: int | None = None, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{flag(name)} must be an integer, got {value!r}")
    if low is not None and value < low:
        raise ConfigError(f"{flag(name)} must be >= {low}, got {value}")
    if high is not None and value > high:
        raise ConfigError(f"{flag(name)} must be <= {high:,}, got {value:,}")
    return value


def check_float(
    name: str, value: float, low: float | None = None, high: float | None = None, low_open: bool = False
) -> float:
    """A finite number in [low, high] (or (low, high] with ``low_open``); NaN and infinities never pass."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{flag(name)} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f"{flag(name)} must be a finite number, got {value}")
    if low is not None and (value <= low if low_open else value < low):
        raise ConfigError(f"{flag(name)} must be {'>' if low_open else '>='} {low}, got {value}")
    if high is not None and value > high:
        raise ConfigError(f"{flag(name)} must be <= {high}, got {value}")
    return value


def check_seed(name: str, seed: int, count: int = 1) -> int:
    """A seed for ``count`` consecutive environments (env i gets seed + i)."""
    check_int(name, seed, 0)
    if seed + count - 1 > MAX_SEED:
        raise ConfigError(
            f"{flag(name)} {seed:,} is too large: env seeds seed..seed+{count - 1} must stay "
            f"<= {MAX_SEED:,} (ALE takes a C int)"
        )
    return seed


def check_device(name: str, device: str) -> str:
    """A torch device name that parses and exists here (``auto`` always does)."""
    if device == "auto":
        return device
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError):
        raise ConfigError(f"{flag(name)} {device!r} is not a torch device; use auto, cpu, cuda or cuda:N") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"{flag(name)} {device}: no CUDA device is visible to torch here; use cpu or auto")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"{flag(name)} {device}: only {torch.cuda.device_count()} CUDA device(s) here")
    elif dev.type not in ("cpu", "mps"):
        raise ConfigError(f"{flag(name)} {device!r}: only cpu and cuda devices are supported")
    elif dev.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(f"{flag(name)} {device}: MPS is not available here; use cpu")
    return device


def _nearest_existing(path: Path) -> Path:
    parent = path
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    return parent


def check_output_file(name: str, path: str | Path, suffixes: tuple[str, ...] = ()) -> Path:
    """A file we may create or replace: not a directory, with a folder above it that exists or can be made
    (no file in the way) and can be written to. Nothing is created here."""
    path = Path(path)
    if suffixes and path.suffix.lower() not in suffixes:
        raise ConfigError(f"{flag(name)} {path}: write a {' or '.join(suffixes)} file")
    if path.is_dir():
        raise ConfigError(f"{flag(name)} {path} is a directory; name a file")
    _check_writable_parent(name, path)
    return path


def check_output_dir(name: str, path: str | Path) -> Path:
    """A directory we may create or write into (it may exist). Nothing is created here."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{flag(name)} {path} exists and is not a directory")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise ConfigError(f"{flag(name)} {path} is not writable")
        return path
    _check_writable_parent(name, path)
    return path


def _check_writable_parent(name: str, path: Path) -> None:
    parent = _nearest_existing(path.parent if path.parent != Path("") else Path("."))
    if not parent.is_dir():
        raise ConfigError(f"{flag(name)} {path} cannot be created: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag(name)} {path} cannot be created: {parent} is not writable")


def check_input_file(name: str, path: str | Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{flag(name)} {path}: no such file")
    if not path.is_file():
        raise ConfigError(f"{flag(name)} {path} is not a file")
    if not os.access(path, os.R_OK):
        raise ConfigError(f"{flag(name)} {path} is not readable")
    return path


def check_memory(what: str, nbytes: int, share: float = 0.8) -> None:
    """Refuse a buffer that cannot fit in this machine's memory (before numpy or torch raise MemoryError
    half-way through allocating it)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return
    if nbytes > share * total:
        raise ConfigError(
            f"{what} needs {nbytes / 2**30:,.1f} GiB of memory, more than this machine's "
            f"{total / 2**30:,.1f} GiB; use fewer envs or a shorter rollout"
        )
