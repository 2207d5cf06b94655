"""The analysis of a comparison, which reads nothing but the run directories: per run, coverage
(``coverage/cells`` vs ``global_step``), the first-goal time and the final ``return_mean_100``; per bonus,
the mean and a Student-t 95% confidence interval over seeds; written as summary.json, summary.md and the
figure (:mod:`.figure`)."""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ... import stats
from ...config import ATTENTION_CELLS
from ...fileio import write_text_atomic
from ...metrics import read_jsonl
from ..common.methods import method_label

#: what the command records of a comparison (its budget among it), beside the run directories
COMPARE_FILE = "compare.json"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
FIGURE = "compare.png"
#: the IDM outputs whose per-update change an IDM bonus logs (``code/<view>_change``)
DRIFT_VIEWS = ("z", "alpha", "f")


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _read_run(run_dir: Path, budget: int | None) -> dict[str, Any] | None:
    """One run's curves and scalars, cut at the budget (through the first update at or past it)."""
    cfg = read_json(run_dir / "config.json") or {}
    rows = [r for r in read_jsonl(run_dir / "metrics.jsonl") if isinstance(r.get("global_step"), (int, float))]
    if not rows:
        return None
    rows.sort(key=lambda r: r["global_step"])
    if budget is not None:
        past = [i for i, r in enumerate(rows) if r["global_step"] >= budget]
        if past:
            rows = rows[: past[0] + 1]
    last_step = int(rows[-1]["global_step"])
    cover = [(int(r["global_step"]), int(r["coverage/cells"])) for r in rows if r.get("coverage/cells") is not None]
    rooms = [r["coverage/rooms"] for r in rows if r.get("coverage/rooms") is not None]
    first_goal = None
    for ep in read_jsonl(run_dir / "episodes.jsonl"):
        step, ret = ep.get("global_step"), ep.get("return")
        if step is None or ret is None or step > last_step:
            continue
        if ret > 0 and (first_goal is None or step < first_goal):
            first_goal = int(step)
    # How much the IDM's outputs of the same 256 held-out frames moved over each update's IDM steps
    # (bonus/idm_input.py, IDMSource.diagnostics), per output: the median over the run's updates, and over each
    # half of them (the IDM of a short run learns to find the agent partway, and the two halves differ).
    drift: dict[str, float] = {}
    for view in DRIFT_VIEWS:
        values = [r[f"code/{view}_change"] for r in rows if isinstance(r.get(f"code/{view}_change"), (int, float))]
        if not values:
            continue
        half = (len(values) + 1) // 2
        drift[view] = float(statistics.median(values))
        drift[f"{view}_first_half"] = float(statistics.median(values[:half]))
        drift[f"{view}_second_half"] = float(statistics.median(values[half:] or values[-1:]))
    # z also as relative L1 like alpha and f: flips per 1 of the old code (share of the cells x cells / n)
    z_scale = ATTENTION_CELLS / max(1, int(cfg.get("code_n") or 1))
    for key in [k for k in drift if k.startswith("z")]:
        drift[key.replace("z", "z_rel_l1", 1)] = drift[key] * z_scale
    return {
        "dir": str(run_dir),
        # the method: the bonus for PPO (as before agents existed), rainbow / rainbow+<bonus> for Rainbow
        "bonus": None if cfg.get("bonus") is None else method_label(cfg.get("agent"), cfg.get("bonus")),
        "seed": cfg.get("seed"),
        "game": cfg.get("game"),
        "steps": last_step,
        "finished": budget is None or last_step >= budget,
        "coverage": {"global_step": [s for s, _ in cover], "cells": [c for _, c in cover]} if cover else None,
        "final_cells": cover[-1][1] if cover else None,
        "final_rooms": rooms[-1] if rooms else None,
        "first_goal_step": first_goal,
        "final_return_mean_100": rows[-1].get("return_mean_100"),
        "code_drift": drift or None,
    }


