"""How much better than the greedy heuristic can these decisions do? A rollout-improvement
policy measures it (``scripts/rollout_headroom.py``; docs/comparison.md).

At every slot the greedy heuristic (``algo=greedy``) proposes the joint action and
:class:`rldc.algos.rollout.RolloutPlanner` scores every one-agent change of it (LT, DC, FT, TD;
ER and AP keep their rules) by ``mc`` Monte-Carlo futures of ``horizon`` slots on copies of the
simulator (never the real environment's future), then applies every agent's best change whose
paired gain exceeds twice its standard error. This is one step of policy iteration by rollouts
on top of the heuristic (a model-based planner: it uses the simulator as a model); by the
policy-improvement argument it should score at least the heuristic, up to the Monte-Carlo
noise, and how much more is the headroom the decisions leave at this horizon.

Both policies play the same evaluation episodes (common random numbers:
``rldc.run.seeds.eval_seed`` for the environment, ``eval_stream_state(i, 0)`` for the
heuristic's tie-breaks, as every evaluation in rldc).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.rollout import DECIDED, RolloutPlanner
from rldc.analysis.decomposition import RoleMeans
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.run.stats import mean_ci
from rldc.sim.simulator import Simulator

SLOT_ROWS = ("captured", "computed_tasks", "delegated_tasks", "overflow_tasks", "drop_no_app",
             "drop_leader_no_app", "dist_m", "hover_s", "e_pro_J", "e_ret_J", "energy_J",
             "ee_bit_per_J")  # fmt: skip


@dataclass(frozen=True)
class Plan:
    """The planner's settings (those of :class:`RolloutPlanner`)."""

    horizon: int = 8
    mc: int = 4
    popularity: str = "known"
    decisions: tuple[str, ...] = DECIDED
    seed: int = 7
    positions: str = "exact"


def episode(
    sc: Scenario, i: int, rollout: bool, horizon: int, mc: int, roles: RoleMeans,
    popularity: str = "known", decisions: tuple[str, ...] = DECIDED, seed: int = 7,
    positions: str = "exact",
) -> tuple[float, dict]:  # fmt: skip
    """Evaluation episode ``i`` under the heuristic, or its rollout improvement; adds every slot
    record to ``roles``. Returns the episode's mean E^effi (bit/J) and the changes per decision."""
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


@dataclass
class Headroom:
    """Both policies on the same evaluation episodes: per-episode E^effi (bit/J), the planner's
    changes per decision (summed over slots) and the per-role slot means of each policy."""

    greedy: list[float] = field(default_factory=list)
    rollout: list[float] = field(default_factory=list)
    changes: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DECIDED, 0))
    roles: dict[str, RoleMeans] = field(default_factory=dict)


def measure(sc: Scenario, episodes: int, first: int = 0, plan: Plan = Plan(),
            log: Callable[[str], None] | None = None) -> Headroom:  # fmt: skip
    """Evaluation episodes ``first`` .. ``first + episodes - 1`` of ``sc`` under greedy and under
    its rollout improvement; ``log`` gets one line per episode."""
    h = Headroom(roles={"greedy": RoleMeans(sc), "rollout": RoleMeans(sc)})
    for i in range(first, first + episodes):
        t0 = time.perf_counter()
        h.greedy.append(episode(sc, i, False, plan.horizon, plan.mc, h.roles["greedy"])[0])
        v, ch = episode(sc, i, True, plan.horizon, plan.mc, h.roles["rollout"], plan.popularity,
                        plan.decisions, plan.seed, plan.positions)  # fmt: skip
        h.rollout.append(v)
        for d in ch:
            h.changes[d] += ch[d]
        if log is not None:
            log(f"episode {i}: greedy {h.greedy[-1]:.1f}  rollout {v:.1f}  changes {ch}  "
                f"({time.perf_counter() - t0:.0f} s)")  # fmt: skip
    return h


def table(h: Headroom, sc: Scenario, first: int, plan: Plan) -> str:
    """The markdown tables: E^effi of both policies and their paired ratio, the changes per
    slot, and the per-slot decomposition (all UAVs) of both."""
    n = len(h.greedy)
    lines = [f"\n| policy (eval episodes {first}-{first + n - 1}, T = {sc.T}, horizon "
             f"{plan.horizon}, mc {plan.mc}, popularity {plan.popularity}, positions "
             f"{plan.positions}, seed {plan.seed}) | E^effi (bit/J) |\n|---|---|",
             f"| greedy heuristic | {mean_ci(h.greedy).fmt()} |",
             f"| rollout improvement of greedy | {mean_ci(h.rollout).fmt()} |",
             "| ratio rollout / greedy (paired) | "
             f"{mean_ci(np.array(h.rollout) / np.array(h.greedy)).fmt(3)} |"]  # fmt: skip
    slots = n * sc.T
    lines.append("changes per slot: "
                 + ", ".join(f"{d} {h.changes[d] / slots:.2f}" for d in DECIDED))  # fmt: skip
    means = {k: v.means()["all"] for k, v in h.roles.items()}
    lines.append("\n| per slot (all UAVs) | greedy | rollout |\n|---|---|---|")
    for q in SLOT_ROWS:
        lines.append(f"| {q} | {means['greedy'][q]:,.3f} | {means['rollout'][q]:,.3f} |")
    return "\n".join(lines)
