"""Per-seed table of learner=expert runs (rldc.analysis.expert): one row a run, the recipe's mean
over seeds, and optionally the CSVs of docs/figures (per seed; per round). With --greedy, the
runs are learner=dqfd runs paired with that algo=greedy run's evaluation episodes.

    python scripts/expert_table.py runs/expert/*/ --csv docs/figures/expert_paper.csv \\
        --rounds docs/figures/expert_paper_rounds.csv
    python scripts/expert_table.py runs/dqfd/*/ --greedy runs/greedy200/*/ \\
        --csv docs/figures/dqfd_paper.csv
"""

from __future__ import annotations

import argparse
import sys

from rldc.analysis.expert import (
    COLUMNS,
    DQFD_COLUMNS,
    dqfd_rows,
    expert_rows,
    recipe_line,
    round_rows,
    write_csv,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "runs", nargs="+", help="run directories of learner=expert (learner=dqfd with --greedy)"
    )
    ap.add_argument("--csv", help="write the per-seed rows here")
    ap.add_argument("--rounds", help="write the rounds' curve here")
    ap.add_argument("--greedy", help="learner=dqfd runs: the algo=greedy run to pair with")
    args = ap.parse_args(argv)
    if args.greedy and args.rounds:
        ap.error("--rounds: learner=expert runs only (not with --greedy)")
    try:
        rows = dqfd_rows(args.runs, args.greedy) if args.greedy else expert_rows(args.runs)
        rows.sort(key=lambda r: (r.get("demo_weight", 0), r.get("lr", 0), r["seed"]))
    except (ValueError, KeyError, OSError) as err:
        print(f"expert_table: {err}", file=sys.stderr)
        return 2
    shown = [c for c in (DQFD_COLUMNS if args.greedy else COLUMNS) if c != "command"]
    print("| " + " | ".join(shown) + " |")
    print("|" + "---|" * len(shown))
    for r in rows:
        print("| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c])
                                for c in shown) + " |")  # fmt: skip
    arms = sorted({(r["demo_weight"], r["lr"]) for r in rows}) if args.greedy else [None]
    for arm in arms:  # learner=dqfd: one line per (demo_weight, lr)
        part = [r for r in rows if arm is None or (r["demo_weight"], r["lr"]) == arm]
        head = "" if arm is None else f"demo_weight={arm[0]:g} lr={arm[1]:g}: "
        print(head + recipe_line(part))
    if args.csv:
        write_csv(rows, args.csv)
    if args.rounds:
        write_csv(round_rows(args.runs), args.rounds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
