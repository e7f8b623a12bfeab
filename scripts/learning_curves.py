"""Learning curves and end points of labelled groups of runs, against a fixed-policy line.

    python scripts/learning_curves.py --out docs/figures/learning_paper \
        --series "DQN aligned=runs/sweeps/learn_paper/*rewards_aligned*" \
        --series "tabular printed=runs/sweeps/learn_tab/*state_printed*" \
        --line "greedy=runs/sweeps/learn_greedy/*"

Each ``--series LABEL=GLOB`` is a group of run directories (one per training seed) holding a
``summary.json``; ``--line LABEL=GLOB`` is a fixed policy drawn as a horizontal line at its mean
evaluation efficiency. Writes ``<out>.png`` (evaluation E^effi against environment-slots: mean
over seeds and its 95% Student-t band) and ``<out>.md`` (per series: final eval E^effi, mean +-
95% CI over seeds, the seeds, the budget, wall seconds per run, and the time to quality: wall
seconds and env-slots until the mean curve first passes the line). Every run must use the same
evaluation episodes (the common evaluation seeds of ``rldc.run.seeds.eval_seed``).
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import numpy as np

from rldc.analysis.plots import curve_axes, save_curve
from rldc.analysis.stats import mean_ci


def _runs(pattern: str) -> list[dict]:
    paths = sorted(p for p in glob.glob(pattern) if (Path(p) / "summary.json").exists())
    if not paths:
        raise SystemExit(f"learning_curves: no run with a summary.json matches {pattern!r}")
    return [json.loads((Path(p) / "summary.json").read_text()) for p in paths]


def _split(spec: str) -> tuple[str, str]:
    if "=" not in spec:
        raise SystemExit(f"learning_curves: expected LABEL=GLOB, got {spec!r}")
    label, pattern = spec.split("=", 1)
    return label.strip(), pattern.strip()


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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--series", action="append", default=[], help="LABEL=GLOB of run dirs")
    ap.add_argument("--line", action="append", default=[], help="LABEL=GLOB of fixed policies")
    ap.add_argument("--out", required=True, help="output path without extension")
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    if not args.series:
        raise SystemExit("learning_curves: give at least one --series LABEL=GLOB")
    fig, ax = curve_axes()
    lines = {}
    for spec in args.line:
        label, pattern = _split(spec)
        runs = _runs(pattern)
        # A fixed policy has no training seed to vary: one run's interval is over its episodes.
        est = mean_ci(runs[0]["eval_ee"] if len(runs) == 1 else [r["eval_ee_mean"] for r in runs])
        lines[label] = (est, runs)
        ax.axhline(est.mean, ls="--", color="k", lw=1)
        ax.text(0, est.mean, f" {label} {est.mean:.0f}", va="bottom", fontsize=8)
    rows = []
    for spec in args.series:
        label, pattern = _split(spec)
        runs = _runs(pattern)
        x, m, h, wall = curve(runs)
        ax.plot(x, m, label=f"{label} (n={len(runs)})")
        ax.fill_between(x, m - h, m + h, alpha=0.2)
        end = mean_ci(r["eval_ee_mean"] for r in runs)
        seeds = ",".join(str(r["seed"]) for r in sorted(runs, key=lambda r: r["seed"]))
        ttq = []
        for ll, (lest, _) in lines.items():
            above = np.flatnonzero(m > lest.mean)
            if above.size:
                i = int(above[0])
                ttq.append(f"{ll}: {wall[i]:.0f} s, {x[i]:.0f} slots")
            else:
                ttq.append(f"{ll}: not passed")
        rows.append(
            f"| {label} | {end.fmt()} | {seeds} | {runs[0]['train_slots']} | "
            f"{np.mean([r['wall_s'] for r in runs]):.0f} | {'; '.join(ttq) or '-'} |"
        )
    out = Path(args.out)
    save_curve(fig, ax, args.title, "training environment-slots", "evaluation E^effi (bit/J)", out)
    md = [
        "| series | final eval E^effi (bit/J, mean ± 95% CI over seeds) | seeds | env-slots/run "
        "| wall s/run | time to quality (first eval above the line) |",
        "|---|---|---|---|---|---|",
        *rows,
    ]
    for label, (est, fixed) in lines.items():
        over = "evaluation episodes" if len(fixed) == 1 else "runs"
        md.append(f"| {label} (fixed policy; interval over {over}) | {est.fmt()} | - | - | - | - |")
    out.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
