"""The paper's claims about Figs. 2-4 and the criteria marking each held / not held.

A claim is *held* from the point estimates (means over training seeds) and *significant* when the
95% intervals support it (:mod:`rldc.run.stats`); ``scripts/report.py`` prints the criteria.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rldc.analysis.sweeps import ALGO_LABELS, Point, SweepInfo, series_map, sort_key
from rldc.run.stats import Estimate, spearman, welch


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
    bx = {sort_key(p.x): p for p in b}
    pairs = [(p, bx[sort_key(p.x)]) for p in a if sort_key(p.x) in bx]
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
    maps = {k: {sort_key(p.x): p for p in v} for k, v in others.items()}
    rows = [(p, [m[sort_key(p.x)] for m in maps.values()]) for p in best
            if all(sort_key(p.x) in m for m in maps.values())]  # fmt: skip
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
                others = {f"q = {q:g} m": sorted(p, key=lambda p: sort_key(p.x))
                          for q, p in sorted(q_series.items()) if q != 50.0}  # fmt: skip
                out.append(best_of_claim(fig, "q = 50 m", q_series[50.0], others, xname))
    return out
