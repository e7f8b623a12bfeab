"""The deviation study (empirical gap to equilibrium) of a trained tabular run.

Everything runs through the run system (:mod:`rldc.run.experiment`): the run is rebuilt with
:func:`~rldc.run.experiment.load_run`, measured with
:func:`~rldc.run.experiment.evaluate_episodes` (the run's own evaluation) and re-learns with
:func:`~rldc.run.experiment.run_episode` on the run's training seeds. Only the learners are
wrapped (:class:`DeviationLearner`).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rldc.run.stats import Estimate, mean_ci


class DeviationLearner:
    """Wraps one decision's learner: every agent plays greedy and nothing learns, except
    ``agent`` (when set), which may explore with its own epsilon and update its own table.

    Records ``agent``'s own reward each slot (summed over active slots) for evaluation, and
    counts the decisions asked of the learner (``decided``: environments x agents per act).
    """

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.agent: int | None = None
        self.learning = False
        self.epsilon = 0.0
        self.reward_sum = 0.0
        self.active_slots = 0
        self.decided = 0

    def reset_record(self) -> None:
        self.reward_sum, self.active_slots = 0.0, 0

    def act(self, state: np.ndarray, mask: np.ndarray, epsilon: float) -> np.ndarray:
        self.decided += int(state.shape[0] * state.shape[1])
        greedy = self.inner.act(state, mask, 0.0)
        if self.agent is None or not self.learning or self.epsilon <= 0:
            return greedy
        explore = self.inner.act(state, mask, self.epsilon)
        out = np.array(greedy, copy=True)
        out[:, self.agent] = explore[:, self.agent]
        return out

    def update(
        self, state, action, reward, next_state, next_mask, active, done, steps=None
    ) -> dict:
        if self.agent is None:
            return {}
        i = self.agent
        act = np.asarray(active, dtype=bool)
        mine = np.zeros_like(act)
        mine[:, i] = act[:, i]
        if mine.any():
            self.reward_sum += float(np.asarray(reward)[:, i][act[:, i]].sum())
            self.active_slots += int(mine.sum())
            if self.learning:
                self.inner.update(state, action, reward, next_state, next_mask, mine, done, steps)
        return {}

    def size(self) -> int:
        return self.inner.size()

    def state_dict(self) -> dict:
        return self.inner.state_dict()

    def load_state_dict(self, d: dict) -> None:
        self.inner.load_state_dict(d)


def _decisions_to_study(c: dict[str, Any], coord: Any, decisions: Sequence[str] | None) -> list:
    """The decisions a tabular run's study re-learns; ValueError naming what is wrong."""
    if c["learner"]["kind"] != "tabular":
        kind = c["learner"]["kind"]
        raise ValueError(f"deviation study needs a tabular run, got learner.kind={kind}")
    if not coord.learners:
        raise ValueError("the run learns no decision")
    todo = list(decisions or coord.learners)
    unknown = [d for d in todo if d not in coord.learners]
    if unknown:
        raise ValueError(f"decisions {unknown} are not learned here ({list(coord.learners)})")
    return todo


def _measure(
    w: DeviationLearner, esim: Any, ecoord: Any, rngs: dict, eval_episodes: int, T: int
) -> tuple[list[float], list[float], int]:
    """The agent's own mean reward per slot and E^effi (bit/J) on each evaluation episode, and
    its active slots in all of them."""
    from rldc.run.experiment import evaluate_episodes

    own, ee, active = [], [], 0
    for i in range(eval_episodes):  # one at a time: the agent's own reward per episode
        w.reset_record()
        (res,) = evaluate_episodes(esim, ecoord, 1, rngs, first=i, learn=True)
        own.append(w.reward_sum / T)
        ee.append(res["ee_mean"])
        active += w.active_slots
    return own, ee, active


