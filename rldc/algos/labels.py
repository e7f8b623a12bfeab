"""Planner labels: a policy's episodes, some of whose slots the rollout planner labels.

A label of an agent-slot is, for every valid action of that agent, the planner's paired gain
(bit/J summed over the horizon) of taking it instead of the greedy rule's action while every other
agent keeps the played policy's action and the rollouts continue with the played policy: the
advantage A^pi(s, a) - A^pi(s, greedy(s)) that one step of policy iteration over ``pi`` reads. The
rows carry what acting reads (the agent's DQN features, the rule block) and nothing hidden.

:func:`label_episode` collects one episode: the played policy acts at every slot (no rollouts
decide what is played: the data are the policy's own states), and at the ``picks`` slots the
planner labels every agent of the decisions it plans. Every random stream is the episode's
(environment seed, the policy's tie-breaks, the labelled slots, the planner's futures), so a
collection split over any number of processes is the same data.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rldc.algos.advantage import rule_block
from rldc.algos.coordinator import Coordinator
from rldc.algos.rollout import RolloutPlanner
from rldc.sim.plan import leader_next_cell, with_plan
from rldc.sim.simulator import Simulator

__all__ = [
    "COLS", "ShardJob", "collect_shard", "join_rows", "label_episode", "label_episodes",
    "label_picks", "played_slots", "relative_to_rule",
]  # fmt: skip

#: Columns of a decision's rows: features, rule block, gains over greedy's action, their
#: standard errors, the action mask, greedy's action.
COLS = ("x", "r", "g", "s", "m", "a")


def label_picks(seed: int, e: int, T: int, k: int) -> NDArray[np.int64]:
    """The k slots of collection episode ``e`` that are labelled (uniform without replacement,
    ``default_rng([seed, e, 5107])``), sorted."""
    if not 1 <= k <= T:
        raise ValueError(f"label_slots={k!r}: must be in [1, T={T}]")
    return np.sort(np.random.default_rng([seed, e, 5107]).choice(T, k, False))


def played_slots(seed: int, episodes: Sequence[int], T: int, k: int) -> int:
    """Environment-slots played to collect ``episodes``: each stops after its last label."""
    return int(sum(label_picks(seed, e, T, k)[-1] + 1 for e in episodes))


def relative_to_rule(
    mean: NDArray, se: NDArray, rule: NDArray[np.int64]
) -> tuple[NDArray, NDArray]:
    """Gains over the played action (n_agents, A), NaN where masked, made gains over the rule's
    action ``rule`` (n_agents,): ``g[a] - g[rule]``. The SE of a difference of two candidates'
    paired gains is bounded by the sum of theirs (they share the futures); the sum is kept."""
    at = np.take_along_axis(mean, rule[:, None], axis=1)
    s_at = np.take_along_axis(se, rule[:, None], axis=1)
    g = mean - at
    s = np.where(np.arange(mean.shape[1])[None] == rule[:, None], 0.0, se + s_at)
    return g, s


def label_episode(
    sim: Simulator, policy: Coordinator, planner: RolloutPlanner, encoder: Any, env_seed: int,
    picks: Sequence[int], decisions: Sequence[str],
) -> tuple[dict[str, dict[str, NDArray]], int]:  # fmt: skip
    """Play ``policy`` on ``sim`` (B = 1) from ``reset(seed=env_seed)`` up to the last of the
    slots ``picks`` and label those slots (module docstring). ``encoder(obs, role)`` gives the
    DQN features; ``planner.episode`` should be set by the caller (the futures' stream). Returns
    the rows per decision (each column stacked over the labelled slots: (k, n_agents, ...)) and
    the number of planner slots simulated (batch rows x slots stepped)."""
    rows, model = label_episodes([sim], [policy], planner, encoder, [env_seed],
                                 [planner.episode], [picks], decisions)  # fmt: skip
    return rows[0], model


def label_episodes(
    sims: Sequence[Simulator], policies: Sequence[Coordinator], planner: RolloutPlanner,
    encoder: Any, env_seeds: Sequence[int], keys: Sequence[int | None],
    picks: Sequence[Sequence[int]], decisions: Sequence[str],
) -> tuple[list[dict[str, dict[str, NDArray]]], int]:  # fmt: skip
    """:func:`label_episode` of several episodes played in lockstep, each on its own simulator
    (B = 1) with its own policy: at every slot the episodes that label it are scored in one
    :meth:`RolloutPlanner.gains_many` call (episode i's futures keyed by ``keys[i]``), and an
    episode stops after its last pick. Every episode's rows are bit for bit its own
    :func:`label_episode`'s (every stream is the episode's; tested). Returns the rows per episode
    and the planner slots simulated."""
    n = len(sims)
    if not n == len(policies) == len(env_seeds) == len(keys) == len(picks):
        raise ValueError("label_episodes: one policy, seed, key and picks per simulator")
    picks = [sorted(int(t) for t in p) for p in picks]
    todo = [set(p) for p in picks]
    obs = [sim.reset(seed=s) for sim, s in zip(sims, env_seeds, strict=True)]
    for policy in policies:
        policy.reset()
    data = [{d: {k: [] for k in COLS} for d in decisions} for _ in range(n)]
    model_slots = 0
    for t in range(max(p[-1] for p in picks) + 1):
        live = [i for i in range(n) if t <= picks[i][-1]]
        actions = {i: policies[i].act(obs[i], 0.0)[0] for i in live}
        now = [i for i in live if t in todo[i]]
        if now:
            gains = planner.gains_many(
                [sims[i] for i in now],
                [obs[i] for i in now],
                [actions[i] for i in now],
                [keys[i] for i in now],
            )
            model_slots += planner.last_rows
            for i, g in zip(now, gains, strict=True):
                _append(data[i], sims[i], obs[i], actions[i], g, encoder, decisions)
        for i in live:
            sims[i].step(actions[i])
            obs[i] = sims[i].observe()
    out = [{d: {k: np.stack(v) for k, v in cols.items()} for d, cols in ep.items()} for ep in data]
    return out, model_slots


def _append(data: dict, sim: Simulator, obs: dict, actions: dict, gains: Any, encoder: Any,
            decisions: Sequence[str]) -> None:  # fmt: skip
    """One labelled slot's rows (module docstring) appended to ``data`` (decision -> column)."""
    side = sim.Gc if sim.sc.flat else sim.sc.G
    pobs = with_plan(obs, leader_next_cell(obs, actions["er"], actions["lt"], side))
    feats = {**encoder(obs, "leader"), **encoder(pobs, "follower")}
    for d in decisions:
        o = obs if d == "lt" else pobs
        block = rule_block(sim, o, d)[0]
        rule = block[:, :-1].argmax(axis=1)
        g, s = relative_to_rule(gains.mean[d], gains.se[d], rule)
        data[d]["x"].append(feats[d][0])
        data[d]["r"].append(block)
        data[d]["g"].append(np.nan_to_num(g, nan=0.0).astype(np.float32))
        data[d]["s"].append(np.nan_to_num(s, nan=0.0).astype(np.float32))
        data[d]["m"].append(obs[f"mask_{d}"][0])
        data[d]["a"].append(rule)


# ------------------------------------------------------------------------------ shards
@dataclass
class ShardJob:
    """One collection shard (picklable: it crosses to worker processes). ``build_policy(sim,
    rng)`` makes the played policy on the shard's simulator (a module-level function, or a
    ``functools.partial`` of one, so that it pickles by name); None: the greedy heuristic."""

    sc: Any  # the Scenario
    seed: int  # the run's seed (the planner's futures, the labelled slots)
    episodes: list[int]  # global collection-episode indices
    env_seeds: list[int]  # their environment seeds (rldc.run.seeds.train_seed)
    rngs: list[np.random.Generator]  # the played policy's generator per episode
    decisions: list[str]
    label_slots: int
    horizon: int
    mc: int
    popularity: str  # the planner's readings (rldc.algos.rollout)
    positions: str
    build_policy: Callable[[Simulator, np.random.Generator], Coordinator] | None = None
    # episodes labelled together in lockstep (learner.batch_episodes; the rows are the same
    # for any value, only the planner's batches and the time differ)
    batch_episodes: int = 1


def collect_shard(job: ShardJob) -> dict[str, Any]:
    """Label the episodes of ``job`` in this process: ``{"rows": {d: {col: array}},
    "env_slots", "planner_slots"}``, rows in episode order. The played policy's tie-breaks are
    one stream per episode (``job.rngs``), the planner's futures keyed by the episode's
    environment seed; groups of ``job.batch_episodes`` episodes are played in lockstep and their
    labelled slots scored together (:func:`label_episodes`: the same rows for any group size)."""
    import torch

    from rldc.algos.coordinator import GUIDE_RULES
    from rldc.envs.features import FeatureEncoder

    torch.set_num_threads(1)
    group = max(1, min(int(getattr(job, "batch_episodes", 1)), len(job.episodes)))
    sims = [Simulator(job.sc, batch_size=1, seed=0) for _ in range(group)]
    rng = job.rngs[0]
    if job.build_policy is None:
        policies = [Coordinator(s, dict(GUIDE_RULES), None, rng=rng) for s in sims]
    else:
        policies = [job.build_policy(s, rng) for s in sims]
    planner = RolloutPlanner(sims[0], policies[0], job.horizon, job.mc, seed=job.seed,
                             decisions=tuple(job.decisions), popularity=job.popularity,
                             positions=job.positions)  # fmt: skip
    encoder = FeatureEncoder(sims[0])
    parts, env_slots, model = [], 0, 0
    for lo in range(0, len(job.episodes), group):
        eps = job.episodes[lo : lo + group]
        seeds, rngs = job.env_seeds[lo : lo + group], job.rngs[lo : lo + group]
        if not len(eps) == len(seeds) == len(rngs):
            raise ValueError("ShardJob: one environment seed and generator per episode")
        for policy, e_rng in zip(policies, rngs):
            policy.rng = e_rng
        picks = [label_picks(job.seed, e, job.sc.T, job.label_slots) for e in eps]
        k = len(eps)
        rows, m = label_episodes(sims[:k], policies[:k], planner, encoder, seeds, seeds, picks,
                                 job.decisions)  # fmt: skip
        parts += rows
        env_slots += sum(int(p[-1]) + 1 for p in picks)
        model += m
    return {"rows": join_rows(parts, job.decisions), "env_slots": env_slots,
            "planner_slots": model}  # fmt: skip


def join_rows(parts: list[dict[str, dict[str, NDArray]]], decisions: Sequence[str]) -> dict:
    """Rows of several episodes or shards, concatenated in order per decision and column."""
    return {d: {k: np.concatenate([p[d][k] for p in parts]) for k in COLS} for d in decisions}
