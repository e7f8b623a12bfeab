"""Advantage heads (rldc.learners.distilled.AdvantageHead) and what they read: the fit learns
the valid gains and ignores masked ones, a floor, per-target weights, ensembles acting on their
members' mean (and reloaded whole); the rule block is greedy's action and the crowd at its
target; followers' rows are taken with their leaders' planned moves; an unreachable margin is
greedy."""

from __future__ import annotations

import numpy as np
import pytest

from rldc.algos.advantage import rule_block
from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.labels import ShardJob, collect_shard
from rldc.algos.rules import RULES
from rldc.envs.features import FeatureEncoder
from rldc.learners import expert as X
from rldc.learners.distilled import AdvantageHead
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.sim.plan import leader_next_cell, planned_cells, with_plan
from rldc.sim.simulator import Simulator
from rldc.sim.tables import STEPS

SC = Scenario(M=2, N=4, K=60, W=900.0, T=4)


def test_fit_learns_the_valid_gains_and_ignores_masked_ones() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 5)).astype(np.float32)
    g = (x[:, :3] * np.array([100.0, -50.0, 20.0])).astype(np.float32)
    m = rng.random((2000, 3)) < 0.7
    heads = []
    for garbage in (0.0, 1e6):
        h = AdvantageHead(5, 3, hidden=32, seed=1)
        tr, ho = h.fit(x, np.where(m, g, garbage).astype(np.float32), m, epochs=20, seed=2)
        heads.append(h)
    pred = [h.q_values(x, np.ones_like(m)) for h in heads]
    err = ((pred[0] - g) ** 2)[m].mean()
    assert err < 0.05 * (g**2)[m].mean(), err  # it learns
    assert np.isfinite(tr) and np.isfinite(ho)
    np.testing.assert_allclose(pred[1], pred[0], rtol=1e-5, atol=1e-3)  # masked targets: no say


def test_rule_block_is_greedys_action_and_the_crowd_at_its_target() -> None:
    sc = Scenario(M=2, N=8, K=200, W=900.0, T=4)
    sim = Simulator(sc, batch_size=3, seed=0)
    obs = sim.reset(seed=5)
    lt = RULES["lt"]["greedy"](sim, obs, np.random.default_rng(0))
    pobs = with_plan(obs, leader_next_cell(obs, np.zeros_like(lt), lt, sc.G))
    r = rule_block(sim, pobs, "ft")
    a = RULES["ft"][GUIDE_RULES["ft"]](sim, pobs, np.random.default_rng(0))
    assert r.shape == (3, 8, sc.action_counts["ft"] + 1)
    np.testing.assert_array_equal(r[..., :-1].argmax(-1), a)
    assert (r[..., :-1].sum(-1) == 1).all()
    _, cell = planned_cells(pobs, sim.L)
    for b in range(3):
        tgt = [tuple(cell[b, i] + STEPS[a[b, i]]) for i in range(8)]
        crowd = [sum(t == u for u in tgt) - 1 for t in tgt]
        np.testing.assert_array_equal(r[b, :, -1], crowd)
    assert (rule_block(sim, obs, "dc")[..., -1] == 0).all()


