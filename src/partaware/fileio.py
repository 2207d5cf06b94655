"""Files written so that a crash leaves either the old or the new content, never half of one."""

from __future__ import annotations

import os
from pathlib import Path


def fsync_dir(path: Path) -> None:
    """Make a rename inside ``path`` durable."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_atomic(path: Path, data: bytes, make_parents: bool = False) -> None:
    """Write to a temporary name beside ``path``, fsync, then rename over it (``make_parents``: create the
    missing folders above it first)."""
    path = Path(path)
    if make_parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str, make_parents: bool = False) -> None:
    """Write a small text file so that a crash leaves either the old or the new content."""
    write_bytes_atomic(path, text.encode(), make_parents)


def save_figure_atomic(fig, path: Path) -> Path:
    """``fig.savefig`` to a temporary name, then rename: a failure leaves no half-written picture."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", dpi=110)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
