"""The one 95% interval of the project: Student's t over a sample (run summaries, sweeps, plots).

:func:`mean_ci` is the interval; :func:`t975` its quantile (also used by Welch's and the paired
intervals of :mod:`rldc.analysis.stats`); :func:`ci95` the JSON-safe half-width of run summaries.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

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
