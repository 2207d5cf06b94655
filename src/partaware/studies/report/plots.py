"""The report's figures: Fig. 12's learning curves (and the IDM's accuracy over training, drawn the same
way), rliable's interval estimates and performance profiles."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ...fileio import save_figure_atomic
from .runs import game_key, method_key


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    save_figure_atomic(fig, path)
    _plt().close(fig)
    return path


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
    games = sorted({e["game"] for e in entries}, key=game_key)
    if not games:
        return None
    colors = _colors(sorted({e["method"] for e in entries}, key=method_key))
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
    return _save(fig, path)


def plot_aggregates(agg: dict[str, Any], path: Path) -> Path | None:
    """rliable's interval-estimate plot of IQM and optimality gap (human-normalised)."""
    if not agg.get("available"):
        return None
    _plt()
    from rliable import plot_utils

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
    return _save(fig, path)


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
    return _save(fig, path)