# ---------------------------------------------------------------------------------------------
# statistics
def mean_ci(values: Sequence[float | None]) -> dict[str, Any]:
    """Mean and 95% CI over seeds (Student t, see stats.mean_ci); the interval is None for fewer than two."""
    xs = [float(v) for v in values if v is not None]
    mean, half = stats.mean_ci(xs)
    if not xs:
        return {"n": 0, "mean": None, "ci95": None}
    return {"n": len(xs), "mean": mean, "ci95": None if math.isnan(half) else [mean - half, mean + half]}


#: the order the summary lists bonuses in: the baselines, then the paper's method and its ablations, then the
#: others; any other registered bonus follows, alphabetically (a presentation order, not a list of bonuses)
_TABLE_ORDER = ("none", "rnd", "part-rnd", "soft-rnd", "feature-rnd", "icm", "oracle-rnd", "fixed-feature-rnd")


def _sort_key(bonus: str) -> tuple[int, str]:
    return (_TABLE_ORDER.index(bonus) if bonus in _TABLE_ORDER else len(_TABLE_ORDER), bonus)


def summarise(
    out_dir: Path | str,
    bonuses: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    total_steps: int | None = None,
) -> dict[str, Any]:
    """Read every run directory under ``out_dir`` (a folder with config.json and metrics.jsonl) and aggregate
    per bonus over seeds. ``bonuses``/``seeds`` keep only those; the budget is ``total_steps``, else the
    comparison's compare.json, else the longest run. Returns a JSON-ready dict (see summary.json)."""
    out = Path(out_dir)
    saved = read_json(out / COMPARE_FILE) or {}
    if total_steps is None:
        total_steps = saved.get("total_steps")
    found = []
    for d in sorted(p for p in out.iterdir() if p.is_dir()) if out.is_dir() else []:
        if not (d / "config.json").is_file():
            continue
        r = _read_run(d, total_steps)
        if r is None or r["bonus"] is None:
            continue
        if (bonuses is not None and r["bonus"] not in bonuses) or (seeds is not None and r["seed"] not in seeds):
            continue
        found.append(r)
    budget = total_steps if total_steps is not None else max((r["steps"] for r in found), default=0)
    order = list(bonuses) if bonuses is not None else sorted({r["bonus"] for r in found}, key=_sort_key)
    games = sorted({r["game"] for r in found if r["game"]})
    per_bonus: dict[str, Any] = {}
    for bonus in order:
        rs = sorted((r for r in found if r["bonus"] == bonus), key=lambda r: r["seed"])
        if not rs:
            continue
        goals = [r["first_goal_step"] for r in rs]
        reached = [g for g in goals if g is not None]
        returns = [r["final_return_mean_100"] for r in rs]
        censored = [budget if g is None else g for g in goals]
        med = float(statistics.median(censored))
        per_bonus[bonus] = {
            "seeds": [r["seed"] for r in rs],
            "n": len(rs),
            "unfinished_seeds": [r["seed"] for r in rs if not r["finished"]],
            "final_cells": mean_ci([r["final_cells"] for r in rs]),
            "first_goal": {
                "per_seed": {str(r["seed"]): g for r, g in zip(rs, goals)},
                "reached": len(reached),
                "fraction_reached": len(reached) / len(rs),
                # never-reached seeds count as the budget here, so the median is a lower bound when it is one of them
                "median_step_never_reached_as_budget": med,
                "median_is_censored": sum(g is None for g in goals) * 2 >= len(rs),
                "mean_of_reached": mean_ci(reached),
            },
            "final_return_mean_100": mean_ci(returns),
        }
        drifts = [r["code_drift"] for r in rs if r["code_drift"]]
        if drifts:
            keys = sorted({key for d in drifts for key in d})
            per_bonus[bonus]["code_drift"] = {key: mean_ci([d.get(key) for d in drifts]) for key in keys}
    game = games[0] if len(games) == 1 else (games or saved.get("game", "?"))
    return {"game": game, "total_steps": budget, "out": str(out), "bonuses": per_bonus, "runs": found}


