"""Reading run directories, and checking that a set of them can be reported together (see the package's
docstring for what a run contributes and when a set is mixed)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...config import EXECUTION_FIELDS, TrainConfig, load_json
from ...errors import UserError
from ...games import short_name
from ...metrics import EPISODES_FILE, METRICS_FILE, read_jsonl
from ...run.rundir import is_run_dir
from .paper import PAPER_GAME_ORDER

#: the files `partaware idm-accuracy` writes (Table I protocol), looked for anywhere under RUNS_ROOT
IDM_ACCURACY_GLOB = "idm-accuracy*.json"
#: Settings never compared between the runs of one method: how a run was executed (the config's own
#: execution fields), and the seed, which tells the runs of a method apart.
UNCOMPARED_FIELDS = EXECUTION_FIELDS | {"seed"}
#: the bonuses whose rows come first, in this order: none, the paper's baseline and the paper's method
LEAD_METHODS = ("none", "rnd", "part-rnd")
#: Settings of the protocol every score is measured under (Section V-E): one value across the whole set.
PROTOCOL_FIELDS = ("num_envs", "num_steps", "frame_skip", "sticky_action_prob", "max_episode_steps")
#: Settings that must agree within a game: its budget (and, for SpriteMaze, which maze).
PER_GAME_FIELDS = ("total_steps", "maze_size")


class RunSetError(UserError):
    """RUNS_ROOT is missing, holds no usable run, or holds runs that cannot be reported together."""


# ---------------------------------------------------------------------------------------------
# reading run directories
@dataclasses.dataclass
class Run:
    """One run directory, read: its config and the series the report uses."""

    path: Path
    cfg: TrainConfig
    steps: np.ndarray  # global_step of each point of the learning curve
    returns: np.ndarray  # return_mean_100 there
    source: str  # where the curve came from: "metrics.jsonl" or "episodes.jsonl"
    last_step: int  # the last global_step any log reached
    idm_steps: np.ndarray  # global_step of each update that logged loss/idm_acc
    idm_acc: np.ndarray
    method: str = ""  # the bonus, or the bonus and what sets it apart (--allow-mixed)

    @property
    def game(self) -> str:
        return short_name(self.cfg.game)

    @property
    def bonus(self) -> str:
        return self.cfg.bonus

    @property
    def seed(self) -> int:
        return self.cfg.seed

    @property
    def final_score(self) -> float:
        return float(self.returns[-1])

    @property
    def finished(self) -> bool:
        return self.last_step >= self.cfg.total_steps


def find_run_dirs(root: Path, skip: Path | None = None) -> list[Path]:
    """Every run directory under ``root`` (``root`` itself included), sorted; nothing inside a run directory
    and nothing under ``skip`` (the report's own folder) or a hidden folder is searched."""
    root = Path(root)
    skip_resolved = Path(skip).resolve() if skip is not None else None
    found = []
    for dirpath, dirnames, _ in os.walk(root):
        here = Path(dirpath)
        if skip_resolved is not None and here.resolve() == skip_resolved:
            dirnames[:] = []
            continue
        if is_run_dir(here):
            found.append(here)
            dirnames[:] = []
            continue
        dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
    return sorted(found)


def rolling_mean_100(returns: Sequence[float], window: int = 100) -> np.ndarray:
    """The mean of the last ``window`` returns after each episode (fewer at the start), as the trainer's
    ``return_mean_100``."""
    r = np.asarray(returns, dtype=np.float64)
    c = np.concatenate([[0.0], np.cumsum(r)])
    idx = np.arange(1, r.size + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def load_run(path: Path) -> Run | None:
    """Read one run directory; None when it has not finished an episode yet. A config.json that does not
    read as a training config raises :class:`partaware.errors.ConfigError` naming the file."""
    path = Path(path)
    cfg = load_json(path / "config.json")
    rows = sorted(
        (r for r in read_jsonl(path / METRICS_FILE) if is_number(r.get("global_step"))), key=lambda r: r["global_step"]
    )
    curve = [(r["global_step"], r["return_mean_100"]) for r in rows if is_number(r.get("return_mean_100"))]
    source = METRICS_FILE
    episodes: list[dict[str, Any]] = []
    if not curve:  # metrics without the score (or none yet): recompute it from the episodes (read only then:
        # a long run's episodes.jsonl has hundreds of thousands of rows)
        episodes = [
            e
            for e in read_jsonl(path / EPISODES_FILE)
            if is_number(e.get("global_step")) and is_number(e.get("return"))
        ]
    if episodes:
        means = rolling_mean_100([e["return"] for e in episodes])
        curve = list(zip([e["global_step"] for e in episodes], means.tolist()))
        curve.sort(key=lambda p: p[0])
        source = EPISODES_FILE
    if not curve:
        return None
    idm = [(r["global_step"], r["loss/idm_acc"]) for r in rows if is_number(r.get("loss/idm_acc"))]
    last = max([p[0] for p in curve] + [r["global_step"] for r in rows] + [e["global_step"] for e in episodes])
    return Run(
        path=path,
        cfg=cfg,
        steps=np.array([p[0] for p in curve], dtype=np.float64),
        returns=np.array([p[1] for p in curve], dtype=np.float64),
        source=source,
        last_step=int(last),
        idm_steps=np.array([p[0] for p in idm], dtype=np.float64),
        idm_acc=np.array([p[1] for p in idm], dtype=np.float64),
        method=cfg.bonus,
    )


# ---------------------------------------------------------------------------------------------
# which runs can be reported together
def show_value(value: Any) -> str:
    return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)


def _differences(runs: Sequence[Run], fields: Iterable[str]) -> dict[str, dict[Any, list[Run]]]:
    """For each field on which ``runs`` disagree: value -> the runs that have it."""
    out = {}
    for f in fields:
        by_value: dict[Any, list[Run]] = {}
        for r in runs:
            by_value.setdefault(json.dumps(getattr(r.cfg, f)), []).append(r)
        if len(by_value) > 1:
            out[f] = {json.loads(k): v for k, v in by_value.items()}
    return out


def _describe(field: str, by_value: dict[Any, list[Run]], root: Path) -> str:
    parts = []
    for value, rs in by_value.items():
        where = rel_path(rs[0].path, root)
        parts.append(f"{show_value(value)} ({len(rs)} run{'s' if len(rs) > 1 else ''}, e.g. {where})")
    return f"{field} is " + " vs ".join(parts)


def rel_path(path: Path, root: Path) -> str:
    try:
        rel = Path(path).resolve().relative_to(Path(root).resolve())
        return str(rel) if str(rel) != "." else Path(root).name or str(root)
    except ValueError:
        return str(path)


def _method_fields() -> list[str]:
    skip = UNCOMPARED_FIELDS | set(PROTOCOL_FIELDS) | set(PER_GAME_FIELDS) | {"game", "bonus"}
    return [f.name for f in dataclasses.fields(TrainConfig) if f.name not in skip]


def check_run_set(runs: list[Run], root: Path, allow_mixed: bool) -> list[str]:
    """Label every run's method and check that the set can be reported together (see the module docstring).
    Raises :class:`RunSetError` on a mixed set unless ``allow_mixed``; returns what differs (for the page)."""
    problems: list[str] = []
    for f, by_value in _differences(runs, PROTOCOL_FIELDS).items():
        problems.append(_describe(f, by_value, root))
    games = sorted({r.game for r in runs})
    for game in games:
        in_game = [r for r in runs if r.game == game]
        for f, by_value in _differences(in_game, PER_GAME_FIELDS).items():
            problems.append(f"{game}: " + _describe(f, by_value, root))
        for bonus in sorted({r.bonus for r in in_game}):
            group = [r for r in in_game if r.bonus == bonus]
            diff = _differences(group, _method_fields())
            for f, by_value in diff.items():
                problems.append(f"{game} {bonus}: " + _describe(f, by_value, root))
            for r in group:
                r.method = bonus
                if diff:
                    r.method += " (" + ", ".join(f"{f}={show_value(getattr(r.cfg, f))}" for f in diff) + ")"
    if problems and not allow_mixed:
        more = (
            f" (and {len(problems) - 1} more difference{'s' if len(problems) > 2 else ''})" if len(problems) > 1 else ""
        )
        raise RunSetError(
            f"{root}: a mixed run set, its scores are not comparable: {problems[0]}{more}; point RUNS_ROOT at "
            "comparable runs only, or pass --allow-mixed to report them side by side"
        )
    seen: dict[tuple[str, str, int], Run] = {}
    for r in runs:
        key = (r.game, r.method, r.seed)
        if key in seen:
            raise RunSetError(
                f"{rel_path(seen[key].path, root)} and {rel_path(r.path, root)} are both "
                f"{r.game} {r.method} seed {r.seed}; "
                "a report holds one run per game, method and seed: move one of them out of RUNS_ROOT"
            )
        seen[key] = r
    return problems


def method_key(method: str) -> tuple[int, str]:
    """No bonus, the paper's baseline (PPO+RND) and its method lead; every other bonus follows by name."""
    bonus = method.split(" (")[0]
    return (LEAD_METHODS.index(bonus) if bonus in LEAD_METHODS else len(LEAD_METHODS), method)


def game_key(game: str) -> tuple[int, str]:
    return (PAPER_GAME_ORDER.index(game) if game in PAPER_GAME_ORDER else len(PAPER_GAME_ORDER), game)


def group_runs(runs: Iterable[Run]) -> dict[tuple[str, str], list[Run]]:
    """(game, method) -> its runs sorted by seed; games in Table II's order, methods in the bonus order."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.game, r.method), []).append(r)
    ordered = sorted(groups, key=lambda k: (game_key(k[0]), method_key(k[1])))
    return {k: sorted(groups[k], key=lambda r: r.seed) for k in ordered}


# ---------------------------------------------------------------------------------------------
# idm-accuracy files (written by `partaware idm-accuracy`, the Table I protocol)
def find_idm_accuracy_files(root: Path, skip: Path | None, runs: Sequence[Run]) -> tuple[list[dict], list[str]]:
    """Every ``idm-accuracy*.json`` under ``root`` (not under ``skip``) that reads as
    ``{"results": [{"checkpoint", "global_step", "accuracy", ...}], "chance": ...}``; the others are warned about
    and left out. Each result is tagged with the run its IDM came from (its ``run_dir``, else the run directory
    the file lies in), when that run is one of ``runs``."""
    root = Path(root)
    skip_resolved = Path(skip).resolve() if skip is not None else None
    files, warnings = [], []
    by_dir = {r.path.resolve(): r for r in runs}

    def who(run: Run | None) -> dict[str, Any] | None:
        return None if run is None else {"game": run.game, "method": run.method, "seed": run.seed}

    for path in sorted(root.rglob(IDM_ACCURACY_GLOB)):
        if not path.is_file() or (skip_resolved is not None and skip_resolved in path.resolve().parents):
            continue
        owner = next((by_dir[p] for p in path.resolve().parents if p in by_dir), None)
        try:
            data = json.loads(path.read_text())
            rows = []
            for item in data["results"]:
                run = owner
                if isinstance(item.get("run_dir"), str):
                    run = by_dir.get(Path(item["run_dir"]).resolve(), owner)
                score = item.get("return_mean_100")
                rows.append(
                    {
                        "checkpoint": str(item["checkpoint"]),
                        "global_step": int(item["global_step"]),
                        "accuracy": float(item["accuracy"]),
                        "idm_input": item.get("idm_input") if isinstance(item.get("idm_input"), str) else None,
                        "return_mean_100": float(score) if is_number(score) else None,
                        "run": who(run),
                    }
                )
            chance, majority = data.get("chance"), data.get("majority")
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as exc:
            warnings.append(
                f"{rel_path(path, root)}: not an idm-accuracy result ({type(exc).__name__}: {exc}); left out"
            )
            continue
        files.append(
            {
                "file": rel_path(path, root),
                "chance": float(chance) if is_number(chance) else None,
                "majority": float(majority) if is_number(majority) else None,
                "agent": data.get("agent") if isinstance(data.get("agent"), str) else None,
                "samples": data.get("samples") if is_number(data.get("samples")) else None,
                "results": sorted(rows, key=lambda r: r["global_step"]),
            }
        )
    return files, warnings
