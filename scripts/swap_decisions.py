"""Which learned decisions beat the greedy heuristic? Swap them one at a time and evaluate.

    python scripts/swap_decisions.py runs/sweeps/cmp_paper_best/* [--episodes 10]

For every trained run (one per seed) the policy is evaluated greedily on the common evaluation
seeds (1) as trained, (2) with one decision replaced by its greedy rule (the others learned), and
(3) with only that decision learned (the others greedy). Prints a markdown table: mean E^effi and
95% Student-t interval over the runs, and the all-greedy policy on the same seeds. A decision
whose "only learned" value is below the greedy policy is one where learning lost to the rule.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from rldc.algos.coordinator import GUIDE_RULES
from rldc.analysis.stats import mean_ci
from rldc.model.decisions import DECISIONS
from rldc.run.experiment import evaluate, load_run


def evaluate_with(run: Path, sources: dict[str, str], episodes: int) -> float:
    """Mean greedy E^effi of the run's learners with some decisions replaced by fixed rules."""
    loaded = load_run(run, algo=sources, device="cpu")
    return float(np.mean(evaluate(*loaded.evaluator(), episodes, loaded.rngs)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--episodes", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(1)  # as in training: more threads only contend on a shared machine
    runs = [r for r in args.runs if (r / "checkpoint.pt").exists()]
    if not runs:
        raise SystemExit("swap_decisions: no run directory with a checkpoint.pt given")
    greedy = {d: GUIDE_RULES[d] for d in DECISIONS}
    rows = [("all learned", mean_ci(evaluate_with(r, {}, args.episodes) for r in runs))]
    for d in DECISIONS:
        swapped = mean_ci(evaluate_with(r, {d: greedy[d]}, args.episodes) for r in runs)
        only = {e: greedy[e] for e in DECISIONS if e != d}
        alone = mean_ci(evaluate_with(r, only, args.episodes) for r in runs)
        rows.append((f"{d}: greedy rule instead", swapped))
        rows.append((f"{d}: only this one learned", alone))
    base = evaluate_with(runs[0], greedy, args.episodes)
    print(f"| policy ({len(runs)} runs, {args.episodes} eval episodes) | eval E^effi (bit/J) |")
    print("|---|---|")
    for name, est in rows:
        print(f"| {name} | {est.fmt()} |")
    print(f"| all greedy (the heuristic) | {base:.1f} |")


if __name__ == "__main__":
    main()
