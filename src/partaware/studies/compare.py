"""``partaware compare``: a budgeted multi-seed comparison of exploration bonuses.

Every (bonus, seed) pair is one ordinary ``partaware train`` run in ``OUT/<bonus>-s<seed>``, a trial of the
sweep engine (:mod:`.sweep`: child processes on Ray). A run that reached the budget is skipped, one that
exists but did not finish is continued with ``train --resume`` (so is a failed one, when it is retried), so a
comparison that was killed is finished by running the same command again.
The analysis (:func:`summarise`) reads nothing but the run directories:

* coverage: ``coverage/cells`` of metrics.jsonl (distinct position cells visited so far) vs ``global_step``,
* first-goal time: the ``global_step`` of the first episode in episodes.jsonl with return > 0
  (``None`` when no episode scored within the budget),
* the final ``return_mean_100``,

aggregated per bonus over seeds (mean and a Student-t 95% confidence interval) into ``OUT/summary.json``,
``OUT/summary.md`` and the figure ``OUT/compare.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .. import stats
from ..config import ATTENTION_CELLS, BONUS_CHOICES, TrainConfig, resolve, validate
from ..errors import ConfigError
from ..fileio import save_figure_atomic, write_text_atomic
from ..metrics import read_jsonl
from . import sweep

DEFAULT_BONUSES = ("none", "rnd", "part-rnd")
DEFAULT_SEEDS = (1, 2, 3)
DEFAULT_NUM_ENVS = 16
#: Calibrated so the default comparison (SpriteMaze, 3 bonuses x 3 seeds, 16 envs, --jobs 1, one torch thread per
#: run) takes 20-30 minutes on a 2-core CPU: 10 rollouts of 16 x 128 steps per run. Measured on such a machine:
#: none ~360, rnd ~270, part-rnd ~120 agent steps/s when it is otherwise idle (~330, ~145, ~90 while it was busy
#: with other work), plus ~2 min per part-rnd run for the random-agent observation statistics (its IDM codes
#: 50 x 128 x 16 = 102,400 RGB frames) and a few seconds start-up per run: ~22 min idle, ~29 min busy.
DEFAULT_TOTAL_STEPS = 20_480
COMPARE_FILE = "compare.json"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
FIGURE = "compare.png"
#: the IDM outputs whose per-update change an IDM bonus logs (``code/<view>_change``)
DRIFT_VIEWS = ("z", "alpha", "f")
LOG_DIR = sweep.LOG_DIR
#: flags of ``train`` that the comparison sets itself (per run) and so may not come in through --train-arg
_OWN_FLAGS = {
    "game": "--game",
    "bonus": "--bonus",
    "seed": "--seeds",
    "num_envs": "--num-envs",
    "total_steps": "--total-steps",
    "run_dir": "--out",
}


def run(args: argparse.Namespace) -> int:
    """Execute ``partaware compare``. ``args`` holds the CLI's options, with ``train_given`` the train fields
    that --train-arg set. Bad input raises :class:`ConfigError`, one line, before anything is created. The runs
    go through the sweep engine (:mod:`.sweep`, on Ray), which skips finished runs, resumes unfinished ones and
    retries a failed one from its last checkpoint."""
    if args.plot_only:
        return _plot_only(args)
    plan = _plan(args)
    sweep.require_ray()
    address = sweep.check_address(args.address)
    out: Path = plan["out"]
    out.mkdir(parents=True, exist_ok=True)
    _write_json(
        out / COMPARE_FILE, {k: plan[k] for k in ("game", "bonuses", "seeds", "total_steps", "num_envs", "train_args")}
    )
    failed = sweep.execute(
        plan["trials"],
        out,
        address=address,
        max_retries=args.max_retries,
        max_concurrent=plan["jobs"],
        record={"command": sys.argv, "compare": True},
        stream=None if plan["progress"] else open(os.devnull, "w"),
    )
    summary = summarise(out, bonuses=plan["bonuses"], seeds=plan["seeds"], total_steps=plan["total_steps"])
    _report(summary, out)
    if failed:
        print(
            f"partaware: error: {len(failed)} of {len(plan['trials'])} runs failed: {', '.join(failed)} "
            f"(logs in {out / LOG_DIR}); run the same command again to retry them",
            file=sys.stderr,
        )
        return 1
    return 0


def _plot_only(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else Path("runs") / f"compare-{_short(args.game or 'SpriteMaze')}"
    if not out.is_dir():
        raise ConfigError(f"--plot-only: {out} is not a directory; pass the comparison's --out")
    saved = _read_json(out / COMPARE_FILE) or {}
    summary = summarise(
        out,
        bonuses=args.bonus or saved.get("bonuses"),
        seeds=args.seeds or saved.get("seeds"),
        total_steps=args.total_steps or saved.get("total_steps"),
    )
    if not summary["runs"]:
        raise ConfigError(f"--plot-only: no run directories with metrics in {out}")
    _report(summary, out)
    return 0


def _short(game: str) -> str:
    return game.removeprefix("ALE/").split("-")[0]


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _check_train_args(given: dict[str, Any]) -> dict[str, Any]:
    """The train flags of --train-arg (parsed by the CLI's own ``train`` parser): refuse those compare
    sets itself for each run."""
    own = [f"{_flag(k)} (use compare's {v})" for k, v in _OWN_FLAGS.items() if k in given]
    if own:
        raise ConfigError(f"--train-arg: compare sets these itself: {', '.join(own)}")
    given = dict(given)
    given.pop("progress", None)  # children never draw bars: their output is not streamed
    return given


def _plan(args: argparse.Namespace) -> dict[str, Any]:
    """Check everything and decide, per run, skip / resume / start. Nothing is created here."""
    from ..games import check_game

    game = args.game or "SpriteMaze"
    bonuses = list(args.bonus or DEFAULT_BONUSES)
    seeds = list(args.seeds or DEFAULT_SEEDS)
    total = DEFAULT_TOTAL_STEPS if args.total_steps is None else args.total_steps
    for b in bonuses:
        if b not in BONUS_CHOICES:
            raise ConfigError(f"unknown bonus {b!r}; choose from {', '.join(BONUS_CHOICES)}")
    for name, values in (("--bonus", bonuses), ("--seeds", seeds)):
        dups = sorted({v for v in values if values.count(v) > 1}, key=str)
        if dups:
            raise ConfigError(f"{name} lists {', '.join(map(str, dups))} more than once")
    if args.num_envs < 1:
        raise ConfigError(f"--num-envs must be >= 1, got {args.num_envs}")
    if args.jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {args.jobs}")
    check_game(game)
    tokens, given = list(args.train_tokens), _check_train_args(args.train_given)
    if "reset_after_obs_init" not in given:
        # Fair coverage: without this the learner of rnd/part-rnd would continue the random agent's
        # episodes (spread over the maze) while `none`, which has no random phase, starts at the start.
        given["reset_after_obs_init"] = True
        tokens = [*tokens, "--reset-after-obs-init"]
    given.setdefault("torch_threads", 1)  # several runs share the machine's cores
    base = resolve(
        TrainConfig(game=game, num_envs=args.num_envs, total_steps=max(total, 1), **{**given, "progress": False})
    )
    if total < base.batch_size:
        raise ConfigError(
            f"--total-steps {total} is less than one rollout (num_envs x num_steps = "
            f"{base.num_envs} x {base.num_steps} = {base.batch_size})"
        )
    out = Path(args.out) if args.out else Path("runs") / f"compare-{_short(game)}"
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} exists and is not a directory")

    trials = []
    for bonus in bonuses:
        for seed in seeds:
            name = f"{bonus}-s{seed}"
            # absolute: the children run in the Ray worker's directory, not ours
            cfg = dataclasses.replace(base, bonus=bonus, seed=seed, run_dir=str(out.absolute() / name))
            validate(cfg)
            trials.append(sweep.Trial(name, cfg, {}, state=sweep.run_state(out / name, cfg, "this comparison")))
    return {
        "out": out,
        "game": game,
        "bonuses": bonuses,
        "seeds": seeds,
        "total_steps": total,
        "num_envs": args.num_envs,
        "train_args": tokens,
        "jobs": args.jobs,
        "trials": trials,
        "progress": getattr(args, "progress", True),
    }


# ---------------------------------------------------------------------------------------------
# reading run directories
def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _read_run(run_dir: Path, budget: int | None) -> dict[str, Any] | None:
    """One run's curves and scalars, cut at the budget (through the first update at or past it)."""
    cfg = _read_json(run_dir / "config.json") or {}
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
    # (part_rnd._IDMBonus.diagnostics), per output: the median over the run's updates, and over each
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
        "bonus": cfg.get("bonus"),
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


def _sort_key(bonus: str) -> tuple[int, str]:
    return (BONUS_CHOICES.index(bonus) if bonus in BONUS_CHOICES else len(BONUS_CHOICES), bonus)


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
    saved = _read_json(out / COMPARE_FILE) or {}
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


# ---------------------------------------------------------------------------------------------
# writing
def _write_json(path: Path, data: Any) -> None:
    from ..checkpoint import write_text_atomic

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


def plot(summary: dict[str, Any], path: Path | str) -> Path:
    """Coverage vs steps (mean and 95% CI band per bonus) and the fraction of seeds that reached the goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    budget = summary["total_steps"]
    fig, (ax_c, ax_g) = plt.subplots(1, 2, figsize=(12, 4.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    any_cover = False
    for i, (bonus, b) in enumerate(summary["bonuses"].items()):
        color = colors[i % len(colors)]
        rs = [r for r in summary["runs"] if r["bonus"] == bonus]
        curves = [r["coverage"] for r in rs if r["coverage"]]
        if curves:
            any_cover = True
            # the common grid: every step any seed logged; a seed counts only inside its own logged range
            grid = np.unique(np.concatenate([c["global_step"] for c in curves]))
            ys = np.full((len(curves), len(grid)), np.nan)
            for k, c in enumerate(curves):
                x, y = np.asarray(c["global_step"], float), np.asarray(c["cells"], float)
                inside = (grid >= x[0]) & (grid <= x[-1])
                ys[k, inside] = np.interp(grid[inside], x, y)
            stats = [mean_ci(col[~np.isnan(col)]) for col in ys.T]  # every grid step is some seed's
            mean = np.array([st["mean"] for st in stats])
            lo = np.array([st["ci95"][0] if st["ci95"] else st["mean"] for st in stats])
            hi = np.array([st["ci95"][1] if st["ci95"] else st["mean"] for st in stats])
            ax_c.plot(grid, mean, color=color, label=f"{bonus} (n={len(curves)})")
            if len(curves) > 1:
                ax_c.fill_between(grid, lo, hi, color=color, alpha=0.2, linewidth=0)
        goals = sorted(g for g in b["first_goal"]["per_seed"].values() if g is not None)
        xs = [0, *goals, budget]
        ys_frac = [0, *[(k + 1) / b["n"] for k in range(len(goals))], len(goals) / b["n"]]
        ax_g.step(xs, ys_frac, where="post", color=color, label=f"{bonus} ({len(goals)}/{b['n']})")
        if goals:
            ax_g.plot(goals, ys_frac[1:-1], "o", color=color, markersize=4)
    if not any_cover:
        ax_c.text(
            0.5,
            0.5,
            "no coverage/cells in these runs\n(the env reports no position)",
            ha="center",
            va="center",
            transform=ax_c.transAxes,
        )
    ax_c.set(
        xlabel="environment steps (agent steps, all envs)",
        ylabel="distinct position cells visited",
        title="coverage: mean and 95% CI over seeds",
    )
    ax_g.set(
        xlabel="environment steps (agent steps, all envs)",
        ylabel="fraction of seeds that reached the goal",
        title="first episode with return > 0",
        ylim=(-0.03, 1.03),
        xlim=(0, budget or None),
    )
    for ax in (ax_c, ax_g):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"{summary['game']}: budget {budget:,} steps per run")
    fig.tight_layout()
    path = Path(path)
    save_figure_atomic(fig, path)
    plt.close(fig)
    return path


def _report(summary: dict[str, Any], out: Path) -> None:
    _write_json(out / SUMMARY_JSON, summary)
    md = summary_markdown(summary)
    write_text_atomic(out / SUMMARY_MD, md)
    plot(summary, out / FIGURE)
    print(md)
    print(f"wrote {out / SUMMARY_JSON}, {out / SUMMARY_MD}, {out / FIGURE}")
