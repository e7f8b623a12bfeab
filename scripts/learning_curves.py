"""Learning curves and end points of labelled groups of runs, against a fixed-policy line.

    python scripts/learning_curves.py --out docs/figures/learning_paper \
        --series "DQN aligned=runs/sweeps/learn_paper/*rewards_aligned*" \
        --series "tabular printed=runs/sweeps/learn_tab/*state_printed*" \
        --line "greedy=runs/sweeps/learn_greedy/*"

Each ``--series LABEL=GLOB`` is a group of run directories (one per training seed) holding a
``summary.json``; ``--line LABEL=GLOB`` is a fixed policy drawn as a horizontal line at its mean
evaluation efficiency. Writes ``<out>.png`` and ``<out>.md``
(:func:`rldc.analysis.curves.learning_curves`).
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

from rldc.analysis.curves import learning_curves


def _runs(pattern: str) -> list[dict]:
    paths = sorted(p for p in glob.glob(pattern) if (Path(p) / "summary.json").exists())
    if not paths:
        raise SystemExit(f"learning_curves: no run with a summary.json matches {pattern!r}")
    return [json.loads((Path(p) / "summary.json").read_text()) for p in paths]


def _group(spec: str) -> tuple[str, list[dict]]:
    if "=" not in spec:
        raise SystemExit(f"learning_curves: expected LABEL=GLOB, got {spec!r}")
    label, pattern = spec.split("=", 1)
    return label.strip(), _runs(pattern.strip())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--series", action="append", default=[], help="LABEL=GLOB of run dirs")
    ap.add_argument("--line", action="append", default=[], help="LABEL=GLOB of fixed policies")
    ap.add_argument("--out", required=True, help="output path without extension")
    ap.add_argument("--title", default="")
    args = ap.parse_args()
    if not args.series:
        raise SystemExit("learning_curves: give at least one --series LABEL=GLOB")
    fixed = [_group(s) for s in args.line]
    series = [_group(s) for s in args.series]
    print("\n".join(learning_curves(series, fixed, Path(args.out), args.title)))


if __name__ == "__main__":
    main()
