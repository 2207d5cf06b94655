"""The drift and stability measures of ``partaware stability`` (see the package's docstring)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ...bonus.attention import AttentionIDM, code_change_fraction, soft_code, top_n_code
from ..common.data import Transitions, oracle_code
from ..common.variants import Variant
from .setup import CODE_NS, IDM_CHUNK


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
    ``bonus.idm_input``'s ``IDMSource.code`` computes them but from one encoder pass, and the argmax cell of m."""
    parts: dict[str, list[torch.Tensor]] = {k: [] for k in [f"z{n}" for n in code_ns] + ["alpha", "f", "cell"]}
    for chunk in idm_frames.split(IDM_CHUNK[idm.input_kind]):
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


def extra_input(variant: Variant, views: dict[str, torch.Tensor], data: Transitions) -> torch.Tensor | None:
    if variant.view is None:
        return None
    if variant.view == "oracle":
        return oracle_code(data.position)
    return views[f"z{variant.code_n}" if variant.view == "z" else variant.view]


def mean_dicts(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def drift_of(variant: Variant, key: str | None, drift: dict[str, float] | None) -> float | None:
    if drift is None or variant.view is None:
        return None
    if variant.view == "oracle":
        return 0.0  # the true cell does not depend on the IDM
    return drift[key]
