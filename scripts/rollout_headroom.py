"""How much better than the greedy heuristic can these decisions do? A rollout-improvement
policy measures it.

    python scripts/rollout_headroom.py [--episodes 10] [--first 0] [--horizon 8] [--mc 4] [k=v ...]

At every slot the greedy heuristic (``algo=greedy``) proposes the joint action and
:class:`rldc.algos.rollout.RolloutPlanner` scores every one-agent change of it (LT, DC, FT, TD;
ER and AP keep their rules) by ``--mc`` Monte-Carlo futures of ``--horizon`` slots on copies of
the simulator (never the real environment's future), then applies every agent's best change
whose paired gain exceeds twice its standard error. This is one step of policy iteration by
rollouts on top of the heuristic (a model-based planner: it uses the simulator as a model); by
the policy-improvement argument it should score at least the heuristic, up to the Monte-Carlo
noise, and how much more is the headroom the decisions leave at this horizon.

Prints the greedy heuristic and the rollout policy on the same evaluation episodes (common
random numbers: ``rldc.run.seeds.eval_seed`` for the environment, ``eval_stream_state(i, 0)``
for the heuristic's tie-breaks, as every evaluation in rldc), mean E^effi with 95% Student-t
intervals over episodes, the paired ratio, how often each decision was changed, and the slot
decomposition of both policies.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.rollout import DECIDED, POPULARITY, POSITIONS, RolloutPlanner
from rldc.analysis.stats import mean_ci
from rldc.cli.evaluate import env_overrides
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.run.metrics import RoleMeans
from rldc.sim.simulator import Simulator

SLOT_ROWS = ("captured", "computed_tasks", "delegated_tasks", "overflow_tasks", "drop_no_app",
             "drop_leader_no_app", "dist_m", "hover_s", "e_pro_J", "e_ret_J", "energy_J",
             "ee_bit_per_J")  # fmt: skip


def episode(
    sc: Scenario, i: int, rollout: bool, horizon: int, mc: int, roles: RoleMeans,
    popularity: str = "known", decisions: tuple[str, ...] = DECIDED, seed: int = 7,
    positions: str = "exact",
) -> tuple[float, dict]:  # fmt: skip
    """Evaluation episode ``i`` under the heuristic, or its rollout improvement; adds every slot
    record to ``roles``. Returns the episode's mean E^effi and the changes per decision."""
    sim = Simulator(sc, batch_size=1, seed=0)
    obs = sim.reset(seed=seeds.eval_seed(i))
    rng = np.random.default_rng()
    rng.bit_generator.state = seeds.eval_stream_state(i, 0)  # the rules' evaluation stream
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=rng)
    planner = (
        RolloutPlanner(sim, greedy, horizon, mc, seed, decisions, popularity, positions)
        if rollout else None
    )  # fmt: skip
    ee, changed = [], dict.fromkeys(DECIDED, 0)
    for _ in range(sc.T):
        actions, _ = greedy.act(obs, 0.0)
        if planner is not None:
            actions, ch, _ = planner.improve(sim, obs, actions)
            for d in ch:
                changed[d] += ch[d]  # decisions not planned stay at 0
        rec = sim.step(actions)
        roles.add(rec)
        ee.append(float(rec["ee"][0]))
        obs = sim.observe()
    return float(np.mean(ee)), changed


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
    g, r = [], []
    total = dict.fromkeys(DECIDED, 0)
    roles = {"greedy": RoleMeans(sc), "rollout": RoleMeans(sc)}
    for i in range(args.first, args.first + args.episodes):
        t0 = time.perf_counter()
        g.append(episode(sc, i, False, args.horizon, args.mc, roles["greedy"])[0])
        v, ch = episode(sc, i, True, args.horizon, args.mc, roles["rollout"], args.popularity,
                        tuple(args.decisions), args.seed, args.positions)  # fmt: skip
        r.append(v)
        for d in ch:
            total[d] += ch[d]
        print(f"episode {i}: greedy {g[-1]:.1f}  rollout {v:.1f}  changes {ch}  "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    n = args.episodes
    last = args.first + n - 1
    print(f"\n| policy (eval episodes {args.first}-{last}, T = {args.T}, horizon {args.horizon}, "
          f"mc {args.mc}, popularity {args.popularity}, positions {args.positions}, "
          f"seed {args.seed}) "
          "| E^effi (bit/J) |\n|---|---|")  # fmt: skip
    print(f"| greedy heuristic | {mean_ci(g).fmt()} |")
    print(f"| rollout improvement of greedy | {mean_ci(r).fmt()} |")
    print(f"| ratio rollout / greedy (paired) | {mean_ci(np.array(r) / np.array(g)).fmt(3)} |")
    slots = n * args.T
    print("changes per slot: " + ", ".join(f"{d} {total[d] / slots:.2f}" for d in DECIDED))
    means = {k: v.means()["all"] for k, v in roles.items()}
    print("\n| per slot (all UAVs) | greedy | rollout |\n|---|---|---|")
    for q in SLOT_ROWS:
        print(f"| {q} | {means['greedy'][q]:,.3f} | {means['rollout'][q]:,.3f} |")


if __name__ == "__main__":
    main()
