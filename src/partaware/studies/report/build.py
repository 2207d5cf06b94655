"""The whole report: every run under RUNS_ROOT read, every number computed, report.json, table2.md and the
figures written (the page is :mod:`partaware.studies.report_html`'s)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TextIO

from ...fileio import write_text_atomic
from ...run.rundir import is_run_dir
from .aggregates import DEFAULT_REPS, DEFAULT_SEED, aggregates
from .paper import PAPER_BUDGET_STEPS
from .plots import plot_aggregates, plot_curves, plot_profiles, report_colors
from .runs import (
    Run,
    RunSetError,
    RunsRead,
    check_run_set,
    find_idm_accuracy_files,
    find_run_dirs,
    group_runs,
    read_runs,
    rel_path,
)
from .summaries import curve_summary, env_protocol, idm_summary
from .tables import caveats, table2, table2_markdown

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
    out = _check_paths(root, out)
    read = _read_runs(root, out, progress)
    runs, skipped = read.runs, read.unfinished
    mixed = check_run_set(runs, root, allow_mixed)
    warnings = read.messages  # runs left out for damaged logs, logs cut, runs without an episode yet
    _warn(warn, warnings)  # only once there is a report to make (otherwise the error says it, in one line)
    groups = group_runs(runs)

    _progress(progress, f"{len(groups)} (game, method) groups; curves and Table II")
    report: dict[str, Any] = {
        "runs_root": str(root),
        "out": str(out),
        "command": command,
        "paper_budget_steps": PAPER_BUDGET_STEPS,
        "runs": [_run_row(r, root) for rs in groups.values() for r in rs],
        "skipped": skipped,
        "left_out": read.left_out,
        "cut": read.cut,
        "warnings": warnings,
        "mixed": mixed,
        "curves": [
            {"game": g, "method": m, "seeds": len(rs), "curve": curve_summary(rs)} for (g, m), rs in groups.items()
        ],
        "band": "min-max over seeds (where two or more seeds reached the step)",
        "table2": table2(groups),
    }
    report["caveats"] = caveats(groups, mixed, skipped, read.left_out, read.cut)

    _progress(progress, f"aggregates across games (rliable, {reps:,} bootstrap reps, seed {seed})")
    report["aggregates"] = aggregates(groups, reps=reps, seed=seed)

    _progress(progress, "IDM accuracy")
    report["idm_training"] = _idm_training(groups)
    files, file_warnings = find_idm_accuracy_files(root, out, runs)
    _warn(warn, file_warnings)
    report["warnings"] += file_warnings
    report["idm_files"] = files

    _progress(progress, f"figures and files in {out}")
    out.mkdir(parents=True, exist_ok=True)
    report["figures"] = _figures(report, out)
    report["files"] = {"json": REPORT_JSON, "table2": TABLE2_MD, "page": PAGE}
    write_text_atomic(out / REPORT_JSON, json.dumps(report, indent=1, allow_nan=False) + "\n")
    write_text_atomic(out / TABLE2_MD, table2_markdown(report))
    return report


def _warn(stream: TextIO | None, messages: list[str]) -> None:
    if stream is not None:
        for msg in messages:
            print(f"partaware: warning: {msg}", file=stream)


def _check_paths(root: Path, out: Path | str | None) -> Path:
    """The report's folder (``out``, or :func:`default_out`), once RUNS_ROOT and it are usable."""
    if not root.exists():
        raise RunSetError(f"RUNS_ROOT {root}: no such directory")
    if not root.is_dir():
        raise RunSetError(f"RUNS_ROOT {root} is not a directory; pass the folder that holds the run directories")
    out = Path(out) if out is not None else default_out(root)
    if out.exists() and not out.is_dir():
        raise RunSetError(f"--out {out} exists and is not a directory")
    return out


def _read_runs(root: Path, out: Path, progress: TextIO | None) -> RunsRead:
    """Every run directory under ``root`` read (:func:`.runs.read_runs`: what it left out or cut, and why)."""
    dirs = find_run_dirs(root, skip=out)
    if not dirs:
        raise RunSetError(
            f"RUNS_ROOT {root} holds no run directory (a folder with a config.json of `partaware train`), at any depth"
        )
    _progress(progress, f"reading {len(dirs)} run director{'y' if len(dirs) == 1 else 'ies'} under {root}")
    return read_runs(dirs, root)


def _run_row(r: Run, root: Path) -> dict[str, Any]:
    return {
        "dir": rel_path(r.path, root),
        "game": r.game,
        "method": r.method,
        "agent": r.agent,
        "bonus": r.bonus,
        "seed": r.seed,
        "total_steps": r.cfg.total_steps,
        "last_step": r.last_step,
        "finished": r.finished,
        "final_score": r.final_score,
        "curve_source": r.source,
        "num_envs": r.cfg.num_envs,
        "num_steps": r.cfg.num_steps,
        "protocol": env_protocol(r),
    }


def _idm_training(groups: dict[tuple[str, str], list[Run]]) -> list[dict[str, Any]]:
    idm = []
    for (g, m), rs in groups.items():
        s = idm_summary(rs)
        if s is not None:
            idm.append({"game": g, "method": m, "seeds": s["seeds"], "curve": s, "at": s["at"]})
    return idm


def _figures(report: dict[str, Any], out: Path) -> dict[str, str | None]:
    """Draw the figures into ``out``; their file names (None for one there was nothing to draw for)."""
    colors = report_colors(report)  # one colour per method across every figure
    drawn = {
        "curves": plot_curves(
            report,
            "curves",
            out / FIGURES["curves"],
            "mean return of the last 100 episodes",
            "Fig. 12, these runs: mean over seeds, band = min-max over seeds",
        ),
        "aggregates": plot_aggregates(report["aggregates"], out / FIGURES["aggregates"], colors),
        "profiles": plot_profiles(report["aggregates"], out / FIGURES["profiles"], colors),
        "idm_accuracy": plot_curves(
            report,
            "idm_training",
            out / FIGURES["idm_accuracy"],
            "IDM training accuracy (loss/idm_acc)",
            "IDM training accuracy (own batches): mean over seeds, band = min-max",
        ),
    }
    return {key: FIGURES[key] if path else None for key, path in drawn.items()}
