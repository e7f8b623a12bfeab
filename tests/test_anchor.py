"""Anchored acting (``learner.explore.anchor``): residual acting over the guide rule."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rldc.algos.coordinator import GUIDE_RULES, Coordinator, anchored_choice
from rldc.learners.deep import DQNConfig
from rldc.learners.tabular import TabularConfig
from rldc.model.decisions import DECISIONS
from rldc.model.scenario import Scenario
from rldc.run.experiment import make_learner_factory, run_episode
from rldc.sim.simulator import Simulator

NEG = -math.inf


def test_anchored_choice_by_hand() -> None:
    q = np.array([[1.0, 1.125, NEG], [0.25, 1.0, 0.5], [0.5, 0.375, 0.125]])
    rule = np.array([0, 2, 0])
    # row 0: the best beats the rule by 0.125; row 1: by 0.5; row 2: the rule is the best
    np.testing.assert_array_equal(anchored_choice(q, rule, 0.25), [0, 1, 0])
    np.testing.assert_array_equal(anchored_choice(q, rule, 0.0625), [1, 1, 0])
    np.testing.assert_array_equal(anchored_choice(q, rule, 0.5), [0, 2, 0])  # not > margin
    np.testing.assert_array_equal(anchored_choice(q, rule, 0.499), [0, 1, 0])
    np.testing.assert_array_equal(anchored_choice(q, rule, 0.0), [1, 1, 0])
    # shapes (B, n, A) keep their leading axes
    q3 = np.broadcast_to(q, (2, 3, 3))
    assert anchored_choice(q3, np.broadcast_to(rule, (2, 3)), 0.1).shape == (2, 3)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, "x", True])
def test_anchor_setting_is_range_checked(bad) -> None:
    with pytest.raises(ValueError, match=r"^explore\.anchor="):
        DQNConfig(explore={"anchor": bad})
    with pytest.raises(ValueError, match=r"^explore\.anchor="):
        TabularConfig(explore={"anchor": bad})


def _records(sim: Simulator, coord: Coordinator, seed: int) -> list[dict]:
    recs: list[dict] = []
    run_episode(sim, coord, seed=seed, epsilon=0.0, learn=False, on_record=recs.append)
    return recs


@pytest.mark.parametrize("kind", ["dqn", "tabular"])
def test_a_huge_margin_acts_exactly_as_the_heuristic(kind: str) -> None:
    """With a margin no Q gap can pass, every learned decision takes the guide rule's action:
    the episode is the greedy heuristic's, slot for slot (same rules generator)."""
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=8)
    sim = Simulator(sc, batch_size=2, seed=0)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(3))
    ref = _records(sim, greedy, seed=9)
    settings = {"kind": kind, "hidden": [8]} if kind == "dqn" else {"kind": kind}
    fac = make_learner_factory({"learner": settings, "seed": 0}, np.random.default_rng(1), "cpu")
    learned = {d: "learn" for d in DECISIONS}
    coord = Coordinator(sim, learned, fac, rng=np.random.default_rng(3), state_fn=fac.state_fn,
                        anchor=1e12)  # fmt: skip
    got = _records(sim, coord, seed=9)
    for a, b in zip(ref, got, strict=True):
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    # and a margin of 0 with an untrained network is not the heuristic
    loose = Coordinator(sim, learned, fac, rng=np.random.default_rng(3), state_fn=fac.state_fn,
                        anchor=0.0)  # fmt: skip
    other = _records(sim, loose, seed=9)
    assert any(not np.array_equal(a["eps"], b["eps"]) or not np.array_equal(
        a["follower_cell"], b["follower_cell"]) for a, b in zip(ref, other))  # fmt: skip


