"""Per-run table of trained runs paired with greedy (rldc.analysis.paired): one row a run, a line
per variant over seeds, and optionally the CSV of docs/figures.

    python scripts/marl_table.py runs/vdn_1m/*/ runs/ippo_1m/*/ --csv docs/figures/marl_paper.csv
    python scripts/marl_table.py runs/mappo_1m/*/ --csv docs/figures/marl_paper.csv --merge
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from rldc.analysis.expert import write_csv
from rldc.analysis.paired import COLUMNS, paired_rows, variant_lines

SHOWN = ("variant", "seed", "ee", "ratio", "ratio_ci95", "better_in", "env_slots", "wall_s",
         "slots_per_s", "captured", "conflicts")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories whose summary pairs with greedy")
    ap.add_argument("--csv", help=f"write the rows here (columns: {', '.join(COLUMNS)})")
    ap.add_argument("--greedy", metavar="RUN",
                    help="an algo=greedy run on the same evaluation episodes, to pair runs "
                    "whose summary has no greedy_ee (learner=dqn, tabular)")  # fmt: skip
    ap.add_argument("--merge", action="store_true",
                    help="keep the --csv file's rows of other runs (a row of the same command "
                    "and seed is replaced)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.merge and not args.csv:
        print("marl_table: --merge needs --csv", file=sys.stderr)
        return 2
    try:
        rows = paired_rows(args.runs, greedy=args.greedy)
        kept = _other_rows(Path(args.csv), rows) if args.merge else []
    except (ValueError, KeyError, OSError) as err:
        print(f"marl_table: {err}", file=sys.stderr)
        return 2
    rows.sort(key=_order)
    print("| " + " | ".join(SHOWN) + " |")
    print("|" + "---|" * len(SHOWN))
    for r in rows:
        print("| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else f"{r[c]}"
                                for c in SHOWN) + " |")  # fmt: skip
    for line in variant_lines(rows):
        print(line)
    if args.csv:
        write_csv(sorted(kept + rows, key=_order), args.csv)
    return 0


def _order(r: dict) -> tuple:
    """Variant, budget, then seed: a new row's values or a kept CSV row's text; a run without a
    recorded seed (None, or "" in the CSV) first, not a TypeError against ints."""
    seed = None if r["seed"] in (None, "") else int(r["seed"])
    return r["variant"], int(r["env_slots"]), seed is not None, seed or 0


def _other_rows(path: Path, rows: list[dict]) -> list[dict]:
    """The CSV's rows (as text) of runs not among ``rows`` (by command and seed)."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        old = list(csv.DictReader(f))
    if old and list(old[0]) != list(COLUMNS):
        raise ValueError(f"{path}: its columns are not {', '.join(COLUMNS)}")
    new = {(str(r["command"]), str(r["seed"])) for r in rows}
    return [r for r in old if (r["command"], r["seed"]) not in new]


if __name__ == "__main__":
    raise SystemExit(main())
