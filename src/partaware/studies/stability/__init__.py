"""``partaware stability``: is the code z stable where alpha and f drift while the IDM keeps learning?

``partaware novelty`` measures each bonus with the IDM frozen after training. The paper's case for the
binary code is about the other situation (Section IV-B, Fig. 3's caption, Fig. 7d, Fig. 8 and the
Conclusion): during RL the IDM keeps learning, so the features f and the soft map alpha of the same
state keep changing, and a bonus fed with them is unstable; the top-n code z (Eq. 13) changes only where
the ranking of the attention scores changes. This experiment measures that without any RL:

1. collect transitions over the whole space (SpriteMaze, or an ALE game with RAM positions) and hold out
   familiar (agent centre x <= ``split_x``) and novel states as in ``novelty``; together they are the
   fixed *probe set*;
2. the rest is the stream an exploring agent would see: sorted by x, and at training fraction
   u = step / steps the minibatch is drawn uniformly from the states with x <= :func:`frontier` (u) =
   split_x + u * (x_max - split_x): the familiar region at the start, the whole space at the end;
3. one attention IDM per seed, briefly pre-trained on the familiar region (``idm_pretrain_steps``: 400
   quick, 600 full; 0 starts it untrained, as at the very start of RL), so that it already looks at the
   agent where the agent has been, keeps learning during the whole run: per minibatch one
   IDM step (Adam at the trainer's ``idm_lr``) and then, as in Algorithm 1, one step of every variant's
   predictor on the same minibatch, whose extra input (z for n = 1, 3, 5, alpha or f) is recomputed by
   the IDM as it is now; the running input statistics fold every minibatch in before its step;
4. at ``evals`` + 1 evaluation points (the start and every steps / evals minibatches), on the probe set:
   the input drift since the last evaluation (z: the share of cells that flip, and flips / ones; alpha,
   f: relative L1 change; and, for every variant, the change of its input as its RND nets see it,
   whitened by its running statistics), the same per IDM step on a subset of the probe (averaged between
   evaluations), each state's bonus and so its relative change since the last evaluation (median over
   states) and, at the end, the Spearman rank correlation of every evaluation's bonus with the final
   one; and the novelty ROC-AUC twice: held-out familiar vs novel (the fixed split, as in ``novelty``;
   it falls as the stream reaches the novel side) and not-yet-streamed vs streamed (x beyond / within
   the current frontier: what an exploring agent's bonus has to tell apart).

Controls: ``rnd`` (no extra input, no drift) and ``oracle`` (the agent's true cell, which does not drift),
so the change of their bonus is what predictor learning and the statistics alone cause.

The package: :mod:`.setup` (the rows, the sizes, the parameters), :mod:`.measures` (the drift and
stability measures), :mod:`.seed` (one seed of the drifting setting), :mod:`.run` (the experiment over
its seeds), :mod:`.summary` (the reduction over seeds and the Markdown table) and :mod:`.plot`.
"""

from __future__ import annotations

from .measures import bonus_change, frontier, idm_views, input_drift, rank_correlation
from .run import run_stability
from .seed import run_seed
from .setup import CODE_NS, FULL, QUICK, VARIANTS, Settings, StabilityParams, drift_key
from .summary import markdown_table, summarise, summarise_curves

__all__ = [
    "CODE_NS",
    "FULL",
    "QUICK",
    "VARIANTS",
    "Settings",
    "StabilityParams",
    "bonus_change",
    "drift_key",
    "frontier",
    "idm_views",
    "input_drift",
    "markdown_table",
    "rank_correlation",
    "run_seed",
    "run_stability",
    "summarise",
    "summarise_curves",
]
