"""How much better than the greedy heuristic can these decisions do? A rollout-improvement
policy measures it.

    python scripts/rollout_headroom.py [--episodes 5] [--first 0] [--horizon 8] [--mc 4] [k=v ...]

At every slot the greedy heuristic (``algo=greedy``) proposes the joint action. For each of the
decisions LT, DC, FT and TD and each agent, every other valid action is tried, one at a time,
with the rest of the joint action kept, on copies of the simulator whose future is re-drawn
from fresh seeds (``--mc`` of them, the same for every candidate: common random numbers; never
the real environment's future). Each copy then follows the greedy heuristic for ``--horizon`` - 1
more slots, and a candidate is scored by the sum of the per-slot E^effi over the horizon (the
paper's objective, P1). Every agent's best change whose paired gain over the heuristic's own
action exceeds twice its standard error (over the ``--mc`` common futures) is applied; ER and AP
keep their rules. This is one step of policy iteration by Monte-Carlo rollouts on top of the
heuristic (a model-based planner: it uses the simulator as a model, which no learner in rldc
does); by the policy-improvement argument it should score at least the heuristic, up to the
Monte-Carlo noise, and how much more is the headroom the decisions leave at this horizon.

Prints the greedy heuristic and the rollout policy on the same evaluation episodes (common
random numbers, ``rldc.run.seeds.eval_seed``), mean E^effi with 95% Student-t intervals over
episodes, the paired ratio, and how often each decision was changed.
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.analysis.stats import mean_ci
from rldc.cli.evaluate import env_overrides
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.run.metrics import RoleMeans
from rldc.sim.simulator import Simulator

# ER and AP are left to their rules: a return's cost (the swarm's lost slots, the recharge) lies
# beyond any short horizon, so short rollouts would send leaders home for the cheap slot.
DECIDED = ("lt", "dc", "ft", "td")
SLOT_ROWS = ("captured", "computed_tasks", "delegated_tasks", "overflow_tasks", "drop_no_app",
             "drop_leader_no_app", "dist_m", "hover_s", "e_pro_J", "e_ret_J", "energy_J",
             "ee_bit_per_J")  # fmt: skip


def _value(sim: Simulator, greedy: Coordinator, actions: dict, horizon: int, seed: int) -> float:
    """Sum of E^effi over ``horizon`` slots: ``actions`` now, then the heuristic, on a copy of
    ``sim`` whose randomness is re-drawn from ``seed``."""
    s = copy.deepcopy(sim)
    s.rng = np.random.default_rng(seed)
    g = greedy.on(s)
    g.rng = np.random.default_rng([seed, 1])
    total = float(s.step(actions)["ee"][0])
    for _ in range(horizon - 1):
        a, _ = g.act(s.observe(), 0.0)
        total += float(s.step(a)["ee"][0])
    return total


def improve(
    sim: Simulator, greedy: Coordinator, obs: dict, base: dict, horizon: int, mc: int, t: int
) -> tuple[dict, dict[str, int]]:
    """The heuristic's joint action ``base`` with every agent's best rollout-improving change."""
    rs = [int(x) for x in np.random.SeedSequence([7, t]).generate_state(mc)]

    def score(actions: dict) -> np.ndarray:
        return np.array([_value(sim, greedy, actions, horizon, r) for r in rs])

    v0 = score(base)
    out = {d: a.copy() for d, a in base.items()}
    changed = dict.fromkeys(DECIDED, 0)
    for d in DECIDED:
        mask = obs[f"mask_{d}"][0]
        for i in range(mask.shape[0]):
            best, best_gain = None, 0.0
            for a in np.flatnonzero(mask[i]):
                if a == base[d][0, i]:
                    continue
                trial = {k: v.copy() for k, v in base.items()}
                trial[d][0, i] = a
                diff = score(trial) - v0  # paired over the common futures
                gain = float(diff.mean())
                se = float(diff.std(ddof=1) / np.sqrt(mc)) if mc > 1 else 0.0
                if gain > max(best_gain, 2.0 * se):  # a change must beat twice its paired SE
                    best, best_gain = a, gain
            if best is not None:
                out[d][0, i] = best
                changed[d] += 1
    return out, changed


def episode(
    sc: Scenario, i: int, rollout: bool, horizon: int, mc: int, roles: RoleMeans
) -> tuple[float, dict]:
    """Evaluation episode ``i`` under the heuristic, or its rollout improvement; adds every slot
    record to ``roles``. Returns the episode's mean E^effi and the changes per decision."""
    sim = Simulator(sc, batch_size=1, seed=0)
    obs = sim.reset(seed=seeds.eval_seed(i))
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng([i, 3]))
    ee, changed = [], dict.fromkeys(DECIDED, 0)
    for t in range(sc.T):
        actions, _ = greedy.act(obs, 0.0)
        if rollout:
            actions, ch = improve(sim, greedy, obs, actions, horizon, mc, t)
            for d in ch:
                changed[d] += ch[d]
        rec = sim.step(actions)
        roles.add(rec)
        ee.append(float(rec["ee"][0]))
        obs = sim.observe()
    return float(np.mean(ee)), changed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--first", type=int, default=0, help="first evaluation episode")
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--mc", type=int, default=4)
    ap.add_argument("--T", type=int, default=100)
    ap.add_argument("env", nargs="*", metavar="key=value", help="scenario overrides")
    args = ap.parse_args()
    if args.episodes < 1 or args.horizon < 1 or args.mc < 1 or args.first < 0:
        raise SystemExit("rollout_headroom: --episodes, --horizon, --mc >= 1 and --first >= 0")
    over = env_overrides(tuple(kv.split("=", 1)) for kv in args.env)
    sc = Scenario(**{**over, "T": args.T})
    g, r = [], []
    total = dict.fromkeys(DECIDED, 0)
    roles = {"greedy": RoleMeans(sc), "rollout": RoleMeans(sc)}
    for i in range(args.first, args.first + args.episodes):
        t0 = time.perf_counter()
        g.append(episode(sc, i, False, args.horizon, args.mc, roles["greedy"])[0])
        v, ch = episode(sc, i, True, args.horizon, args.mc, roles["rollout"])
        r.append(v)
        for d in ch:
            total[d] += ch[d]
        print(f"episode {i}: greedy {g[-1]:.1f}  rollout {v:.1f}  changes {ch}  "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    n = args.episodes
    last = args.first + n - 1
    print(f"\n| policy (eval episodes {args.first}-{last}, T = {args.T}, horizon {args.horizon}, "
          f"mc {args.mc}) "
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
