"""Benchmark: the cost and the noise of the planner's labels, compact batches against full ones,
and several episodes labelled in one batch against one at a time.

    python benchmarks/bench_labels.py [--slots 8] [--mc 8] [--horizon 8] [--episodes 32]
        [--group 32] [--label-slots 8] [k=v ...]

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

The second table is a collection as ``learner=expert`` runs it (:func:`rldc.algos.labels.
collect_shard`: greedy plays ``--episodes`` training episodes, ``--label-slots`` slots of each
labelled by the observed teacher): one episode at a time (``learner.batch_episodes=1``) against
``--group`` episodes in lockstep, their labelled slots of a slot scored in one batch; labelled
slots per second per core of each, their ratio, and a check that the rows are the same bit for
bit (the script stops otherwise). The times include playing the episodes.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.labels import COLS, ShardJob, collect_shard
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


def collect(sc: Scenario, episodes: int, decisions: tuple[str, ...], k: int, mc: int,
            horizon: int, group: int) -> tuple[float, dict]:  # fmt: skip
    """(seconds, rows) of labelling ``episodes`` training episodes of seed 0 in one shard with
    ``batch_episodes=group``."""
    eps = list(range(episodes))
    job = ShardJob(sc, 0, eps, [seeds.train_seed(0, e) for e in eps],
                   [seeds.collect_rules_rng(0, e) for e in eps], list(decisions), k, horizon, mc,
                   "estimated", "cell", None, group)  # fmt: skip
    t0 = time.perf_counter()
    out = collect_shard(job)
    return time.perf_counter() - t0, out["rows"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", type=int, default=8)
    ap.add_argument("--mc", type=int, default=8)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=32, help="collection episodes (table 2)")
    ap.add_argument("--group", type=int, default=32, help="episodes labelled together")
    ap.add_argument("--label-slots", type=int, default=8, help="labelled slots an episode")
    ap.add_argument("--skip-compact", action="store_true", help="only the second table")
    ap.add_argument("env", nargs="*", metavar="key=value", help="scenario overrides")
    args = ap.parse_args()
    if (args.slots < 1 or args.mc < 2 or args.horizon < 1 or args.episodes < 1
            or args.group < 1 or args.label_slots < 1):  # fmt: skip
        raise SystemExit("bench_labels: --slots, --horizon, --episodes, --group, --label-slots "
                         ">= 1, --mc >= 2")  # fmt: skip
    torch.set_num_threads(1)
    sc = Scenario(**env_overrides(tuple(kv.split("=", 1)) for kv in args.env))
    print(f"M={sc.M} N={sc.N} K={sc.K}; mc {args.mc}, horizon {args.horizon}")
    if not args.skip_compact:
        compact_table(sc, args)
    n = args.episodes * args.label_slots
    print(f"\n{args.episodes} collection episodes, {args.label_slots} labelled slots each")
    print(f"| decisions | slots/s one at a time | slots/s {args.group} together | speed-up |")
    print("|---|---|---|---|")
    for dec in SETS:
        t1, r1 = collect(sc, args.episodes, dec, args.label_slots, args.mc, args.horizon, 1)
        tg, rg = collect(sc, args.episodes, dec, args.label_slots, args.mc, args.horizon,
                         args.group)  # fmt: skip
        for d in dec:
            for c in COLS:
                if not np.array_equal(r1[d][c], rg[d][c]):
                    raise SystemExit(f"bench_labels: grouped labels differ ({d}/{c})")
        print(f"| {'+'.join(dec).upper()} | {n / t1:.1f} | {n / tg:.1f} | {t1 / tg:.2f}x |",
              flush=True)  # fmt: skip


def compact_table(sc: Scenario, args: argparse.Namespace) -> None:
    """The compact-against-full table (module docstring)."""
    slots = states(sc, args.slots)
    print(f"{args.slots} greedy slots")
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
