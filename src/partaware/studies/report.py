"""``partaware report``: many run directories -> the paper's Fig. 12, Table II, aggregates across games
(rliable) and the IDM's accuracy over training (Table I-like), as numbers and figures.

This module reads the runs and computes and draws everything: ``OUT/report.json`` (every number, and the
display text of every table cell, so the Markdown and the HTML page say the same), ``OUT/table2.md`` and the
PNG figures. The page ``OUT/index.html`` is rendered from that same dict by :mod:`.report_html`.

What a run contributes (a run directory as :func:`partaware.rundirs.is_run_dir` accepts it, found anywhere
under RUNS_ROOT, e.g. the trials of a ``partaware sweep`` folder):

* its learning curve: ``return_mean_100`` of each update row of metrics.jsonl (the mean of the last 100
  finished episodes' raw returns, the paper's score, Table II caption) against ``global_step``; a run whose
  metrics lack it has it recomputed from episodes.jsonl (a rolling mean of the last 100 returns, in file order);
* its final score: the last value of that curve (Table II: "the final score throughout training");
* the IDM's training accuracy ``loss/idm_acc`` of its update rows, where it logged one (part-rnd and the
  other IDM bonuses).

Runs are grouped by game (its short name, so any spelling of a game is one game), method and seed. A run set
is *mixed* (refused with one line unless ``--allow-mixed``) when its scores are not measured under one
protocol (:data:`PROTOCOL_FIELDS` differ anywhere, or :data:`PER_GAME_FIELDS` within a game), or when the runs
of one game and bonus differ in any other setting that changes what is learned (everything but
:data:`EXECUTION_FIELDS`): their mean over seeds would average two methods. With ``--allow-mixed`` such runs
become separate methods labelled by what differs (``part-rnd (code_n=3)``) and the page lists the
differences. Two runs of the same game, method and seed are refused always.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .. import stats
from ..config import BONUS_CHOICES, TrainConfig, load_json
from ..errors import UserError
from ..fileio import save_figure_atomic, write_text_atomic
from ..games import PAPER_GAMES, short_name
from ..metrics import EPISODES_FILE, METRICS_FILE, read_jsonl
from ..rundirs import is_run_dir

REPORT_JSON = "report.json"
TABLE2_MD = "table2.md"
PAGE = "index.html"
FIGURES = {
    "curves": "fig12-learning-curves.png",
    "aggregates": "aggregates-iqm-optimality-gap.png",
    "profiles": "performance-profiles.png",
    "idm_accuracy": "idm-accuracy-training.png",
}
DEFAULT_OUT = "report"
DEFAULT_REPS = 2000
DEFAULT_SEED = 0
#: points of the common step grid the seeds of one curve are interpolated onto
CURVE_POINTS = 200
#: the files `partaware idm-accuracy` writes (Table I protocol), looked for anywhere under RUNS_ROOT
IDM_ACCURACY_GLOB = "idm-accuracy*.json"

#: Table II's column order (the paper's six games, Section V-A).
PAPER_GAME_ORDER = ("Zaxxon", "Hero", "Qbert", "Seaquest", "Solaris", "MontezumaRevenge")

#: Table II of the paper ("Summary of Atari results. Each number is the final score throughout training,
#: calculated as the mean of the last 100 episode rewards averaged over exactly three agents trained with
#: different random seeds"), as printed. The Rainbow rows are the paper's citations [33] (epsilon-greedy),
#: [6] (CTS), [7] (PixelCNN) and [13] (ICM); PPO+RND is [5] (Burda et al.'s RND); "Ours" is the paper's method.
#: Checked twice, number by number, against the paper's text (seed/000_1a729894bf040d3f.txt, lines 866-875).
PAPER_TABLE2: dict[str, dict[str, int]] = {
    "Rainbow+ε-greedy": {
        "Zaxxon": 15_101,
        "Hero": 43_671,
        "Qbert": 17_606,
        "Seaquest": 16_044,
        "Solaris": 1_792,
        "MontezumaRevenge": 780,
    },
    "Rainbow+CTS": {
        "Zaxxon": 10_559,
        "Hero": 41_244,
        "Qbert": 17_247,
        "Seaquest": 27_027,
        "Solaris": 1_622,
        "MontezumaRevenge": 5_028,
    },
    "Rainbow+PixelCNN": {
        "Zaxxon": 12_248,
        "Hero": 44_286,
        "Qbert": 17_293,
        "Seaquest": 11_185,
        "Solaris": 1_252,
        "MontezumaRevenge": 4_652,
    },
    "Rainbow+ICM": {
        "Zaxxon": 8_451,
        "Hero": 45_974,
        "Qbert": 18_603,
        "Seaquest": 15_469,
        "Solaris": 1_470,
        "MontezumaRevenge": 2_795,
    },
    "PPO+RND": {
        "Zaxxon": 23_489,
        "Hero": 32_271,
        "Qbert": 17_037,
        "Seaquest": 23_245,
        "Solaris": 1_172,
        "MontezumaRevenge": 6_733,
    },
    "Ours": {
        "Zaxxon": 26_572,
        "Hero": 36_243,
        "Qbert": 22_081,
        "Seaquest": 30_331,
        "Solaris": 2_128,
        "MontezumaRevenge": 6_927,
    },
}
#: The percentages Table II prints beside "Ours": the change of the paper's method over PPO+RND,
#: 100 * (Ours - PPO+RND) / PPO+RND (five of the six agree with the printed scores to the printed digit,
#: truncated; Seaquest's scores give +30.5%, the paper prints +30.3%).
PAPER_PRINTED_CHANGE: dict[str, float] = {
    "Zaxxon": 13.1,
    "Hero": 12.3,
    "Qbert": 29.6,
    "Seaquest": 30.3,
    "Solaris": 81.5,
    "MontezumaRevenge": 2.8,
}
#: our bonus -> the Table II row it reproduces (the paper's baseline is reference RND's PPO, so is ours)
PAPER_ROW_OF_BONUS = {"rnd": "PPO+RND", "part-rnd": "Ours"}
#: The paper's budget: Table I reports 50M, 100M and 200M steps and Fig. 12's axis is "total environment
#: steps"; the paper states no other, so Table II's scores are read as the end of 200M steps (like the
#: `paper-table2` sweep preset, we read its steps as agent steps, 4 frames each).
PAPER_BUDGET_STEPS = 200_000_000
PAPER_SEEDS = 3

#: Random and human reference scores of the Atari-57 benchmark, (random, human), for human-normalised
#: scores (score - random) / (human - random). Source: Badia et al. 2020, "Agent57: Outperforming the Atari
#: Human Benchmark", appendix (the table of random and human scores); the same values as DeepMind's DQN Zoo
#: (dqn_zoo/atari_data.py). Mnih et al. 2015 (Nature DQN) measured them first; its human scores for some of
#: these games are older ones and it has no Solaris, so the Atari-57 set is used for all six.
HUMAN_REFERENCE: dict[str, tuple[float, float]] = {
    "Seaquest": (68.4, 42_054.7),
    "Qbert": (163.9, 13_455.0),
    "Zaxxon": (32.5, 9_173.3),
    "Hero": (1_027.0, 30_826.4),
    "Solaris": (1_236.3, 12_326.7),
    "MontezumaRevenge": (0.0, 4_753.3),
}
HUMAN_REFERENCE_SOURCE = (
    "Atari-57 random and human scores of Badia et al. 2020 (Agent57), appendix; identical to DeepMind's "
    "DQN Zoo (dqn_zoo/atari_data.py)"
)

#: Settings that say how a run was executed, not what it learned: never compared. (env_backend picks the
#: C++ vector env or one Python ALE per env with RAM reads; both run the same protocol.)
EXECUTION_FIELDS = frozenset(
    {
        "run_dir",
        "seed",
        "device",
        "progress",
        "torch_threads",
        "env_threads",
        "checkpoint_every",
        "keep_checkpoints",
        "channels_last",
        "env_backend",
    }
)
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


def _numeric(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def load_run(path: Path) -> Run | None:
    """Read one run directory; None when it has not finished an episode yet. A config.json that does not
    read as a training config raises :class:`partaware.errors.ConfigError` naming the file."""
    path = Path(path)
    cfg = load_json(path / "config.json")
    rows = sorted(
        (r for r in read_jsonl(path / METRICS_FILE) if _numeric(r.get("global_step"))), key=lambda r: r["global_step"]
    )
    curve = [(r["global_step"], r["return_mean_100"]) for r in rows if _numeric(r.get("return_mean_100"))]
    source = METRICS_FILE
    episodes: list[dict[str, Any]] = []
    if not curve:  # metrics without the score (or none yet): recompute it from the episodes (read only then:
        # a long run's episodes.jsonl has hundreds of thousands of rows)
        episodes = [
            e for e in read_jsonl(path / EPISODES_FILE) if _numeric(e.get("global_step")) and _numeric(e.get("return"))
        ]
    if episodes:
        means = rolling_mean_100([e["return"] for e in episodes])
        curve = list(zip([e["global_step"] for e in episodes], means.tolist()))
        curve.sort(key=lambda p: p[0])
        source = EPISODES_FILE
    if not curve:
        return None
    idm = [(r["global_step"], r["loss/idm_acc"]) for r in rows if _numeric(r.get("loss/idm_acc"))]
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
def _show(value: Any) -> str:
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
        where = _rel(rs[0].path, root)
        parts.append(f"{_show(value)} ({len(rs)} run{'s' if len(rs) > 1 else ''}, e.g. {where})")
    return f"{field} is " + " vs ".join(parts)


def _rel(path: Path, root: Path) -> str:
    try:
        rel = Path(path).resolve().relative_to(Path(root).resolve())
        return str(rel) if str(rel) != "." else Path(root).name or str(root)
    except ValueError:
        return str(path)


def _method_fields() -> list[str]:
    skip = EXECUTION_FIELDS | set(PROTOCOL_FIELDS) | set(PER_GAME_FIELDS) | {"game", "bonus"}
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
                    r.method += " (" + ", ".join(f"{f}={_show(getattr(r.cfg, f))}" for f in diff) + ")"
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
                f"{_rel(seen[key].path, root)} and {_rel(r.path, root)} are both {r.game} {r.method} seed {r.seed}; "
                "a report holds one run per game, method and seed: move one of them out of RUNS_ROOT"
            )
        seen[key] = r
    return problems


def _method_key(method: str) -> tuple[int, str]:
    bonus = method.split(" (")[0]
    return (BONUS_CHOICES.index(bonus) if bonus in BONUS_CHOICES else len(BONUS_CHOICES), method)


def _game_key(game: str) -> tuple[int, str]:
    return (PAPER_GAME_ORDER.index(game) if game in PAPER_GAME_ORDER else len(PAPER_GAME_ORDER), game)


def group_runs(runs: Iterable[Run]) -> dict[tuple[str, str], list[Run]]:
    """(game, method) -> its runs sorted by seed; games in Table II's order, methods in the bonus order."""
    groups: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        groups.setdefault((r.game, r.method), []).append(r)
    ordered = sorted(groups, key=lambda k: (_game_key(k[0]), _method_key(k[1])))
    return {k: sorted(groups[k], key=lambda r: r.seed) for k in ordered}


