"""Reading sweeps back: run summaries, the swept parameter, statistics over seeds, paper claims.

Shared by ``scripts/plot.py``, ``scripts/report.py``, ``scripts/ablate.py`` and
``scripts/deviation.py``. A *sweep directory* is any directory holding run directories (each with a
``summary.json`` written by :func:`rldc.experiment.train`), usually a Hydra multirun directory
``runs/sweeps/<name>``. Nothing here assumes how or where the runs were launched.

Statistics: a point (one algorithm at one value of the swept parameter) is the mean over training
seeds of each run's greedy evaluation efficiency (``eval_ee_mean``, itself a mean over evaluation
episodes on seeds shared by every run); its 95% confidence interval is Student's t over seeds
(undefined for one seed). Differences use Welch's t interval, or a paired t interval over seeds
where two series were trained on the same seeds (ablations).
"""

from __future__ import annotations

import copy
import csv
import json
import math
import socket
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rldc.model.decisions import DECISIONS

try:  # hydra is a dependency of the project; the callback base is only a convenience
    from hydra.experimental.callback import Callback as _HydraCallback
except ImportError:  # pragma: no cover
    _HydraCallback = object  # type: ignore[assignment,misc]

SUMMARY = "summary.json"
TIMING = "sweep_timing.json"

# Config keys that never define a point of a figure.
IGNORED_KEYS = frozenset(
    {
        "seed", "name", "progress", "tensorboard", "device", "threads", "train.resume",
        "train.checkpoint_every", "train.log_every", "env.T", "env.no_swarm",
    }
)  # fmt: skip
X_PREFERENCE = ("env.K", "env.v", "env.S_L")
FIGURES = {"env.K": "fig2", "env.v": "fig3", "env.S_L": "fig4"}
AXIS_LABELS = {
    "env.K": "Number of IoT devices",
    "env.v": "UAV velocity (m/s)",
    "env.S_L": "Storage capacity of each leader UAV",
    "env.q": "Small grid side q (m)",
}
Y_LABEL = "Energy efficiency (bit/J)"
TITLES = {
    "fig2": "Energy efficiency w.r.t. the amounts of IoT devices",
    "fig3": "Energy efficiency w.r.t. UAV velocities",
    "fig4": "Energy efficiency w.r.t. storage capacities of each leader UAV",
    "ablation": "Ablation: each learned decision replaced by a fixed rule",
}
ALGO_LABELS = {
    "rldc": "RLDC",
    "fixed_swarm": "Fixed swarm",
    "no_swarm": "No swarm",
    "greedy": "Greedy",
    "random": "Random",
}
ALGO_ORDER = ("rldc", "fixed_swarm", "no_swarm", "greedy", "random")
FULL_LABEL = "full RLDC"

# Two-sided 95% quantiles of Student's t (df 1..30, then 40, 60, 120, infinity).
_T975 = {
    1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
    10: 2.228, 11: 2.201, 12: 2.179, 13: 2.160, 14: 2.145, 15: 2.131, 16: 2.120, 17: 2.110,
    18: 2.101, 19: 2.093, 20: 2.086, 21: 2.080, 22: 2.074, 23: 2.069, 24: 2.064, 25: 2.060,
    26: 2.056, 27: 2.052, 28: 2.048, 29: 2.045, 30: 2.042, 40: 2.021, 60: 2.000, 120: 1.980,
}  # fmt: skip


# --------------------------------------------------------------------------------------------
# statistics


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


# --------------------------------------------------------------------------------------------
# loading runs


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> {"a.b.c": value}; lists become tuples (hashable)."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        elif isinstance(v, list):
            out[key] = tuple(v)
        else:
            out[key] = v
    return out


@dataclass
class Run:
    """One finished run: its directory, summary.json and flattened resolved config."""

    path: Path
    summary: dict[str, Any]
    flat: dict[str, Any]

    @property
    def value(self) -> float:
        return float(self.summary["eval_ee_mean"])

    @property
    def seed(self) -> int:
        return int(self.flat.get("seed", self.summary.get("seed", 0)))


def load_runs(sweep_dir: str | Path) -> list[Run]:
    """Every run under ``sweep_dir`` (recursively) that has a readable summary.json."""
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a directory")
    runs = []
    for path in sorted(root.rglob(SUMMARY)):
        try:
            summary = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        cfg = summary.get("config")
        if cfg is None and (path.parent / "config.json").exists():
            cfg = json.loads((path.parent / "config.json").read_text())
        if not isinstance(cfg, Mapping) or "eval_ee_mean" not in summary:
            continue
        runs.append(Run(path.parent, summary, flatten(cfg)))
    return runs


def _num(v: Any) -> Any:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else v


def _sort_key(v: Any) -> tuple:
    return (0, float(v), "") if isinstance(v, int | float) and not isinstance(v, bool) else (
        1, 0.0, str(v))  # fmt: skip


