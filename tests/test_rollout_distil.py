"""scripts/rollout_distil.py: the collected gains line up with the masks and greedy's actions,
the regression ignores masked actions, and the anchored policy at an unreachable margin is
exactly greedy (same evaluation streams)."""

from __future__ import annotations

import numpy as np
import pytest

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.rollout import DECIDED
from rldc.algos.rules import RULES
from rldc.envs.features import FeatureEncoder
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.sim.plan import leader_next_cell, planned_cells, with_plan
from rldc.sim.simulator import Simulator
from rldc.sim.tables import STEPS

from .conftest import load_script

SC = Scenario(M=2, N=4, K=60, W=900.0, T=4)


def _script():
    return load_script("rollout_distil")


def test_collected_gains_are_zero_at_greedy_and_masked_where_invalid() -> None:
    mod = _script()
    data = mod.collect(SC, seed=0, episodes=2, horizon=2, mc=2, log=False)
    assert set(data) == set(DECIDED)
    for d, c in data.items():
        slots, agents = 2 * SC.T, (SC.M if d == "lt" else SC.N)
        assert c["x"].shape[:2] == c["g"].shape[:2] == c["m"].shape[:2] == (slots, agents), d
        assert c["a"].shape == (slots, agents)
        at_base = np.take_along_axis(c["g"], c["a"][..., None], axis=-1)
        assert (at_base == 0).all(), d
        assert np.take_along_axis(c["m"], c["a"][..., None], axis=-1).all(), d  # greedy is valid
        assert (c["g"][~c["m"]] == 0).all() and np.isfinite(c["g"]).all(), d
    assert any((c["g"] != 0).any() for c in data.values())  # some change matters


def test_fit_learns_the_valid_gains_and_ignores_masked_ones() -> None:
    mod = _script()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 5)).astype(np.float32)
    g = (x[:, :3] * np.array([100.0, -50.0, 20.0])).astype(np.float32)
    m = rng.random((2000, 3)) < 0.7
    heads = []
    for garbage in (0.0, 1e6):
        h = mod.AdvantageHead(5, 3, hidden=32, seed=1)
        tr, ho = h.fit(x, np.where(m, g, garbage).astype(np.float32), m, epochs=20, seed=2)
        heads.append(h)
    pred = [h.q_values(x, np.ones_like(m)) for h in heads]
    err = ((pred[0] - g) ** 2)[m].mean()
    assert err < 0.05 * (g**2)[m].mean(), err  # it learns
    assert np.isfinite(tr) and np.isfinite(ho)
    np.testing.assert_allclose(pred[1], pred[0], rtol=1e-5, atol=1e-3)  # masked targets: no say


def test_policy_at_an_unreachable_margin_is_greedy() -> None:
    mod = _script()
    rng = np.random.default_rng(0)
    heads = {}
    enc = FeatureEncoder(Simulator(SC))
    for d in DECIDED:
        n_a = SC.action_counts[d]
        n_in = enc.dims[d] + n_a + 1  # features, then the rule block
        heads[d] = mod.AdvantageHead(n_in, n_a, hidden=8, seed=int(rng.integers(99)))
    sim = Simulator(SC)
    a = mod.scores(SC, mod.policy(sim, heads, 1e12, seed=3), 0, 2)
    b = mod.scores(SC, mod.greedy(sim, seed=3), 0, 2)
    assert a == b
    c = mod.scores(SC, mod.policy(sim, heads, 0.0, seed=3), 0, 2)  # untrained heads: not greedy
    assert c != b


def test_rule_block_is_greedys_action_and_the_crowd_at_its_target() -> None:
    mod = _script()

    sc = Scenario(M=2, N=8, K=200, W=900.0, T=4)
    sim = Simulator(sc, batch_size=3, seed=0)
    obs = sim.reset(seed=5)
    lt = RULES["lt"]["greedy"](sim, obs, np.random.default_rng(0))
    pobs = with_plan(obs, leader_next_cell(obs, np.zeros_like(lt), lt, sc.G))
    r = mod.rule_block(sim, pobs, "ft")
    a = RULES["ft"][GUIDE_RULES["ft"]](sim, pobs, np.random.default_rng(0))
    assert r.shape == (3, 8, sc.action_counts["ft"] + 1)
    np.testing.assert_array_equal(r[..., :-1].argmax(-1), a)
    assert (r[..., :-1].sum(-1) == 1).all()
    _, cell = planned_cells(pobs, sim.L)
    for b in range(3):
        tgt = [tuple(cell[b, i] + STEPS[a[b, i]]) for i in range(8)]
        crowd = [sum(t == u for u in tgt) - 1 for t in tgt]
        np.testing.assert_array_equal(r[b, :, -1], crowd)
    assert (mod.rule_block(sim, obs, "dc")[..., -1] == 0).all()


