"""What resuming a run may change, and what a checkpoint must agree with to be resumed.

A run is resumed as it was configured: only the settings that do not change what is learned
(:data:`partaware.config.RESUME_OVERRIDES`: the budget, the device, the precision, ...) may differ, and the
run's ``config.json`` is rewritten with them, so it says how the run last ran.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from ..checkpoint import load_latest, mismatch
from ..checks import flag
from ..config import RESUME_OVERRIDES, TrainConfig, load_json
from ..errors import CheckpointError, ConfigError
from .prepare import prepare_config


def resume_config(run_dir: Path, overrides: dict[str, Any]) -> TrainConfig:
    """The prepared config of the run in ``run_dir`` with ``overrides`` (field name -> value) on top;
    :class:`ConfigError` for a missing run, an unreadable or invalid config.json, or an override that would
    change what the run learns."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ConfigError(f"--resume {run_dir}: no such run directory")
    if not (run_dir / "config.json").is_file():
        raise ConfigError(f"--resume {run_dir}: no config.json there; is it a partaware run directory?")
    not_allowed = sorted(set(overrides) - RESUME_OVERRIDES)
    if not_allowed:
        allowed = ", ".join(flag(n) for n in sorted(RESUME_OVERRIDES))
        raise ConfigError(
            f"--resume continues a run as it was configured; these flags would change it: "
            f"{', '.join(flag(n) for n in not_allowed)} (allowed: {allowed})"
        )
    given_dir = overrides.get("run_dir")
    if given_dir is not None and Path(given_dir).resolve() != run_dir.resolve():
        raise ConfigError(f"--resume {run_dir} continues the run where it is; drop --run-dir {given_dir}")
    saved = load_json(run_dir / "config.json")
    values = {k: v for k, v in overrides.items() if k in RESUME_OVERRIDES and k != "run_dir"}
    cfg = dataclasses.replace(saved, run_dir=str(run_dir), **values)
    try:
        return prepare_config(cfg, new_run=False)
    except ConfigError as exc:
        raise ConfigError(f"--resume {run_dir}: config.json: {exc}") from None


def check_compatible(
    state: dict[str, Any], path: Path, *, checkpoint_format: int, identity: dict[str, Any], cfg: TrainConfig
) -> None:
    """Raise :class:`CheckpointError` unless the checkpoint ``state`` (read from ``path``) comes from this very
    run's settings: the agent family's checkpoint format, its identity (game, bonus, action count, ...),
    then every setting that shapes what is learned (a checkpoint of another --code-fusion would otherwise
    fail deep in ``load_state_dict``). A checkpoint of another agent family is named as such: its format differs
    too, but "a checkpoint of --agent rainbow" says what went wrong (a config.json edited to another agent)."""
    saved_config = state.get("config") if isinstance(state, dict) else None
    saved_agent = saved_config.get("agent", "ppo") if isinstance(saved_config, dict) else None
    if saved_agent is not None and saved_agent != cfg.agent:
        raise CheckpointError(
            f"{path}: a checkpoint of --agent {saved_agent}; this run is --agent {cfg.agent} (a run keeps its agent)"
        )
    why = mismatch(state, {"format": checkpoint_format, "identity": identity, "config": cfg.to_dict()})
    if why is not None:
        raise CheckpointError(f"{path}: {why}")


def load_resumable(
    run_dir: Path,
    map_location: str | torch.device,
    *,
    checkpoint_format: int,
    identity: dict[str, Any],
    cfg: TrainConfig,
) -> tuple[dict[str, Any], Path]:
    """The newest checkpoint of the run in ``run_dir`` that loads and :func:`check_compatible` accepts, and its
    path. Unreadable files newer than it are moved to ``checkpoints/set-aside/`` with one warning; a crafted
    file, a checkpoint of another run, or no loadable file at all is refused in one line with nothing moved."""

    def check(state: dict[str, Any], path: Path) -> None:
        check_compatible(state, path, checkpoint_format=checkpoint_format, identity=identity, cfg=cfg)

    return load_latest(run_dir, map_location, check=check, set_aside=True)