def write_json(path: Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2) + "\n")


def _fmt(x: float | None, digits: int = 1) -> str:
    return "n/a" if x is None else f"{x:,.{digits}f}"


def summary_markdown(summary: dict[str, Any]) -> str:
    lines = [
        f"# {summary['game']}: {len(summary['bonuses'])} bonuses, budget {summary['total_steps']:,} steps",
        "",
        "| bonus | seeds | final cells mean [95% CI] | goal reached | median first-goal step | final return_mean_100 |",
        "|---|---|---|---|---|---|",
    ]
    for bonus, b in summary["bonuses"].items():
        cell_txt = _mean_ci_text(b["final_cells"], 1)
        g = b["first_goal"]
        med = g["median_step_never_reached_as_budget"]
        med_txt = f">= {med:,.0f}" if g["median_is_censored"] else f"{med:,.0f}"
        ret = b["final_return_mean_100"]
        ret_txt = "n/a" if ret["mean"] is None else f"{ret['mean']:.2f} ({ret['n']}/{b['n']} seeds)"
        seeds = " ".join(map(str, b["seeds"])) + (
            f" (unfinished: {' '.join(map(str, b['unfinished_seeds']))})" if b["unfinished_seeds"] else ""
        )
        lines.append(f"| {bonus} | {seeds} | {cell_txt} | {g['reached']}/{b['n']} | {med_txt} | {ret_txt} |")
    lines += [
        "",
        "- final cells: distinct position cells visited by the end of the budget (`coverage/cells`); mean "
        "over seeds, 95% CI from Student's t.",
        "- goal reached: seeds with an episode of return > 0 within the budget.",
        "- median first-goal step: median over seeds of the `global_step` of the first such episode, "
        "**a seed that never reached the goal counted as the budget** (`>=` when that makes the median "
        "only a lower bound).",
        "- final return_mean_100: mean over the seeds that finished any episode (k/n) of the mean return of "
        "their last 100 episodes.",
        "",
    ]
    drifting = {bonus: b["code_drift"] for bonus, b in summary["bonuses"].items() if b.get("code_drift")}
    if drifting:
        lines += [
            "## How much the IDM's outputs moved per update, during RL",
            "",
            "| bonus | z, 1st half | z, 2nd half | alpha, 1st half | alpha, 2nd half | f, 1st half | f, 2nd half |",
            "|---|---|---|---|---|---|---|",
        ]
        empty = {"mean": None}
        for bonus, d in drifting.items():
            cols = [
                _mean_ci_text(d.get(f"{view}_{half}_half", empty), 3)
                for view in ("z_rel_l1", "alpha", "f")
                for half in ("first", "second")
            ]
            lines.append(f"| {bonus} | {' | '.join(cols)} |")
        lines += [
            "",
            "- Every run with an attention IDM logs, per update, how much z (top-n of m, at the run's n), alpha "
            "and f of the same 256 held-out frames changed over that update's IDM steps (`code/*_change` in "
            "metrics.jsonl). Per run the median over the first and over the second half of its updates; "
            "mean [95% CI] over seeds. summary.json also has the median over all updates.",
            "- All relative L1: for z the flipped cells per 1 of the old code (flips / n; a top-1 cell that "
            "moves is 2), for alpha and f sum |new - old| / sum |old|.",
            "",
        ]
    return "\n".join(lines)


def _mean_ci_text(m: dict[str, Any], digits: int) -> str:
    if m["mean"] is None:
        return "n/a"
    if m["ci95"] is None:
        return f"{m['mean']:.{digits}f} [n=1]"
    return f"{m['mean']:.{digits}f} [{m['ci95'][0]:.{digits}f}, {m['ci95'][1]:.{digits}f}]"
