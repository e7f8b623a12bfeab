"""How much better than the greedy heuristic can these decisions do? A rollout-improvement
policy measures it (:mod:`rldc.analysis.headroom`).

    python scripts/rollout_headroom.py [--episodes 10] [--first 0] [--horizon 8] [--mc 4] [k=v ...]

Prints the greedy heuristic and the rollout policy on the same evaluation episodes, mean E^effi
with 95% Student-t intervals over episodes, the paired ratio, how often each decision was
changed, and the slot decomposition of both policies.
"""

from __future__ import annotations

import argparse

from rldc.algos.rollout import DECIDED, POPULARITY, POSITIONS
from rldc.analysis.headroom import Plan, episode, measure, table
from rldc.cli.evaluate import env_overrides
from rldc.model.scenario import Scenario

__all__ = ["episode", "main"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--first", type=int, default=0, help="first evaluation episode")
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--mc", type=int, default=4)
    ap.add_argument("--T", type=int, default=100)
    ap.add_argument("--popularity", choices=POPULARITY, default="known",
                    help="the ranking the futures start from (RolloutPlanner)")  # fmt: skip
    ap.add_argument("--positions", choices=POSITIONS, default="exact",
                    help="the copies' devices: exact, or drawn inside their cells")  # fmt: skip
    ap.add_argument("--seed", type=int, default=7, help="the planner's futures (RolloutPlanner)")
    ap.add_argument("--decisions", nargs="+", choices=DECIDED, default=list(DECIDED),
                    help="the decisions the planner may change")  # fmt: skip
    ap.add_argument("env", nargs="*", metavar="key=value", help="scenario overrides")
    args = ap.parse_args()
    if args.episodes < 1 or args.horizon < 1 or args.mc < 2 or args.first < 0:
        raise SystemExit("rollout_headroom: --episodes, --horizon >= 1, --mc >= 2, --first >= 0")
    over = env_overrides(tuple(kv.split("=", 1)) for kv in args.env)
    sc = Scenario(**{**over, "T": args.T})
    plan = Plan(args.horizon, args.mc, args.popularity, tuple(args.decisions), args.seed,
                args.positions)  # fmt: skip
    h = measure(sc, args.episodes, args.first, plan, log=lambda s: print(s, flush=True))
    print(table(h, sc, args.first, plan))


if __name__ == "__main__":
    main()