def _gap_row(
    agent: int, before: tuple[list[float], list[float], int],
    after: tuple[list[float], list[float], int], seen: float,
) -> dict[str, Any]:  # fmt: skip
    """One decision's result: the agent's own reward per slot (and E^effi, bit/J, and its active
    slots) before and after re-learning, and the paired gap with its 95% interval."""
    (own_b, ee_b, act_b), (own_a, ee_a, act_a) = before, after
    gap = mean_ci(a - b for a, b in zip(own_a, own_b))
    b_est, a_est = mean_ci(own_b), mean_ci(own_a)
    return {
        "agent": agent,
        "before_mean": b_est.mean, "before_ci95": b_est.ci95,
        "after_mean": a_est.mean, "after_ci95": a_est.ci95,
        "gap_mean": gap.mean, "gap_ci95": gap.ci95,
        "gap_significant": bool(math.isfinite(gap.ci95) and (gap.low > 0 or gap.high < 0)),
        "ee_before_mean": float(np.mean(ee_b)), "ee_after_mean": float(np.mean(ee_a)),
        "active_slots_before": act_b, "active_slots_after": act_a,
        "eval_states_seen": seen,
        "before": own_b, "after": own_a,
    }  # fmt: skip


def deviation_study(
    run_dir: str | Path, *, episodes: int = 20, eval_episodes: int = 10, agent: int = 0,
    epsilon: float | None = None, decisions: Sequence[str] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Unilateral re-learning from a trained tabular run (the empirical gap to equilibrium).

    All learners are frozen greedy. For each learned decision, ``agent`` alone continues
    Q-learning from its trained table with exploration ``epsilon`` (default: the run's
    learner.explore.epsilon) for ``episodes`` fresh training episodes (the training seeds after
    the run's last episode, on the run's B = train.batch_envs environments), while every other
    agent and decision stays frozen greedy. Its own mean reward per slot (inactive slots count 0) is
    measured on the evaluation seeds before and after by the run's own evaluation
    (:func:`rldc.run.experiment.evaluate_episodes`: greedy, B = 1, the generators re-seeded per
    episode); the gap is the paired mean of after - before with a 95% t interval over evaluation
    episodes. Trained tables are restored between decisions.
    """
    from rldc.run.experiment import load_run, run_episode
    from rldc.run.seeds import train_seed

    run = load_run(run_dir, device="cpu")
    c, sim, coord, rngs = run.config, run.sim, run.coord, run.rngs
    todo = _decisions_to_study(c, coord, decisions)
    eps = float(c["learner"]["explore"]["epsilon"] if epsilon is None else epsilon)
    trained = {d: copy.deepcopy(lr.state_dict()) for d, lr in coord.learners.items()}
    wrappers = {d: DeviationLearner(lr) for d, lr in coord.learners.items()}
    coord.learners = wrappers  # the coordinator calls act/update on the wrappers
    esim, ecoord = run.evaluator()  # the evaluation simulator, acting with the wrappers
    T = sim.sc.T
    start = int(run.state.get("episode", c["train"]["episodes"]))

    def measure(w: DeviationLearner) -> tuple[list[float], list[float], int]:
        return _measure(w, esim, ecoord, rngs, eval_episodes, T)

    saved_rngs = {k: r.bit_generator.state for k, r in rngs.items()}
    # Coverage: the share of greedy evaluation decisions taken in a state the agent's table holds
    # (an unseen state has all-zero Q values: its action is a uniform tie-break), from the
    # learners' own unseen-state counts (stats(), reset first).
    for lr in wrappers.values():
        lr.inner.stats()
        lr.decided = 0
    measure(wrappers[todo[0]])
    coverage = {d: _seen_share(lr) for d, lr in wrappers.items()}
    results: dict[str, Any] = {}
    t0 = time.perf_counter()
    for d in todo:
        for name, lr in wrappers.items():
            lr.load_state_dict(copy.deepcopy(trained[name]))
            lr.agent, lr.learning, lr.epsilon = None, False, 0.0
        w = wrappers[d]
        n_agents = coord.decisions[d].n_agents
        if not 0 <= agent < n_agents:
            raise ValueError(f"agent={agent}: decision {d} has agents 0..{n_agents - 1}")
        w.agent = agent
        before, ee_before, act_before = measure(w)
        w.learning, w.epsilon = True, eps
        for k, r in rngs.items():
            r.bit_generator.state = saved_rngs[k]
        for k in range(episodes):
            w.reset_record()
            run_episode(sim, coord, seed=train_seed(c["seed"], start + k), epsilon=eps, learn=True)
        w.learning, w.epsilon = False, 0.0
        after, ee_after, act_after = measure(w)
        results[d] = _gap_row(agent, (before, ee_before, act_before),
                              (after, ee_after, act_after), coverage[d])  # fmt: skip
    for name, lr in wrappers.items():
        lr.load_state_dict(trained[name])
    return {
        "run_dir": str(Path(run_dir)),
        "algo": c["algo"]["name"],
        "seed": c["seed"],
        "trained_episodes": start,
        "relearn_episodes": episodes,
        "eval_episodes": eval_episodes,
        "epsilon": eps,
        "agent": agent,
        "wall_s": time.perf_counter() - t0,
        "eval_states_seen": coverage,
        "decisions": results,
    }


def _seen_share(w: DeviationLearner) -> float:
    """Share of ``w``'s decisions since the reset taken in states its table holds (nan if none):
    the learner's ``stats()`` unseen share, turned back into a count of ``w.decided``."""
    if not w.decided:
        return math.nan
    unseen = round(w.inner.stats()["unseen"] * w.decided)
    return (w.decided - unseen) / w.decided


def deviation_markdown(res: Mapping[str, Any]) -> str:
    """Markdown table of a deviation study."""
    lines = [
        f"Run `{res['run_dir']}` ({res['algo']}, seed {res['seed']}, "
        f"{res['trained_episodes']} training episodes). Agent {res['agent']} of each learner type "
        f"re-learns alone for {res['relearn_episodes']} episodes (epsilon {res['epsilon']:g}), "
        f"all other agents frozen greedy; own mean reward per slot on {res['eval_episodes']} "
        "evaluation episodes, 95% t intervals (gap: paired over episodes). Last column: share of "
        "the greedy evaluation decisions (all agents) taken in a state present in the agent's "
        "table (elsewhere all Q values are 0 and the action is a uniform tie-break).",
        "",
        "| learner | own reward before | own reward after | gap (after - before) | significant |"
        " E^effi before → after (bit/J) | eval states seen in training |",
        "|---|---|---|---|---|---|---|",
    ]
    for d, r in res["decisions"].items():
        b = Estimate(r["before_mean"], r["before_ci95"], math.nan, 0)
        a = Estimate(r["after_mean"], r["after_ci95"], math.nan, 0)
        g = Estimate(r["gap_mean"], r["gap_ci95"], math.nan, 0)
        lines.append(
            f"| {d.upper()} | {b.fmt(3)} | {a.fmt(3)} | {g.fmt(3)} | "
            f"{'yes' if r['gap_significant'] else 'no'} | "
            f"{r['ee_before_mean']:.1f} → {r['ee_after_mean']:.1f} | "
            f"{100 * r.get('eval_states_seen', math.nan):.0f}% |"
        )
    unseen = [d.upper() for d, r in res["decisions"].items()
              if r.get("eval_states_seen", 1.0) < 0.05]  # fmt: skip
    if unseen:
        lines += [
            "",
            f"Caution: for {', '.join(unseen)} fewer than 5% of the evaluation decisions are taken "
            "in states seen in training, so the greedy policy there is a uniform tie-break that "
            "re-learning cannot change (new states every slot): a zero gap for these learners "
            "says that the tables do not generalise, not that the policy is an equilibrium.",
        ]
    return "\n".join(lines) + "\n"
