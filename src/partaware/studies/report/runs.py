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
from pydantic import BaseModel

from ...config import AGENTS, EXECUTION_FIELDS, TrainConfig, load_json, resolve
from ...errors import UserError
from ...games import short_name
from ...loaders import EpisodeRow, FileFormatError, JsonlRead, MetricsRow, read_json, read_jsonl
from ...metrics import EPISODES_FILE, METRICS_FILE
from ...run.rundir import is_run_dir
from ..common.methods import method_label
from .paper import PAPER_GAME_ORDER

#: the files `partaware idm-accuracy` writes (Table I protocol), looked for anywhere under RUNS_ROOT
IDM_ACCURACY_GLOB = "idm-accuracy*.json"
#: Settings never compared between the runs of one method: how a run was executed (the config's own
#: execution fields), and the seed, which tells the runs of a method apart.
UNCOMPARED_FIELDS = EXECUTION_FIELDS | {"seed"}
#: the methods whose rows come first, in this order: none, the paper's baseline and the paper's method (the
#: other families' methods, ``rainbow`` and ``rainbow+<bonus>``, follow by name)
LEAD_METHODS = ("none", "rnd", "part-rnd")
#: Settings of the protocol every score is measured under (Section V-E): one value across the runs of one agent
#: family under one environment protocol (``protocol``: a Rainbow run under Dopamine's protocol has 1 env and a
#: 27,000-step episode cap, a PPO run under RND's 128 envs and 4,500 steps; each is compared with its own kind).
PROTOCOL_FIELDS = ("num_envs", "num_steps", "frame_skip", "sticky_action_prob", "max_episode_steps")
#: Settings that must agree within a game (for one agent family under one protocol): its budget (and, for
#: SpriteMaze, which maze).
PER_GAME_FIELDS = ("total_steps", "maze_size")
#: Settings that tell methods apart rather than make a mixed set: the agent family and its environment protocol
#: (a method's runs under two protocols are two rows, the protocol in the second's name)
SETUP_FIELDS = ("agent", "protocol")


class RunSetError(UserError):
    """RUNS_ROOT is missing, holds no usable run, or holds runs that cannot be reported together."""


class RunLogsError(UserError):
    """A run's metrics.jsonl or episodes.jsonl is damaged beyond a half-written last row: the run is left out."""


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
    notes: list[str] = dataclasses.field(default_factory=list)  # what was cut reading its logs, one line each

    @property
    def game(self) -> str:
        return short_name(self.cfg.game)

    @property
    def bonus(self) -> str:
        return self.cfg.bonus

    @property
    def agent(self) -> str:
        return self.cfg.agent

    @property
    def protocol(self) -> str:
        """The environment protocol the run ran under (``rnd`` for a run recorded before the setting existed)."""
        return self.cfg.protocol or AGENTS.get(self.cfg.agent, "rnd")

    @property
    def label(self) -> str:
        """The method's name without what sets its variants apart: the bonus for PPO, ``rainbow[+bonus]``."""
        return method_label(self.cfg.agent, self.cfg.bonus)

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


def _read_log(path: Path, model: type[MetricsRow] | type[EpisodeRow], notes: list[str]) -> JsonlRead:
    """One of a run's logs, checked: a half-written last row is cut and noted, any other damage (garbage, rows of
    the wrong shape, an unreadable file) raises :class:`RunLogsError`; a missing or empty file is noted."""
    if not path.exists():
        notes.append(f"{path}: no such file")
        return JsonlRead(rows=[])
    try:
        read = read_jsonl(path, model)
    except FileFormatError as exc:
        raise RunLogsError(str(exc)) from None
    if read.damaged:
        raise RunLogsError(read.first_damage())
    if read.cut is not None:
        notes.append(read.cut)
    if not read.rows:
        notes.append(f"{path}: no rows")
    return read


