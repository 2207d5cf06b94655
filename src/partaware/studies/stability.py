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
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..bonus.attention import AttentionIDM, code_change_fraction, soft_code, top_n_code
from ..bonus.registry import make_bonus
from ..config import TrainConfig
from ..fileio import save_figure_atomic, write_text_atomic
from ..nets.layers import use_channels_last
from ..nets.precision import use_precision
from ..stats import mean_ci, roc_auc
from ..transitions import (
    GRID,
    MAZE_SPLIT_X,
    Split,
    Transitions,
    code_cell,
    collect_atari,
    collect_maze,
    oracle_code,
    split_by_position,
    study_config,
)

#: the code sizes whose z the IDM views hold (the part-rnd rows)
CODE_NS = (1, 3, 5)
#: IDM inputs per no-grad pass when computing the views (as part_rnd's IDM_CHUNK on a CPU)
_CHUNK = {"gray84": 256, "rgb160": 64}
#: at least this many probe states on each side of the frontier for its AUC
_MIN_SIDE = 10
#: states of the first region whose frames and codes initialise the input statistics (the trainer's
#: random-agent phase)
_STATS_INIT = 2048


# ------------------------------------------------------------------------------------- variants
@dataclass(frozen=True)
class Variant:
    name: str  # row label
    bonus: str  # registry name of the bonus whose nets and fusion are used
    code_n: int = 1
    #: the extra input: "z" (top-n code), "alpha", "f", "oracle" (true cell) or None (plain RND)
    view: str | None = None

    @property
    def drift_key(self) -> str | None:
        """The key of :func:`input_drift` that measures this variant's input (None: no input, or one the
        IDM does not make)."""
        if self.view == "z":
            return f"z{self.code_n}_rel"
        return {"alpha": "alpha_rel", "f": "f_rel"}.get(self.view or "")


VARIANTS = (
    Variant("rnd", "rnd"),
    Variant("part-rnd n=1", "part-rnd", 1, "z"),
    Variant("part-rnd n=3", "part-rnd", 3, "z"),
    Variant("part-rnd n=5", "part-rnd", 5, "z"),
    Variant("soft-rnd", "soft-rnd", view="alpha"),
    Variant("feature-rnd", "feature-rnd", view="f"),
    Variant("oracle", "part-rnd", 1, "oracle"),
)


@dataclass
class Settings:
    """One experiment's sizes. ``QUICK`` is the <5 minute setting, ``FULL`` the documented one."""

    transitions: int
    held_out: int  # per side: familiar and novel probe states
    steps: int  # minibatches: one IDM step, then one step of every predictor
    idm_batch: int
    predictor_batch: int
    evals: int  # evaluation points after the start
    step_probe: int  # probe states whose inputs are compared after every IDM step
    idm_pretrain_steps: int  # IDM steps on the familiar region before the run (0: untrained at the start)
    seeds: tuple[int, ...]


QUICK = Settings(
    transitions=4_000,
    held_out=300,
    steps=120,
    idm_batch=32,
    predictor_batch=32,
    evals=5,
    step_probe=64,
    idm_pretrain_steps=400,
    seeds=(1, 2, 3),
)
FULL = Settings(
    transitions=16_000,
    held_out=1_000,
    steps=2_000,
    idm_batch=64,
    predictor_batch=64,
    evals=10,
    step_probe=128,
    idm_pretrain_steps=600,
    seeds=(1, 2, 3),
)


# ---------------------------------------------------------------------------------- measurements
def frontier(u: float, split_x: float, x_max: float) -> float:
    """The widening schedule: the stream at training fraction u in [0, 1] holds the states whose agent
    centre x is <= this, from the familiar region (u = 0) linearly to the whole space (u = 1)."""
    u = min(max(float(u), 0.0), 1.0)
    return split_x + u * max(x_max - split_x, 0.0)


