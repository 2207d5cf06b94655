"""``partaware report``: many run directories -> the paper's Fig. 12, Table II, aggregates across games
(rliable) and the IDM's accuracy over training (Table I-like), as numbers and figures.

This module reads the runs and computes and draws everything: ``OUT/report.json`` (every number, and the
display text of every table cell, so the Markdown and the HTML page say the same), ``OUT/table2.md`` and the
PNG figures. The page ``OUT/index.html`` is rendered from that same dict by :mod:`.report_html`.

What a run contributes (a run directory as :func:`partaware.run.rundir.is_run_dir` accepts it, found anywhere
under RUNS_ROOT, e.g. the trials of a ``partaware sweep`` folder):

* its learning curve: ``return_mean_100`` of each update row of metrics.jsonl (the mean of the last 100
  finished episodes' raw returns, the paper's score, Table II caption) against ``global_step``; a run whose
  metrics lack it has it recomputed from episodes.jsonl (a rolling mean of the last 100 returns, in file order);
* its final score: the last value of that curve (Table II: "the final score throughout training");
* the IDM's training accuracy ``loss/idm_acc`` of its update rows, where it logged one (part-rnd and the
  other IDM bonuses).

Runs are grouped by game (its short name, so any spelling of a game is one game), method and seed. A method is
the agent family and its bonus (config.json's ``agent``, ``ppo`` for a run recorded before that setting): a PPO
run is named by its bonus (``rnd``, ``part-rnd``, ...), a Rainbow run ``rainbow`` (no bonus; its row sits under
the paper's Rainbow+ε-greedy) or ``rainbow+<bonus>``. Each row names the environment protocol its runs ran
under (``protocol``, ``rnd`` for an older run); a method run under two protocols is two rows, never one. A run set
is *mixed* (refused with one line unless ``--allow-mixed``) when its scores are not measured under one
protocol (:data:`.runs.PROTOCOL_FIELDS` differ between runs of one agent family under one protocol, or
:data:`.runs.PER_GAME_FIELDS` within a game),
or when the runs of one game and bonus differ in any other setting that changes what is learned
(everything but :data:`.runs.UNCOMPARED_FIELDS`): their mean over seeds would average two methods. With
``--allow-mixed`` such runs become separate methods labelled by what differs (``part-rnd (code_n=3)``) and
the page lists the differences. Two runs of the same game, method and seed are refused always.

The package, by job: :mod:`.runs` (reading run directories and checking that they can be reported
together), :mod:`.paper` (the paper's published numbers), :mod:`.reference` (the Atari-57 random and human
scores), :mod:`.summaries` (final scores, curves and the IDM's accuracy per game and method),
:mod:`.aggregates` (rliable across games), :mod:`.tables` (Table II and the caveats beside it),
:mod:`.plots` (the figures) and :mod:`.build` (the whole report, written).
"""

from __future__ import annotations

from .aggregates import DEFAULT_REPS, DEFAULT_SEED, aggregates
from .build import DEFAULT_OUT, FIGURES, PAGE, REPORT_JSON, TABLE2_MD, build, default_out
from .paper import (
    PAPER_BUDGET_STEPS,
    PAPER_GAME_ORDER,
    PAPER_PRINTED_CHANGE,
    PAPER_PROTOCOL_OF_ROW,
    PAPER_ROW_OF_BONUS,
    PAPER_SEEDS,
    PAPER_TABLE2,
)
from .reference import ATARI57_REFERENCE, REFERENCE_SOURCE, reference_score
from .runs import (
    PER_GAME_FIELDS,
    PROTOCOL_FIELDS,
    UNCOMPARED_FIELDS,
    Run,
    RunSetError,
    check_run_set,
    find_idm_accuracy_files,
    find_run_dirs,
    group_runs,
    load_run,
    rolling_mean_100,
)
from .summaries import (
    curve_summary,
    format_score,
    format_steps,
    human_normalized,
    idm_summary,
    interpolate_seeds,
    relative_change,
    score_summary,
)
from .tables import caveats, table2, table2_markdown

__all__ = [
    "DEFAULT_OUT",
    "DEFAULT_REPS",
    "DEFAULT_SEED",
    "FIGURES",
    "ATARI57_REFERENCE",
    "PAGE",
    "PAPER_BUDGET_STEPS",
    "PAPER_GAME_ORDER",
    "PAPER_PRINTED_CHANGE",
    "PAPER_PROTOCOL_OF_ROW",
    "PAPER_ROW_OF_BONUS",
    "PAPER_SEEDS",
    "PAPER_TABLE2",
    "PER_GAME_FIELDS",
    "PROTOCOL_FIELDS",
    "REFERENCE_SOURCE",
    "REPORT_JSON",
    "TABLE2_MD",
    "UNCOMPARED_FIELDS",
    "Run",
    "RunSetError",
    "aggregates",
    "build",
    "caveats",
    "check_run_set",
    "curve_summary",
    "default_out",
    "find_idm_accuracy_files",
    "find_run_dirs",
    "format_score",
    "format_steps",
    "group_runs",
    "human_normalized",
    "idm_summary",
    "interpolate_seeds",
    "load_run",
    "reference_score",
    "relative_change",
    "rolling_mean_100",
    "score_summary",
    "table2",
    "table2_markdown",
]
