"""Algorithm 1 of the paper as one orchestrator: which decisions are learned, which are fixed.

An algorithm is a map decision -> source, where source is ``"learn"`` or the name of a fixed rule
in ``rldc.algos.rules``. A learner kind (tabular, dqn) says how a learned decision is represented;
it is built by a factory handed in by the caller. Baselines and ablations are configurations of
this one class, not new loops.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from rldc import rewards as R
from rldc.algos.rules import RULES
from rldc.envs.simulator import Simulator
from rldc.learners.encoders import printed_states

LEADER_DECISIONS = ("er", "ap", "lt")
FOLLOWER_DECISIONS = ("dc", "ft", "td")
DECISIONS = LEADER_DECISIONS + FOLLOWER_DECISIONS


@dataclass(frozen=True)
class Decision:
    """One of the six learners' decision problems."""

    name: str
    role: str  # "leader" or "follower"
    n_agents: int
    n_actions: int


def decisions_of(sim: Simulator) -> dict[str, Decision]:
    """The six decisions of a simulator's scenario."""
    M, N = sim.M, sim.N
    sizes = {"er": 2, "ap": len(sim.placements), "lt": 4, "dc": M, "ft": 4, "td": 2}
    return {
        d: Decision(
            d,
            "leader" if d in LEADER_DECISIONS else "follower",
            M if d in LEADER_DECISIONS else N,
            sizes[d],
        )
        for d in DECISIONS
    }


class Learner(Protocol):
    """How a learned decision is represented (tabular Q tables, DQN heads, ...)."""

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
    ) -> dict[str, float]: ...

    def size(self) -> int: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, d: dict[str, Any]) -> None: ...


LearnerFactory = Callable[[Decision, Simulator], Learner]


