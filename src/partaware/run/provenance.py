"""What made a run, recorded in its ``versions.json``: the libraries, the code's git commit, the command
line, the GPU and every installed package."""

from __future__ import annotations

import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__


def library_versions() -> dict[str, Any]:
    """The versions that decide a run's numbers, and :func:`provenance`."""
    import ale_py
    import gymnasium

    return {
        "partaware": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "ale_py": ale_py.__version__,
        "platform": platform.platform(),
        **provenance(),
    }


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=10, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout


def provenance() -> dict[str, Any]:
    """What else made a run: the git commit of the code and whether its tree was dirty (None without git or
    outside a checkout), the command line, the GPU, CUDA and cuDNN (None without them), and every installed
    package as name==version."""
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    cuda = torch.cuda.is_available()
    packages = {(d.metadata["Name"] or "?", d.version) for d in metadata.distributions()}
    return {
        "git_commit": commit.strip() if commit else None,
        "git_dirty": None if status is None else bool(status.strip()),
        "command": list(sys.argv),
        "gpu": torch.cuda.get_device_name(0) if cuda else None,
        "cuda": torch.version.cuda if cuda else None,
        "cudnn": torch.backends.cudnn.version() if cuda and torch.backends.cudnn.is_available() else None,
        "packages": sorted(f"{name}=={version}" for name, version in packages),
    }