def _varying(runs: Sequence[Run], keys: Iterable[str] | None = None) -> list[str]:
    keys = sorted(set().union(*(r.flat for r in runs))) if keys is None else list(keys)
    return [k for k in keys if len({_hashable(r.flat.get(k)) for r in runs}) > 1]


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def decision_label(flat: Mapping[str, Any]) -> str:
    """Which decisions an algorithm does not learn, e.g. 'er=threshold'; FULL_LABEL if none."""
    fixed = [f"{d}={flat.get(f'algo.{d}')}" for d in DECISIONS if flat.get(f"algo.{d}") != "learn"]
    if flat.get("algo.no_swarm"):
        fixed.insert(0, "no_swarm")
    return ", ".join(fixed) if fixed else FULL_LABEL


@dataclass
class SweepInfo:
    """What a sweep varied: the x axis, the keys splitting series, and the figure it makes."""

    kind: str  # fig2 | fig3 | fig4 | ablation | sweep | single
    x_key: str | None
    series_keys: list[str]  # non-algo keys that split series (e.g. env.q in Fig. 4)
    label_keys: list[str]  # algo./learner. keys varying within one algorithm or learner kind
    varying: list[str]

    @property
    def x_label(self) -> str:
        return AXIS_LABELS.get(self.x_key or "", self.x_key or "")


def infer_sweep(runs: Sequence[Run]) -> SweepInfo:
    """Infer the swept parameter from the configs: the keys that vary besides seed and algo."""
    if not runs:
        raise ValueError("no finished runs (summary.json) found")
    varying = _varying(runs)
    swept = [
        k for k in varying if k not in IGNORED_KEYS and not k.startswith(("algo.", "learner."))
    ]
    x_key = next((k for k in X_PREFERENCE if k in swept), None)
    if x_key is None and swept:
        x_key = max(swept, key=lambda k: (len({_hashable(r.flat.get(k)) for r in runs}), k))
    series_keys = [k for k in swept if k != x_key]
    label_keys: list[str] = []
    for prefix, by in (("algo.", "algo.name"), ("learner.", "learner.kind")):
        groups: dict[Any, list[Run]] = {}
        for r in runs:
            groups.setdefault(r.flat.get(by), []).append(r)
        keys = [k for k in varying if k.startswith(prefix) and k not in (by, "algo.no_swarm")]
        label_keys += [k for k in keys if any(_varying(g, [k]) for g in groups.values())]
    if x_key is not None:
        kind = FIGURES.get(x_key, "sweep")
    elif any(k.startswith("algo.") for k in varying):
        kind = "ablation"
    else:
        kind = "single"
    return SweepInfo(kind, x_key, series_keys, label_keys, varying)


@dataclass
class Point:
    """One series at one x: per-seed values and their estimate."""

    series: tuple
    label: str
    algo: str
    learner: str
    extra: dict[str, Any]
    x: Any
    values: dict[int, float] = field(default_factory=dict)
    runs: list[Path] = field(default_factory=list)

    @property
    def est(self) -> Estimate:
        return mean_ci(self.values.values())


def _extra_label(key: str, value: Any) -> str:
    short = key.split(".")[-1]
    if key == "env.q":
        return f"q = {value:g} m"
    return f"{short} = {value}"


def series_of(run: Run, info: SweepInfo) -> tuple[tuple, str]:
    """(sort key, legend label) of the series a run belongs to."""
    f = run.flat
    algo = str(f.get("algo.name", "rldc"))
    kind_varies = "learner.kind" in info.varying
    if info.kind == "ablation":
        label = decision_label(f)
        fixed = [i for i, d in enumerate(DECISIONS) if f.get(f"algo.{d}") != "learn"]
        base: tuple = (min(fixed) + 1 if fixed else 0, label)
    else:
        label = ALGO_LABELS.get(algo, algo)
        rank = ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER)
        base = (rank, algo)
    parts = [label]
    if kind_varies:
        parts[0] += " (DQN)" if f.get("learner.kind") == "dqn" else " (tabular)"
    if info.kind != "ablation":
        parts += [f"{k.split('.', 1)[1]}={f.get(k)}" for k in info.label_keys]
    parts += [_extra_label(k, f.get(k)) for k in info.series_keys]
    key = (
        *base,
        str(f.get("learner.kind")) if kind_varies else "",
        *(str(f.get(k)) for k in info.label_keys if info.kind != "ablation"),
        *(_sort_key(f.get(k)) for k in info.series_keys),
    )
    return key, ", ".join(parts)


def aggregate(runs: Sequence[Run], info: SweepInfo) -> list[Point]:
    """Group runs into points (series, x); per seed the run's eval_ee_mean (last run wins)."""
    points: dict[tuple, Point] = {}
    for r in runs:
        skey, label = series_of(r, info)
        x = r.flat.get(info.x_key) if info.x_key else None
        key = (skey, _sort_key(x) if x is not None else None)
        if key not in points:
            points[key] = Point(
                skey, label, str(r.flat.get("algo.name")), str(r.flat.get("learner.kind")),
                {k: r.flat.get(k) for k in info.series_keys}, x,
            )  # fmt: skip
        points[key].values[r.seed] = r.value
        points[key].runs.append(r.path)
    return [points[k] for k in sorted(points, key=lambda k: (k[0], k[1] or ()))]