# ---------------------------------------------------------------------------------------------
# numbers
def relative_change(new: float | None, base: float | None) -> float | None:
    """Table II's percentage beside "Ours": 100 * (new - base) / |base| (the paper's scores are all positive,
    so this is its 100 * (Ours - PPO+RND) / PPO+RND); None when either is missing or base is 0."""
    if new is None or base is None or base == 0 or not (math.isfinite(new) and math.isfinite(base)):
        return None
    return 100.0 * (new - base) / abs(base)


def human_normalized(score: float, game: str) -> float | None:
    """(score - random) / (human - random) with :data:`HUMAN_REFERENCE`; None for a game without one."""
    ref = HUMAN_REFERENCE.get(short_name(game))
    if ref is None:
        return None
    random, human = ref
    return (score - random) / (human - random)


def format_steps(n: float | int) -> str:
    """200,000,000 -> '200M', 40,960 -> '41k'."""
    n = float(n)
    for unit, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(n) >= scale:
            return f"{n / scale:.3g}{unit}"
    return f"{n:.0f}"


def format_score(x: float | None) -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:,.2f}"


def score_summary(runs: Sequence[Run]) -> dict[str, Any]:
    """Final scores of one (game, method) over its seeds: mean, Student-t 95% CI (stats.mean_ci), the seed
    count and the budget, plus the display text of its Table II cell."""
    scores = [r.final_score for r in runs]
    mean, half = stats.mean_ci(scores)
    ci = None if math.isnan(half) else [mean - half, mean + half]
    budgets = sorted({r.cfg.total_steps for r in runs})
    reached = [r.last_step for r in runs]
    unfinished = [r.seed for r in runs if not r.finished]
    budget_text = format_steps(budgets[0]) + (f"-{format_steps(budgets[-1])}" if len(budgets) > 1 else "")
    n = len(runs)
    detail = (f"95% CI [{format_score(ci[0])}, {format_score(ci[1])}]" if ci else "no CI (1 seed)") + (
        f"; {n} seed{'s' if n > 1 else ''}; {budget_text} steps"
    )
    if unfinished:
        detail += f"; unfinished: seed {', '.join(map(str, unfinished))}"
    return {
        "n": n,
        "seeds": [r.seed for r in runs],
        "scores": scores,
        "mean": mean,
        "ci95": ci,
        "budget_steps": budgets,
        "steps_reached": [min(reached), max(reached)],
        "unfinished_seeds": unfinished,
        "curve_source": sorted({r.source for r in runs}),
        "human_normalized_mean": human_normalized(mean, runs[0].game),
        "text": format_score(mean),
        "detail": detail,
    }


