"""The episode loop of the slot learners: Algorithm 1 over training episodes.

:func:`build` makes a run's training simulator and coordinator; :func:`run_episode` plays one
episode (and, when learning, hands every executed transition to the learners);
:class:`EpisodeTrainer` is the :class:`rldc.learners.base.Trainer` of every slot learner (tabular,
dqn, distilled) and of the fixed-rule baselines: one unit is one training episode.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rldc.algos.coordinator import Coordinator
from rldc.algos.rollout import RolloutPlanner
from rldc.learners.base import RunContext
from rldc.learners.config import learner_config
from rldc.model.decisions import DECISIONS
from rldc.run import checkpoint as ckpt
from rldc.run import metrics as M
from rldc.run import seeds
from rldc.run.config import scenario_from_cfg
from rldc.run.metrics import RecordMeans
from rldc.sim.simulator import Simulator


def make_learner_factory(c: dict[str, Any], rng: np.random.Generator, device: str):
    """The learner factory of a config's ``learner`` (built by its settings dataclass, with the
    states it reads as ``.state_fn``); ``rng`` is the learners' generator."""
    return learner_config(c["learner"]).make(
        rng=rng, seed_of=lambda name: seeds.decision_seed(c["seed"], name), device=device
    )


def build(c: dict[str, Any], device: str = "cpu") -> tuple[Simulator, Coordinator, dict]:
    """Training simulator (B = train.batch_envs) and coordinator of a validated plain config,
    plus the RNGs to checkpoint."""
    sc = scenario_from_cfg(c)
    sim = Simulator(sc, batch_size=c["train"]["batch_envs"], seed=seeds.train_seed(c["seed"], 0))
    rngs = {"rules": seeds.rules_rng(c["seed"]), "learners": seeds.learners_rng(c["seed"])}
    sources = {d: c["algo"][d] for d in DECISIONS}
    factory = make_learner_factory(c, rngs["learners"], device)
    rewards = {d: c["rewards"][d] for d in DECISIONS}
    coord = Coordinator(
        sim, sources, factory, rng=rngs["rules"], rewards=rewards, state_fn=factory.state_fn,
        anchor=float(learner_config(c["learner"]).explore.anchor),
    )  # fmt: skip
    pl = c["algo"].get("plan") or {}
    if pl.get("decisions"):  # algo=rollout: the rules' joint action improved by rollouts
        coord.planner = RolloutPlanner(
            sim, coord, pl["horizon"], pl["mc"], seed=pl["seed"],
            decisions=tuple(pl["decisions"]), popularity=pl["popularity"],
            positions=pl.get("positions", "exact"),
        )  # fmt: skip
    return sim, coord, rngs


def run_episode(
    sim: Simulator,
    coord: Coordinator,
    *,
    seed: int,
    epsilon: float | Callable[[int], float],
    learn: bool,
    guide: Callable[[int], float] | None = None,
    on_record: Callable[[dict[str, np.ndarray]], None] | None = None,
) -> dict[str, Any]:
    """Play one episode of T slots in every environment; update the learners when ``learn``.

    ``epsilon``: a rate, or a function of the episode's slot t giving it; ``guide`` likewise the
    probability of heuristic-guided exploration (:meth:`Coordinator.act`). Returns the episode's
    E^effi (time average and Algorithm 1's sum), under ``rewards`` the episode means of what the
    coordinator reports per decision (rewards, executed shares, learner metrics) by tag, and the
    ``record/...`` per-slot means (:mod:`rldc.run.metrics`). ``on_record`` is called with every
    slot record."""
    obs = sim.reset(seed=seed)
    coord.reset()
    T = sim.sc.T
    ee = np.zeros((T, sim.B))
    sums: dict[tuple[str, str], float] = {}
    counts: dict[tuple[str, str], int] = {}
    rec_means = RecordMeans(sim.sc.kappa)
    eps_of = epsilon if callable(epsilon) else (lambda t: epsilon)
    for t in range(T):
        actions, states = coord.act(obs, eps_of(t), guide(t) if guide is not None else 0.0)
        record = sim.step(actions)
        next_obs = sim.observe()
        ee[t] = record["ee"]
        rec_means.add(record)
        if on_record is not None:
            on_record(record)
        if learn:
            metrics = coord.update(obs, states, actions, record, next_obs, done=t == T - 1)
            for k, v in metrics.items():
                sums[k] = sums.get(k, 0.0) + v
                counts[k] = counts.get(k, 0) + 1
        obs = next_obs
    out: dict[str, Any] = {
        "ee_mean": float(ee.mean()),  # time-average E^effi (P1), averaged over the B envs
        "ee_sum": float(ee.sum(axis=0).mean()),  # Algorithm 1's per-episode sum
    }
    out["rewards"] = M.decision_scalars({k: sums[k] / counts[k] for k in sums})
    serving = sim.sc.n_serving
    out["record"] = rec_means.means(serving)
    return out


