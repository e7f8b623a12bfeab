"""The six decisions of Algorithm 1: the one vocabulary every layer reads them from.

Leaders decide ER (return to the depot or stay), AP (the placement installed on a return) and LT
(the move); followers decide DC (the leader to follow), FT (the move inside the swarm) and TD
(delegate or not). Each row of :data:`TABLE` names the decision, its role, the observation key of
its mask, the reward function of :mod:`rldc.model.rewards` that reads it as printed (with its
unit), the fixed rules :mod:`rldc.algos.rules` offers for it and a short description. The action
count is not stored here: it is ``Scenario.action_counts[name]`` (the one source of counts,
which depends on the scenario).

The order of :data:`DECISIONS` is part of reproducibility: per-decision seeds are derived from
the index of a decision in it (``rldc.run.seeds.decision_seed``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rldc.model.scenario import Scenario

ROLES = ("leader", "follower")


@dataclass(frozen=True)
class DecisionSpec:
    """One row of the vocabulary (scenario-independent)."""

    name: str
    role: str  # "leader" or "follower"
    reward: str  # the reward of rldc.model.rewards that reads the decision as printed
    reward_unit: str  # unit of that reward (as printed; the ``paper`` rewards group)
    rules: tuple[str, ...]  # names of its fixed rules in rldc.algos.rules.RULES
    description: str

    @property
    def mask_key(self) -> str:
        """Key of the decision's action mask in the simulator's observation."""
        return f"mask_{self.name}"

    def n_agents(self, sc: Scenario) -> int:
        """Agents taking the decision: the M leaders or the N followers."""
        return sc.M if self.role == "leader" else sc.N

    def n_actions(self, sc: Scenario) -> int:
        """Choices per agent: ``sc.action_counts`` (the mask's width)."""
        return sc.action_counts[self.name]


TABLE: tuple[DecisionSpec, ...] = (
    DecisionSpec("er", "leader", "reward_er", "1", ("random", "never", "threshold"),
                 "energy replenishment: 1 = return to the depot this slot (eq. 18)"),
    DecisionSpec("ap", "leader", "APReward", "tasks", ("random", "keep", "popularity"),
                 "application placement installed on a return: one of C(C, S_L) (eq. 19)"),
    DecisionSpec("lt", "leader", "reward_lt", "bit/J", ("random", "greedy"),
                 "leader trajectory: a move on the large-grid lattice, or stay (eq. 20)"),
    DecisionSpec("dc", "follower", "reward_dc", "bit/J", ("stay", "random"),
                 "dynamic clustering: the leader whose swarm the follower joins (r^DC)"),
    DecisionSpec("ft", "follower", "reward_ft", "bit/J", ("random", "greedy", "myopic"),
                 "follower trajectory: a move inside its swarm, or stay (eq. 21)"),
    DecisionSpec("td", "follower", "reward_td", "bit/J", ("always", "never", "random", "greedy"),
                 "task delegation: 1 = hand its uncomputable tasks to its leader (eq. 22)"),
)  # fmt: skip

SPECS: dict[str, DecisionSpec] = {s.name: s for s in TABLE}
DECISIONS: tuple[str, ...] = tuple(SPECS)
LEADER_DECISIONS: tuple[str, ...] = tuple(s.name for s in TABLE if s.role == "leader")
FOLLOWER_DECISIONS: tuple[str, ...] = tuple(s.name for s in TABLE if s.role == "follower")
#: The decisions a rollout planner may change (rldc.algos.rollout; ER and AP keep the base
#: policy's choice: a return's cost lies beyond any short horizon).
ROLLOUT_DECISIONS = ("lt", "dc", "ft", "td")
#: What a rollout planner's futures take as the task-type ranking in force now.
ROLLOUT_POPULARITY = ("known", "estimated", "unknown")
#: Where a rollout planner's copies put the devices: their exact positions, or drawn uniformly
#: inside the small cell each is counted in (what an observation holds).
ROLLOUT_POSITIONS = ("exact", "cell")
BY_ROLE: dict[str, tuple[str, ...]] = {"leader": LEADER_DECISIONS, "follower": FOLLOWER_DECISIONS}
#: The source of a learned decision (``algo.<d>``); any other source is one of its rules.
LEARN = "learn"


@dataclass(frozen=True)
class Decision:
    """One decision in a scenario: what a learner factory is built for."""

    name: str
    role: str  # "leader" or "follower"
    n_agents: int
    n_actions: int


def decisions_of(scenario: Scenario | Any) -> dict[str, Decision]:
    """The six decisions of a scenario (or of a simulator's scenario, ``sim.sc``)."""
    sc = scenario if isinstance(scenario, Scenario) else scenario.sc
    return {s.name: Decision(s.name, s.role, s.n_agents(sc), s.n_actions(sc)) for s in TABLE}


def check_source(name: str, source: Any) -> str:
    """``source`` if it is ``learn`` or one of the decision's fixed rules; else one ValueError
    ``algo.<name>=<source>: must be 'learn' or one of [...]``."""
    rules = SPECS[name].rules
    if source != LEARN and source not in rules:
        raise ValueError(f"algo.{name}={source!r}: must be 'learn' or one of {sorted(rules)}")
    return source
