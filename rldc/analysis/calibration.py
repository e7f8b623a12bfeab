"""The demand calibration: time-average E^effi of the fixed policies against the request
probability (``scripts/calibrate.py``; docs/model.md, "Demand calibration"). Fixed policies
only: the demand parameters are chosen once for the scenario, never tuned per algorithm.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.model.decisions import DECISIONS
from rldc.model.scenario import Scenario
from rldc.run.experiment import ci95, run_episode
from rldc.run.seeds import eval_seed
from rldc.sim.simulator import Simulator

POLICIES: dict[str, dict[str, str]] = {
    "random": dict.fromkeys(DECISIONS, "random"),  # algo=random
    "greedy": dict(GUIDE_RULES),  # algo=greedy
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


def efficiency(sc: Scenario, sources: Mapping[str, str], episodes: int) -> tuple[float, float]:
    """Mean and 95% CI half-width of the episode time-average E^effi (bit/J) of a fixed policy
    over the first ``episodes`` evaluation episodes."""
    sim = Simulator(sc, seed=0)
    coord = Coordinator(sim, sources, None, rng=np.random.default_rng(0))
    vals = [run_episode(sim, coord, seed=eval_seed(i), epsilon=0.0, learn=False)["ee_mean"]
            for i in range(episodes)]  # fmt: skip
    return float(np.mean(vals)), ci95(vals)


def table(p_requests: Iterable[float], episodes: int) -> str:
    """Markdown table: one row per request probability, one column per policy of
    :data:`POLICIES` (mean ± 95% half-width, bit/J), at the default scenario otherwise."""
    names = list(POLICIES)
    lines = ["| p_request | " + " | ".join(f"{n} (bit/J)" for n in names) + " |",
             "|---|" + "---|" * len(names)]  # fmt: skip
    for p in p_requests:
        cells = []
        for n in names:
            mean, ci = efficiency(Scenario(p_request=p), POLICIES[n], episodes)
            cells.append(f"{mean:.1f} ± {ci:.1f}")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
