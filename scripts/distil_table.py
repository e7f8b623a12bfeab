"""The seeds table of distilled runs: per seed and over seeds (95% Student-t), greedy as the bar.

    python scripts/distil_table.py runs/distil_layouts_lt_nf/s* [--margin 0] [--wide 0 50]
        [--suffix _large]

Reads each run's ``result.json`` (the margin chosen on validation episodes 100-109, the
evaluation episodes 0-9 at every margin, greedy on them) and, with ``--wide FIRST N``, its
``eval_FIRST_N.json`` (``rollout_distil.py --evaluate``: more evaluation episodes, paired with
greedy). Prints markdown: per seed the chosen margin, E^effi on episodes 0-9 at the chosen
margin and at ``--margin``, and the paired ratio to greedy on the wide set at ``--margin``; then
the mean and 95% Student-t interval over seeds of each column.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rldc.analysis.stats import mean_ci


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+")
    ap.add_argument("--margin", type=float, default=0.0, help="the fixed margin reported")
    ap.add_argument("--wide", type=int, nargs=2, default=None, metavar=("FIRST", "N"))
    ap.add_argument("--suffix", default="",
                    help="read eval_FIRST_N<suffix>.json (say +s80 or _large; the 0-9 columns "
                    "stay the runs' own scenario)")  # fmt: skip
    args = ap.parse_args()
    key = str(float(args.margin))
    cols: dict[str, list[float]] = {"chosen": [], "fixed": [], "greedy": [], "wide": [], "wv": []}
    gw_all = None
    print(f"| seed | margin chosen on validation | E^effi at it, episodes 0-9 | E^effi at margin "
          f"{args.margin:g}, episodes 0-9 | greedy, episodes 0-9 |"
          + (f" E^effi at margin {args.margin:g}, episodes {args.wide[0]}-{sum(args.wide) - 1} |"
             f" paired ratio to greedy there (better in) |" if args.wide else "")
          + "\n|---|---|---|---|---|" + ("---|---|" if args.wide else ""))  # fmt: skip
    for run in args.runs:
        res = json.loads((run / "result.json").read_text())
        chosen = float(np.mean(res["test"]))
        fixed = float(res["test_by_margin"][key])
        g = float(np.mean(res["greedy"]))
        cols["chosen"].append(chosen)
        cols["fixed"].append(fixed)
        cols["greedy"].append(g)
        row = f"| {res['seed']} | {res['margin']:g} | {chosen:.1f} | {fixed:.1f} | {g:.1f} |"
        if args.wide:
            name = f"eval_{args.wide[0]}_{args.wide[1]}{args.suffix}.json"
            ev = json.loads((run / name).read_text())
            v, gw = np.array(ev[key]["scores"]), np.array(ev["greedy_scores"])
            r = mean_ci(v / gw)
            cols["wide"].append(r.mean)
            cols["wv"].append(float(v.mean()))
            gw_all = gw
            row += f" {v.mean():.1f} | {r.fmt(3)} ({int((v > gw).sum())} of {len(v)}) |"
        print(row)
    over = "| mean ± 95% CI over seeds | - | " + " | ".join(
        mean_ci(np.array(cols[c])).fmt() for c in ("chosen", "fixed", "greedy")
    ) + " |"  # fmt: skip
    if args.wide:
        over += (
            f" {mean_ci(np.array(cols['wv'])).fmt()} | {mean_ci(np.array(cols['wide'])).fmt(3)} |"
        )
    print(over)
    if gw_all is not None:
        print(f"\ngreedy on episodes {args.wide[0]}-{sum(args.wide) - 1}: {mean_ci(gw_all).fmt()} "
              "(95% Student-t over the episodes)")  # fmt: skip


if __name__ == "__main__":
    main()