def test_anchored_decisions_follow_the_q_gap() -> None:
    """Learners whose Q prefers the last valid action by 1 override every rule at margin 0.5 and
    none at margin 2 (then the actions are the heuristic's, drawn from the same generator)."""
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=4)
    sim = Simulator(sc, batch_size=2, seed=0)
    fac = make_learner_factory({"learner": {"kind": "dqn", "hidden": [8]}, "seed": 0},
                               np.random.default_rng(1), "cpu")  # fmt: skip

    class Fixed:
        """Q = 1 at the last valid action, 0 at the other valid ones."""

        def q_values(self, state, mask):
            q = np.where(mask, 0.0, -np.inf)
            np.put_along_axis(q, _last(mask)[..., None], 1.0, axis=-1)
            return q

    def _last(mask):
        return mask.shape[-1] - 1 - np.argmax(mask[..., ::-1], axis=-1)

    obs = sim.reset(seed=2)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(7))
    ref, _ = greedy.act(obs, 0.0)
    for margin, expect_rule in ((0.5, False), (2.0, True)):
        coord = Coordinator(
            sim, {d: "learn" for d in DECISIONS}, fac, rng=np.random.default_rng(7),
            state_fn=fac.state_fn, anchor=margin,
        )  # fmt: skip
        coord.learners = {d: Fixed() for d in coord.learners}
        actions, _ = coord.act(obs, 0.0)
        for d in ("er", "lt", "ap", "td"):
            want = ref[d] if expect_rule else _last(obs[f"mask_{d}"])
            np.testing.assert_array_equal(actions[d], want, err_msg=f"{d} at margin {margin}")


def test_each_decision_can_have_its_own_margin() -> None:
    """A mapping of margins: the same Q gap (1 at the last valid action) overrides the rule
    where the decision's margin is 0.5 and not where it is 2 (or where the mapping leaves the
    decision out: 0, plain argmax); bad mappings are refused in one line."""
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=4)
    sim = Simulator(sc, batch_size=2, seed=0)
    fac = make_learner_factory({"learner": {"kind": "dqn", "hidden": [8]}, "seed": 0},
                               np.random.default_rng(1), "cpu")  # fmt: skip

    class Fixed:
        def q_values(self, state, mask):
            q = np.where(mask, 0.0, -np.inf)
            np.put_along_axis(q, _last(mask)[..., None], 1.0, axis=-1)
            return q

        def act(self, state, mask, epsilon=0.0):
            return _last(mask)

    def _last(mask):
        return mask.shape[-1] - 1 - np.argmax(mask[..., ::-1], axis=-1)

    obs = sim.reset(seed=2)
    ref, _ = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(7)).act(obs, 0.0)
    learned = {d: "learn" for d in DECISIONS}
    coord = Coordinator(sim, learned, fac, rng=np.random.default_rng(7), state_fn=fac.state_fn,
                        anchor={"er": 2.0, "lt": 0.5, "ap": 2.0})  # fmt: skip
    assert coord.anchors == {"er": 2.0, "lt": 0.5, "ap": 2.0, "dc": 0.0, "ft": 0.0, "td": 0.0}
    assert coord.anchor == 2.0
    coord.learners = {d: Fixed() for d in coord.learners}
    actions, _ = coord.act(obs, 0.0)
    for d in ("er", "ap"):
        np.testing.assert_array_equal(actions[d], ref[d], err_msg=d)
    for d in ("lt", "td"):
        np.testing.assert_array_equal(actions[d], _last(obs[f"mask_{d}"]), err_msg=d)
    for bad, msg in (
        ({"lt": -1.0}, r"^learner\.explore\.anchor\.lt=-1\.0: must be"),
        ({"zz": 1.0}, r"^learner\.explore\.anchor: \['zz'\] are not learned"),
    ):
        with pytest.raises(ValueError, match=msg):
            Coordinator(sim, learned, fac, rng=np.random.default_rng(7), anchor=bad)


def test_a_margin_for_a_decision_the_scenario_fixes_is_unused() -> None:
    """With no swarm and absent leaders the scenario fixes LT and DC to rules: a mapping that
    names them (the expert's heads of every learned decision) is accepted and unused, as a
    scalar is; a decision the caller does not learn is still refused."""
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=4, no_swarm=True)
    sim = Simulator(sc, batch_size=1, seed=0)
    fac = make_learner_factory({"learner": {"kind": "dqn", "hidden": [8]}, "seed": 0},
                               np.random.default_rng(1), "cpu")  # fmt: skip
    learned = {d: "learn" for d in DECISIONS}
    coord = Coordinator(sim, learned, fac, rng=np.random.default_rng(7), state_fn=fac.state_fn,
                        anchor={"lt": 1.0, "dc": 2.0, "ft": 0.5})  # fmt: skip
    assert "lt" not in coord.learners and coord.anchors == {"ft": 0.5}
    with pytest.raises(ValueError, match=r"^learner\.explore\.anchor: \['lt'\] are not learned"):
        Coordinator(sim, {**learned, "lt": "greedy"}, fac, rng=np.random.default_rng(7),
                    state_fn=fac.state_fn, anchor={"lt": 1.0})  # fmt: skip