def test_fit_with_a_floor_fits_the_raised_gains() -> None:
    """floor: gains below it are fitted as the floor (a bad action's size does not matter)."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 4)).astype(np.float32)
    g = np.stack([50.0 * x[:, 0], np.full(2000, -1000.0)], axis=1).astype(np.float32)
    m = np.ones_like(g, dtype=bool)
    h = AdvantageHead(4, 2, hidden=32, seed=1)
    h.fit(x, g, m, epochs=20, seed=2, floor=-10.0)
    pred = h.q_values(x, m)
    assert abs(pred[:, 1].mean() + 10.0) < 3.0, pred[:, 1].mean()
    err = ((pred[:, 0] - np.maximum(g[:, 0], -10.0)) ** 2).mean()
    assert err < 0.05 * (np.maximum(g[:, 0], -10.0) ** 2).mean(), err


def test_an_ensemble_head_acts_on_its_members_mean_and_reloads_whole(tmp_path) -> None:
    """members=K: K networks from their own seeds, each fitted on the same rows; the head's
    gains are the mean of the members' outputs (recomputed here member by member), member 0 is
    exactly the one-network head of the same seeds, and load_heads rebuilds all K. Catches
    members sharing seeds or weights, a fit that trains only the first, a prediction that reads
    one member, and a file that keeps one."""
    import torch

    from rldc.learners.distilled import load_heads

    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 4)).astype(np.float32)
    g = np.stack([40.0 * x[:, 0] * x[:, 1], 10.0 * x[:, 2]], axis=1).astype(np.float32)
    m = rng.random((600, 2)) < 0.8
    one = AdvantageHead(4, 2, hidden=16, seed=5)
    one.fit(x, g, m, epochs=3, seed=9)
    ens = AdvantageHead(4, 2, hidden=16, seed=5, members=3)
    untrained = [[p.clone() for p in net.parameters()] for net in ens.nets]
    assert not torch.equal(untrained[0][0], untrained[1][0])  # their own initial weights
    ens.fit(x, g, m, epochs=3, seed=9)
    assert ens.members == 3 and ens.size() == 3 * one.size()
    for a, b in zip(one.net.parameters(), ens.nets[0].parameters()):
        assert torch.equal(a, b)  # member 0: the one-network head
    for net, before in zip(ens.nets, untrained):
        assert any(not torch.equal(p, q) for p, q in zip(net.parameters(), before))  # all fitted
    w = [np.concatenate([p.detach().numpy().ravel() for p in n.parameters()]) for n in ens.nets]
    assert not np.allclose(w[1], w[2]) and not np.allclose(w[0], w[1])  # their own seeds
    with torch.no_grad():
        outs = [net(torch.from_numpy(x)).numpy() for net in ens.nets]
    want = np.mean(outs, axis=0) * ens.scale
    np.testing.assert_allclose(ens.q_values(x, np.ones_like(m)), want, rtol=1e-5, atol=1e-4)
    assert not np.allclose(want, outs[0] * ens.scale, atol=1e-3)  # the mean is not member 0
    ens.pessimism = 1.5  # acting on mean - 1.5 sd of the members (population sd)
    low = (np.mean(outs, axis=0) - 1.5 * np.std(outs, axis=0)) * ens.scale
    np.testing.assert_allclose(ens.q_values(x, np.ones_like(m)), low, rtol=1e-4, atol=1e-3)
    assert (low < want - 1e-3).mean() > 0.9
    ens.pessimism = 0.0
    torch.save({"lt": {**ens.state_dict(), "rule": False}}, tmp_path / "heads.pt")
    back = load_heads(tmp_path / "heads.pt")["lt"]
    assert back.members == 3
    np.testing.assert_array_equal(back.q_values(x, m), ens.q_values(x, m))
    assert "members" not in one.state_dict()  # a one-network file is as before
    with pytest.raises(ValueError, match="members=0"):
        AdvantageHead(4, 2, members=0)


def test_fit_weights_each_target_and_reports_the_unweighted_error() -> None:
    """weight: one input, targets +10 (weight 1) and -30 (weight 1/9) in equal numbers: the
    weighted least-squares answer is (10 - 30/9) / (1 + 1/9) = 6; unweighted it is -10. The MSE
    returned is the plain one of that prediction (hand-computed). Bad weights are refused."""
    x = np.ones((4000, 1), dtype=np.float32)
    g = np.where(np.arange(4000)[:, None] % 2 == 0, 10.0, -30.0).astype(np.float32)
    m = np.ones_like(g, dtype=bool)
    w = np.where(g > 0, 1.0, 1.0 / 9.0).astype(np.float32)
    preds, trs = [], []
    for weight in (w, None):
        h = AdvantageHead(1, 1, hidden=8, seed=3)
        trs.append(h.fit(x, g, m, epochs=40, seed=4, held_out=0.0, weight=weight)[0])
        preds.append(float(h.q_values(x[:1], m[:1])[0, 0]))
    assert preds[0] == pytest.approx(6.0, abs=1.0) and preds[1] == pytest.approx(-10.0, abs=1.0)
    for p, tr in zip(preds, trs):  # plain MSE of the prediction: about 656 and 400
        assert tr == pytest.approx(((p - g) ** 2).mean(), rel=0.01)
    with pytest.raises(ValueError, match="weight"):
        h.fit(x, g, m, epochs=1, seed=4, weight=-w)


def test_followers_rows_are_taken_with_their_leaders_planned_moves() -> None:
    job = ShardJob(SC, 4, [0], [seeds.train_seed(4, 0)], [seeds.collect_rules_rng(4, 0)],
                   ["lt", "dc", "ft"], 1, 1, 2, "known", "exact")  # fmt: skip
    t = int(np.sort(np.random.default_rng([4, 0, 5107]).choice(SC.T, 1, False))[0])
    data = collect_shard(job)["rows"]
    sim = Simulator(SC, batch_size=1, seed=0)
    obs = sim.reset(seed=seeds.train_seed(4, 0))
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=seeds.collect_rules_rng(4, 0))
    for step in range(t + 1):  # greedy replayed by hand up to the labelled slot
        base, _ = greedy.act(obs, 0.0)
        if step < t:
            sim.step(base)
            obs = sim.observe()
    enc = FeatureEncoder(sim)
    pobs = with_plan(obs, leader_next_cell(obs, base["er"], base["lt"], SC.G))
    np.testing.assert_array_equal(data["ft"]["x"][0], enc(pobs, "follower")["ft"][0])
    np.testing.assert_array_equal(data["dc"]["x"][0], enc(pobs, "follower")["dc"][0])
    np.testing.assert_array_equal(data["lt"]["x"][0], enc(obs, "leader")["lt"][0])
    assert not np.array_equal(data["ft"]["x"][0], enc(obs, "follower")["ft"][0])  # no plan


def test_policy_at_an_unreachable_margin_is_greedy() -> None:
    from rldc.run.evaluation import evaluate

    rng = np.random.default_rng(0)
    enc = FeatureEncoder(Simulator(SC))
    heads = {}
    for d in ("lt", "dc", "ft"):
        n_a = SC.action_counts[d]
        heads[d] = AdvantageHead(enc.dims[d] + n_a + 1, n_a, hidden=8, seed=int(rng.integers(99)))
        heads[d].scale = 100.0
    sim = Simulator(SC, batch_size=1, seed=0)
    src = X.learned_sources({"name": "rldc"}, ["lt", "dc", "ft"])

    def score(h: dict, margin: float) -> list[float]:
        r = np.random.default_rng(3)
        return evaluate(sim, X.make_policy(sim, h, src, margin, r), 2, {"rules": r})

    assert score(heads, 1e12) == score({}, 0.0)
    assert score(heads, 0.0) != score({}, 0.0)  # untrained heads: not greedy