@torch.no_grad()
def idm_views(idm: AttentionIDM, idm_frames: torch.Tensor, code_ns: tuple[int, ...] = CODE_NS) -> dict[str, Any]:
    """What the IDM, as it is now, gives each variant for states whose IDM view is ``idm_frames``: z for
    each n (B, 1, 7, 7) (Eq. 13), alpha (B, 1, 7, 7) (Eq. 11) and f (B, C, 7, 7) (Eq. 8), exactly as
    ``part_rnd``'s ``make_code`` computes them but from one encoder pass, and the argmax cell of m."""
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in [f"z{n}" for n in code_ns] + ["alpha", "f", "cell"]}
    for chunk in idm_frames.split(_CHUNK[idm.input_kind]):
        f = idm.encode(chunk)
        m = idm.attention_logits(f)
        for n in code_ns:
            parts[f"z{n}"].append(top_n_code(m, n).unsqueeze(1))
        parts["alpha"].append(soft_code(m).unsqueeze(1))
        parts["f"].append(f)
        parts["cell"].append(m.flatten(1).argmax(1))
    return {k: torch.cat(v) for k, v in parts.items()}


def input_drift(before: dict[str, torch.Tensor], after: dict[str, torch.Tensor]) -> dict[str, float]:
    """How much the IDM's outputs for the same states changed: per code size the share of z's cells that
    flipped (``z{n}_flip``, the trainer's ``code/z_change``) and the flips per one of the old code
    (``z{n}_rel``, the relative L1 change, comparable with alpha's and f's); alpha's and f's relative
    L1 change, sum |new - old| / sum |old| (alpha sums to 1 per state: 2 means disjoint maps)."""
    out: dict[str, float] = {}
    for key in before:
        if not key.startswith("z"):
            continue
        out[f"{key}_flip"] = code_change_fraction(before[key], after[key])
        out[f"{key}_rel"] = float((before[key] != after[key]).sum() / before[key].sum().clamp_min(1.0))
    for key in ("alpha", "f"):
        out[f"{key}_rel"] = float((after[key] - before[key]).abs().sum() / before[key].abs().sum().clamp_min(1e-12))
    return out


def bonus_change(before: np.ndarray, after: np.ndarray) -> float:
    """Median over states of the relative change of the bonus, |b_new - b_old| / b_old."""
    return float(np.median(np.abs(after - before) / np.maximum(before, 1e-12)))