class Coordinator:
    """Runs one slot of Algorithm 1 for B environments: act, then update every learner."""

    def __init__(
        self,
        sim: Simulator,
        sources: Mapping[str, str],
        learner_factory: LearnerFactory | None,
        *,
        rng: np.random.Generator,
        ap_reward: str = "cumulative",
        td_reward: str = "swarm",
        state_fn: Callable[[dict[str, np.ndarray], Simulator], dict[str, NDArray]] = printed_states,
    ) -> None:
        unknown = sorted(set(sources) - set(DECISIONS))
        if unknown:
            raise ValueError(
                f"algo: unknown decision(s) {unknown}; decisions are {list(DECISIONS)}"
            )
        self.sim, self.rng = sim, rng
        self.sources = {d: sources.get(d, "learn") for d in DECISIONS}
        for d, src in self.sources.items():
            if src != "learn" and src not in RULES[d]:
                raise ValueError(f"algo.{d}={src!r}: must be 'learn' or one of {sorted(RULES[d])}")
        if sim.sc.no_swarm:
            # No swarm: there is no clustering or delegation to decide.
            for d, rule in (("dc", "stay"), ("td", "never")):
                self.sources[d] = rule
        self.decisions = decisions_of(sim)
        if any(s == "learn" for s in self.sources.values()) and learner_factory is None:
            raise ValueError("a learned decision needs a learner (learner.kind)")
        self.learners: dict[str, Learner] = {
            d: learner_factory(self.decisions[d], sim)  # type: ignore[misc]
            for d, s in self.sources.items()
            if s == "learn"
        }
        if td_reward not in R.TD_MODES:
            raise ValueError(f"rewards.td={td_reward!r}: must be one of {R.TD_MODES}")
        self.td_reward = td_reward
        self.ap = R.APReward(sim.B, sim.M, sim.sc.kappa, ap_reward)
        self.state_fn = state_fn
        self._pending: dict[str, np.ndarray] | None = None  # since_placement AP decisions
        self._cache: tuple[dict, dict] | None = None

    def on(self, sim: Simulator) -> Coordinator:
        """The same policy (shared learners and rules RNG) acting on another simulator of the
        same scenario, e.g. a B = 1 evaluation simulator."""
        other = copy.copy(self)
        other.sim = sim
        other.ap = R.APReward(sim.B, sim.M, sim.sc.kappa, self.ap.mode)
        other._pending = None
        other._cache = None
        return other

    # ------------------------------------------------------------------ episode
    def reset(self) -> None:
        """Start of an episode: clear per-episode reward bookkeeping."""
        self.ap.reset()
        self._pending = None
        self._cache = None

    # -------------------------------------------------------------------- act
    def _states(self, obs: dict[str, np.ndarray]) -> dict[str, NDArray]:
        """Per-decision states of an observation, computed once (update's next states are the
        next slot's states)."""
        if not self.learners:
            return {}
        if self._cache is not None and self._cache[0] is obs:
            return self._cache[1]
        states = self.state_fn(obs, self.sim)
        for arr in states.values():
            arr.setflags(write=False)  # handed to several learners and slots: immutable
        self._cache = (obs, states)
        return states

    def act(
        self, obs: dict[str, np.ndarray], epsilon: float
    ) -> tuple[dict[str, NDArray[np.int64]], dict[str, NDArray]]:
        """Choose every decision for this slot. Returns (simulator actions, per-decision states)."""
        states = self._states(obs)
        actions: dict[str, NDArray[np.int64]] = {}
        for d in DECISIONS:
            src = self.sources[d]
            if src == "learn":
                actions[d] = self.learners[d].act(states[d], obs[f"mask_{d}"], epsilon)
            else:
                actions[d] = RULES[d][src](self.sim, obs, self.rng)
        return actions, states

    # ----------------------------------------------------------------- update
    def update(
        self,
        obs: dict[str, np.ndarray],
        states: dict[str, NDArray],
        actions: dict[str, NDArray[np.int64]],
        record: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        done: bool,
    ) -> dict[str, float]:
        """Compute the six rewards from the slot record and update the learned decisions.

        Returns the mean reward of each decision over its active agents (for logging).
        """
        sim = self.sim
        eps = record["eps"]
        rew = {
            "er": R.reward_er(record),
            "ap": self.ap.observe(record),
            "lt": R.reward_lt(record),
            "dc": R.reward_dc(record, sim.N),
            "ft": R.reward_ft(record, sim.sc),
            "td": R.reward_td(record, sim.sc, self.td_reward),
        }
        ones_M = np.ones_like(eps)
        ones_N = np.ones(record["task_F"].shape, dtype=bool)
        active = {"er": ones_M, "ap": eps, "lt": ~eps, "dc": ones_N, "ft": ones_N, "td": ones_N}
        # ER learns from the executed choice: a forced return counts as "return".
        executed = dict(actions)
        executed["er"] = eps.astype(np.int64)
        metrics = {}
        for d in DECISIONS:
            if active[d].any():
                metrics[f"rewards/{d}"] = float(rew[d][active[d]].mean())
        if not self.learners:
            return metrics
        next_states = self._states(next_obs)
        for d, learner in self.learners.items():
            if d == "ap" and self.ap.mode == "since_placement":
                metrics.update(
                    self._update_ap_deferred(
                        learner, states, obs, executed, rew["ap"], next_states, next_obs, done
                    )
                )
                continue
            if not active[d].any():
                continue
            metrics.update(
                learner.update(
                    states[d],
                    executed[d],
                    rew[d],
                    next_states[d],
                    next_obs[f"mask_{d}"],
                    active[d],
                    done,
                )
                or {}
            )
        return metrics

    def _update_ap_deferred(
        self, learner, states, obs, executed, reward, next_states, next_obs, done
    ) -> dict[str, float]:
        """since_placement: a placement is rewarded, with the tasks computed under it, at the
        leader's next return (the next AP decision) or at the end of the episode."""
        metrics: dict[str, float] = {}
        eps = executed["er"].astype(bool)
        if self._pending is None:
            self._pending = {
                "state": np.zeros_like(states["ap"]),
                "action": np.zeros(eps.shape, dtype=np.int64),
                "valid": np.zeros(eps.shape, dtype=bool),
            }
        pend = self._pending
        due = pend["valid"] & eps
        if due.any():
            metrics.update(
                learner.update(
                    pend["state"], pend["action"], reward, states["ap"], obs["mask_ap"], due, False
                )
                or {}
            )
        pend["state"][eps] = states["ap"][eps]
        pend["action"][eps] = executed["ap"][eps]
        pend["valid"] |= eps
        if done and pend["valid"].any():
            final = np.where(eps, 0.0, reward)  # a placement made in the last slot earned nothing
            metrics.update(
                learner.update(
                    pend["state"],
                    pend["action"],
                    final,
                    next_states["ap"],
                    next_obs["mask_ap"],
                    pend["valid"],
                    False,
                )
                or {}
            )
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
