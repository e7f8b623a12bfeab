"""Demand calibration: time-average E^effi of the fixed policies against the demand parameters.

    python scripts/calibrate.py [--episodes 20] [--p 0.1 0.25 0.5 1.0]

Prints a markdown table (docs/model.md, "Demand calibration"). Fixed policies only: the demand
parameters are chosen once for the scenario, never tuned per algorithm.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from rldc.algos.coordinator import Coordinator
from rldc.model.decisions import DECISIONS
from rldc.model.scenario import Scenario
from rldc.run.experiment import ci95, run_episode
from rldc.run.seeds import eval_seed
from rldc.sim.simulator import Simulator

CONF = Path(__file__).resolve().parent.parent / "conf" / "algo"


def algo_sources(name: str) -> dict[str, str]:
    """Decision -> rule of a fixed-policy algorithm, read from its conf/algo/<name>.yaml."""
    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    return {d: str(cfg.get(d, "learn")) for d in DECISIONS}


POLICIES = {
    "random": algo_sources("random"),
    "greedy": algo_sources("greedy"),
    # never return voluntarily, keep the placement, random-walk, always delegate
    "static": {
        "er": "never",
        "ap": "keep",
        "lt": "random",
        "dc": "stay",
        "ft": "random",
        "td": "always",
    },  # fmt: skip
}


def efficiency(sc: Scenario, sources: dict[str, str], episodes: int) -> tuple[float, float]:
    """Mean and 95% CI half-width of the episode time-average E^effi (bit/J)."""
    sim = Simulator(sc, seed=0)
    coord = Coordinator(sim, sources, None, rng=np.random.default_rng(0))
    vals = [run_episode(sim, coord, seed=eval_seed(i), epsilon=0.0, learn=False)["ee_mean"]
            for i in range(episodes)]  # fmt: skip
    return float(np.mean(vals)), ci95(vals)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--p", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0])
    args = ap.parse_args()
    t0 = time.perf_counter()
    names = list(POLICIES)
    print("| p_request | " + " | ".join(f"{n} (bit/J)" for n in names) + " |")
    print("|---|" + "---|" * len(names))
    for p in args.p:
        cells = []
        for n in names:
            mean, ci = efficiency(Scenario(p_request=p), POLICIES[n], args.episodes)
            cells.append(f"{mean:.1f} ± {ci:.1f}")
        print(f"| {p} | " + " | ".join(cells) + " |")
    print(f"\n{args.episodes} episodes x 100 slots per cell; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
