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
    "COLS", "ShardJob", "collect_shard", "join_rows", "label_episode", "label_picks",
    "played_slots", "relative_to_rule",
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
    picks = sorted(int(t) for t in picks)
    obs = sim.reset(seed=env_seed)
    policy.reset()
    side = sim.Gc if sim.sc.flat else sim.sc.G
    data: dict[str, dict[str, list]] = {d: {k: [] for k in COLS} for d in decisions}
    model_slots = 0
    todo = set(picks)
    for t in range(picks[-1] + 1):
        actions, _ = policy.act(obs, 0.0)
        if t in todo:
            pobs = with_plan(obs, leader_next_cell(obs, actions["er"], actions["lt"], side))
            feats = {**encoder(obs, "leader"), **encoder(pobs, "follower")}
            gains = planner.gains(sim, obs, actions)
            model_slots += planner.last_rows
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
        sim.step(actions)
        obs = sim.observe()
    out = {d: {k: np.stack(v) for k, v in cols.items()} for d, cols in data.items()}
    return out, model_slots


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


def collect_shard(job: ShardJob) -> dict[str, Any]:
    """Label the episodes of ``job`` in this process: ``{"rows": {d: {col: array}},
    "env_slots", "planner_slots"}``, rows in episode order. The played policy's tie-breaks are
    one stream per episode (``job.rngs``), the planner's futures keyed by the episode's
    environment seed."""
    import torch

    from rldc.algos.coordinator import GUIDE_RULES
    from rldc.envs.features import FeatureEncoder

    torch.set_num_threads(1)
    sim = Simulator(job.sc, batch_size=1, seed=0)
    rng = job.rngs[0]
    if job.build_policy is None:
        policy = Coordinator(sim, dict(GUIDE_RULES), None, rng=rng)
    else:
        policy = job.build_policy(sim, rng)
    planner = RolloutPlanner(sim, policy, job.horizon, job.mc, seed=job.seed,
                             decisions=tuple(job.decisions), popularity=job.popularity,
                             positions=job.positions)  # fmt: skip
    encoder = FeatureEncoder(sim)
    parts, env_slots, model = [], 0, 0
    for e, env_seed, e_rng in zip(job.episodes, job.env_seeds, job.rngs, strict=True):
        policy.rng = e_rng
        planner.episode = env_seed
        picks = label_picks(job.seed, e, job.sc.T, job.label_slots)
        rows, m = label_episode(sim, policy, planner, encoder, env_seed, picks, job.decisions)
        parts.append(rows)
        env_slots += int(picks[-1]) + 1
        model += m
    return {"rows": join_rows([p for p in parts], job.decisions), "env_slots": env_slots,
            "planner_slots": model}  # fmt: skip


def join_rows(parts: list[dict[str, dict[str, NDArray]]], decisions: Sequence[str]) -> dict:
    """Rows of several episodes or shards, concatenated in order per decision and column."""
    return {d: {k: np.concatenate([p[d][k] for p in parts]) for k in COLS} for d in decisions}