def test_followers_features_are_taken_with_their_leaders_planned_moves() -> None:

    mod = _script()
    data = mod.collect(SC, seed=4, episodes=1, horizon=1, mc=2, log=False)
    sim = Simulator(SC, batch_size=1, seed=0)
    obs = sim.reset(seed=seeds.train_seed(4, 0))
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=seeds.rules_rng(4))
    base, _ = greedy.act(obs, 0.0)
    enc = FeatureEncoder(sim)
    pobs = with_plan(obs, leader_next_cell(obs, base["er"], base["lt"], SC.G))
    np.testing.assert_array_equal(data["ft"]["x"][0], enc(pobs, "follower")["ft"][0])
    np.testing.assert_array_equal(data["dc"]["x"][0], enc(pobs, "follower")["dc"][0])
    np.testing.assert_array_equal(data["lt"]["x"][0], enc(obs, "leader")["lt"][0])
    np.testing.assert_array_equal(data["lt"]["a"][0], base["lt"][0])
    assert not np.array_equal(data["ft"]["x"][0], enc(obs, "follower")["ft"][0])  # no plan


def test_collect_with_a_plan_labels_only_the_planned_decision() -> None:
    mod = _script()
    data = mod.collect(SC, seed=0, episodes=2, horizon=2, mc=2, log=False, plan=("lt",))
    assert set(data) == {"lt"}
    c = data["lt"]
    assert c["g"].shape == (2 * SC.T, SC.M, SC.action_counts["lt"])
    assert (np.take_along_axis(c["g"], c["a"][..., None], axis=-1) == 0).all()
    assert (c["g"] != 0).any()


def test_collect_with_label_slots_labels_k_slots_of_greedys_episodes() -> None:
    """label_slots=k: k rows per episode, at the states greedy reaches (the labelled slots'
    features equal those of a greedy episode replayed by hand at the same slots), gains 0 at
    greedy's action. Catches labelling every slot, or playing the planner's changes."""
    mod = _script()
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=6)
    data = mod.collect(sc, seed=0, episodes=3, horizon=2, mc=2, log=False, plan=("lt", "ft"),
                       label_slots=2)  # fmt: skip
    for d, c in data.items():
        assert c["g"].shape[0] == 3 * 2, d
        assert (np.take_along_axis(c["g"], c["a"][..., None], axis=-1) == 0).all(), d
    sim = Simulator(sc, batch_size=1, seed=0)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(0))
    enc = FeatureEncoder(sim)
    rows = []
    for e in range(3):
        obs = sim.reset(seed=seeds.train_seed(0, e))
        greedy.reset()
        greedy.rng = seeds.collect_rules_rng(0, e)  # one tie-break stream per episode
        picks = sorted(np.random.default_rng([0, e, 5107]).choice(sc.T, 2, False))
        for t in range(max(picks) + 1):
            base, _ = greedy.act(obs, 0.0)
            if t in picks:
                rows.append(enc(obs, "leader")["lt"][0])
            sim.step(base)
            obs = sim.observe()
    np.testing.assert_array_equal(data["lt"]["x"], np.stack(rows))


def test_collect_with_workers_gives_the_same_data_as_one_process() -> None:
    """workers=2 splits the episodes between two processes; the data (every column, in episode
    order) equal one process's. Catches a stream shared across episodes (tie-breaks) or blocks
    joined out of order."""
    mod = _script()
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=6)
    kw = dict(seed=3, episodes=5, horizon=2, mc=2, log=False, plan=("lt", "ft"), label_slots=3)
    one = mod.collect(sc, workers=1, **kw)
    two = mod.collect(sc, workers=2, **kw)
    three = mod.collect(sc, workers=7, **kw)  # more workers than episodes: 5 blocks
    for d in ("lt", "ft"):
        for k in mod.COLS:
            np.testing.assert_array_equal(one[d][k], two[d][k], err_msg=f"{d} {k}")
            np.testing.assert_array_equal(one[d][k], three[d][k], err_msg=f"{d} {k}")
    with pytest.raises(ValueError, match="workers=0"):
        mod.collect(sc, workers=0, **kw)