def series_map(points: Sequence[Point]) -> dict[str, list[Point]]:
    """label -> points sorted by x (insertion order of series follows their sort key)."""
    out: dict[str, list[Point]] = {}
    for p in points:
        out.setdefault(p.label, []).append(p)
    for pts in out.values():
        pts.sort(key=lambda p: _sort_key(p.x))
    return out


# --------------------------------------------------------------------------------------------
# CSV


def write_points_csv(points: Sequence[Point], info: SweepInfo, path: str | Path) -> None:
    """One row per point: series, swept value, n seeds, mean, std, 95% CI and per-seed values."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = list(info.series_keys)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["kind", "series", "algo", "learner", *extra, "x_key", "x", "n", "mean",
                    "std", "ci95", "ci_low", "ci_high", "seeds", "values"])  # fmt: skip
        for p in points:
            e = p.est
            seeds = sorted(p.values)
            w.writerow([
                info.kind, p.label, p.algo, p.learner, *(p.extra.get(k) for k in extra),
                info.x_key or "", "" if p.x is None else p.x, e.n, _f(e.mean), _f(e.std),
                _f(e.ci95), _f(e.low), _f(e.high), " ".join(map(str, seeds)),
                " ".join(repr(p.values[s]) for s in seeds),
            ])  # fmt: skip


def _f(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else ""


def read_points_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------------------------
# claims


@dataclass
class Claim:
    """One claim of the paper checked against a sweep."""

    figure: str
    claim: str
    held: bool | None  # None: cannot be checked (missing points)
    significant: bool | None
    evidence: str

    @property
    def verdict(self) -> str:
        if self.held is None:
            return "not checked"
        return "**held**" if self.held else "**not held**"

    @property
    def significance(self) -> str:
        """Only for held claims: whether the 95% intervals support it ('—' otherwise)."""
        if not self.held:
            return "—"
        if self.significant is None:
            return "n/a (1 seed)"
        return "significant" if self.significant else "not significant"


def _lower_pos(e: Estimate) -> bool | None:
    """Whether a difference's 95% interval lies above 0 (None when the interval is undefined)."""
    if not math.isfinite(e.ci95):
        return None
    return bool(e.low > 0)


def _all(flags: Sequence[bool | None]) -> bool | None:
    """All true -> True; any undefined -> None; else False."""
    if any(f is None for f in flags):
        return None
    return all(flags)