def interpolate_seeds(series: Sequence[tuple[np.ndarray, np.ndarray]], grid: np.ndarray) -> np.ndarray:
    """Each seed's (steps, values) linearly interpolated onto ``grid``; nan outside the seed's own logged
    range (a seed never speaks for steps it did not reach). Shape (seeds, len(grid))."""
    out = np.full((len(series), len(grid)), np.nan)
    for k, (x, y) in enumerate(series):
        if len(x) == 0:
            continue
        inside = (grid >= x[0]) & (grid <= x[-1])
        out[k, inside] = np.interp(grid[inside], x, y)
    return out


def _band(ys: np.ndarray) -> dict[str, list[float | None]]:
    """Mean over the seeds present at each grid point, and the min-max range over them (where >= 2)."""
    n = np.sum(~np.isnan(ys), axis=0)
    safe = np.where(np.isnan(ys), 0.0, ys)
    mean = np.where(n > 0, safe.sum(axis=0) / np.maximum(n, 1), np.nan)
    lo = np.where(n > 0, np.where(np.isnan(ys), np.inf, ys).min(axis=0), np.nan)
    hi = np.where(n > 0, np.where(np.isnan(ys), -np.inf, ys).max(axis=0), np.nan)

    def clean(a: np.ndarray) -> list[float | None]:
        return [None if not math.isfinite(v) else float(v) for v in a]

    return {"mean": clean(mean), "min": clean(lo), "max": clean(hi), "n": n.astype(int).tolist()}