def test_fit_with_a_floor_fits_the_raised_gains() -> None:
    """floor: gains below it are fitted as the floor (a bad action's size does not matter)."""
    mod = _script()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 4)).astype(np.float32)
    g = np.stack([50.0 * x[:, 0], np.full(2000, -1000.0)], axis=1).astype(np.float32)
    m = np.ones_like(g, dtype=bool)
    h = mod.AdvantageHead(4, 2, hidden=32, seed=1)
    h.fit(x, g, m, epochs=20, seed=2, floor=-10.0)
    pred = h.q_values(x, m)
    assert abs(pred[:, 1].mean() + 10.0) < 3.0, pred[:, 1].mean()
    err = ((pred[:, 0] - np.maximum(g[:, 0], -10.0)) ** 2).mean()
    assert err < 0.05 * (np.maximum(g[:, 0], -10.0) ** 2).mean(), err


def test_an_ensemble_head_acts_on_its_members_mean_and_reloads_whole(tmp_path) -> None:
    """--members K: K networks from their own seeds, each fitted on the same rows; the head's
    gains are the mean of the members' outputs (recomputed here member by member), member 0 is
    exactly the one-network head of the same seeds, and load_heads rebuilds all K. Catches
    members sharing seeds or weights, a fit that trains only the first, a prediction that reads
    one member, and a file that keeps one."""
    import torch

    from rldc.learners.distilled import load_heads

    mod = _script()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(600, 4)).astype(np.float32)
    g = np.stack([40.0 * x[:, 0] * x[:, 1], 10.0 * x[:, 2]], axis=1).astype(np.float32)
    m = rng.random((600, 2)) < 0.8
    one = mod.AdvantageHead(4, 2, hidden=16, seed=5)
    one.fit(x, g, m, epochs=3, seed=9)
    ens = mod.AdvantageHead(4, 2, hidden=16, seed=5, members=3)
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
        mod.AdvantageHead(4, 2, members=0)


def test_members_fitted_in_processes_join_to_the_head_one_process_fits() -> None:
    """fit_head(workers=2): the members fitted apart and joined are bit-identical to the
    sequentially fitted ensemble, with the same reported MSEs. Catches a member given another
    seed or shuffle in the parallel path, a join that drops or reorders members, and a scale
    not carried over."""
    import torch

    from rldc.learners.distilled import AdvantageHead

    mod = _script()
    rng = np.random.default_rng(1)
    x = rng.normal(size=(400, 3)).astype(np.float32)
    g = (30.0 * x[:, :2] * x[:, 2:]).astype(np.float32)
    m = rng.random((400, 2)) < 0.9
    seq, e1 = mod.fit_head(x, g, m, 8, seed=4, fit_seed=6, epochs=2, rule=True, members=3)
    par, e2 = mod.fit_head(x, g, m, 8, seed=4, fit_seed=6, epochs=2, rule=True, members=3,
                           workers=2)  # fmt: skip
    assert par.members == 3 and (par.scale, par.rule) == (seq.scale, seq.rule)
    for a, b in zip(seq.nets, par.nets):
        for p, q in zip(a.parameters(), b.parameters()):
            assert torch.equal(p, q)
    assert e1 == pytest.approx(e2, rel=1e-6)
    other = AdvantageHead(3, 2, 8)
    other.scale = 2.0
    with pytest.raises(ValueError, match="join"):
        AdvantageHead.join([par, other])