def rank_correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation of two bonuses over the same states (1: the same order)."""
    from scipy.stats import spearmanr

    if np.array_equal(a, b):
        return 1.0  # also for a constant bonus, where spearmanr has no answer
    return float(spearmanr(a, b).statistic)


def _extra(variant: Variant, views: dict[str, torch.Tensor], data: Transitions) -> torch.Tensor | None:
    if variant.view is None:
        return None
    if variant.view == "oracle":
        return oracle_code(data.position)
    return views[f"z{variant.code_n}" if variant.view == "z" else variant.view]


# ---------------------------------------------------------------------------------------- one seed
def run_seed(
    split: Split,
    num_actions: int,
    cfg: TrainConfig,
    settings: Settings,
    seed: int,
    variants: tuple[Variant, ...] = VARIANTS,
    freeze_idm: bool = False,
    freeze_predictors: bool = False,
    on_step: Callable[[], None] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One seed of the drifting setting on ``split`` (``transitions.split_by_position``: its held-out
    familiar and novel states are the probe, all its other states the stream). Returns the seed's record
    (stream, IDM, per-evaluation drift) and one record per variant (per-evaluation bonus change, rank
    correlation with the final bonus, AUCs).

    ``freeze_idm`` keeps the IDM as it starts (pre-trained or not): the drift is then exactly zero.
    ``freeze_predictors`` trains no predictor and keeps the input statistics as initialised: a variant
    whose input does not drift then has exactly the same bonus at every evaluation (both are controls
    that the measurements can be checked against)."""
    code_ns = tuple(sorted({v.code_n for v in variants if v.view == "z"} | set(CODE_NS)))
    if len(split.novel_rest) == 0:
        raise ValueError("no novel states left for the stream after holding out the probe: collect more transitions")
    pool = Transitions.cat([split.train, split.novel_rest])
    pool = pool[torch.argsort(pool.position[:, 1], stable=True)]
    xs = pool.position[:, 1].contiguous()
    x_max = float(xs.max())
    probe = Transitions.cat([split.familiar, split.novel])
    is_novel = np.r_[np.zeros(len(split.familiar), bool), np.ones(len(split.novel), bool)]
    probe_x = probe.position[:, 1].numpy()
    gen = torch.Generator().manual_seed(seed + 7)
    step_probe = probe[torch.randperm(len(probe), generator=gen)[: settings.step_probe]]

    def region(u: float) -> int:  # the stream's states are pool[:region(u)]
        return int(torch.searchsorted(xs, torch.tensor(frontier(u, split.split_x, x_max)), right=True))

    torch.manual_seed(seed)
    idm = use_channels_last(use_precision(AttentionIDM(num_actions, cfg.idm_input), cfg.precision), cfg.channels_last)
    idm_opt = torch.optim.Adam(idm.parameters(), lr=cfg.idm_lr)
    idm_log: list[tuple[float, float]] = []

    def idm_step(batch: Transitions) -> None:
        idm.train()
        loss, acc = idm.loss(batch.idm_prev, batch.idm_next, batch.actions)
        idm_opt.zero_grad(set_to_none=True)
        loss.backward()
        idm_opt.step()
        idm.eval()
        idm_log.append((loss.item(), acc.item()))

    first = region(0.0)
    for _ in range(settings.idm_pretrain_steps):
        idm_step(pool[torch.randint(first, (settings.idm_batch,), generator=gen)])
    idm.eval()
    pretrain_log, idm_log = idm_log, []

    bonuses: dict[str, Any] = {}
    init = pool[torch.randperm(first, generator=gen)[:_STATS_INIT]]
    init_views = idm_views(idm, init.idm_next, code_ns)
    for variant in variants:
        torch.manual_seed(seed)
        vcfg = dataclasses.replace(cfg, bonus=variant.bonus, code_n=variant.code_n)
        bonus = make_bonus(vcfg, num_actions, torch.device("cpu"))
        bonus.observe_frames(init.frames, _extra(variant, init_views, init))  # the random-agent phase's statistics
        bonuses[variant.name] = bonus
    del init, init_views

    scores: dict[str, list[np.ndarray]] = {v.name: [] for v in variants}
    evals: list[dict[str, Any]] = []
    losses: dict[str, list[float]] = {v.name: [] for v in variants}
    step_drift: list[dict[str, float]] = []
    last_views: dict[str, torch.Tensor] = {}

    def evaluate(step: int) -> None:
        nonlocal last_views, idm_log, step_drift
        u = step / settings.steps
        views = idm_views(idm, probe.idm_next, code_ns)
        edge = frontier(u, split.split_x, x_max)
        seen = probe_x <= edge
        hits = _near(views["cell"], code_cell(probe.position))
        record: dict[str, Any] = {
            "step": step,
            "u": u,
            "frontier": edge,
            "stream_states": region(u),
            "idm_loss": float(np.mean([a for a, _ in idm_log])) if idm_log else None,
            "idm_acc": float(np.mean([b for _, b in idm_log])) if idm_log else None,
            "attention_hit_familiar": float(hits[~is_novel].mean()),
            "attention_hit_novel": float(hits[is_novel].mean()),
            "drift": input_drift(last_views, views) if last_views else None,
            "drift_per_step": _mean_dicts(step_drift) if step_drift else None,
            "variants": {},
        }
        for variant in variants:
            b = bonuses[variant.name].score_frames(
                probe.frames, _extra(variant, views, probe), prev_frames=probe.prev_frames, actions=probe.actions
            )
            b = b.cpu().numpy().astype(np.float64)
            prev = scores[variant.name][-1] if scores[variant.name] else None
            scores[variant.name].append(b)
            whitened = None
            if variant.view in ("z", "alpha", "f") and last_views:
                norm = bonuses[variant.name].code_norm.normalize  # the statistics as they are now, for both
                old, new = _extra(variant, last_views, probe), _extra(variant, views, probe)
                whitened = float((norm(new) - norm(old)).abs().mean())
            elif variant.view == "oracle" and last_views:
                whitened = 0.0
            both_sides = min(seen.sum(), (~seen).sum()) >= _MIN_SIDE
            record["variants"][variant.name] = {
                "auc": roc_auc(b[is_novel], b[~is_novel]),
                "auc_frontier": roc_auc(b[~seen], b[seen]) if both_sides else float("nan"),
                "bonus_change": None if prev is None else bonus_change(prev, b),
                "drift_whitened": whitened,
                "bonus_mean": float(b.mean()),
                "loss": float(np.mean(losses[variant.name])) if losses[variant.name] else None,
            }
            losses[variant.name] = []
        evals.append(record)
        last_views, idm_log, step_drift = views, [], []

    eval_at = {round(k * settings.steps / settings.evals) for k in range(1, settings.evals + 1)}
    started = time.perf_counter()
    evaluate(0)
    probe_views = idm_views(idm, step_probe.idm_next, code_ns)
    width = max(settings.idm_batch, settings.predictor_batch)
    for step in range(1, settings.steps + 1):
        batch = pool[torch.randint(region(step / settings.steps), (width,), generator=gen)]
        if not freeze_idm:
            idm_step(batch[torch.arange(settings.idm_batch)])
            now = idm_views(idm, step_probe.idm_next, code_ns)
            step_drift.append(input_drift(probe_views, now))
            probe_views = now
        else:
            step_drift.append(input_drift(probe_views, probe_views))
        if not freeze_predictors:
            mini = batch[torch.arange(settings.predictor_batch)]
            views = idm_views(idm, mini.idm_next, code_ns)  # the IDM as it is now (after its step)
            for variant in variants:
                bonus, extra = bonuses[variant.name], _extra(variant, views, mini)
                bonus.observe_frames(mini.frames, extra)
                out = bonus.train_frames(mini.frames, extra, prev_frames=mini.prev_frames, actions=mini.actions)
                losses[variant.name].append(out["loss"])
        if step in eval_at:
            evaluate(step)
        if on_step is not None:
            on_step()
    seconds = time.perf_counter() - started

    rows = []
    for variant in variants:
        final = scores[variant.name][-1]
        curve = []
        for k, record in enumerate(evals):
            entry = {"step": record["step"], **record["variants"][variant.name]}
            entry["rank_corr"] = rank_correlation(scores[variant.name][k], final)
            key = variant.drift_key
            entry["drift"] = _drift_of(variant, key, record["drift"])
            entry["drift_per_step"] = _drift_of(variant, key, record["drift_per_step"])
            curve.append(entry)
        rows.append({"variant": variant.name, "seed": seed, "curve": curve})
    for record in evals:
        del record["variants"]
    info = {
        "seed": seed,
        "split_x": split.split_x,
        "x_max": x_max,
        "stream": len(pool),
        "stream_start": first,
        "familiar": len(split.familiar),
        "novel": len(split.novel),
        "idm_pretrain": {"loss": pretrain_log[-1][0], "acc": pretrain_log[-1][1]} if pretrain_log else None,
        "evals": evals,
        "loop_seconds": seconds,
    }
    return info, rows