def _grid(series: Sequence[tuple[np.ndarray, np.ndarray]], points: int = CURVE_POINTS) -> np.ndarray:
    firsts = [x[0] for x, _ in series if len(x)]
    lasts = [x[-1] for x, _ in series if len(x)]
    lo, hi = min(firsts), max(lasts)
    if hi <= lo:
        return np.array([lo], dtype=np.float64)
    # the grid's points, plus every seed's first and last step (so a short seed's ends are on it)
    return np.unique(np.concatenate([np.linspace(lo, hi, points), firsts, lasts]))


def curve_summary(runs: Sequence[Run]) -> dict[str, Any]:
    """Fig. 12 for one (game, method): the seeds' return_mean_100 on a common step grid, mean and min-max."""
    series = [(r.steps, r.returns) for r in runs]
    grid = _grid(series)
    return {"global_step": grid.tolist(), **_band(interpolate_seeds(series, grid))}


def idm_summary(runs: Sequence[Run]) -> dict[str, Any] | None:
    """The IDM's training accuracy (loss/idm_acc) over steps for one (game, method), and its value at 1/4,
    1/2 and all of the budget (Table I reports 50M, 100M and 200M of 200M)."""
    series = [(r.idm_steps, r.idm_acc) for r in runs if len(r.idm_steps)]
    if not series:
        return None
    grid = _grid(series)
    budget = max(r.cfg.total_steps for r in runs)
    at = []
    for frac in (0.25, 0.5, 1.0):
        step = frac * budget
        if frac == 1.0:  # the end: every seed's last logged value (an unfinished seed's too)
            vals = [float(y[-1]) for _, y in series]
        else:  # the last update at or before the step, of the seeds that got that far
            vals = [float(y[x <= step][-1]) for x, y in series if x[-1] >= step and np.any(x <= step)]
        mean = float(np.mean(vals)) if vals else None
        at.append({"fraction": frac, "global_step": int(step), "n": len(vals), "mean": mean, "values": vals})
    return {"global_step": grid.tolist(), **_band(interpolate_seeds(series, grid)), "at": at, "seeds": len(series)}


