"""Learning curves and end points of labelled groups of runs, against fixed-policy lines
(``scripts/learning_curves.py``; docs/comparison.md's figures).

A series is a group of runs (one per training seed, their ``summary.json`` dicts); a line is a
fixed policy drawn at its mean evaluation efficiency. Every run must use the same evaluation
episodes (the common evaluation seeds of ``rldc.run.seeds.eval_seed``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rldc.analysis.plots import curve_axes, save_curve
from rldc.run.stats import Estimate, mean_ci

Group = tuple[str, list[dict]]  # (label, the runs' summaries)


def curve(runs: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(env-slots, mean, 95% half-width, mean wall s) at the evaluations all runs share."""
    hist = [np.asarray(r["eval_history"], dtype=float) for r in runs]
    n = min(len(h) for h in hist)
    slots = hist[0][:n, 2]
    vals = np.stack([h[:n, 1] for h in hist])  # (seeds, points)
    est = [mean_ci(vals[:, i]) for i in range(n)]
    walls = [r.get("eval_wall_s", [])[:n] for r in runs]
    wall = np.mean([w for w in walls if len(w) == n], axis=0) if all(walls) else np.full(n, np.nan)
    return (
        slots,
        np.array([e.mean for e in est]),
        np.nan_to_num(np.array([e.ci95 for e in est])),
        wall,
    )


def fixed_line(runs: list[dict]) -> Estimate:
    """A fixed policy's level: it has no training seed to vary, so one run's interval is over
    its evaluation episodes, several runs' over the runs."""
    return mean_ci(runs[0]["eval_ee"] if len(runs) == 1 else [r["eval_ee_mean"] for r in runs])


def _time_to_quality(x: np.ndarray, m: np.ndarray, wall: np.ndarray,
                     lines: dict[str, tuple[Estimate, list[dict]]]) -> str:  # fmt: skip
    ttq = []
    for ll, (lest, _) in lines.items():
        above = np.flatnonzero(m > lest.mean)
        if above.size:
            i = int(above[0])
            ttq.append(f"{ll}: {wall[i]:.0f} s, {x[i]:.0f} slots")
        else:
            ttq.append(f"{ll}: not passed")
    return "; ".join(ttq) or "-"


def learning_curves(series: Sequence[Group], fixed: Sequence[Group], out: Path,
                    title: str = "") -> list[str]:  # fmt: skip
    """Write ``<out>.png`` (evaluation E^effi against environment-slots: mean over seeds and its
    95% Student-t band, fixed policies as dashed lines) and ``<out>.md`` (per series: final
    evaluation E^effi, mean ± 95% CI over seeds, the seeds, the budget, wall seconds per run and
    the time to quality: wall seconds and env-slots until the mean curve first passes each
    line). Returns the markdown lines."""
    fig, ax = curve_axes()
    lines = {}
    for label, runs in fixed:
        est = fixed_line(runs)
        lines[label] = (est, runs)
        ax.axhline(est.mean, ls="--", color="k", lw=1)
        ax.text(0, est.mean, f" {label} {est.mean:.0f}", va="bottom", fontsize=8)
    rows = []
    for label, runs in series:
        x, m, h, wall = curve(runs)
        ax.plot(x, m, label=f"{label} (n={len(runs)})")
        ax.fill_between(x, m - h, m + h, alpha=0.2)
        end = mean_ci(r["eval_ee_mean"] for r in runs)
        seeds = ",".join(str(r["seed"]) for r in sorted(runs, key=lambda r: r["seed"]))
        rows.append(
            f"| {label} | {end.fmt()} | {seeds} | {runs[0]['train_slots']} | "
            f"{np.mean([r['wall_s'] for r in runs]):.0f} | "
            f"{_time_to_quality(x, m, wall, lines)} |"
        )
    save_curve(fig, ax, title, "training environment-slots", "evaluation E^effi (bit/J)", out)
    md = [
        "| series | final eval E^effi (bit/J, mean ± 95% CI over seeds) | seeds | env-slots/run "
        "| wall s/run | time to quality (first eval above the line) |",
        "|---|---|---|---|---|---|",
        *rows,
    ]
    for label, (est, runs) in lines.items():
        over = "evaluation episodes" if len(runs) == 1 else "runs"
        md.append(f"| {label} (fixed policy; interval over {over}) | {est.fmt()} | - | - | - | - |")
    out.with_suffix(".md").write_text("\n".join(md) + "\n")
    return md