def load_run(path: Path) -> Run | None:
    """Read one run directory; None when it has not finished an episode yet. A config.json that does not
    read as a training config raises :class:`partaware.errors.ConfigError` naming the file; a damaged log
    raises :class:`RunLogsError` (one line naming the file and the line); what was cut is in ``Run.notes``."""
    path = Path(path)
    # A run recorded before the agent family and its protocol were settings has neither: resolve gives it the
    # values it ran with (ppo, the rnd protocol); a recorded config's other values are all set already.
    cfg = resolve(load_json(path / "config.json"))
    notes: list[str] = []
    rows = sorted(_read_log(path / METRICS_FILE, MetricsRow, notes).rows, key=lambda r: r.global_step)
    curve = [(r.global_step, r.return_mean_100) for r in rows if is_number(r.return_mean_100)]
    source = METRICS_FILE
    episodes: list[EpisodeRow] = []
    if not curve:  # metrics without the score (or none yet): recompute it from the episodes (read only then:
        # a long run's episodes.jsonl has hundreds of thousands of rows)
        episodes = [e for e in _read_log(path / EPISODES_FILE, EpisodeRow, notes).rows if is_number(e.return_)]
    if episodes:
        means = rolling_mean_100([e.return_ for e in episodes])
        curve = list(zip([e.global_step for e in episodes], means.tolist()))
        curve.sort(key=lambda p: p[0])
        source = EPISODES_FILE
    if not curve:
        return None
    idm = [(r.global_step, r.idm_acc) for r in rows if is_number(r.idm_acc)]
    last = max([p[0] for p in curve] + [r.global_step for r in rows] + [e.global_step for e in episodes])
    return Run(
        path=path,
        cfg=cfg,
        steps=np.array([p[0] for p in curve], dtype=np.float64),
        returns=np.array([p[1] for p in curve], dtype=np.float64),
        source=source,
        last_step=int(last),
        idm_steps=np.array([p[0] for p in idm], dtype=np.float64),
        idm_acc=np.array([p[1] for p in idm], dtype=np.float64),
        method=method_label(cfg.agent, cfg.bonus),
        notes=notes,
    )


@dataclasses.dataclass
class RunsRead:
    """The run directories of a report, read: the runs it uses and those it leaves out, and why."""

    runs: list[Run]
    #: run directories (relative to RUNS_ROOT) without a finished episode yet
    unfinished: list[str]
    #: one line per run left out for damaged logs: the file, the line and what is wrong with it
    left_out: list[str]
    #: one line per log that was cut or noted (a half-written last row, an empty or missing log) in a run used
    cut: list[str]

    @property
    def messages(self) -> list[str]:
        """Every run left out or cut, one line each (the report prints them as warnings and shows them)."""
        return self.left_out + self.cut + [f"{d}: no episode finished yet; skipped" for d in self.unfinished]


def read_runs(dirs: Sequence[Path], root: Path) -> RunsRead:
    """Read every run directory of ``dirs``; raises :class:`RunSetError` when none of them can be reported,
    saying why (the first run's damage, or that no episode has finished yet)."""
    read = RunsRead([], [], [], [])
    for d in dirs:
        try:
            r = load_run(d)
        except RunLogsError as exc:
            read.left_out.append(f"{exc}; run {rel_path(d, root)} left out")
            continue
        if r is None:
            read.unfinished.append(rel_path(d, root))
        else:
            read.runs.append(r)
            read.cut += r.notes
    if not read.runs:
        if read.left_out:
            more = len(dirs) - 1
            others = f" (and {more} other run director{'y' if more == 1 else 'ies'} unusable)" if more else ""
            raise RunSetError(f"{read.left_out[0]}{others}: nothing to report")
        which = "its one run directory has not" if len(dirs) == 1 else f"none of its {len(dirs)} run directories has"
        raise RunSetError(f"RUNS_ROOT {root}: {which} finished an episode yet; nothing to report")
    return read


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
    skip = UNCOMPARED_FIELDS | set(PROTOCOL_FIELDS) | set(PER_GAME_FIELDS) | set(SETUP_FIELDS) | {"game", "bonus"}
    return [f.name for f in dataclasses.fields(TrainConfig) if f.name not in skip]