def learner_stats(coord: Coordinator, prefix: str) -> dict[str, float]:
    """``<prefix>/<stat>_<decision>`` (:func:`rldc.run.metrics.stats_tag`) of every learner
    offering ``stats()`` (tabular: the share of decisions taken in unseen states since the last
    call)."""
    out: dict[str, float] = {}
    for d, learner in coord.learners.items():
        stats = getattr(learner, "stats", None)
        if stats is not None:
            out.update({M.stats_tag(prefix, k, d): v for k, v in stats().items()})
    return out


def table_scalars(coord: Coordinator) -> dict[str, float]:
    """``tables/<d>``: the Q-table entries of each tabular learner. Only tabular learners log
    them: a DQN head's size is its replay, already logged as ``replay/<d>``."""
    from rldc.learners.tabular import TabularLearner

    return {
        M.decision_tag("table_size", d): learner.size()
        for d, learner in coord.learners.items()
        if isinstance(learner, TabularLearner)
    }


class EpisodeTrainer:
    """The slot learners' training (:class:`rldc.learners.base.Trainer`; a unit is an episode).

    ``state`` is what a checkpoint holds besides the coordinator and the generators: episode,
    global_step (env-slots so far), wall_s, eval_history, eval_wall_s, last_eval, budget_slots.
    """

    unit = "episode"

    def __init__(self, c: dict[str, Any], device: str) -> None:
        import torch

        self.c = c
        self.tr, self.ev = c["train"], c["eval"]
        self.explore = learner_config(c["learner"]).explore  # the per-slot schedules
        torch.set_num_threads(c["threads"])
        self.sim, self.coord, self.rngs = build(c, device)
        self.esim = Simulator(self.sim.sc, batch_size=1, seed=0)  # evaluation: single envs
        self.state: dict[str, Any] = {"episode": 0, "global_step": 0, "wall_s": 0.0,
                                      "eval_history": []}  # fmt: skip
        self.slots_per_episode = self.tr["slots"] * self.tr["batch_envs"]
        self.last_eval: list[float] = []
        self._ctx: RunContext | None = None
        self._fix_budget()

    def _fix_budget(self) -> None:
        # The exploration schedule's budget (slots per environment) is the one the run started
        # with: extending a finished run (a larger train.episodes on resume) keeps its schedule.
        self.total_slots = self.state.setdefault(
            "budget_slots", self.tr["episodes"] * self.tr["slots"]
        )

    # ------------------------------------------------------------------ Trainer protocol
    @property
    def total(self) -> int:
        return int(self.tr["episodes"])

    @property
    def done(self) -> int:
        return int(self.state["episode"])

    @property
    def global_step(self) -> int:
        return int(self.state["global_step"])

    def state_dict(self) -> dict[str, Any]:
        if self._ctx is not None:
            self.state["wall_s"] = self._ctx.wall()
        self.state["last_eval"] = self.last_eval
        return {
            "state": self.state,
            "coordinator": self.coord.state_dict(),
            "rngs": {k: ckpt.numpy_rng_state(r) for k, r in self.rngs.items()},
            "torch_rng": ckpt.torch_rng_state(),
        }

    def load_state_dict(self, payload: dict[str, Any]) -> None:
        self.coord.load_state_dict(payload["coordinator"])
        for k, r in self.rngs.items():
            ckpt.set_numpy_rng_state(r, payload["rngs"][k])
        ckpt.set_torch_rng_state(payload["torch_rng"])
        self.state = payload["state"]
        self.last_eval = self.state.get("last_eval", [])
        self._fix_budget()

    def policy(self, sim: Simulator) -> tuple[Coordinator, dict[str, np.random.Generator]]:
        return self.coord.on(sim), self.rngs

    def start(self, ctx: RunContext, resumed: bool) -> None:
        self._ctx = ctx
        if not resumed and self.ev["episodes"] > 0 and self.coord.learners:
            self.evaluate(
                ctx, 0, 0
            )  # the untrained policy (random tie-breaking): the curve's start

    def step(self, ctx: RunContext) -> dict[str, float]:
        episode = self.state["episode"]
        res = self.episode(ctx, episode)
        done = episode + 1
        if (done % self.ev["every"] == 0 or done == self.total) and self.ev["episodes"] > 0:
            self.last_eval = self.evaluate(ctx, self.state["global_step"], done)
        return {"ee": res["ee_mean"]}

    def checkpoint_due(self) -> bool:
        every = self.tr["checkpoint_every"]
        return bool(every) and self.done % every == 0

    # ------------------------------------------------------------------ the episode
    def evaluate(self, ctx: RunContext, step: int, episode: int) -> list[float]:
        """Evaluate, log eval/ee, the greedy policy's record/... means and (tabular) the share
        of its decisions in unseen states; append to the eval history."""
        coord = self.coord
        train_stats = learner_stats(coord, M.UNSEEN)  # the training decisions so far
        results = ctx.evaluate(coord.on(self.esim), self.rngs, self.ev["episodes"])
        values = [r["ee_mean"] for r in results]
        scalars = {M.EVAL_EE: float(np.mean(values)), **learner_stats(coord, M.EVAL + M.UNSEEN)}
        for key in results[0]["record"]:
            scalars[M.EVAL + key] = float(np.mean([r["record"][key] for r in results]))
        ctx.log(step, scalars)
        if train_stats and step > 0:
            ctx.log(step, train_stats)
        self.state["eval_history"].append([episode, float(np.mean(values)), step])
        self.state.setdefault("eval_wall_s", []).append(ctx.wall())  # wall s at each evaluation
        return values

    def episode(self, ctx: RunContext, episode: int) -> dict[str, Any]:
        """Play and learn one training episode (B environments); log its scalars."""
        tr, ex, total = self.tr, self.explore, self.total_slots
        first = episode * tr["slots"]

        def epsilon(t: int) -> float:
            return ex.epsilon_at(first + t, total)

        def guide(t: int) -> float:
            return ex.guide_at(first + t, total)

        t0 = time.perf_counter()
        seed = seeds.train_seed(self.c["seed"], episode)
        learn = bool(self.coord.learners)
        res = run_episode(
            self.sim, self.coord, seed=seed, epsilon=epsilon, learn=learn, guide=guide
        )
        dt = time.perf_counter() - t0
        self.state["episode"] = episode + 1
        self.state["global_step"] += self.slots_per_episode
        if (episode + 1) % tr["log_every"] == 0 or episode + 1 == tr["episodes"]:
            scalars = {
                M.EE_EPISODE: res["ee_mean"],
                M.EE_SUM: res["ee_sum"],
                M.EPSILON: epsilon(tr["slots"] - 1),
                M.GUIDE: guide(tr["slots"] - 1),
                M.SPS: self.slots_per_episode / dt,
                **res["rewards"],
                **res["record"],
            }
            scalars.update(table_scalars(self.coord))
            scalars.update({M.decision_tag("plan", d): n / self.slots_per_episode
                            for d, n in self.coord.plan_changes.items()})  # fmt: skip
            ctx.log(self.state["global_step"], scalars)
        return res

    def summary(self, ctx: RunContext) -> dict[str, Any]:
        """The loop's part of summary.json (the history, the budget)."""
        state = self.state
        return {
            "eval_ee": [float(x) for x in self.last_eval],
            "eval_history": state["eval_history"],  # [episode, eval E^effi, env-slots]
            "eval_wall_s": state.get("eval_wall_s", []),
            "train_episodes": state["episode"],
            "train_slots": state["global_step"],
            "table_sizes": self.coord.table_sizes(),
        }


def make_trainer(c: dict[str, Any], device: str) -> Any:
    """The :class:`rldc.learners.base.Trainer` of a validated config: the learner's own
    (``LearnerConfig.make_trainer``: a loop learner) or the episode loop of the slot learners."""
    trainer = learner_config(c["learner"]).make_trainer(
        c, device, scenario=scenario_from_cfg(c), streams=seeds
    )
    return trainer if trainer is not None else EpisodeTrainer(c, device)
