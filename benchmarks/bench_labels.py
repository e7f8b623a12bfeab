"""Benchmark: the cost and the noise of the planner's labels, compact batches against full ones.

    python benchmarks/bench_labels.py [--slots 8] [--mc 8] [--horizon 8] [k=v ...]

``learner=expert`` labels a slot with :meth:`rldc.algos.rollout.RolloutPlanner.gains` (the
observed teacher: estimated ranking, devices drawn in their cells). The reference is the full
batch (``compact=False``: one row per candidate, a masked change replaying the base action);
the current planner simulates only the valid candidates (``compact=True``). Both label the same
greedy slots of evaluation episodes 0.. (every ``T // slots``-th slot), one thread, and give the
same gains bit for bit (tests/test_rollout.py), so only time and rows differ. For LT, DC, FT
alone and for the three in one call the script prints the ratio of rows simulated, labelled
slots per second per core (compact, full, their ratio) and the labels' noise at equal cost: the
mean standard error of a gain (bit/J over the horizon) of the full batch with ``mc`` futures
against the compact batch with ``mc`` x the measured speed-up futures (rounded down), and their
ratio (< 1: less noise).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.rollout import RolloutPlanner
from rldc.cli.evaluate import env_overrides
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.sim.simulator import Simulator

SETS = (("lt",), ("dc",), ("ft",), ("lt", "dc", "ft"))


def states(sc: Scenario, n: int) -> list[tuple[Simulator, dict, dict]]:
    """``n`` greedy slots (a simulator copy each, its observation and greedy's action)."""
    import copy

    out, every, e = [], max(1, sc.T // n), 0
    while len(out) < n:
        sim = Simulator(sc, batch_size=1, seed=0)
        obs = sim.reset(seed=seeds.eval_seed(e))
        greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=seeds.rules_rng(e))
        for t in range(sc.T):
            base, _ = greedy.act(obs, 0.0)
            if t % every == 0 and len(out) < n:
                out.append((copy.deepcopy(sim), obs, base))
            sim.step(base)
            obs = sim.observe()
        e += 1
    return out


def label(slots: list, decisions: tuple[str, ...], mc: int, horizon: int,
          compact: bool) -> tuple[float, float, int]:  # fmt: skip
    """(seconds per labelled slot, mean SE of the valid non-base gains, planner slots) over
    ``slots``, timed on
    a second pass of one planner (its batches made on the first, as in a collection)."""
    sim0 = slots[0][0]
    greedy = Coordinator(sim0, dict(GUIDE_RULES), None, rng=np.random.default_rng(0))
    p = RolloutPlanner(sim0, greedy, horizon, mc, seed=7, decisions=decisions,
                       popularity="estimated", positions="cell", compact=compact)  # fmt: skip
    p.episode = 0
    t, se, rows = 0.0, [], 0
    for timed in (False, True):
        for sim, obs, base in slots:
            t0 = time.perf_counter()
            g = p.gains(sim, obs, base)
            if timed:
                t += time.perf_counter() - t0
                rows += p.last_rows
                for d in decisions:
                    s = g.se[d][np.isfinite(g.mean[d]) & (g.se[d] > 0)]
                    se.extend(s.tolist())
    return t / len(slots), float(np.mean(se)) if se else float("nan"), rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=8)
    ap.add_argument("--mc", type=int, default=8)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("env", nargs="*", metavar="key=value", help="scenario overrides")
    args = ap.parse_args()
    if args.slots < 1 or args.mc < 2 or args.horizon < 1:
        raise SystemExit("bench_labels: --slots >= 1, --mc >= 2, --horizon >= 1")
    torch.set_num_threads(1)
    sc = Scenario(**env_overrides(tuple(kv.split("=", 1)) for kv in args.env))
    slots = states(sc, args.slots)
    print(f"M={sc.M} N={sc.N} K={sc.K}; {args.slots} slots, mc {args.mc}, horizon {args.horizon}")
    print(
        "| decisions | rows compact / full | slots/s compact | slots/s full | speed-up "
        "| SE full (mc) | SE compact (mc) at equal cost | SE ratio |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for dec in SETS:
        t_c, _, r_c = label(slots, dec, args.mc, args.horizon, True)
        t_f, se_f, r_f = label(slots, dec, args.mc, args.horizon, False)
        mc_eq = max(2, int(args.mc * t_f / t_c))
        _, se_c, _ = label(slots, dec, mc_eq, args.horizon, True)
        print(
            f"| {'+'.join(dec).upper()} | {r_c / r_f:.2f} | {1 / t_c:.1f} | {1 / t_f:.1f} "
            f"| {t_f / t_c:.2f}x "
            f"| {se_f:.2f} ({args.mc}) | {se_c:.2f} ({mc_eq}) | {se_c / se_f:.2f} |"
        )


if __name__ == "__main__":
    main()
