"""The figures of a sweep: efficiency per series over the swept parameter with 95% bands (Figs.
2-4), the ablation bar chart, and the axes and saving of the learning-curve scripts' figures
(matplotlib, Agg backend, imported on first use)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rldc.analysis.sweeps import FULL_LABEL, AblationRow, Point, SweepInfo, series_map

Y_LABEL = "Energy efficiency (bit/J)"
TITLES = {
    "fig2": "Energy efficiency w.r.t. the amounts of IoT devices",
    "fig3": "Energy efficiency w.r.t. UAV velocities",
    "fig4": "Energy efficiency w.r.t. storage capacities of each leader UAV",
    "ablation": "Ablation: each learned decision replaced by a fixed rule",
}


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


def curve_axes(figsize: tuple[float, float] = (7.0, 4.2)):
    """A new (figure, axes) for a learning curve (the scripts' efficiency against slots)."""
    return _pyplot().subplots(figsize=figsize)


def save_curve(fig, ax, title: str, xlabel: str, ylabel: str, out: str | Path) -> Path:
    """Label, legend and grid a learning curve's axes, save it as ``out`` with suffix .png
    (folders made), close it; returns the PNG's path."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    png = Path(out).with_suffix(".png")
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    _pyplot().close(fig)
    return png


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
