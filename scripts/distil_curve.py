"""The data curve of distilled runs: evaluation E^effi against the environment-slots collected.

    python scripts/distil_curve.py --out docs/figures/distil_curve_paper \
        runs/distil_layouts_lt_mc4/s9? [--fits fit500 fit1000 fit2000] [--wide 0 50] [--margin 0]

A distilled run (``scripts/rollout_distil.py``) learns from a collection, not online, so its
learning curve is the same fit on growing prefixes of the collection: ``<run>/<fit>`` holds a
fit of the run's first N episodes (``rollout_distil.py --episodes 0 --pool <run>
--fit-episodes N --out <run>/fitN`` with the run's seed; N = all its episodes gives the run's own
heads). Each point is read from its ``result.json`` (``env_slots``: the slots greedy played to
collect it; ``wall_fit_s``; the run's collection time is charged pro rata by episodes) and
its ``eval_FIRST_N.json``
(``--evaluate FIRST N``: E^effi at ``--margin`` paired by episode with greedy). The runs are
the training seeds; every one must have every fit.

Writes ``<out>.png`` (mean over seeds and its 95% Student-t band, greedy's mean as a line) and
``<out>.md`` (per point: env-slots, the wall seconds it took, E^effi and the paired ratio to
greedy, mean +- 95% CI over seeds; then the first point whose mean passes greedy).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rldc.analysis.plots import curve_axes, save_curve
from rldc.analysis.stats import mean_ci


def point(run: Path, fit: str, wide: str, margin: str, whole: dict) -> dict:
    """One fit's env-slots, wall seconds (its share of the run's collection, pro rata by
    episodes, plus its own fit), E^effi and paired ratio on the wide evaluation set; ``whole``
    is the run's own result.json."""
    d = run / fit
    for f in ("result.json", f"eval_{wide}.json"):
        if not (d / f).exists():
            raise SystemExit(f"distil_curve: no {f} in {d}")
    res = json.loads((d / "result.json").read_text())
    ev = json.loads((d / f"eval_{wide}.json").read_text())
    if margin not in ev:
        raise SystemExit(f"distil_curve: {d}/eval_{wide}.json has no margin {margin}")
    v, g = np.asarray(ev[margin]["scores"]), np.asarray(ev["greedy_scores"])
    if not res.get("fit_episodes"):
        raise SystemExit(f"distil_curve: {d} is not a --fit-episodes fit")
    share = res["fit_episodes"] / whole["episodes"]
    return {
        "slots": res["env_slots"],
        "wall": share * whole["wall_collect_s"] + res["wall_fit_s"],
        "ee": float(v.mean()),
        "ratio": float((v / g).mean()),
        "greedy": float(g.mean()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="the runs (training seeds)")
    ap.add_argument("--fits", nargs="+", required=True, help="the prefix fits' folders in each run")
    ap.add_argument("--wide", type=int, nargs=2, default=(0, 50), metavar=("FIRST", "N"))
    ap.add_argument("--margin", type=float, default=0.0)
    ap.add_argument("--out", required=True, help="output path without extension")
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    wide, margin = f"{args.wide[0]}_{args.wide[1]}", str(float(args.margin))
    pts = []  # (seeds, points)
    for run in args.runs:
        if not (run / "result.json").exists():
            raise SystemExit(f"distil_curve: no result.json in {run}")
        whole = json.loads((run / "result.json").read_text())
        pts.append([point(run, f, wide, margin, whole) for f in args.fits])
    cols = {k: np.array([[p[k] for p in row] for row in pts]) for k in pts[0][0]}
    order = np.argsort(cols["slots"].mean(axis=0))
    cols = {k: v[:, order] for k, v in cols.items()}
    x = cols["slots"].mean(axis=0)
    est = [mean_ci(cols["ee"][:, i]) for i in range(x.size)]
    bar = float(cols["greedy"].mean())
    fig, ax = curve_axes()
    m = np.array([e.mean for e in est])
    h = np.nan_to_num(np.array([e.ci95 for e in est]))
    ax.plot(x, m, marker="o", label=f"distilled head (n={len(pts)} seeds, margin {args.margin:g})")
    ax.fill_between(x, m - h, m + h, alpha=0.2)
    ax.axhline(bar, ls="--", color="k", lw=1)
    ax.text(
        0.01, bar, f"greedy {bar:.0f}", va="bottom", fontsize=8, transform=ax.get_yaxis_transform()
    )
    out = Path(args.out)
    save_curve(
        fig, ax, args.title,
        "environment-slots collected (greedy's play; the planner's labels on top)",
        f"evaluation E^effi, episodes {args.wide[0]}-{sum(args.wide) - 1} (bit/J)", out,
    )  # fmt: skip
    md = [
        f"runs: {', '.join(str(r) for r in args.runs)}; evaluation episodes "
        f"{args.wide[0]}-{sum(args.wide) - 1}, margin {args.margin:g}; greedy {bar:.1f} "
        "(mean over the runs' tie-break streams)",
        "",
        "| env-slots collected (mean over seeds) | wall s (collection pro rata + fit) | "
        "E^effi (bit/J, mean ± 95% CI over seeds) | paired ratio to greedy (mean ± 95% CI "
        "over seeds) |",
        "|---|---|---|---|",
    ]
    for i in range(x.size):
        md.append(
            f"| {x[i]:,.0f} | {cols['wall'][:, i].mean():,.0f} | {est[i].fmt()} | "
            f"{mean_ci(cols['ratio'][:, i]).fmt(3)} |"
        )
    above = np.flatnonzero(m > bar)
    md += [
        "",
        "time to quality (first point whose mean passes greedy): "
        + (
            f"{x[above[0]]:,.0f} env-slots, {cols['wall'][:, above[0]].mean():,.0f} s"
            if above.size
            else "not passed"
        ),
    ]
    out.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
