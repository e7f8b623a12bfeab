"""Statistics over seeds and episodes: the one Student-t interval and the comparisons built on it.

:func:`mean_ci` (a mean and its 95% Student-t interval) and :func:`t975` are defined once, at the
run layer (:mod:`rldc.run.stats`: run summaries use them too) and re-exported here. Differences
use Welch's t interval, or a paired t interval over seeds where two series were trained on the
same seeds (ablations); trends use Spearman's rank correlation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rldc.run.stats import Estimate, mean_ci, t975

__all__ = ["Estimate", "mean_ci", "paired", "spearman", "t975", "welch"]


def welch(a: Sequence[float], b: Sequence[float]) -> Estimate:
    """mean(a) - mean(b) with Welch's 95% t interval (half-width nan if either n < 2)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a.size == 0 or b.size == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    diff = float(a.mean() - b.mean())
    if a.size < 2 or b.size < 2:
        return Estimate(diff, math.nan, math.nan, int(min(a.size, b.size)))
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = math.sqrt(va + vb)
    if se == 0:
        return Estimate(diff, 0.0, 0.0, int(min(a.size, b.size)))
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    return Estimate(diff, t975(df) * se, se, int(min(a.size, b.size)))


def paired(a: Mapping[Any, float], b: Mapping[Any, float]) -> Estimate:
    """Mean of a[k] - b[k] over the common keys (seeds) with a t interval; Welch if none shared."""
    common = sorted(set(a) & set(b))
    if len(common) >= 2:
        return mean_ci(a[k] - b[k] for k in common)
    return welch(list(a.values()), list(b.values()))


def _ranks(x: Sequence[float]) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    i = 0
    while i < len(x):
        j = i
        while j + 1 < len(x) and x[order[j + 1]] == x[order[i]]:
            j += 1
        ranks[order[i : j + 1]] = (i + j) / 2.0
        i = j + 1
    return ranks


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman rank correlation (average ranks for ties); nan if undefined."""
    if len(x) < 2 or len(x) != len(y):
        return math.nan
    rx, ry = _ranks(x), _ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return math.nan
    return float(np.corrcoef(rx, ry)[0, 1])