# ---------------------------------------------------------------------------------------------
# aggregates across games (rliable)
def _seeded(seed: int, fn: Callable[[], Any]) -> Any:
    """Run ``fn`` with NumPy's global generator seeded, then put the generator back. rliable's stratified
    bootstrap draws its indices from ``np.random`` itself (library.StratifiedBootstrap.update_indices), so its
    ``random_state`` argument would not make the intervals reproducible (and arch deprecates it)."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        return fn()
    finally:
        np.random.set_state(state)


def aggregates(
    groups: dict[tuple[str, str], list[Run]], reps: int = DEFAULT_REPS, seed: int = DEFAULT_SEED
) -> dict[str, Any]:
    """Human-normalised final scores across games, with rliable (Agarwal et al. 2021): IQM and optimality
    gap with stratified bootstrap 95% CIs (percentile), performance profiles (score distributions), and the
    probability that part-rnd improves on rnd. Only games with a :data:`HUMAN_REFERENCE` score count, and only
    those on which every method has a run (rliable compares methods on the same games); a method's runs are
    cut to its smallest seed count across those games (rliable needs a runs x games matrix)."""
    from rliable import library as rly
    from rliable import metrics

    methods = sorted({m for (g, m) in groups if g in HUMAN_REFERENCE}, key=_method_key)
    all_games = sorted({g for (g, _) in groups}, key=_game_key)
    no_ref = [g for g in all_games if g not in HUMAN_REFERENCE]
    base: dict[str, Any] = {
        "reference": {g: {"random": r, "human": h} for g, (r, h) in HUMAN_REFERENCE.items()},
        "reference_source": HUMAN_REFERENCE_SOURCE,
        "games_without_reference": no_ref,
        "reps": reps,
        "seed": seed,
        "ci": "95% percentile interval of a stratified bootstrap over runs (rliable), each game resampled apart",
    }
    games = [g for g in all_games if g in HUMAN_REFERENCE and all((g, m) in groups for m in methods)]
    left_out = [g for g in all_games if g in HUMAN_REFERENCE and g not in games]
    base["games"], base["games_left_out"] = games, left_out
    if not methods or not games:
        why = (
            "no run is on a game with a human reference score (the paper's six Atari games)"
            if not methods
            else "no game with a human reference score has runs of every method"
        )
        return {**base, "available": False, "why": why, "methods": []}

    seeds_used = {m: min(len(groups[(g, m)]) for g in games) for m in methods}
    matrices = {}
    for m in methods:
        cols = [[human_normalized(r.final_score, g) for r in groups[(g, m)][: seeds_used[m]]] for g in games]
        matrices[m] = np.array(cols, dtype=np.float64).T  # (runs, games)

    def iqm_og(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_optimality_gap(x)])

    point, interval = _seeded(seed, lambda: rly.get_interval_estimates(matrices, iqm_og, reps=reps))
    everything = np.concatenate([v.ravel() for v in matrices.values()])
    # tau from 0 (random) to just past the best run, so short runs far below human level stay readable
    tau_lo = min(0.0, float(everything.min()))
    tau_hi = float(everything.max()) * 1.05 if everything.max() > tau_lo else tau_lo + 1.0
    taus = np.linspace(tau_lo, tau_hi, 101)
    profiles, profile_cis = _seeded(seed, lambda: rly.create_performance_profile(matrices, taus, reps=reps))
    result: dict[str, Any] = {
        **base,
        "available": True,
        "methods": methods,
        "seeds_used": seeds_used,
        "normalized_scores": {m: matrices[m].tolist() for m in methods},
        "iqm": {m: _estimate(point[m][0], interval[m][:, 0]) for m in methods},
        "optimality_gap": {m: _estimate(point[m][1], interval[m][:, 1]) for m in methods},
        "profiles": {
            "tau": taus.tolist(),
            "fraction": {m: profiles[m].tolist() for m in methods},
            "ci_low": {m: profile_cis[m][0].tolist() for m in methods},
            "ci_high": {m: profile_cis[m][1].tolist() for m in methods},
        },
        "single_seed": all(v == 1 for v in seeds_used.values()),
        "single_game": len(games) == 1,
    }
    result["probability_of_improvement"] = None
    if "part-rnd" in matrices and "rnd" in matrices:
        x, y = matrices["part-rnd"], matrices["rnd"]
        p, ci = _seeded(
            seed,
            lambda: rly.get_interval_estimates({"part-rnd>rnd": [x, y]}, metrics.probability_of_improvement, reps=reps),
        )
        result["probability_of_improvement"] = {
            "x": "part-rnd",
            "y": "rnd",
            **_estimate(p["part-rnd>rnd"], ci["part-rnd>rnd"][:, 0]),
        }
    return result


def _estimate(point: Any, interval: Any) -> dict[str, Any]:
    lo, hi = (float(v) for v in np.ravel(interval))
    p = float(point)
    return {"point": p, "ci95": [lo, hi], "text": f"{p:.3f} [{lo:.3f}, {hi:.3f}]"}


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
                        "return_mean_100": float(score) if _numeric(score) else None,
                        "run": who(run),
                    }
                )
            chance, majority = data.get("chance"), data.get("majority")
        except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, AttributeError) as exc:
            warnings.append(f"{_rel(path, root)}: not an idm-accuracy result ({type(exc).__name__}: {exc}); left out")
            continue
        files.append(
            {
                "file": _rel(path, root),
                "chance": float(chance) if _numeric(chance) else None,
                "majority": float(majority) if _numeric(majority) else None,
                "agent": data.get("agent") if isinstance(data.get("agent"), str) else None,
                "samples": data.get("samples") if _numeric(data.get("samples")) else None,
                "results": sorted(rows, key=lambda r: r["global_step"]),
            }
        )
    return files, warnings


# ---------------------------------------------------------------------------------------------
# what the runs cannot say
def caveats(groups: dict[tuple[str, str], list[Run]], mixed: list[str], skipped: list[str]) -> list[dict[str, str]]:
    """Sentences the page and table2.md show next to Table II: where these runs cannot speak to the paper."""
    out: list[dict[str, str]] = []
    runs = [r for rs in groups.values() for r in rs]
    budgets = sorted({r.cfg.total_steps for r in runs})
    if budgets and budgets[0] < PAPER_BUDGET_STEPS:
        share = budgets[-1] / PAPER_BUDGET_STEPS
        span = format_steps(budgets[0]) + (f"-{format_steps(budgets[-1])}" if len(budgets) > 1 else "")
        out.append(
            {
                "kind": "budget",
                "level": "strong" if share < 0.25 else "note",
                "text": f"Budget: these runs trained for {span} environment steps each, "
                f"{100 * budgets[0] / PAPER_BUDGET_STEPS:.3g}%"
                + (f"-{100 * share:.3g}%" if len(budgets) > 1 else "")
                + f" of the paper's {format_steps(PAPER_BUDGET_STEPS)} (Table I, Fig. 12). Their final scores are "
                "scores early in training: they cannot confirm or refute the paper's Table II numbers, which are "
                "final scores after 200M steps, nor the relative changes beside them.",
            }
        )
    seeds = sorted({len(rs) for rs in groups.values()})
    if seeds and seeds != [PAPER_SEEDS]:
        out.append(
            {
                "kind": "seeds",
                "level": "note",
                "text": f"Seeds: the paper averages exactly {PAPER_SEEDS} seeds per cell; here a cell has "
                f"{', '.join(map(str, seeds))}.",
            }
        )
    protocol = sorted({(r.cfg.num_envs, r.cfg.num_steps) for r in runs})
    if protocol and protocol != [(128, 128)]:
        shown = ", ".join(f"{e} x {s}" for e, s in protocol)
        out.append(
            {
                "kind": "protocol",
                "level": "note",
                "text": f"Protocol: the paper uses 128 envs x 128 steps per rollout (Section V-E); these runs use "
                f"{shown}.",
            }
        )
    others = sorted({g for (g, _) in groups if g not in PAPER_GAMES}, key=_game_key)
    if others:
        out.append(
            {
                "kind": "games",
                "level": "note",
                "text": f"{', '.join(others)}: not one of the paper's games, so no published row to compare with and "
                "no human reference score (left out of the aggregates).",
            }
        )
    unfinished = [f"{r.game} {r.method} seed {r.seed}" for r in runs if not r.finished]
    if unfinished:
        out.append(
            {
                "kind": "unfinished",
                "level": "strong",
                "text": f"Unfinished runs (final score taken where they stopped, before their budget): "
                f"{', '.join(unfinished)}.",
            }
        )
    if mixed:
        out.append(
            {
                "kind": "mixed",
                "level": "strong",
                "text": "Mixed run set (--allow-mixed): " + "; ".join(mixed) + ".",
            }
        )
    if skipped:
        out.append(
            {
                "kind": "skipped",
                "level": "note",
                "text": f"Left out, no episode finished yet: {', '.join(skipped)}.",
            }
        )
    out.append(
        {
            "kind": "baselines",
            "level": "note",
            "text": "The paper's rows are its published numbers, copied as printed; the four Rainbow rows are "
            "results the paper cites from other work ([33], [6], [7], [13]), not runs of this repository. Only "
            "rnd (PPO+RND) and part-rnd (Ours) have counterparts here.",
        }
    )
    return out


# ---------------------------------------------------------------------------------------------
# Table II
def table2(groups: dict[tuple[str, str], list[Run]]) -> dict[str, Any]:
    """Table II: the paper's six rows as printed, our rows (mean over seeds of the final score, 95% CI, seeds,
    budget), and the relative change of part-rnd over rnd, the paper's (printed, and recomputed from its
    scores) and ours."""
    games = list(PAPER_GAME_ORDER) + sorted({g for (g, _) in groups if g not in PAPER_GAME_ORDER}, key=_game_key)
    methods = sorted({m for (_, m) in groups}, key=_method_key)
    ours = {m: {g: score_summary(groups[(g, m)]) for g in games if (g, m) in groups} for m in methods}
    paper_change = {g: relative_change(PAPER_TABLE2["Ours"][g], PAPER_TABLE2["PPO+RND"][g]) for g in PAPER_GAME_ORDER}
    our_change: dict[str, float | None] = {}
    for g in games:
        a, b = ours.get("part-rnd", {}).get(g), ours.get("rnd", {}).get(g)
        if a is not None and b is not None:
            our_change[g] = relative_change(a["mean"], b["mean"])
    return {
        "games": games,
        "paper": PAPER_TABLE2,
        "paper_budget_steps": PAPER_BUDGET_STEPS,
        "paper_seeds": PAPER_SEEDS,
        "paper_change_printed": PAPER_PRINTED_CHANGE,
        "paper_change_recomputed": paper_change,
        "ours": ours,
        "our_methods": methods,
        "paper_row_of_method": {m: PAPER_ROW_OF_BONUS.get(m) for m in methods},
        "our_change": our_change,
        "change_formula": "100 * (part-rnd - rnd) / |rnd|, of the means over seeds (the paper: (Ours - PPO+RND) / "
        "PPO+RND)",
    }


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{x:+.1f}%"


def table2_markdown(report: dict[str, Any]) -> str:
    t = report["table2"]
    games = t["games"]
    lines = [
        "# Table II: final scores (mean of the last 100 episode returns at the end of training)",
        "",
        "| method | source | " + " | ".join(games) + " |",
        "|---|---|" + "---|" * len(games),
    ]
    for method, row in t["paper"].items():
        cells = [f"{row[g]:,}" if g in row else "-" for g in games]
        lines.append(f"| {method} | paper, Table II | " + " | ".join(cells) + " |")
    for method in t["our_methods"]:
        cells = []
        for g in games:
            s = t["ours"][method].get(g)
            cells.append("-" if s is None else f"{s['text']} ({s['detail']})")
        lines.append(f"| {method} | this repo | " + " | ".join(cells) + " |")
    printed = [_pct(t["paper_change_printed"].get(g)) for g in games]
    recomputed = [_pct(t["paper_change_recomputed"].get(g)) for g in games]
    mine = [_pct(t["our_change"].get(g)) if g in t["our_change"] else "-" for g in games]
    lines.append(
        "| Ours vs PPO+RND | paper, as printed | " + " | ".join(p if p != "n/a" else "-" for p in printed) + " |"
    )
    lines.append(
        "| Ours vs PPO+RND | recomputed from the paper's scores | "
        + " | ".join(p if p != "n/a" else "-" for p in recomputed)
        + " |"
    )
    lines.append("| part-rnd vs rnd | this repo | " + " | ".join(mine) + " |")
    lines += ["", f"Relative change: {t['change_formula']}.", ""]
    for c in report["caveats"]:  # the strong ones (budget far below the paper's, unfinished, mixed) in bold
        lines.append(f"- **{c['text']}**" if c["level"] == "strong" else f"- {c['text']}")
    lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# figures
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colors(methods: Sequence[str]) -> dict[str, Any]:
    plt = _plt()
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    return {m: cycle[i % len(cycle)] for i, m in enumerate(methods)}


def _panels(games: Sequence[str]):
    plt = _plt()
    cols = min(3, len(games))
    rows = math.ceil(len(games) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(max(6.0, 5.0 * cols), 3.8 * rows), squeeze=False)
    for ax in axes.ravel()[len(games) :]:
        ax.set_visible(False)
    return fig, axes.ravel()


def plot_curves(report: dict[str, Any], key: str, path: Path, ylabel: str, title: str) -> Path | None:
    """One panel per game, the methods overlaid: the mean over seeds and the min-max band (Fig. 12)."""
    entries = report[key]
    games = sorted({e["game"] for e in entries}, key=_game_key)
    if not games:
        return None
    plt = _plt()
    colors = _colors(sorted({e["method"] for e in entries}, key=_method_key))
    fig, axes = _panels(games)
    for ax, game in zip(axes, games):
        for e in (e for e in entries if e["game"] == game):
            c = e["curve"]
            x = np.array(c["global_step"], dtype=np.float64)
            nan = float("nan")
            mean = np.array([nan if v is None else v for v in c["mean"]], dtype=np.float64)
            lo = np.array([nan if v is None else v for v in c["min"]], dtype=np.float64)
            hi = np.array([nan if v is None else v for v in c["max"]], dtype=np.float64)
            color = colors[e["method"]]
            label = f"{e['method']} (n={e['seeds']})"
            if x.size == 1:
                ax.plot(x, mean, "o", color=color, label=label)
            else:
                ax.plot(x, mean, color=color, label=label)
            if e["seeds"] > 1:
                band = np.array(c["n"]) > 1
                ax.fill_between(x, lo, hi, where=band, color=color, alpha=0.2, linewidth=0)
        ax.set_title(game)
        ax.set_xlabel("environment steps (agent steps, all envs)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)
    return path


def plot_aggregates(agg: dict[str, Any], path: Path) -> Path | None:
    """rliable's interval-estimate plot of IQM and optimality gap (human-normalised)."""
    if not agg.get("available"):
        return None
    _plt()
    from rliable import plot_utils

    plt = _plt()
    methods = agg["methods"]
    point = {m: np.array([agg["iqm"][m]["point"], agg["optimality_gap"][m]["point"]]) for m in methods}
    interval = {
        m: np.array(
            [
                [agg["iqm"][m]["ci95"][0], agg["optimality_gap"][m]["ci95"][0]],
                [agg["iqm"][m]["ci95"][1], agg["optimality_gap"][m]["ci95"][1]],
            ]
        )
        for m in methods
    }
    fig, _ = plot_utils.plot_interval_estimates(
        point,
        interval,
        metric_names=["IQM", "Optimality gap"],
        algorithms=methods,
        colors=_colors(methods),
        xlabel="human-normalised score",
        subfigure_width=4.0,
        row_height=max(0.6, 2.4 / len(methods)),
    )
    fig.suptitle(f"{', '.join(agg['games'])}: 95% stratified-bootstrap CIs ({agg['reps']:,} reps)", fontsize=9)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)
    return path


