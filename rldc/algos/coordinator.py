"""Algorithm 1 of the paper as one orchestrator: which decisions are learned, which are fixed.

An algorithm is a map decision -> source, where source is ``"learn"`` or the name of a fixed rule
in ``rldc.algos.rules``. A learner kind (tabular, dqn) says how a learned decision is represented;
it is built by a factory handed in by the caller. Baselines and ablations are configurations of
this one class, not new loops.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rldc.algos.rules import RULES, random_valid
from rldc.algos.states import printed_states
from rldc.model import rewards as R
from rldc.model.decisions import (
    DECISIONS,
    FOLLOWER_DECISIONS,
    LEADER_DECISIONS,
    Decision,
    check_source,
    decisions_of,
)
from rldc.sim.plan import leader_next_cell, with_plan
from rldc.sim.simulator import Simulator


class Learner(Protocol):
    """How a learned decision is represented (tabular Q tables, DQN heads, ...).

    ``update`` gets only executed decisions as active rows; ``steps`` (B, n_agents), when given,
    is how many slots each transition spans (the bootstrap is discounted by sigma**steps).
    ``done`` is a true terminal; the episode end is a time limit and is bootstrapped through.
    ``update`` returns what it wants logged as ``{quantity: value}`` (e.g. ``loss``; the
    coordinator keys it by decision, :mod:`rldc.run.metrics` names the tags).
    """

    def act(self, state: NDArray, mask: NDArray[np.bool_], epsilon: float) -> NDArray[np.int64]: ...

    def update(
        self,
        state: NDArray,
        action: NDArray[np.int64],
        reward: NDArray[np.float64],
        next_state: NDArray,
        next_mask: NDArray[np.bool_],
        active: NDArray[np.bool_],
        done: bool,
        steps: NDArray[np.int64] | None = None,
    ) -> dict[str, float]: ...

    def size(self) -> int: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, d: dict[str, Any]) -> None: ...


LearnerFactory = Callable[[Decision, Simulator], Learner]
# The greedy heuristic (algo=greedy) as the default guide of heuristic-guided exploration.
GUIDE_RULES = {"er": "threshold", "ap": "popularity", "lt": "greedy", "dc": "stay",
               "ft": "greedy", "td": "greedy"}  # fmt: skip
# state_fn(obs, sim, role) -> {decision: (B, n_agents, d)} of that role's decisions
StateFn = Callable[..., dict[str, NDArray]]


class Coordinator:
    """Runs one slot of Algorithm 1 for B environments: act (leaders, then followers who know
    their leaders' moves), then update every learner on the decisions that took effect.

    Follower transitions are completed one slot late: their next state holds the next slot's
    leader moves, known only when the leaders act again (at the episode's end: "no move").
    """

    def __init__(
        self,
        sim: Simulator,
        sources: Mapping[str, str],
        learner_factory: LearnerFactory | None,
        *,
        rng: np.random.Generator,
        rewards: Mapping[str, str] | str = "paper",
        state_fn: StateFn = printed_states,
        guide: Mapping[str, str] | None = None,
        anchor: float | Mapping[str, float] = 0.0,
    ) -> None:
        unknown = sorted(set(sources) - set(DECISIONS))
        if unknown:
            raise ValueError(
                f"algo: unknown decision(s) {unknown}; decisions are {list(DECISIONS)}"
            )
        self.sim, self.rng = sim, rng
        self.sources = {d: sources.get(d, "learn") for d in DECISIONS}
        for d, src in self.sources.items():
            check_source(d, src)
        asked = {d for d, src in self.sources.items() if src == "learn"}  # as the caller asked
        self.sources.update(fixed_by_scenario(sim.sc))
        self.decisions = decisions_of(sim.sc)
        if any(s == "learn" for s in self.sources.values()) and learner_factory is None:
            raise ValueError("a learned decision needs a learner (learner.kind)")
        self.learners: dict[str, Learner] = {
            d: learner_factory(self.decisions[d], sim)  # type: ignore[misc]
            for d, s in self.sources.items()
            if s == "learn"
        }
        if isinstance(rewards, str):
            if rewards not in R.GROUPS:
                raise ValueError(f"rewards={rewards!r}: must be one of {sorted(R.GROUPS)}")
            rewards = R.GROUPS[rewards]
        self.reward_modes = {d: str(rewards[d]) for d in DECISIONS}
        R.check_modes(self.reward_modes)
        self.ap = R.APReward(sim.B, sim.M, sim.sc.kappa, self.reward_modes["ap"])
        self.state_fn = state_fn
        # Heuristic-guided exploration: the fixed rule per learned decision whose action replaces
        # the learner's with probability ``guide`` (act's argument; 0 in evaluation).
        self.guide = dict(GUIDE_RULES if guide is None else guide)
        for d, rule in self.guide.items():
            if rule not in RULES[d]:
                raise ValueError(f"guide.{d}={rule!r}: must be one of {sorted(RULES[d])}")
        # Anchored acting (residual over the guide rule): keep the rule's action unless the
        # learned Q of the best valid action beats the rule's by more than ``anchor``; a mapping
        # gives each learned decision its own margin (a decision it leaves out: 0, off).
        scalar = not isinstance(anchor, Mapping)
        per = {d: anchor for d in self.learners} if scalar else dict(anchor)
        for key, m in [("", anchor)] if scalar else [(f".{d}", m) for d, m in per.items()]:
            if not (isinstance(m, int | float) and math.isfinite(m) and m >= 0.0):
                raise ValueError(
                    f"learner.explore.anchor{key}={m!r}: must be a finite number >= 0 (0: off)"
                )
        # a decision the scenario leaves to a fixed rule (no swarm, absent leaders) has no
        # learner: its margin is unused, as a scalar's is
        unknown = sorted(set(per) - asked)
        if unknown:
            raise ValueError(f"learner.explore.anchor: {unknown} are not learned decisions")
        self.anchors = {d: float(per.get(d, 0.0)) for d in self.learners}
        # the margin reported (evaluation's "anchor"): the scalar, or the largest of a mapping
        self.anchor = float(anchor) if scalar else max(self.anchors.values(), default=0.0)
        for d in (d for d, m in self.anchors.items() if m > 0.0):
            if d not in self.guide:
                raise ValueError(f"learner.explore.anchor needs a guide rule for decision {d!r}")
            if not callable(getattr(self.learners[d], "q_values", None)):
                raise ValueError(f"learner.explore.anchor: the {d} learner has no q_values")
        self._pending: dict[str, np.ndarray] | None = None  # since_placement AP decisions
        self._pending_f: dict[str, tuple] = {}  # follower transitions awaiting their next state
        self._cache: tuple[dict, dict] | None = None
        self._t = 0  # slot of the episode
        self._guide_p = 0.0
        self._deviate: dict[str, float] = {}  # anchored acting: share of agents off the rule
        # Decision-time planning over the rules (``algo.plan``): an object whose
        # ``improve(sim, obs, actions)`` returns (actions, changes per decision, ...), set by
        # ``rldc.run.experiment.build`` (rldc.algos.rollout.RolloutPlanner); None: no planning.
        self.planner: Any = None
        self.plan_changes: dict[str, int] = {}  # the planner's changes this episode

    def on(self, sim: Simulator) -> Coordinator:
        """The same policy (shared learners and rules RNG) acting on another simulator of the
        same scenario, e.g. a B = 1 evaluation simulator."""
        other = copy.copy(self)
        other.sim = sim
        other.ap = R.APReward(sim.B, sim.M, sim.sc.kappa, self.ap.mode)
        other._pending = None
        other._pending_f = {}
        other._cache = None
        other._deviate = {}
        other.plan_changes = {}
        return other

    # ------------------------------------------------------------------ episode
    def reset(self) -> None:
        """Start of an episode: clear per-episode reward bookkeeping."""
        self.ap.reset()
        self._pending = None
        self._pending_f = {}
        self._cache = None
        self._t = 0
        self.plan_changes = {}

    # -------------------------------------------------------------------- act
    def _leader_states(self, obs: dict[str, np.ndarray]) -> dict[str, NDArray]:
        """Leader decisions' states of an observation, computed once (update's next states are
        the next slot's states)."""
        if not any(d in self.learners for d in LEADER_DECISIONS):
            return {}
        if self._cache is not None and self._cache[0] is obs:
            return self._cache[1]
        states = self.state_fn(obs, self.sim, "leader")
        for arr in states.values():
            arr.setflags(write=False)  # handed to several learners and slots: immutable
        self._cache = (obs, states)
        return states

    def _follower_states(self, pobs: dict[str, np.ndarray]) -> dict[str, NDArray]:
        if not any(d in self.learners for d in FOLLOWER_DECISIONS):
            return {}
        states = self.state_fn(pobs, self.sim, "follower")
        for arr in states.values():
            arr.setflags(write=False)
        return states

    def act(
        self, obs: dict[str, np.ndarray], epsilon: float, guide: float = 0.0
    ) -> tuple[dict[str, NDArray[np.int64]], dict[str, NDArray]]:
        """Choose every decision for this slot. Returns (simulator actions, per-decision states).

        Leaders decide first; followers see ``leader_next_cell`` (:func:`with_plan`). With
        ``guide`` > 0 each agent's learned decision is, with that probability, the guide rule's
        action instead (heuristic-guided exploration; the learner still learns from it).
        """
        self._guide_p = float(guide)
        actions: dict[str, NDArray[np.int64]] = {}
        states = dict(self._leader_states(obs))
        for d in LEADER_DECISIONS:
            actions[d] = self._choose(d, states, obs, epsilon)
        side = self.sim.Gc if self.sim.sc.flat else self.sim.sc.G
        pobs = with_plan(obs, leader_next_cell(obs, actions["er"], actions["lt"], side))
        fstates = self._follower_states(pobs)
        self._flush_followers(fstates, obs)
        states.update(fstates)
        for d in FOLLOWER_DECISIONS:
            actions[d] = self._choose(d, states, pobs, epsilon)
        if self.planner is not None:  # fixed rules only (validated): states is empty
            actions, changed, _ = self.planner.improve(self.sim, obs, actions)
            for d, n in changed.items():
                self.plan_changes[d] = self.plan_changes.get(d, 0) + n
        return actions, states

    @property
    def off_rule(self) -> dict[str, float]:
        """Anchored acting (``anchor`` > 0): per learned decision, the share of its agents whose
        action of the last slot is not the guide rule's."""
        return dict(self._deviate)

    def _choose(self, d: str, states: dict, obs: dict, epsilon: float) -> NDArray[np.int64]:
        if self.sources[d] != "learn":
            return RULES[d][self.sources[d]](self.sim, obs, self.rng)
        mask = obs[f"mask_{d}"]
        if self.anchors[d] > 0.0:
            rule = RULES[d][self.guide[d]](self.sim, obs, self.rng)
            q = self.learners[d].q_values(states[d], mask)
            a = anchored_choice(q, rule, self.anchors[d])
            self._deviate[d] = float((a != rule).mean())
            if epsilon > 0.0:
                explore = self.rng.random(a.shape) < epsilon
                a = np.where(explore, random_valid(mask, self.rng), a)
        else:
            a = self.learners[d].act(states[d], mask, epsilon)
            if self._guide_p > 0.0 and d in self.guide:
                rule = RULES[d][self.guide[d]](self.sim, obs, self.rng)
        if self._guide_p > 0.0 and d in self.guide:
            a = np.where(self.rng.random(a.shape) < self._guide_p, rule, a)
        return a

    # ----------------------------------------------------------------- update
    def update(
        self,
        obs: dict[str, np.ndarray],
        states: dict[str, NDArray],
        actions: dict[str, NDArray[np.int64]],
        record: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        done: bool,
    ) -> dict[tuple[str, str], float]:
        """Compute the six rewards from the slot record and update the learned decisions.

        ``done`` marks the episode's last slot: a time limit, bootstrapped through (pending
        transitions are completed with the final observation). Only decisions that took effect
        (the record's ``executed_<d>``; ER always, with the executed choice) are learned; an
        unexecuted decision stores nothing. Returns ``{(quantity, decision): value}`` for logging
        (tags: :mod:`rldc.run.metrics`): the mean ``reward`` of each decision over its active
        agents, the share of agents whose decision took effect (``executed``) and what the
        learners' updates report.
        """
        eps = record["eps"]
        rew = R.decision_rewards(record, self.sim.sc, self.reward_modes, self.ap)
        active = {d: record[f"executed_{d}"] for d in DECISIONS}
        active["er"] = np.ones_like(eps)  # ER is learned every slot, with the executed choice
        executed = dict(actions)
        executed["er"] = eps.astype(np.int64)  # a forced return counts as "return"
        metrics: dict[tuple[str, str], float] = {}
        for d in DECISIONS:
            if active[d].any():
                metrics["reward", d] = float(rew[d][active[d]].mean())
            metrics["executed", d] = float(record[f"executed_{d}"].mean())
            if d in self._deviate:
                metrics["deviate", d] = self._deviate[d]
        self._t += 1
        if not self.learners:
            return metrics
        next_states = self._leader_states(next_obs)
        for d in LEADER_DECISIONS:
            learner = self.learners.get(d)
            if learner is None:
                continue
            if d == "ap" and self.ap.mode == "since_placement":
                metrics.update(
                    self._update_ap_deferred(
                        learner, states, obs, executed, rew["ap"], next_states, next_obs, done
                    )
                )
                continue
            if active[d].any():
                metrics.update(_of(d, learner.update(
                    states[d], executed[d], rew[d], next_states[d], next_obs[f"mask_{d}"],
                    active[d], False,
                )))  # fmt: skip
        for d in FOLLOWER_DECISIONS:
            if d in self.learners and active[d].any():
                self._pending_f[d] = (states[d], executed[d], rew[d], active[d])
        if done and self._pending_f:
            # The episode ends: the next state is the final observation with no leader move.
            final = with_plan(next_obs, next_obs["leader_cell"])
            metrics.update(self._flush_followers(self._follower_states(final), next_obs))
        return metrics

    def _flush_followers(
        self, next_states: dict[str, NDArray], next_obs: dict[str, np.ndarray]
    ) -> dict[tuple[str, str], float]:
        """Complete last slot's follower transitions with their next states."""
        metrics: dict[tuple[str, str], float] = {}
        for d, (s, a, r, act) in self._pending_f.items():
            out = self.learners[d].update(
                s, a, r, next_states[d], next_obs[f"mask_{d}"], act, False
            )
            metrics.update(_of(d, out))
        self._pending_f = {}
        return metrics

    def _update_ap_deferred(
        self, learner, states, obs, executed, reward, next_states, next_obs, done
    ) -> dict[tuple[str, str], float]:
        """since_placement: a placement is rewarded, with the tasks computed under it, at the
        leader's next return (the next AP decision, k slots later: the bootstrap is discounted
        by sigma**k) or at the end of the episode (bootstrapped through the time limit)."""
        metrics: dict[tuple[str, str], float] = {}
        eps = executed["er"].astype(bool)
        t = self._t - 1  # this slot
        if self._pending is None:
            self._pending = {
                "state": np.zeros_like(states["ap"]),
                "action": np.zeros(eps.shape, dtype=np.int64),
                "valid": np.zeros(eps.shape, dtype=bool),
                "t": np.zeros(eps.shape, dtype=np.int64),
            }
        pend = self._pending
        due = pend["valid"] & eps
        if due.any():
            metrics.update(_of("ap", learner.update(
                pend["state"], pend["action"], reward, states["ap"], obs["mask_ap"], due,
                False, np.maximum(t - pend["t"], 1),
            )))  # fmt: skip
        pend["state"][eps] = states["ap"][eps]
        pend["action"][eps] = executed["ap"][eps]
        pend["t"][eps] = t
        pend["valid"] |= eps
        if done and pend["valid"].any():
            final = np.where(eps, 0.0, reward)  # a placement made in the last slot earned nothing
            metrics.update(_of("ap", learner.update(
                pend["state"], pend["action"], final, next_states["ap"], next_obs["mask_ap"],
                pend["valid"], False, np.maximum(t + 1 - pend["t"], 1),
            )))  # fmt: skip
            pend["valid"][:] = False
        return metrics

    # ------------------------------------------------------------ persistence
    def table_sizes(self) -> dict[str, int]:
        return {d: learner.size() for d, learner in self.learners.items()}

    def state_dict(self) -> dict[str, Any]:
        return {
            "learners": {d: lr.state_dict() for d, lr in self.learners.items()},
            "ap": self.ap.state_dict(),
            "pending": self._pending,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        missing = sorted(set(self.learners) - set(d["learners"]))
        if missing:
            raise ValueError(f"checkpoint has no learner for decision(s) {missing}")
        for name, lr in self.learners.items():
            lr.load_state_dict(d["learners"][name])
        self.ap.load_state_dict(d["ap"])
        self._pending = d["pending"]


def fixed_by_scenario(sc: Any) -> dict[str, str]:
    """The decisions a scenario leaves to a fixed rule, whatever the algo asks: no swarm has no
    clustering or delegation to decide (DC ``stay``, TD ``never``); with the leaders absent
    (followers_only, docs/model.md D15) they take no part (ER ``never``, AP ``keep``, LT
    ``random``)."""
    fixed: dict[str, str] = {}
    if sc.no_swarm:
        fixed.update(dc="stay", td="never")
    if sc.leaders_absent:
        fixed.update(er="never", ap="keep", lt="random")
    return fixed


def anchored_choice(q: NDArray, rule: NDArray[np.int64], margin: float) -> NDArray[np.int64]:
    """Residual acting over a rule: per agent, the rule's action unless the best valid action's
    Q exceeds the rule action's Q by more than ``margin`` (then the best one). ``q`` is
    (..., A) with ``-inf`` at masked actions; ``rule`` (...) holds valid actions."""
    q_rule = np.take_along_axis(q, rule[..., None], axis=-1)[..., 0]
    best = np.argmax(q, axis=-1)
    gap = np.take_along_axis(q, best[..., None], axis=-1)[..., 0] - q_rule
    return np.where(gap > margin, best, rule).astype(np.int64)


def _of(decision: str, metrics: dict[str, float] | None) -> dict[tuple[str, str], float]:
    """A learner's update metrics ``{quantity: value}`` keyed by ``(quantity, decision)``."""
    return {(q, decision): v for q, v in (metrics or {}).items()}
