"""Statistics across seeds and of detectors, shared by ``novelty`` and ``compare``."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def mean_ci(values: Sequence[float | None], level: float = 0.95) -> tuple[float, float]:
    """Mean over seeds and the half-width of its Student-t interval, t_{(1+level)/2, n-1} * s / sqrt(n)
    with s the sample std (ddof 1). None and nan values are skipped; the half-width is nan for one value
    and both are nan for none."""
    from scipy.stats import t

    v = np.asarray([x for x in values if x is not None and not math.isnan(x)], dtype=np.float64)
    if v.size == 0:
        return float("nan"), float("nan")
    if v.size == 1:
        return float(v[0]), float("nan")
    return float(v.mean()), float(t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))


def roc_auc(positive: np.ndarray, negative: np.ndarray) -> float:
    """P(a random positive scores above a random negative), ties counted half: the Mann-Whitney U
    statistic of the positives divided by n_pos * n_neg (scipy computes U with midranks)."""
    from scipy.stats import mannwhitneyu

    positive, negative = np.asarray(positive, np.float64), np.asarray(negative, np.float64)
    if positive.size == 0 or negative.size == 0:
        return float("nan")
    return float(mannwhitneyu(positive, negative).statistic / (positive.size * negative.size))