def plot_profiles(agg: dict[str, Any], path: Path) -> Path | None:
    """rliable's performance profiles: the fraction of runs with a human-normalised score above tau."""
    if not agg.get("available"):
        return None
    _plt()
    from rliable import plot_utils

    plt = _plt()
    methods = agg["methods"]
    pr = agg["profiles"]
    taus = np.array(pr["tau"])
    profiles = {m: np.array(pr["fraction"][m]) for m in methods}
    cis = {m: np.array([pr["ci_low"][m], pr["ci_high"][m]]) for m in methods}
    fig, ax = plt.subplots(figsize=(7, 4.5))
    plot_utils.plot_performance_profiles(
        profiles,
        taus,
        performance_profile_cis=cis,
        colors=_colors(methods),
        xlabel=r"human-normalised score ($\tau$)",
        ax=ax,
    )
    lines = {line.get_label(): line for line in ax.get_lines()}
    ax.legend(
        [lines[m] for m in methods if m in lines],
        [f"{m} ({agg['seeds_used'][m]} seeds x {len(agg['games'])} games)" for m in methods if m in lines],
        fontsize=8,
    )
    ax.set_title("Performance profiles (score distributions), 95% stratified-bootstrap bands", fontsize=9)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------
# the whole report
def _progress(stream: TextIO | None, text: str) -> None:
    if stream is not None:
        print(f"report: {text}", file=stream, flush=True)