def check_run_set(runs: list[Run], root: Path, allow_mixed: bool) -> list[str]:
    """Label every run's method and check that the set can be reported together (see the module docstring).
    Raises :class:`RunSetError` on a mixed set unless ``allow_mixed``; returns what differs (for the page)."""
    problems: list[str] = []
    setups = sorted({(r.agent, r.protocol) for r in runs})
    for agent, protocol in setups:  # a family under one protocol is measured one way (PROTOCOL_FIELDS)
        kind = [r for r in runs if (r.agent, r.protocol) == (agent, protocol)]
        where = f"{agent} under the {protocol} protocol: " if len(setups) > 1 else ""
        for f, by_value in _differences(kind, PROTOCOL_FIELDS).items():
            problems.append(where + _describe(f, by_value, root))
    # a method (family and bonus) run under two protocols is two rows: the second protocol is in its name
    protocols_of = {label: sorted({r.protocol for r in runs if r.label == label}) for label in {r.label for r in runs}}
    games = sorted({r.game for r in runs})
    for game in games:
        in_game = [r for r in runs if r.game == game]
        for agent, protocol in setups:
            kind = [r for r in in_game if (r.agent, r.protocol) == (agent, protocol)]
            where = f"{game} {agent} under the {protocol} protocol: " if len(setups) > 1 else f"{game}: "
            for f, by_value in _differences(kind, PER_GAME_FIELDS).items():
                problems.append(where + _describe(f, by_value, root))
        for label, protocol in sorted({(r.label, r.protocol) for r in in_game}):
            group = [r for r in in_game if (r.label, r.protocol) == (label, protocol)]
            name = label if len(protocols_of[label]) == 1 else f"{label} ({protocol} protocol)"
            diff = _differences(group, _method_fields())
            for f, by_value in diff.items():
                problems.append(f"{game} {name}: " + _describe(f, by_value, root))
            for r in group:
                r.method = name
                if diff:
                    shown = ", ".join(f"{f}={show_value(getattr(r.cfg, f))}" for f in diff)
                    r.method = f"{label} ({shown})" if name == label else f"{label} ({protocol} protocol, {shown})"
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
    """No bonus, the paper's baseline (PPO+RND) and its method lead; every other method (bonus, or
    ``rainbow[+bonus]``) follows by name."""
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
class IdmResult(BaseModel):
    """One IDM checkpoint's row of an idm-accuracy file."""

    checkpoint: str
    global_step: int
    accuracy: float
    idm_input: str | None = None
    return_mean_100: float | None = None
    run_dir: str | None = None


class IdmAccuracyFile(BaseModel):
    """What the report uses of a file `partaware idm-accuracy` wrote (other keys are ignored)."""

    results: list[IdmResult]
    chance: float | None = None
    majority: float | None = None
    agent: str | None = None
    samples: int | None = None
    episodes: int | None = None
    transitions: int | None = None
    seed: int | None = None
    num_actions: int | None = None


def find_idm_accuracy_files(root: Path, skip: Path | None, runs: Sequence[Run]) -> tuple[list[dict], list[str]]:
    """Every ``idm-accuracy*.json`` under ``root`` (not under ``skip``) that reads as an
    :class:`IdmAccuracyFile`; the others are warned about (one line naming the file and the field) and left
    out. Each result is tagged with the run its IDM came from (its ``run_dir``, else the run directory the file
    lies in), when that run is one of ``runs``."""
    root = Path(root)
    skip_resolved = Path(skip).resolve() if skip is not None else None
    files, warnings = [], []
    by_dir = {r.path.resolve(): r for r in runs}

    def who(run: Run | None) -> dict[str, Any] | None:
        return None if run is None else {"game": run.game, "method": run.method, "seed": run.seed}

    def finite(value: float | None) -> float | None:
        return value if is_number(value) else None

    for path in sorted(root.rglob(IDM_ACCURACY_GLOB)):
        if not path.is_file() or (skip_resolved is not None and skip_resolved in path.resolve().parents):
            continue
        owner = next((by_dir[p] for p in path.resolve().parents if p in by_dir), None)
        try:
            data = read_json(path, IdmAccuracyFile)
        except FileFormatError as exc:
            warnings.append(f"{exc}: not an idm-accuracy result; left out")
            continue
        rows = [
            {
                "checkpoint": item.checkpoint,
                "global_step": item.global_step,
                "accuracy": item.accuracy,
                "idm_input": item.idm_input,
                "return_mean_100": finite(item.return_mean_100),
                "run": who(by_dir.get(Path(item.run_dir).resolve(), owner) if item.run_dir is not None else owner),
            }
            for item in data.results
        ]
        files.append(
            {
                "file": rel_path(path, root),
                "chance": finite(data.chance),
                "majority": finite(data.majority),
                "agent": data.agent,
                **{k: getattr(data, k) for k in ("samples", "episodes", "transitions", "seed", "num_actions")},
                "results": sorted(rows, key=lambda r: r["global_step"]),
            }
        )
    return files, warnings