def test_fit_weights_each_target_and_reports_the_unweighted_error() -> None:
    """weight: one input, targets +10 (weight 1) and -30 (weight 1/9) in equal numbers: the
    weighted least-squares answer is (10 - 30/9) / (1 + 1/9) = 6; unweighted it is -10. The MSE
    returned is the plain one of that prediction (hand-computed). Bad weights are refused."""
    mod = _script()
    x = np.ones((4000, 1), dtype=np.float32)
    g = np.where(np.arange(4000)[:, None] % 2 == 0, 10.0, -30.0).astype(np.float32)
    m = np.ones_like(g, dtype=bool)
    w = np.where(g > 0, 1.0, 1.0 / 9.0).astype(np.float32)
    preds, trs = [], []
    for weight in (w, None):
        h = mod.AdvantageHead(1, 1, hidden=8, seed=3)
        trs.append(h.fit(x, g, m, epochs=40, seed=4, held_out=0.0, weight=weight)[0])
        preds.append(float(h.q_values(x[:1], m[:1])[0, 0]))
    assert preds[0] == pytest.approx(6.0, abs=1.0) and preds[1] == pytest.approx(-10.0, abs=1.0)
    for p, tr in zip(preds, trs):  # plain MSE of the prediction: about 656 and 400
        assert tr == pytest.approx(((p - g) ** 2).mean(), rel=0.01)
    with pytest.raises(ValueError, match="weight"):
        h.fit(x, g, m, epochs=1, seed=4, weight=-w)


def test_evaluate_reloads_the_saved_heads(tmp_path, monkeypatch) -> None:
    """--evaluate: the heads saved by a run, reloaded, act as the fitted ones did (same scores at
    the run's own margins) and at an unreachable margin are exactly greedy (ratio 1 in every
    episode). Catches a reload with the wrong widths or without the fitted weights."""
    import json
    import sys

    mod = _script()
    out = tmp_path / "run"
    argv = ["rollout_distil.py", "--seed", "1", "--episodes", "2", "--mc", "2", "--horizon", "2",
            "--plan", "lt", "--epochs", "1", "--eval-episodes", "2", "--margins", "0",
            "--out", str(out), "M=2", "N=4", "K=60", "W=900.0", "T=4"]  # fmt: skip
    monkeypatch.setattr(sys, "argv", argv)
    mod.main()
    res = json.loads((out / "result.json").read_text())
    monkeypatch.setattr(sys, "argv", argv + ["--evaluate", "0", "2", "--margins", "0", "1e12"])
    mod.main()
    ev = json.loads((out / "eval_0_2.json").read_text())
    assert np.mean(ev["0.0"]["scores"]) == pytest.approx(res["test_by_margin"]["0.0"], rel=1e-12)
    assert ev["1000000000000.0"]["scores"] == ev["greedy_scores"] == res["greedy"]
    # --tag names the file (another scenario's evaluation keeps the run's own); a path refused
    k80 = ["K=80" if a == "K=60" else a for a in argv]
    monkeypatch.setattr(sys, "argv", k80 + ["--evaluate", "0", "2", "--margins", "0", "--tag",
                                            "other"])  # fmt: skip
    mod.main()
    other = json.loads((out / "eval_0_2_other.json").read_text())
    assert other["greedy_scores"] != ev["greedy_scores"]  # K=80: another scenario
    assert json.loads((out / "eval_0_2.json").read_text()) == ev
    monkeypatch.setattr(sys, "argv", argv + ["--evaluate", "0", "2", "--tag", "../x"])
    with pytest.raises(SystemExit, match="--tag='../x'"):
        mod.main()


def test_evaluate_with_joins_another_runs_heads(tmp_path, monkeypatch) -> None:
    """--with: an LT run's heads joined by an FT run's act together (both heads in the record,
    scores differ from each alone); a run with the same decision or other inputs is refused.
    Catches the extra heads being loaded but not acting (scores equal to the LT run alone)."""
    import json
    import sys

    mod = _script()
    base = ["rollout_distil.py", "M=2", "N=4", "K=60", "W=900.0", "T=4", "--episodes", "2",
            "--mc", "2", "--horizon", "2", "--epochs", "1", "--eval-episodes", "2"]  # fmt: skip
    runs = {}
    for name, d, extra in (("lt", "lt", []), ("ft", "ft", []), ("ft2", "ft", []),
                           ("ftn", "ft", ["--no-rule"])):  # fmt: skip
        runs[name] = tmp_path / name
        argv = base + ["--seed", "1", "--plan", d, "--margins", "0", "--out", str(runs[name]),
                       *extra]  # fmt: skip
        monkeypatch.setattr(sys, "argv", argv)
        mod.main()
    ev_args = ["--evaluate", "0", "2", "--margins", "0", "--out", str(runs["lt"])]
    monkeypatch.setattr(sys, "argv", base + ev_args)
    mod.main()
    monkeypatch.setattr(sys, "argv", base + ev_args + ["--with", str(runs["ft"])])
    mod.main()
    alone = json.loads((runs["lt"] / "eval_0_2.json").read_text())
    joined = json.loads((runs["lt"] / "eval_0_2+ft.json").read_text())
    assert joined["heads"] == {"lt": str(runs["lt"]), "ft": str(runs["ft"])}
    assert joined["greedy_scores"] == alone["greedy_scores"]
    assert joined["0.0"]["scores"] != alone["0.0"]["scores"]
    for bad, msg in (([str(runs["ft"]), str(runs["ft2"])], "heads of \\['ft'\\] twice"),
                     ([str(runs["ftn"])], "rule=False")):  # fmt: skip
        monkeypatch.setattr(sys, "argv", base + ev_args + ["--with", *bad])
        with pytest.raises(SystemExit, match=msg):
            mod.main()