def fmt_x(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def trend_claim(fig: str, what: str, pts: Sequence[Point], xname: str) -> Claim:
    """'rises with x': Spearman rho of the point means >= 0.8 and last > first.

    Significant when Welch's 95% CI of (last - first) excludes 0.
    """
    text = f"{what} rises with {xname}"
    if len(pts) < 2:
        return Claim(fig, text, None, None, "fewer than 2 points")
    xs = [float(p.x) for p in pts]
    means = [p.est.mean for p in pts]
    rho = spearman(xs, means)
    ups = sum(b > a for a, b in zip(means, means[1:]))
    d = welch(list(pts[-1].values.values()), list(pts[0].values.values()))
    held = bool(math.isfinite(rho) and rho >= 0.8 - 1e-9 and d.mean > 0)
    ev = (
        f"Spearman ρ = {rho:.2f} over {len(pts)} points, {ups}/{len(pts) - 1} steps up; "
        f"{xname}={fmt_x(pts[-1].x)} vs {fmt_x(pts[0].x)}: {pts[-1].est.fmt()} vs "
        f"{pts[0].est.fmt()} (Δ = {d.fmt()})"
    )
    return Claim(fig, text, held, _lower_pos(d) if held else None, ev)


def peak_claim(fig: str, what: str, pts: Sequence[Point], xname: str) -> Claim:
    """'rises then falls': the maximum of the point means is interior.

    Significant when the maximum exceeds both end points with Welch's 95% CIs excluding 0.
    """
    text = f"{what} rises then falls with {xname} (interior maximum)"
    if len(pts) < 3:
        return Claim(fig, text, None, None, "fewer than 3 points")
    means = [p.est.mean for p in pts]
    i = int(np.nanargmax(means))
    best = pts[i]
    held = 0 < i < len(pts) - 1
    d_first = welch(list(best.values.values()), list(pts[0].values.values()))
    d_last = welch(list(best.values.values()), list(pts[-1].values.values()))
    ev = (
        f"max {best.est.fmt()} at {xname}={fmt_x(best.x)}; first ({fmt_x(pts[0].x)}) "
        f"{pts[0].est.fmt()}, last ({fmt_x(pts[-1].x)}) {pts[-1].est.fmt()}; "
        f"max - first = {d_first.fmt()}, max - last = {d_last.fmt()}"
    )
    sig = _all([_lower_pos(d_first), _lower_pos(d_last)]) if held else None
    return Claim(fig, text, held, sig, ev)


def order_claim(
    fig: str, better: str, worse: str, a: Sequence[Point], b: Sequence[Point], xname: str
) -> Claim:
    """'better > worse' at every common x; a point is significant when the 95% CIs do not
    overlap. Held when the means are ordered at every point; significant when every point is."""
    text = f"{better} > {worse}"
    bx = {_sort_key(p.x): p for p in b}
    pairs = [(p, bx[_sort_key(p.x)]) for p in a if _sort_key(p.x) in bx]
    if not pairs:
        return Claim(fig, text, None, None, "no common points")
    wins = [pa.est.mean > pb.est.mean for pa, pb in pairs]
    sig = [_separated(pa.est, [pb.est]) for pa, pb in pairs]
    lost = [f"{xname}={fmt_x(pa.x)}" for w, (pa, _) in zip(wins, pairs) if not w]
    rev = [_separated(pb.est, [pa.est]) for pa, pb in pairs]
    ev = (
        f"at {sum(wins)}/{len(pairs)} points ({sum(bool(s) for s in sig)} with non-overlapping "
        f"CIs; reversed with non-overlapping CIs at {sum(bool(r) for r in rev)})"
    )
    if lost:
        ev += "; not at " + ", ".join(lost[:6]) + (" ..." if len(lost) > 6 else "")
    ratio = np.mean([pa.est.mean / pb.est.mean for pa, pb in pairs if pb.est.mean > 0] or [np.nan])
    if math.isfinite(ratio):
        ev += f"; mean ratio {ratio:.2f}"
    held = all(wins)
    return Claim(fig, text, held, _all(sig) if held else None, ev)


def _separated(a: Estimate, others: Sequence[Estimate]) -> bool | None:
    """a's 95% interval lies above every other's (None when an interval is undefined)."""
    if not math.isfinite(a.ci95) or any(not math.isfinite(o.ci95) for o in others):
        return None
    return bool(all(a.low > o.high for o in others))


def best_of_claim(
    fig: str,
    best_label: str,
    best: Sequence[Point],
    others: Mapping[str, Sequence[Point]],
    xname: str,
) -> Claim:
    """'best beats every other series at every x' (Fig. 4: q = 50 m vs 25 m and 75 m)."""
    text = f"{best_label} beats " + " and ".join(others)
    maps = {k: {_sort_key(p.x): p for p in v} for k, v in others.items()}
    rows = [(p, [m[_sort_key(p.x)] for m in maps.values()]) for p in best
            if all(_sort_key(p.x) in m for m in maps.values())]  # fmt: skip
    if not rows or not others:
        return Claim(fig, text, None, None, "no common points")
    wins = [all(p.est.mean > o.est.mean for o in os) for p, os in rows]
    sig = [_separated(p.est, [o.est for o in os]) for p, os in rows]
    lost = [f"{xname}={fmt_x(p.x)}" for w, (p, _) in zip(wins, rows) if not w]
    ev = f"at {sum(wins)}/{len(rows)} points ({sum(bool(s) for s in sig)} with non-overlapping CIs)"
    if lost:
        ev += "; not at " + ", ".join(lost[:6]) + (" ..." if len(lost) > 6 else "")
    avg = {lbl: float(np.mean([p.est.mean for p in pts])) for lbl, pts in
           [(best_label, best), *others.items()]}  # fmt: skip
    ev += "; mean over the axis: " + ", ".join(f"{k} {v:.1f}" for k, v in avg.items())
    held = all(wins)
    return Claim(fig, text, held, _all(sig) if held else None, ev)


XNAMES = {"env.K": "K", "env.v": "v", "env.S_L": "S_L"}


def claims_for(points: Sequence[Point], info: SweepInfo) -> list[Claim]:
    """The paper's claims about the figure this sweep reproduces (empty for other sweeps)."""
    fig = info.kind
    xname = XNAMES.get(info.x_key or "", info.x_key or "")
    series = series_map(points)
    by_algo: dict[str, dict[str, list[Point]]] = {}  # rest-of-label -> algo -> points
    for label, pts in series.items():
        p0 = pts[0]
        rest = label.split(", ", 1)[1] if ", " in label else ""
        by_algo.setdefault(rest, {})[p0.algo] = pts
    out: list[Claim] = []
    if fig in ("fig2", "fig3"):
        for label, pts in series.items():
            if fig == "fig2":
                out.append(trend_claim(fig, f"E^effi of {label}", pts, xname))
            else:
                out.append(peak_claim(fig, f"E^effi of {label}", pts, xname))
        for rest, algos in by_algo.items():
            suffix = f" ({rest})" if rest else ""
            for hi, lo in (("rldc", "fixed_swarm"), ("rldc", "no_swarm"),
                           ("fixed_swarm", "no_swarm")):  # fmt: skip
                if hi in algos and lo in algos:
                    out.append(order_claim(
                        fig, ALGO_LABELS[hi] + suffix, ALGO_LABELS[lo], algos[hi], algos[lo],
                        xname,
                    ))  # fmt: skip
    elif fig == "fig4":
        for label, pts in series.items():
            out.append(trend_claim(fig, f"E^effi of {label}", pts, xname))
        if "env.q" in info.series_keys:
            q_series: dict[float, list[Point]] = {}
            for pts in series.values():
                q_series.setdefault(float(pts[0].extra["env.q"]), []).extend(pts)
            if 50.0 in q_series and len(q_series) > 1:
                others = {f"q = {q:g} m": sorted(p, key=lambda p: _sort_key(p.x))
                          for q, p in sorted(q_series.items()) if q != 50.0}  # fmt: skip
                out.append(best_of_claim(fig, "q = 50 m", q_series[50.0], others, xname))
    return out


# --------------------------------------------------------------------------------------------
# ablations


@dataclass
class AblationRow:
    label: str
    est: Estimate
    delta: Estimate  # vs full RLDC (paired over seeds)
    runs: int

    @property
    def significant(self) -> bool:
        d = self.delta
        return math.isfinite(d.ci95) and (d.low > 0 or d.high < 0)


def ablation_rows(points: Sequence[Point]) -> list[AblationRow]:
    """Each variant's efficiency and its change vs the full RLDC (paired by seed)."""
    full = next((p for p in points if p.label.split(", (")[0] == FULL_LABEL
                 or p.label.startswith(FULL_LABEL)), None)  # fmt: skip
    rows = []
    for p in points:
        delta = (
            paired(p.values, full.values) if full is not None and p is not full
            else Estimate(0.0 if p is full else math.nan, math.nan, math.nan, 0)
        )  # fmt: skip
        rows.append(AblationRow(p.label, p.est, delta, len(p.runs)))
    return rows


def write_ablation_csv(rows: Sequence[AblationRow], path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["variant", "n", "mean", "ci95", "delta", "delta_ci95", "delta_low",
                    "delta_high", "significant"])  # fmt: skip
        for r in rows:
            w.writerow([r.label, r.est.n, _f(r.est.mean), _f(r.est.ci95), _f(r.delta.mean),
                        _f(r.delta.ci95), _f(r.delta.low), _f(r.delta.high),
                        r.significant])  # fmt: skip


# --------------------------------------------------------------------------------------------
# figures


_STYLE = {
    "rldc": ("tab:red", "o"),
    "fixed_swarm": ("tab:blue", "s"),
    "no_swarm": ("tab:green", "^"),
    "greedy": ("tab:purple", "D"),
    "random": ("tab:gray", "v"),
}
_EXTRA_STYLE = [("tab:red", "o"), ("tab:blue", "s"), ("tab:green", "^"), ("tab:orange", "D"),
                ("tab:purple", "v"), ("tab:brown", "P"), ("tab:pink", "X")]  # fmt: skip


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_points(points: Sequence[Point], info: SweepInfo, path: str | Path,
                title: str | None = None) -> Path:  # fmt: skip
    """The figure: mean over seeds per series and x, with a 95% CI band; PNG at ``path``."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5.6, 4.0), dpi=150)
    series = series_map(points)
    use_extra = bool(info.series_keys) or len({p[0].algo for p in series.values()}) < len(series)
    for i, (label, pts) in enumerate(series.items()):
        color, marker = (
            _EXTRA_STYLE[i % len(_EXTRA_STYLE)] if use_extra
            else _STYLE.get(pts[0].algo, _EXTRA_STYLE[i % len(_EXTRA_STYLE)])
        )  # fmt: skip
        xs = np.array([float(p.x) for p in pts])
        est = [p.est for p in pts]
        m = np.array([e.mean for e in est])
        ci = np.array([e.ci95 if math.isfinite(e.ci95) else 0.0 for e in est])
        ax.plot(xs, m, marker=marker, color=color, label=label, lw=1.6, ms=5)
        if np.any(ci > 0):
            ax.fill_between(xs, m - ci, m + ci, color=color, alpha=0.18, lw=0)
    ax.set_xlabel(info.x_label)
    ax.set_ylabel(Y_LABEL)
    if info.x_key == "env.S_L":
        ax.set_xticks(sorted({int(p.x) for p in points}))
    seeds = sorted({p.est.n for p in points})
    n = f"{seeds[0]}" if len(seeds) == 1 else f"{seeds[0]}-{seeds[-1]}"
    band = ", band: 95% CI" if seeds[-1] > 1 else ""
    ax.set_title(
        (title or TITLES.get(info.kind, "")) + f"\n(mean over {n} training seeds{band})",
        fontsize=9,
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_ablation(rows: Sequence[AblationRow], path: str | Path, title: str | None = None) -> Path:
    """Bar chart of the change in efficiency vs full RLDC with 95% CIs (paired over seeds)."""
    plt = _pyplot()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [r for r in rows if not r.label.startswith(FULL_LABEL)]
    fig, ax = plt.subplots(figsize=(5.6, 0.45 * max(len(rows), 2) + 1.4), dpi=150)
    ys = np.arange(len(rows))
    d = np.array([r.delta.mean for r in rows])
    err = np.array([r.delta.ci95 if math.isfinite(r.delta.ci95) else 0.0 for r in rows])
    colors = ["tab:green" if v > 0 else "tab:red" for v in d]
    ax.barh(ys, d, xerr=err, color=colors, alpha=0.8, capsize=3)
    ax.set_yticks(ys, [r.label for r in rows], fontsize=8)
    ax.axvline(0, color="k", lw=0.8)
    ax.invert_yaxis()
    ax.set_xlabel("Change in energy efficiency vs full RLDC (bit/J)")
    ax.set_title(title or TITLES["ablation"], fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# sweep metadata (budget, wall time, command)


class SweepTimer(_HydraCallback):  # type: ignore[misc,valid-type]
    """Hydra callback: writes ``<sweep dir>/sweep_timing.json`` (start, end, wall clock, launcher).

    Enabled by the presets (``hydra.callbacks.sweep_timer._target_: rldc.analysis.SweepTimer``).
    """

    def __init__(self) -> None:
        self.t0 = time.time()

    def _write(self, config: Any, **extra: Any) -> None:
        try:
            sweep = Path(str(config.hydra.sweep.dir))
            launcher = str(config.hydra.launcher.get("_target_", ""))
        except Exception:  # noqa: BLE001 - timing is best effort, never fail a sweep
            return
        sweep.mkdir(parents=True, exist_ok=True)
        data = {"start": self.t0, "host": socket.gethostname(), "launcher": launcher, **extra}
        try:
            (sweep / TIMING).write_text(json.dumps(data, indent=2))
        except OSError:
            pass

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        self.t0 = time.time()
        self._write(config, end=None, wall_s=None)

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        end = time.time()
        self._write(config, end=end, wall_s=end - self.t0)


def _load_yaml(path: Path) -> dict[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return {}
    return data if isinstance(data, dict) else {}


@dataclass
class SweepMeta:
    name: str
    n_runs: int
    budget: dict[str, Any]
    sum_wall_s: float
    sweep_wall_s: float | None
    wall_source: str
    command: str | None
    launcher: str | None
    revisions: list[str]
    host: str | None


def _unique(values: Iterable[Any]) -> Any:
    u = sorted({_hashable(v) for v in values}, key=_sort_key)
    return u[0] if len(u) == 1 else u


def sweep_meta(sweep_dir: str | Path, runs: Sequence[Run]) -> SweepMeta:
    """Budget, wall times and the regenerating command of a sweep directory."""
    root = Path(sweep_dir)
    budget = {
        k: _unique(r.flat.get(k) for r in runs)
        for k in (
            "train.episodes",
            "train.slots",
            "train.batch_envs",
            "eval.episodes",
            "eval.every",
            "learner.kind",
        )  # fmt: skip
    }
    budget["seeds"] = sorted({r.seed for r in runs})
    budget["train_slots_total"] = int(sum(r.summary.get("train_slots", 0) for r in runs))
    sum_wall = float(sum(r.summary.get("wall_s", 0.0) for r in runs))
    timing = {}
    if (root / TIMING).exists():
        try:
            timing = json.loads((root / TIMING).read_text())
        except (OSError, json.JSONDecodeError):
            timing = {}
    if timing.get("wall_s"):
        sweep_wall, source = float(timing["wall_s"]), "sweep_timing.json"
    else:
        starts = [p.stat().st_mtime for p in root.rglob(".hydra/config.yaml")]
        ends = [(r.path / SUMMARY).stat().st_mtime for r in runs]
        first = min(starts) if starts else None
        if first is not None and ends:
            sweep_wall, source = max(ends) - first, "file times"
        else:
            sweep_wall, source = None, "unknown"
    mr = _load_yaml(root / "multirun.yaml")
    command, launcher = None, timing.get("launcher")
    hydra = mr.get("hydra", {}) if isinstance(mr.get("hydra"), dict) else {}
    ov = hydra.get("overrides", {}) or {}
    if ov:
        task = list(ov.get("task") or [])
        hyd = [o for o in (ov.get("hydra") or [])
               if not o.split("=")[0].lstrip("+~").startswith(("hydra.sweep.dir", "hydra.run.dir",
                                                              "hydra.mode"))]  # fmt: skip
        command = "rldc-train -m " + " ".join(_quote(o) for o in hyd + task)
        choices = (hydra.get("runtime") or {}).get("choices") or {}
        launcher = choices.get("hydra/launcher", launcher)
    name = str(_unique(r.flat.get("name") for r in runs)) if runs else root.name
    revisions = sorted({str(r.summary.get("git_revision", "unknown")) for r in runs})
    return SweepMeta(name, len(runs), budget, sum_wall, sweep_wall, source, command, launcher,
                     revisions, timing.get("host"))  # fmt: skip


def _quote(s: str) -> str:
    import shlex

    return shlex.quote(s)


# --------------------------------------------------------------------------------------------
# deviation study (empirical gap to equilibrium)


class DeviationLearner:
    """Wraps one decision's learner: every agent plays greedy and nothing learns, except
    ``agent`` (when set), which may explore with its own epsilon and update its own table.

    Records ``agent``'s own reward each slot (summed over active slots) for evaluation.
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.agent: int | None = None
        self.learning = False
        self.epsilon = 0.0
        self.reward_sum = 0.0
        self.active_slots = 0
        self.count_states = False  # count decisions taken in states present in the tables
        self.seen = 0
        self.asked = 0

    def reset_record(self) -> None:
        self.reward_sum, self.active_slots = 0.0, 0

    def act(self, state: np.ndarray, mask: np.ndarray, epsilon: float) -> np.ndarray:
        if self.count_states and hasattr(self.inner, "q"):
            tables = self.inner.q._tables
            for env in self.inner.keys(state):
                self.seen += sum(k in t for k, t in zip(env, tables))
                self.asked += len(env)
        greedy = self.inner.act(state, mask, 0.0)
        if self.agent is None or not self.learning or self.epsilon <= 0:
            return greedy
        explore = self.inner.act(state, mask, self.epsilon)
        out = np.array(greedy, copy=True)
        out[:, self.agent] = explore[:, self.agent]
        return out

    def update(
        self, state, action, reward, next_state, next_mask, active, done, steps=None
    ) -> dict:
        if self.agent is None:
            return {}
        i = self.agent
        act = np.asarray(active, dtype=bool)
        mine = np.zeros_like(act)
        mine[:, i] = act[:, i]
        if mine.any():
            self.reward_sum += float(np.asarray(reward)[:, i][act[:, i]].sum())
            self.active_slots += int(mine.sum())
            if self.learning:
                self.inner.update(state, action, reward, next_state, next_mask, mine, done, steps)
        return {}

    def size(self) -> int:
        return self.inner.size()

    def state_dict(self) -> dict:
        return self.inner.state_dict()

    def load_state_dict(self, d: dict) -> None:
        self.inner.load_state_dict(d)


def load_trained(run_dir: str | Path):
    """(plain config, simulator, coordinator, rngs, checkpoint state) of a finished run."""
    from rldc.run import checkpoint as ckpt
    from rldc.run.config import validate
    from rldc.run.experiment import CHECKPOINT, build, run_meta

    run = Path(run_dir)
    src = run / "config.json"
    if not src.exists():
        src = run / SUMMARY
    if not src.exists():
        raise FileNotFoundError(f"{run} holds no config.json or summary.json")
    data = json.loads(src.read_text())
    c = validate(data.get("config", data) if src.name == SUMMARY else data)
    sim, coord, rngs = build(c, "cpu")
    meta = run_meta(c)
    _, payload = ckpt.load_checkpoint(run / CHECKPOINT, expect_meta=meta)
    coord.load_state_dict(payload["coordinator"])
    return c, sim, coord, rngs, payload["state"]


def deviation_study(
    run_dir: str | Path,
    *,
    episodes: int = 20,
    eval_episodes: int = 10,
    agent: int = 0,
    epsilon: float | None = None,
    decisions: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Unilateral re-learning from a trained tabular run (the empirical gap to equilibrium).

    All learners are frozen greedy. For each learned decision, ``agent`` alone continues
    Q-learning from its trained table with exploration ``epsilon`` (default: the run's
    learner.epsilon) for ``episodes`` fresh training episodes (the training seeds after the run's
    last episode, on the run's B = train.batch_envs environments), while every other agent and
    decision stays frozen greedy. Its own mean reward per slot (inactive slots count 0) is
    measured on the evaluation seeds before and after, greedy, with the same per-episode
    generator seeds as rldc.experiment.evaluate; the gap is the paired mean of after - before
    with a 95% t interval over evaluation episodes. Trained tables are restored between decisions.
    """
    from rldc.run.experiment import run_episode
    from rldc.run.seeds import eval_seed, eval_stream_state, train_seed
    from rldc.sim.simulator import Simulator

    c, sim, coord, rngs, state = load_trained(run_dir)
    if c["learner"]["kind"] != "tabular":
        kind = c["learner"]["kind"]
        raise ValueError(f"deviation study needs a tabular run, got learner.kind={kind}")
    if not coord.learners:
        raise ValueError("the run learns no decision")
    eps = float(c["learner"]["epsilon"] if epsilon is None else epsilon)
    todo = list(decisions or coord.learners)
    unknown = [d for d in todo if d not in coord.learners]
    if unknown:
        raise ValueError(f"decisions {unknown} are not learned here ({list(coord.learners)})")
    trained = {d: copy.deepcopy(lr.state_dict()) for d, lr in coord.learners.items()}
    wrappers = {d: DeviationLearner(lr) for d, lr in coord.learners.items()}
    coord.learners = wrappers  # the coordinator calls act/update on the wrappers
    # Evaluation as in rldc.experiment.evaluate: one environment, the evaluation seeds, and the
    # policy's generators re-seeded per episode (so "before" reproduces the run's final eval).
    esim = Simulator(sim.sc, batch_size=1, seed=0)
    ecoord = coord.on(esim) if hasattr(coord, "on") else coord
    T = sim.sc.T
    start = int(state.get("episode", c["train"]["episodes"]))

    def measure(w: DeviationLearner) -> tuple[list[float], list[float], int]:
        own, ee, active = [], [], 0
        for i in range(eval_episodes):
            for j, r in enumerate(rngs.values()):
                r.bit_generator.state = eval_stream_state(i, j)
            w.reset_record()
            res = run_episode(esim, ecoord, seed=eval_seed(i), epsilon=0.0, learn=True)
            own.append(w.reward_sum / T)
            ee.append(res["ee_mean"])
            active += w.active_slots
        return own, ee, active

    saved_rngs = {k: r.bit_generator.state for k, r in rngs.items()}
    # Coverage: the share of greedy evaluation decisions taken in a state the agent's table holds
    # (an unseen state has all-zero Q values: its action is a uniform tie-break).
    for lr in wrappers.values():
        lr.count_states = True
    measure(wrappers[todo[0]])
    coverage = {d: (lr.seen / lr.asked if lr.asked else math.nan) for d, lr in wrappers.items()}
    for lr in wrappers.values():
        lr.count_states = False
    results: dict[str, Any] = {}
    t0 = time.perf_counter()
    for d in todo:
        for name, lr in wrappers.items():
            lr.load_state_dict(copy.deepcopy(trained[name]))
            lr.agent, lr.learning, lr.epsilon = None, False, 0.0
        w = wrappers[d]
        n_agents = coord.decisions[d].n_agents
        if not 0 <= agent < n_agents:
            raise ValueError(f"agent={agent}: decision {d} has agents 0..{n_agents - 1}")
        w.agent = agent
        before, ee_before, act_before = measure(w)
        w.learning, w.epsilon = True, eps
        for k, r in rngs.items():
            r.bit_generator.state = saved_rngs[k]
        for k in range(episodes):
            w.reset_record()
            run_episode(sim, coord, seed=train_seed(c["seed"], start + k), epsilon=eps, learn=True)
        w.learning, w.epsilon = False, 0.0
        after, ee_after, act_after = measure(w)
        gap = mean_ci(a - b for a, b in zip(after, before))
        b_est, a_est = mean_ci(before), mean_ci(after)
        results[d] = {
            "agent": agent,
            "before_mean": b_est.mean, "before_ci95": b_est.ci95,
            "after_mean": a_est.mean, "after_ci95": a_est.ci95,
            "gap_mean": gap.mean, "gap_ci95": gap.ci95,
            "gap_significant": bool(math.isfinite(gap.ci95) and (gap.low > 0 or gap.high < 0)),
            "ee_before_mean": float(np.mean(ee_before)), "ee_after_mean": float(np.mean(ee_after)),
            "active_slots_before": act_before, "active_slots_after": act_after,
            "eval_states_seen": coverage[d],
            "before": before, "after": after,
        }  # fmt: skip
    for name, lr in wrappers.items():
        lr.load_state_dict(trained[name])
    return {
        "run_dir": str(Path(run_dir)),
        "algo": c["algo"]["name"],
        "seed": c["seed"],
        "trained_episodes": start,
        "relearn_episodes": episodes,
        "eval_episodes": eval_episodes,
        "epsilon": eps,
        "agent": agent,
        "wall_s": time.perf_counter() - t0,
        "eval_states_seen": coverage,
        "decisions": results,
    }


def deviation_markdown(res: Mapping[str, Any]) -> str:
    """Markdown table of a deviation study."""
    lines = [
        f"Run `{res['run_dir']}` ({res['algo']}, seed {res['seed']}, "
        f"{res['trained_episodes']} training episodes). Agent {res['agent']} of each learner type "
        f"re-learns alone for {res['relearn_episodes']} episodes (epsilon {res['epsilon']:g}), "
        f"all other agents frozen greedy; own mean reward per slot on {res['eval_episodes']} "
        "evaluation episodes, 95% t intervals (gap: paired over episodes). Last column: share of "
        "the greedy evaluation decisions (all agents) taken in a state present in the agent's "
        "table (elsewhere all Q values are 0 and the action is a uniform tie-break).",
        "",
        "| learner | own reward before | own reward after | gap (after - before) | significant |"
        " E^effi before → after (bit/J) | eval states seen in training |",
        "|---|---|---|---|---|---|---|",
    ]
    for d, r in res["decisions"].items():
        b = Estimate(r["before_mean"], r["before_ci95"], math.nan, 0)
        a = Estimate(r["after_mean"], r["after_ci95"], math.nan, 0)
        g = Estimate(r["gap_mean"], r["gap_ci95"], math.nan, 0)
        lines.append(
            f"| {d.upper()} | {b.fmt(3)} | {a.fmt(3)} | {g.fmt(3)} | "
            f"{'yes' if r['gap_significant'] else 'no'} | "
            f"{r['ee_before_mean']:.1f} → {r['ee_after_mean']:.1f} | "
            f"{100 * r.get('eval_states_seen', math.nan):.0f}% |"
        )
    unseen = [d.upper() for d, r in res["decisions"].items()
              if r.get("eval_states_seen", 1.0) < 0.05]  # fmt: skip
    if unseen:
        lines += [
            "",
            f"Caution: for {', '.join(unseen)} fewer than 5% of the evaluation decisions are taken "
            "in states seen in training, so the greedy policy there is a uniform tie-break that "
            "re-learning cannot change (new states every slot): a zero gap for these learners "
            "says that the tables do not generalise, not that the policy is an equilibrium.",
        ]
    return "\n".join(lines) + "\n"
