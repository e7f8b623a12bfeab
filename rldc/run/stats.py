"""The project's statistics: the one 95% interval (Student's t over a sample) and the comparisons
built on it (run summaries, sweeps, studies, plots).

:func:`mean_ci` is the interval; :func:`t975` its quantile; :func:`ci95` the JSON-safe half-width
of run summaries. Differences use Welch's t interval (:func:`welch`), or a paired t interval over
seeds where two series were trained on the same seeds (:func:`paired`, ablations); trends use
Spearman's rank correlation (:func:`spearman`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

# Two-sided 95% quantiles of Student's t (df 1..30, then 40, 60, 120, infinity).
_T975 = {
    1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
    10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120, 17: 2.110,
    18: 2.101, 19: 2.093, 20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064, 25: 2.060,
    26: 2.056, 27: 2.052, 28: 2.048, 29: 2.045, 30: 2.042, 40: 2.021, 60: 2.000, 120: 1.980,
}  # fmt: skip


def t975(df: float) -> float:
    """Two-sided 95% Student t quantile; non-integer df interpolate linearly in 1/df."""
    if not df >= 1:
        return math.nan
    keys = sorted(_T975)
    if df in _T975:
        return _T975[int(df)]
    if df > keys[-1]:
        lo, hi, qlo, qhi = keys[-1], math.inf, _T975[keys[-1]], 1.960
    else:
        hi = next(k for k in keys if k > df)
        lo = max(k for k in keys if k < df)
        qlo, qhi = _T975[lo], _T975[hi]
    w = (1 / lo - 1 / df) / (1 / lo - (0.0 if hi == math.inf else 1 / hi))
    return qlo + w * (qhi - qlo)


@dataclass
class Estimate:
    """Mean and 95% confidence half-width (nan when undefined) of a sample."""

    mean: float
    ci95: float
    std: float
    n: int

    @property
    def low(self) -> float:
        return self.mean - self.ci95

    @property
    def high(self) -> float:
        return self.mean + self.ci95

    def fmt(self, digits: int = 1) -> str:
        if not math.isfinite(self.mean):
            return "n/a"
        if not math.isfinite(self.ci95):
            return f"{self.mean:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {self.ci95:.{digits}f}"


def mean_ci(values: Iterable[float]) -> Estimate:
    """Mean and Student-t 95% half-width over a sample (half-width nan for n < 2)."""
    v = np.asarray(list(values), dtype=float)
    n = int(v.size)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    if n == 1:
        return Estimate(float(v[0]), math.nan, math.nan, 1)
    sd = float(v.std(ddof=1))
    return Estimate(float(v.mean()), t975(n - 1) * sd / math.sqrt(n), sd, n)


def ci95(values: Sequence[float]) -> float:
    """:func:`mean_ci`'s half-width; 0.0 for fewer than 2 values (JSON holds no NaN)."""
    half = mean_ci(values).ci95
    return float(half) if math.isfinite(half) else 0.0


def interval_text(
    mean: float, half: float, n: int, *, unit: str = "bit/J", over: str = "episodes"
) -> str:
    """A mean and its 95% half-width for printing: ``"941.20 +- 12.30 bit/J over 5 episodes"``;
    one value has no interval: ``"941.20 bit/J, no interval (1 episode)"``; none is
    ``"not evaluated (0 episodes)"``."""
    if n == 0:
        return f"not evaluated (0 {over})"
    if n < 2:
        return f"{mean:.2f} {unit}, no interval ({n} {over.removesuffix('s')})"
    return f"{mean:.2f} +- {half:.2f} {unit} over {n} {over}"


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