def default_out(root: Path) -> Path:
    """RUNS_ROOT/report; beside a RUNS_ROOT that is itself one run directory (never inside it, which would
    put a foreign entry into the run)."""
    root = Path(root)
    return root.parent / f"{root.name}-report" if is_run_dir(root) else root / DEFAULT_OUT


def build(
    root: Path | str,
    out: Path | str | None = None,
    allow_mixed: bool = False,
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    progress: TextIO | None = None,
    warn: TextIO | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Read every run under ``root``, compute everything, write ``out``/report.json, table2.md and the
    figures, and return the report (what :func:`.report_html.write_page` renders). ``progress`` gets a line per
    stage, ``warn`` a line per run left out (the CLI passes stderr for both; the warnings are in the report
    too). Bad input raises :class:`RunSetError` (or ConfigError for an unreadable config.json) before anything
    is written."""
    root = Path(root)
    if not root.exists():
        raise RunSetError(f"RUNS_ROOT {root}: no such directory")
    if not root.is_dir():
        raise RunSetError(f"RUNS_ROOT {root} is not a directory; pass the folder that holds the run directories")
    out = Path(out) if out is not None else default_out(root)
    if out.exists() and not out.is_dir():
        raise RunSetError(f"--out {out} exists and is not a directory")
    dirs = find_run_dirs(root, skip=out)
    if not dirs:
        raise RunSetError(
            f"RUNS_ROOT {root} holds no run directory (a folder with a config.json of `partaware train`), at any depth"
        )
    _progress(progress, f"reading {len(dirs)} run director{'y' if len(dirs) == 1 else 'ies'} under {root}")
    runs, skipped = [], []
    for d in dirs:
        r = load_run(d)
        if r is None:
            skipped.append(_rel(d, root))
        else:
            runs.append(r)
    if not runs:
        which = "its one run directory has not" if len(dirs) == 1 else f"none of its {len(dirs)} run directories has"
        raise RunSetError(f"RUNS_ROOT {root}: {which} finished an episode yet; nothing to report")
    mixed = check_run_set(runs, root, allow_mixed)
    warnings = [f"{s}: no episode finished yet; skipped" for s in skipped]
    for msg in warnings:  # only once there is a report to make (otherwise the error says it, in one line)
        if warn is not None:
            print(f"partaware: warning: {msg}", file=warn)
    groups = group_runs(runs)

    _progress(progress, f"{len(groups)} (game, method) groups; curves and Table II")
    report: dict[str, Any] = {
        "runs_root": str(root),
        "out": str(out),
        "command": command,
        "paper_budget_steps": PAPER_BUDGET_STEPS,
        "runs": [
            {
                "dir": _rel(r.path, root),
                "game": r.game,
                "method": r.method,
                "bonus": r.bonus,
                "seed": r.seed,
                "total_steps": r.cfg.total_steps,
                "last_step": r.last_step,
                "finished": r.finished,
                "final_score": r.final_score,
                "curve_source": r.source,
                "num_envs": r.cfg.num_envs,
                "num_steps": r.cfg.num_steps,
            }
            for rs in groups.values()
            for r in rs
        ],
        "skipped": skipped,
        "warnings": warnings,
        "mixed": mixed,
        "curves": [
            {"game": g, "method": m, "seeds": len(rs), "curve": curve_summary(rs)} for (g, m), rs in groups.items()
        ],
        "band": "min-max over seeds (where two or more seeds reached the step)",
        "table2": table2(groups),
    }
    report["caveats"] = caveats(groups, mixed, skipped)

    _progress(progress, f"aggregates across games (rliable, {reps:,} bootstrap reps, seed {seed})")
    report["aggregates"] = aggregates(groups, reps=reps, seed=seed)

    _progress(progress, "IDM accuracy")
    idm = []
    for (g, m), rs in groups.items():
        s = idm_summary(rs)
        if s is not None:
            idm.append({"game": g, "method": m, "seeds": s["seeds"], "curve": s, "at": s["at"]})
    files, file_warnings = find_idm_accuracy_files(root, out, runs)
    for msg in file_warnings:
        if warn is not None:
            print(f"partaware: warning: {msg}", file=warn)
    report["warnings"] += file_warnings
    report["idm_training"] = idm
    report["idm_files"] = files

    _progress(progress, f"figures and files in {out}")
    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, str | None] = {}
    drawn = plot_curves(
        report,
        "curves",
        out / FIGURES["curves"],
        "mean return of the last 100 episodes",
        "Fig. 12, these runs: mean over seeds, band = min-max over seeds",
    )
    figures["curves"] = FIGURES["curves"] if drawn else None
    figures["aggregates"] = (
        FIGURES["aggregates"] if plot_aggregates(report["aggregates"], out / FIGURES["aggregates"]) else None
    )
    figures["profiles"] = (
        FIGURES["profiles"] if plot_profiles(report["aggregates"], out / FIGURES["profiles"]) else None
    )
    drawn = plot_curves(
        report,
        "idm_training",
        out / FIGURES["idm_accuracy"],
        "IDM training accuracy (loss/idm_acc)",
        "IDM training accuracy (own batches): mean over seeds, band = min-max",
    )
    figures["idm_accuracy"] = FIGURES["idm_accuracy"] if drawn else None
    report["figures"] = figures
    report["files"] = {"json": REPORT_JSON, "table2": TABLE2_MD, "page": PAGE}
    write_text_atomic(out / REPORT_JSON, json.dumps(report, indent=1, allow_nan=False) + "\n")
    write_text_atomic(out / TABLE2_MD, table2_markdown(report))
    return report
