"""Residual acting over the heuristic: evaluate trained policies at several anchor margins.

    python scripts/anchor_sweep.py runs/sweeps/cmp_paper_best/* [--margins 0 0.05 0.1 inf]

Each trained run (one per seed) is evaluated greedily on the common evaluation seeds with
``learner.anchor`` = each margin: an agent keeps the guide rule's action (the greedy heuristic)
unless the learned Q of its best valid action beats the rule action's Q by more than the margin
(in the learner's normalised Q units). Margin 0 is the learned policy itself; ``inf`` is the
heuristic. Prints a markdown table: mean E^effi and 95% Student-t interval over the runs.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from rldc.algos.coordinator import GUIDE_RULES
from rldc.analysis.stats import mean_ci
from rldc.run.experiment import evaluate, load_run


def evaluate_at(run: Path, margin: float, episodes: int, first: int = 0) -> float:
    """Mean greedy E^effi of a run's policy acting with anchor ``margin`` (inf: the rules) on
    evaluation episodes first .. first + episodes - 1."""
    if math.isinf(margin):
        loaded = load_run(run, algo=dict(GUIDE_RULES), device="cpu")
    else:
        loaded = load_run(run, anchor=margin, device="cpu")
    return float(np.mean(evaluate(*loaded.evaluator(), episodes, loaded.rngs, first)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--margins", nargs="+", type=float, default=[0.0, 0.02, 0.05, 0.1, 0.2,
                                                                  0.5, 1.0, math.inf])  # fmt: skip
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--first", type=int, default=0,
                    help="first evaluation episode (e.g. 100: validation episodes, not the "
                    "reported 0-9)")  # fmt: skip
    args = ap.parse_args()
    torch.set_num_threads(1)
    runs = [r for r in args.runs if (r / "checkpoint.pt").exists()]
    if not runs:
        raise SystemExit("anchor_sweep: no run directory with a checkpoint.pt given")
    bad = [m for m in args.margins if not m >= 0.0]
    if bad:
        raise SystemExit(f"anchor_sweep: --margins {bad[0]}: must be >= 0 (inf: the heuristic)")
    last = args.first + args.episodes - 1
    print(f"| anchor margin ({len(runs)} runs, eval episodes {args.first}-{last}) "
          "| eval E^effi (bit/J) | per run |")  # fmt: skip
    print("|---|---|---|")
    for m in args.margins:
        values = [evaluate_at(r, m, args.episodes, args.first) for r in runs]
        est = mean_ci(values)
        name = f"{m:g}" + (" (learned)" if m == 0 else "")
        if math.isinf(m):
            name = "inf (the heuristic)"
        per = ", ".join(f"{v:.1f}" for v in values)
        print(f"| {name} | {est.fmt()} | {per} |", flush=True)


if __name__ == "__main__":
    main()