def _near(cell: torch.Tensor, true: torch.Tensor) -> np.ndarray:
    """Whether the attention's argmax cell is within one cell of the agent's true cell (novelty's
    ``attention_hits``, per state)."""
    return (((cell // GRID - true // GRID).abs() <= 1) & ((cell % GRID - true % GRID).abs() <= 1)).numpy()


def _mean_dicts(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def _drift_of(variant: Variant, key: str | None, drift: dict[str, float] | None) -> float | None:
    if drift is None or variant.view is None:
        return None
    if variant.view == "oracle":
        return 0.0  # the true cell does not depend on the IDM
    return drift[key]


# ---------------------------------------------------------------------------------------- runner
def run_stability(
    source: str,
    game: str,
    settings: Settings,
    out: Path,
    idm_input: str = "gray84",
    split_x: float | None = None,
    variants: tuple[Variant, ...] = VARIANTS,
    bonus_lr: float | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
    precision: str = "fp32",
    freeze_idm: bool = False,
    freeze_predictors: bool = False,
) -> dict[str, Any]:
    """The whole experiment over ``settings.seeds``; writes stability.json, stability.md and stability.png.
    The IDM and every variant's nets run in ``precision`` (fp32, bf16 or auto, as ``train --precision``)."""
    if settings.evals < 2 or settings.evals > settings.steps:
        raise ValueError(f"evals must be between 2 and the {settings.steps} steps, got {settings.evals}")
    out.mkdir(parents=True, exist_ok=True)
    cfg = study_config(source, game, idm_input, precision, bonus_lr)
    if source == "maze" and split_x is None:
        split_x = MAZE_SPLIT_X
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(settings.seeds) * settings.steps, desc=f"stability {source}", unit="step", dynamic_ncols=True
        )
    started = time.perf_counter()
    seeds_info, rows = [], []
    for seed in settings.seeds:
        t0 = time.perf_counter()
        if source == "maze":
            data, num_actions = collect_maze(seed, settings.transitions, idm_input)
        else:
            data, num_actions = collect_atari(game, seed, settings.transitions, idm_input)
        split = split_by_position(data, split_x, settings.held_out, seed)
        del data  # the split holds copies; the stream is built from it
        collected = time.perf_counter() - t0
        info, seed_rows = run_seed(
            split,
            num_actions,
            cfg,
            settings,
            seed,
            variants,
            freeze_idm=freeze_idm,
            freeze_predictors=freeze_predictors,
            on_step=None if bar is None else lambda: bar.update(1),
        )
        del split
        info["collect_seconds"] = collected
        seeds_info.append(info)
        rows += seed_rows
        last = info["evals"][-1]
        log(
            f"seed {seed}: IDM accuracy over the last interval {_fmt(last['idm_acc'], math.nan, 2)}, "
            f"attention on the agent familiar {last['attention_hit_familiar']:.2f} / novel "
            f"{last['attention_hit_novel']:.2f}, {info['loop_seconds']:.0f} s"
        )
    if bar is not None:
        bar.close()
    result = {
        "source": source,
        "game": game if source == "atari" else "SpriteMaze (10x10)",
        "idm_input": idm_input,
        "precision": cfg.precision,
        "settings": dataclasses.asdict(settings),
        "frozen_idm": freeze_idm,
        "frozen_predictors": freeze_predictors,
        "schedule": "stream at training fraction u = step/steps: states with agent x <= split_x + u*(x_max - split_x)",
        "bonus_lr": cfg.bonus_lr,
        "idm_lr": cfg.idm_lr,
        "seconds": time.perf_counter() - started,
        "seeds": seeds_info,
        "runs": rows,
    }
    result["curves"] = summarise_curves(result, variants)
    result["table"] = summarise(result, variants)
    write_text_atomic(out / "stability.json", json.dumps(_jsonable(result), indent=2) + "\n")
    write_text_atomic(out / "stability.md", markdown_table(result) + "\n")
    plot_stability(result, out / "stability.png")
    return result


def _jsonable(x: Any) -> Any:
    """nan -> None, so that stability.json is strict JSON."""
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


# --------------------------------------------------------------------------------------- summaries
_CURVE_KEYS = ("auc", "auc_frontier", "bonus_change", "rank_corr", "drift", "drift_per_step", "drift_whitened")


def _ci(values: list[Any]) -> tuple[float, float]:
    return mean_ci([v for v in values if v is not None])


def summarise_curves(result: dict[str, Any], variants: tuple[Variant, ...]) -> dict[str, Any]:
    """Per variant and evaluation point: mean and 95% t-interval half-width over seeds of every curve;
    plus, per IDM output, the drift curves (z flip fraction per n, relative changes)."""
    curves: dict[str, Any] = {}
    for variant in variants:
        mine = [r["curve"] for r in result["runs"] if r["variant"] == variant.name]
        entry: dict[str, Any] = {"step": [c["step"] for c in mine[0]]}
        for key in _CURVE_KEYS:
            stats = [_ci([curve[k][key] for curve in mine]) for k in range(len(mine[0]))]
            entry[key], entry[key + "_ci"] = [s[0] for s in stats], [s[1] for s in stats]
        curves[variant.name] = entry
    evals = [info["evals"] for info in result["seeds"]]
    points = range(len(evals[0]))

    def over_seeds(get: Callable[[dict[str, Any]], Any]) -> list[tuple[float, float]]:
        return [_ci([get(seed[k]) for seed in evals]) for k in points]

    keys = next(e["drift"] for e in evals[0] if e["drift"] is not None).keys()
    drift: dict[str, Any] = {
        kind: {key: over_seeds(lambda e, kind=kind, key=key: e[kind] and e[kind][key]) for key in keys}
        for kind in ("drift", "drift_per_step")
    }
    for key in ("attention_hit_familiar", "attention_hit_novel", "idm_acc"):
        drift[key] = over_seeds(lambda e, key=key: e[key])
    curves["_idm"] = drift
    return curves


_TABLE_KEYS = ("drift_per_step", "drift", "flip_per_step", "drift_whitened", "bonus_change", "rank_corr", "auc_end",
               "auc_frontier", "auc_start1")  # fmt: skip


def summarise(result: dict[str, Any], variants: tuple[Variant, ...]) -> list[dict[str, Any]]:
    """One row per variant; every number is first reduced per seed, then mean and CI over seeds:

    - ``drift_per_step``: the input's relative change per IDM step, mean over the run; ``flip_per_step``
      the share of z's cells flipped per IDM step (part-rnd only); ``drift``: the change between
      successive evaluations, mean over the intervals; ``drift_whitened``: the same change as the RND nets
      see it, whitened by the variant's input statistics, mean absolute change per entry in units of the
      running std (a near-uniform alpha changes little in L1 but its cells' std is tiny too);
    - ``bonus_change``: median over probe states of the relative change between evaluations, mean over
      the intervals after the first (in the first, every predictor makes its initial fit, ~0.5 for all);
    - ``rank_corr``: Spearman's correlation with the final bonus, mean over the evaluations strictly
      between the start and the end;
    - ``auc_end``: held-out familiar vs novel at the end; ``auc_frontier``: not-yet-streamed vs streamed,
      mean over the evaluations where both sides are populated; ``auc_start1``: familiar vs novel at the
      first evaluation after the start, when the stream has barely left the familiar region."""
    table = []
    for variant in variants:
        mine = [r["curve"] for r in result["runs"] if r["variant"] == variant.name]
        per_seed: dict[str, list[float | None]] = {k: [] for k in _TABLE_KEYS}
        for seed_index, curve in enumerate(mine):
            later = curve[1:]
            per_seed["drift_per_step"].append(_nanmean([c["drift_per_step"] for c in later]))
            per_seed["drift"].append(_nanmean([c["drift"] for c in later]))
            per_seed["drift_whitened"].append(_nanmean([c["drift_whitened"] for c in later]))
            per_seed["bonus_change"].append(_nanmean([c["bonus_change"] for c in curve[2:]]))
            per_seed["rank_corr"].append(_nanmean([c["rank_corr"] for c in curve[1:-1]]))
            per_seed["auc_end"].append(curve[-1]["auc"])
            per_seed["auc_frontier"].append(_nanmean([c["auc_frontier"] for c in curve[1:]]))
            per_seed["auc_start1"].append(curve[1]["auc"])
            flips = None
            if variant.view == "z":
                evals = result["seeds"][seed_index]["evals"][1:]
                flips = _nanmean([e["drift_per_step"][f"z{variant.code_n}_flip"] for e in evals])
            elif variant.view == "oracle":
                flips = 0.0
            per_seed["flip_per_step"].append(flips)
        entry: dict[str, Any] = {"variant": variant.name, "seeds": len(mine), "input": variant.view or "none"}
        for key, values in per_seed.items():
            entry[key], entry[key + "_ci"] = _ci(values)
        table.append(entry)
    return table


def _nanmean(values: list[Any]) -> float | None:
    v = [x for x in values if x is not None and not math.isnan(x)]
    return float(np.mean(v)) if v else None


def _fmt(mean: float, half: float, digits: int = 3) -> str:
    if mean is None or math.isnan(mean):
        return "—"
    if abs(mean) < 10**-digits and mean != 0:
        body = f"{mean:.1e}" if math.isnan(half) else f"{mean:.1e} ± {half:.1e}"
        return body
    return f"{mean:.{digits}f}" if math.isnan(half) else f"{mean:.{digits}f} ± {half:.{digits}f}"


def markdown_table(result: dict[str, Any]) -> str:
    s = result["settings"]
    idm = "frozen " if result["frozen_idm"] else "drifting "
    start = f"pre-trained {s['idm_pretrain_steps']} steps" if s["idm_pretrain_steps"] else "untrained at the start"
    lines = [
        f"Stability under a {idm}IDM, {result['game']}, IDM input {result['idm_input']} ({start}); "
        f"{len(s['seeds'])} seeds {tuple(s['seeds'])}, mean ± 95% t-interval over seeds. "
        f"{s['steps']} minibatches, each one IDM step ({s['idm_batch']} transitions, lr {result['idm_lr']:g}) "
        f"then one step of every predictor ({s['predictor_batch']} states, lr {result['bonus_lr']:g}); "
        f"the stream widens from x <= split_x to the whole space; {s['evals']} evaluations on "
        f"{2 * s['held_out']} probe states (half familiar, half novel).",
        "",
        "| variant | input | drift per IDM step (rel. L1) | z cells flipped per IDM step | drift between evals "
        "(rel. L1) | drift between evals, whitened (std) | bonus change between evals (median, after the 1st) "
        "| rank corr. with final bonus | AUC fam. vs novel, 1st eval | AUC fam. vs novel, end "
        "| AUC not-yet-seen vs seen |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in result["table"]:
        lines.append(
            f"| {e['variant']} | {e['input']} | {_fmt(e['drift_per_step'], e['drift_per_step_ci'], 4)} "
            f"| {_fmt(e['flip_per_step'], e['flip_per_step_ci'], 4)} | {_fmt(e['drift'], e['drift_ci'])} "
            f"| {_fmt(e['drift_whitened'], e['drift_whitened_ci'])} "
            f"| {_fmt(e['bonus_change'], e['bonus_change_ci'])} | {_fmt(e['rank_corr'], e['rank_corr_ci'])} "
            f"| {_fmt(e['auc_start1'], e['auc_start1_ci'])} | {_fmt(e['auc_end'], e['auc_end_ci'])} "
            f"| {_fmt(e['auc_frontier'], e['auc_frontier_ci'])} |"
        )
    per_seed = []
    for info in result["seeds"]:
        last = info["evals"][-1]
        acc = "n/a" if last["idm_acc"] is None else f"{last['idm_acc']:.2f}"
        per_seed.append(
            f"seed {info['seed']}: stream {info['stream_start']} -> {info['stream']} states, IDM accuracy over the "
            f"last interval {acc}, attention on the agent at the end {last['attention_hit_familiar']:.2f} familiar / "
            f"{last['attention_hit_novel']:.2f} novel"
        )
    lines += [
        "",
        "Drift: z relative L1 = flipped cells / ones of the old code; alpha, f: sum |new - old| / sum |old|; "
        "whitened: mean |change| per entry of the input as the RND nets see it (whitened by the variant's running "
        "statistics), in standard deviations. Drift: mean over the evaluation intervals; bonus change: over "
        "the intervals after the first (the predictors' initial fit, ~0.5 for every variant); rank "
        "correlation (Spearman, probe states) with the final bonus: mean over the evaluations between the start "
        "and the end; AUC not-yet-seen vs seen: probe states beyond vs within the stream's current frontier, mean "
        "over the evaluations after the start. rnd has no extra input; the oracle's (the agent's true cell) does "
        "not depend on the IDM.",
        "Per seed: " + "; ".join(per_seed) + ".",
        f"Runtime {result['seconds']:.0f} s.",
    ]
    return "\n".join(lines)


def plot_stability(result: dict[str, Any], path: Path) -> None:
    """Over training (IDM updates): (a) the input drift per IDM step, (b) the bonus's relative change
    between evaluations, (c) its rank correlation with the final bonus, (d) the AUC of held-out familiar
    vs novel, (e) the AUC of not-yet-streamed vs streamed; (f) whether the IDM looks at the agent. One line
    per variant, mean over seeds with its 95% band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(16, 8.5))
    panels = [
        ("drift_per_step", "input drift per IDM step (relative L1; rnd has no input)"),
        ("bonus_change", "bonus change between evaluations (median relative)"),
        ("rank_corr", "Spearman rank corr. with the final bonus"),
        ("auc", "AUC held-out familiar vs novel"),
        ("auc_frontier", "AUC not-yet-streamed vs streamed"),
    ]
    colors = plt.get_cmap("tab10")
    names = [e["variant"] for e in result["table"]]
    for ax, (key, title) in zip(axes.flat, panels):
        for i, name in enumerate(names):
            c = result["curves"][name]
            y = np.array([np.nan if v is None else v for v in c[key]], dtype=float)
            half = np.array([np.nan if v is None else v for v in c[key + "_ci"]], dtype=float)
            if np.all(np.isnan(y)):
                continue
            x = np.array(c["step"])
            ax.plot(x, y, marker=".", color=colors(i), label=name)
            band = np.nan_to_num(half)
            ax.fill_between(x, y - band, y + band, color=colors(i), alpha=0.15, lw=0)
        if key.startswith("auc"):
            ax.axhline(0.5, color="gray", lw=0.8, ls="--")
            ax.set_ylim(0, 1)
        elif key == "rank_corr":
            ax.set_ylim(top=1.02)
        else:
            ax.set_ylim(bottom=0)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("IDM updates (= predictor steps)")
    axes.flat[3].legend(fontsize=8, ncol=2, loc="lower left")
    ax = axes.flat[5]
    idm = result["curves"]["_idm"]
    steps = result["curves"][names[0]]["step"]
    for key, label, color in (
        ("attention_hit_familiar", "attention on agent, familiar", "#2c7fb8"),
        ("attention_hit_novel", "attention on agent, novel", "#d95f0e"),
        ("idm_acc", "IDM accuracy (interval)", "#555555"),
    ):
        y = np.array([np.nan if m is None else m for m, _ in idm[key]], dtype=float)
        ax.plot(steps, y, marker=".", color=color, label=label)
    ax.set_ylim(0, 1)
    ax.set_title("the IDM: does it look at the agent?", fontsize=10)
    ax.set_xlabel("IDM updates")
    ax.legend(fontsize=8)
    fig.suptitle(
        f"{result['game']}, IDM input {result['idm_input']}: {'frozen' if result['frozen_idm'] else 'drifting'} IDM, "
        f"stream widening to the whole space; {len(result['settings']['seeds'])} seeds",
        fontsize=11,
    )
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)
