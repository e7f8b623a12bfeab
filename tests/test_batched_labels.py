"""Several collection episodes labelled in one planner batch (learner.batch_episodes): the rows
are bit for bit those of one episode at a time, for every decision set, both teachers, greedy and
learned base policies, any group size and any split of a slot's blocks into batches."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import rldc.algos.rollout as rollout
from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.labels import COLS, ShardJob, collect_shard, label_picks
from rldc.algos.rollout import RolloutPlanner
from rldc.envs.features import FeatureEncoder
from rldc.learners import expert as X
from rldc.learners.distilled import AdvantageHead
from rldc.run import seeds as S
from rldc.sim.simulator import Simulator

from .test_expert import SC

EPISODES = list(range(6))


def _job(decisions, teacher="observed", group=1, build=None, episodes=EPISODES, k=3) -> ShardJob:
    pop, pos = X.TEACHERS[teacher]
    return ShardJob(SC, 0, episodes, [S.train_seed(0, e) for e in episodes],
                    [S.collect_rules_rng(0, e) for e in episodes], list(decisions), k, 3, 2,
                    pop, pos, build, group)  # fmt: skip


def _heads(decisions) -> dict:
    sim = Simulator(SC, batch_size=1, seed=0)
    enc, n = FeatureEncoder(sim), SC.action_counts
    out = {}
    for i, d in enumerate(decisions):
        h = AdvantageHead(enc.dims[d] + n[d] + 1, n[d], 16, seed=i, rule=True)
        h.scale = 300.0  # predicted gains of tens of bit/J: the heads deviate from greedy
        out[d] = h.state_dict()
    return out


def _learned(decisions):
    src = X.learned_sources({"name": "rldc"}, list(decisions))
    return functools.partial(X.build_policy, _heads(decisions), src, 0.0)


def _same(a: dict, b: dict) -> None:
    assert a["env_slots"] == b["env_slots"] and a["planner_slots"] == b["planner_slots"]
    for d, cols in a["rows"].items():
        for c in COLS:
            np.testing.assert_array_equal(cols[c], b["rows"][d][c], err_msg=f"{d}/{c}")


def test_the_episodes_share_slots_and_end_apart() -> None:
    """The fixture's groups score several blocks at a slot, other slots one, and some episodes
    end before others (their last pick earlier): the cases the tests below need."""
    picks = [label_picks(0, e, SC.T, 3) for e in EPISODES]
    per_slot = np.bincount(np.concatenate(picks), minlength=SC.T)
    assert per_slot.max() >= 3 and 1 in per_slot
    assert len({int(p[-1]) for p in picks}) > 1


@pytest.mark.parametrize("decisions", [("lt",), ("dc",), ("ft",), ("lt", "dc", "ft")])
@pytest.mark.parametrize("teacher", ["observed", "privileged"])
def test_grouped_labels_are_one_at_a_times_bit_for_bit(decisions, teacher) -> None:
    """Groups of 2, 4 and all 6 episodes give the rows, env-slots and planner slots of one
    episode at a time, with greedy as the base policy. Catches blocks sharing one episode's
    futures, tie-breaks or devices, rows read back from the wrong block, and an episode played
    past its last pick."""
    one = collect_shard(_job(decisions, teacher))
    for group in (2, 4, 6):
        _same(one, collect_shard(_job(decisions, teacher, group)))


@pytest.mark.parametrize("decisions", [("ft",), ("lt", "dc", "ft")])
def test_grouped_labels_with_a_learned_base_policy(decisions) -> None:
    """The learned policy as the rollouts' base (rounds >= 1): its rule block's fixed-seed
    tie-breaks and its heads' matrix products are per block, so the rows are the same too."""
    build = _learned(decisions)
    one = collect_shard(_job(decisions, "observed", 1, build))
    _same(one, collect_shard(_job(decisions, "observed", 6, build)))


def test_blocks_split_over_several_batches_give_the_same_labels(monkeypatch) -> None:
    """A row cap below two blocks sends a slot's blocks to several batches; padding (a bucket
    larger than the rows) changes nothing either."""
    one = collect_shard(_job(("lt", "ft"), "observed"))
    monkeypatch.setattr(rollout, "MAX_ROW_DEVICES", 40 * SC.K)
    _same(one, collect_shard(_job(("lt", "ft"), "observed", 6)))


def _states(n: int):
    out = []
    for e in range(n):
        sim = Simulator(SC, batch_size=1, seed=0)
        obs = sim.reset(seed=S.train_seed(0, e))
        pol = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(e))
        for _ in range(2):
            a, _ = pol.act(obs, 0.0)
            sim.step(a)
            obs = sim.observe()
        out.append((sim, obs, pol.act(obs, 0.0)[0]))
    return out


@pytest.mark.parametrize("positions", ["exact", "cell"])
def test_gains_many_is_gains_block_by_block(positions) -> None:
    """gains_many of one block, and of three, equals each episode's gains (mean, SE, values)."""
    st = _states(3)
    sim0, _, _ = st[0]
    pol = Coordinator(sim0, dict(GUIDE_RULES), None, rng=np.random.default_rng(0))
    kw = dict(decisions=("lt", "ft"), popularity="estimated", positions=positions)
    pl = RolloutPlanner(sim0, pol, 3, 2, **kw)
    ref = []
    for i, (sim, obs, base) in enumerate(st):
        pl.episode = 10 + i
        ref.append((pl.gains(sim, obs, base), pl.last_values.copy()))
    for blocks in ([0], [0, 1, 2], [2, 0]):
        got = pl.gains_many([st[i][0] for i in blocks], [st[i][1] for i in blocks],
                            [st[i][2] for i in blocks], [10 + i for i in blocks])  # fmt: skip
        for i, g, v in zip(blocks, got, pl.block_values, strict=True):
            for d in g.mean:
                np.testing.assert_array_equal(g.mean[d], ref[i][0].mean[d], err_msg=f"{i} {d}")
                np.testing.assert_array_equal(g.se[d], ref[i][0].se[d], err_msg=f"{i} {d}")
            np.testing.assert_array_equal(v, ref[i][1])


@pytest.mark.parametrize("bad", [0, -1, 1.5, "x"])
def test_bad_batch_episodes_is_one_line(bad) -> None:
    with pytest.raises(ValueError, match=rf"^batch_episodes={bad!r}: must be an integer >= 1$"):
        X.ExpertConfig(batch_episodes=bad).validate()