def test_fit_episodes_fits_a_prefix_and_counts_the_slots_played(tmp_path, monkeypatch) -> None:
    """--fit-episodes N on a --label-slots k run's data: the first N episodes' k*N slots are
    fitted, env_slots is the slots greedy played up to each episode's last labelled slot
    (recomputed here from the picks' generator), and N = all episodes with the run's seed gives
    the run's own heads. Catches a prefix cut by rows instead of slots, an env-slot count of T
    per episode or one short, and bad N accepted."""
    import json
    import sys

    import torch

    mod = _script()
    env = ["M=2", "N=4", "K=60", "W=900.0", "T=6"]
    base = ["rollout_distil.py", *env, "--mc", "2", "--horizon", "2", "--epochs", "2",
            "--eval-episodes", "2", "--margins", "0", "--plan", "lt", "--seed", "4",
            "--label-slots", "2"]  # fmt: skip
    run = tmp_path / "run"
    monkeypatch.setattr(sys, "argv", base + ["--episodes", "4", "--out", str(run)])
    mod.main()

    def played(n: int) -> int:
        return sum(int(max(np.random.default_rng([4, e, 5107]).choice(6, 2, False))) + 1
                   for e in range(n))  # fmt: skip

    full = json.loads((run / "result.json").read_text())
    assert full["env_slots"] == played(4) and full["fit_slots"] == {"lt": 8}
    pre = {}
    for n in (2, 4):
        pre[n] = tmp_path / f"fit{n}"
        argv = base + ["--episodes", "0", "--pool", str(run), "--fit-episodes", str(n),
                       "--out", str(pre[n])]  # fmt: skip
        monkeypatch.setattr(sys, "argv", argv)
        mod.main()
        res = json.loads((pre[n] / "result.json").read_text())
        assert res["fit_slots"] == {"lt": 2 * n} and res["env_slots"] == played(n), n
        assert res["fit_episodes"] == n
    own = torch.load(run / "heads.pt")["lt"]
    same = torch.load(pre[4] / "heads.pt")["lt"]
    assert all(torch.equal(own[k], same[k]) for k in own if isinstance(own[k], torch.Tensor))
    for bad, msg in (
        (["--pool", str(run), "--fit-episodes", "5"], r"must be in \[2, 4\]"),
        (["--pool", str(run), "--fit-episodes", "1"], r"must be in \[2, 4\]"),
        (["--pool", str(run), str(run), "--fit-episodes", "2"], "one --pool run"),
    ):
        monkeypatch.setattr(sys, "argv", base + ["--episodes", "0", "--out",
                                                 str(tmp_path / "bad"), *bad])  # fmt: skip
        with pytest.raises(SystemExit, match=msg):
            mod.main()


@pytest.mark.parametrize(
    "opts, msg",
    [
        (["--members", "0"], "--members=0: must be >= 1"),
        (["--se-weight", "0"], "--se-weight=0.0: must be > 0"),
        (["--pessimism", "nan", "--evaluate", "0", "2"], "--pessimism=nan: must be finite"),
        (["--pessimism", "1"], "--pessimism need --evaluate"),
    ],
)
def test_bad_fit_and_acting_options_refused_with_the_option(opts, msg, monkeypatch) -> None:
    import sys

    mod = _script()
    monkeypatch.setattr(sys, "argv", ["rollout_distil.py", *opts, "M=2", "N=4", "K=60", "T=4"])
    with pytest.raises(SystemExit, match=msg):
        mod.main()
