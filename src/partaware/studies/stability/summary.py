"""``partaware stability``'s results reduced over seeds: curves, the table and its Markdown."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ...stats import mean_ci
from ..common.variants import Variant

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


def fmt(mean: float, half: float, digits: int = 3) -> str:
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
            f"| {e['variant']} | {e['input']} | {fmt(e['drift_per_step'], e['drift_per_step_ci'], 4)} "
            f"| {fmt(e['flip_per_step'], e['flip_per_step_ci'], 4)} | {fmt(e['drift'], e['drift_ci'])} "
            f"| {fmt(e['drift_whitened'], e['drift_whitened_ci'])} "
            f"| {fmt(e['bonus_change'], e['bonus_change_ci'])} | {fmt(e['rank_corr'], e['rank_corr_ci'])} "
            f"| {fmt(e['auc_start1'], e['auc_start1_ci'])} | {fmt(e['auc_end'], e['auc_end_ci'])} "
            f"| {fmt(e['auc_frontier'], e['auc_frontier_ci'])} |"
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
