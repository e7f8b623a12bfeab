"""Benchmark: the batched rollout planner against per-candidate simulator copies, same slots.

    python benchmarks/bench_rollout.py [--slots 3] [--horizon 8] [--mc 4] [k=v ...]

The reference scores every candidate of ``RolloutPlanner`` (the base joint action and every
one-agent change of LT, DC, FT, TD) by deep copies of the batch-1 simulator, one per candidate
and future, stepped slot by slot with the greedy heuristic, as ``scripts/rollout_headroom.py``
did before ``rldc.algos.rollout``. Both run on the same greedy slots of evaluation episode 0;
the script prints seconds per planned slot for each and their ratio (a speed-up > 1 means the
batched planner is faster). The two do not draw the same futures, so only the time is compared.
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.rollout import RolloutPlanner
from rldc.cli.evaluate import env_overrides
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.sim.simulator import Simulator


def reference(sim: Simulator, greedy: Coordinator, planner: RolloutPlanner, obs: dict,
              base: dict) -> None:  # fmt: skip
    """Every candidate x future on its own deep copy (the cost of the unbatched planner)."""
    acts, _ = planner._candidates(obs, base)
    H = min(planner.horizon, sim.sc.T - sim.t)
    for c in range(planner.n_cand):
        cand = {k: v[c : c + 1] for k, v in acts.items()}
        for j in range(planner.mc):
            s = copy.deepcopy(sim)
            s.rng = np.random.default_rng([j, sim.t])
            g = greedy.on(s)
            g.rng = np.random.default_rng([j, sim.t, 1])
            s.step(cand)
            for _ in range(H - 1):
                a, _ = g.act(s.observe(), 0.0)
                s.step(a)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=3)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--mc", type=int, default=4)
    ap.add_argument("env", nargs="*", metavar="key=value", help="scenario overrides")
    args = ap.parse_args()
    if args.slots < 1:
        raise SystemExit("bench_rollout: --slots >= 1")
    sc = Scenario(**env_overrides(tuple(kv.split("=", 1)) for kv in args.env))
    sim = Simulator(sc, batch_size=1, seed=0)
    obs = sim.reset(seed=seeds.eval_seed(0))
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=seeds.rules_rng(0))
    planner = RolloutPlanner(sim, greedy, args.horizon, args.mc)
    t_b = t_r = 0.0
    for _ in range(args.slots):
        base, _ = greedy.act(obs, 0.0)
        t0 = time.perf_counter()
        planner.gains(sim, obs, base)
        t_b += time.perf_counter() - t0
        t0 = time.perf_counter()
        reference(sim, greedy, planner, obs, base)
        t_r += time.perf_counter() - t0
        sim.step(base)
        obs = sim.observe()
    n = args.slots
    print(f"candidates {planner.n_cand}, futures {args.mc}, horizon {args.horizon}, slots {n}")
    print(f"per-candidate copies: {t_r / n:.3f} s/slot")
    print(f"batched planner:      {t_b / n:.3f} s/slot")
    print(f"speed-up: {t_r / t_b:.1f}x")


if __name__ == "__main__":
    main()
