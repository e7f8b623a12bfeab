"""Tests for deep RLDC: feature encoders (rldc.envs.features) and the DQN learner/factory
(rldc.learners.deep) through the Learner protocol, the Coordinator and the training system."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from rldc.algos.coordinator import Coordinator
from rldc.envs.features import FeatureEncoder
from rldc.learners.deep import DQNLearner
from rldc.model.decisions import DECISIONS, decisions_of
from rldc.model.scenario import Scenario
from rldc.run.experiment import make_learner_factory
from rldc.run.seeds import decision_seed
from rldc.sim.simulator import Simulator

CONF = Path(__file__).resolve().parent.parent / "conf"
SMALL = {
    "hidden": [32, 32],
    "warmup": 32,
    "batch_size": 32,
    "buffer_size": 2000,
    "replay_ratio": 4.0,
}


def make_dqn_factory(settings: dict, seed: int, device: str):
    """The DQN learner factory a run with these learner settings and ``seed`` builds."""
    c = {"learner": {"kind": "dqn", **settings}, "seed": seed}
    return make_learner_factory(c, np.random.default_rng(0), device)


def _rollout(sim: Simulator, coord: Coordinator, slots: int, epsilons=(0.0, 0.5, 1.0)):
    """Play ``slots`` slots with learning; yield (obs, actions) of each slot."""
    obs = sim.reset(seed=11)
    coord.reset()
    for t in range(slots):
        actions, states = coord.act(obs, epsilons[t % len(epsilons)])
        yield obs, actions
        record = sim.step(actions)
        nxt = sim.observe()
        coord.update(obs, states, actions, record, nxt, done=t == slots - 1)
        obs = nxt


# ------------------------------------------------------------------------------ features


@pytest.mark.parametrize("no_swarm", [False, True])
def test_masked_actions_never_chosen_over_a_rollout(no_swarm: bool) -> None:
    # every_uav: the leaders act without swarms too (followers_only has no leader learners)
    sc = Scenario(T=12, no_swarm=no_swarm, no_swarm_mode="every_uav")
    sim = Simulator(sc, batch_size=3, seed=4)
    fac = make_dqn_factory(SMALL, seed=0, device="cpu")
    coord = Coordinator(
        sim, {d: "learn" for d in DECISIONS}, fac, rng=np.random.default_rng(0),
        state_fn=fac.state_fn,
    )  # fmt: skip
    assert set(coord.learners) == ({"er", "ap", "lt", "ft"} if no_swarm else set(DECISIONS))
    restricted = 0
    for obs, actions in _rollout(sim, coord, 12):
        for d in coord.learners:
            mask = obs[f"mask_{d}"]
            a = actions[d]
            assert a.dtype == np.int64 and a.shape == mask.shape[:2]
            chosen = np.take_along_axis(mask, a[..., None], axis=2)[..., 0]
            assert chosen.all(), f"{d} chose a masked action"
            restricted += int((~mask).any(axis=2).sum())
    assert restricted > 0  # the masks did restrict something
    for d, learner in coord.learners.items():
        assert learner.size() > 0
        if d != "ap":  # AP learns on return slots only
            assert learner.head.n_updates > 0


def test_feature_sizes_do_not_depend_on_K_and_are_bounded() -> None:
    dims = []
    for K, layout in ((100, "uniform"), (2000, "uniform"), (2000, "hotspot")):
        sim = Simulator(Scenario(K=K, layout=layout), batch_size=2, seed=1)
        enc = FeatureEncoder(sim, view=2)
        obs = sim.observe()
        rng = np.random.default_rng(0)
        for _ in range(3):
            feats = enc(obs)
            for d, x in feats.items():
                n_agents = sim.M if d in ("er", "ap", "lt") else sim.N
                assert x.shape == (2, n_agents, enc.dims[d]) and x.dtype == np.float32
                assert np.isfinite(x).all()
                assert x.min() >= -1.0 and x.max() <= 10.0, (d, x.min(), x.max())
            acts = {d: np.argmax(rng.random(obs[f"mask_{d}"].shape) * obs[f"mask_{d}"], -1)
                    for d in DECISIONS}  # fmt: skip
            sim.step(acts)
            obs = sim.observe()
        dims.append(enc.dims)
        assert {d: sum(n for _, n in b) for d, b in enc.layout().items()} == enc.dims
    assert dims[0] == dims[1] == dims[2]


def test_feature_sizes_grow_only_with_M_for_dc() -> None:
    small = FeatureEncoder(Simulator(Scenario(), seed=0), view=2).dims
    big_sc = Scenario(M=10, N=90, K=1000, W=11200.0, l_over_q=4)
    big = FeatureEncoder(Simulator(big_sc, seed=0), view=2).dims
    for d in ("er", "ap", "lt", "ft", "td"):
        assert small[d] == big[d]
    assert big["dc"] - small["dc"] == 9 * (10 - 3)
    assert FeatureEncoder(Simulator(Scenario(), seed=0), view=1).dims["ft"] == small["ft"] - 16 * 4


def test_feature_values_match_the_simulator_state() -> None:
    sc = Scenario(K=800)
    sim = Simulator(sc, batch_size=2, seed=3)
    obs = sim.observe()
    enc = FeatureEncoder(sim, view=1)
    feats = enc(obs)
    lead, foll = feats["er"], feats["ft"]
    w2 = 9
    centre = 4  # (0, 0) offset in a 3x3 window
    e_grid = sc.K * sc.q**2 / sc.W**2 * sim.L**2
    L, G, Gc = sim.L, sc.G, sim.Gc
    dev = obs["cell_devices"].reshape(2, Gc, Gc)[:, : G * L, : G * L]
    dev = dev.reshape(2, G, L, G, L).sum(axis=(2, 4))
    fine = lead[..., : 4 * w2].reshape(2, sim.M, w2, 4)
    for b in range(2):
        for m in range(sim.M):
            x, y = obs["leader_cell"][b, m]
            assert fine[b, m, centre, 0] == pytest.approx(np.log1p(dev[b, x, y] / e_grid), rel=1e-5)
            assert fine[b, m, centre, 2] == 1.0  # its own grid is occupied (by itself)
            assert fine[b, m, centre, 3] == 1.0
            # the coarse centre block is the fine window: same mean over on-lattice cells
            coarse = lead[b, m, 4 * w2 : 4 * w2 + 36].reshape(9, 4)
            valid = fine[b, m, :, 3] == 1
            mean_dev = np.expm1(fine[b, m, valid, 0].astype(np.float64)).mean()
            assert np.expm1(coarse[centre, 0]) == pytest.approx(mean_dev, rel=1e-4)
            assert coarse[centre, 3] == pytest.approx(valid.mean())
    # energy, placement and swarm features
    at = enc.slices("er")
    E = lead[..., at["energy / E_max"]][..., 0]
    np.testing.assert_allclose(E, obs["energy"] / sc.E_max, rtol=1e-6)
    omega = lead[..., at["omega_L own"]]
    np.testing.assert_array_equal(omega, obs["omega_L"].astype(np.float32))
    others = lead[..., at["other leaders holding each type / (M-1)"]] * (sim.M - 1)
    np.testing.assert_allclose(others, obs["omega_L"].sum(1, keepdims=True) - obs["omega_L"])
    size = lead[..., at["swarm size / (l/q)^2"]][..., 0] * L * L
    np.testing.assert_allclose(size, np.stack([np.bincount(lo, minlength=sim.M)
                                               for lo in obs["leader_of"]]))  # fmt: skip
    t = lead[..., at["t / T"]]
    assert (t == 0).all()
    # followers: the own-region channel counts the swarm's cells inside the window
    ffine = foll[..., : 4 * w2].reshape(2, sim.N, w2, 4)
    off = obs["follower_off"]
    expected = (np.minimum(off + 1, L - 1) - np.maximum(off - 1, 0) + 1).prod(axis=-1)
    np.testing.assert_array_equal(ffine[..., 3].sum(axis=2), expected)
    assert (ffine[:, :, centre, 2] == 1).all()
    fat = enc.slices("ft")
    lead_omega = foll[..., fat["omega_L of its leader"]]
    np.testing.assert_array_equal(
        lead_omega, np.take_along_axis(obs["omega_L"], obs["leader_of"][..., None], 1)
    )
    # DC block: the current-leader one-hot and the DC mask
    dc = feats["dc"][..., enc.dims["ft"] :].reshape(2, sim.N, 9, sim.M)
    np.testing.assert_array_equal(dc[:, :, 0].argmax(-1), obs["leader_of"])
    np.testing.assert_array_equal(dc[:, :, 8], obs["mask_dc"].astype(np.float32))


# -------------------------------------------------------------------------------- learner


def test_learns_the_optimal_policy_of_a_one_step_problem() -> None:
    """Reward determined by (context, action) alone, episodes of one step, random masks: the
    greedy policy must be the best valid action for every context and mask; rewards in the
    thousands exercise the normalisation."""
    rng = np.random.default_rng(0)
    n_agents, n_actions, B = 4, 5, 8
    table = np.array([[1.0, 3.0, 2.0, 5.0, 4.0], [5.0, 1.0, 4.0, 2.0, 3.0]]) * 1000.0
    cfg = {"hidden": [32], "lr": 1e-2, "warmup": 64, "batch_size": 64, "buffer_size": 4000,
           "replay_ratio": 32.0, "target_tau": 0.1}  # fmt: skip
    lr = DQNLearner("toy", n_agents, n_actions, 3, cfg, seed=0)

    def draw(n):
        ctx = rng.integers(0, 2, size=(n, n_agents))
        state = np.zeros((n, n_agents, 3), dtype=np.float32)
        state[..., 0] = ctx == 0
        state[..., 1] = ctx == 1
        state[..., 2] = 1.0
        mask = rng.random((n, n_agents, n_actions)) < 0.6
        mask[..., 0] |= ~mask.any(axis=2)
        return ctx, state, mask

    for _ in range(400):
        ctx, state, mask = draw(B)
        a = lr.act(state, mask, epsilon=1.0)
        reward = table[ctx, a]
        lr.update(state, a, reward, state, mask, np.ones((B, n_agents), bool), done=True)
    assert lr.head.n_updates > 300
    ctx, state, mask = draw(200)
    greedy = lr.act(state, mask, epsilon=0.0)
    best = np.where(mask, table[ctx], -np.inf).argmax(axis=2)
    np.testing.assert_array_equal(greedy, best)
    # Q approximates reward / rms on valid actions
    q = lr.q_values(state, mask)
    assert np.isinf(q[~mask]).all()
    rms = math.sqrt(np.mean(table**2))  # uniform exploration over a balanced problem
    assert lr.reward_rms() == pytest.approx(rms, rel=0.1)
    err = np.abs(q[mask] * lr.reward_rms() - table[ctx][mask])
    assert err.mean() < 250.0


def test_reward_normalisation_statistics() -> None:
    lr = DQNLearner("x", 2, 3, 4, {"hidden": [8], "warmup": 0, "batch_size": 2}, seed=0)
    s = np.zeros((2, 2, 4), dtype=np.float32)
    m = np.ones((2, 2, 3), dtype=bool)
    a = np.zeros((2, 2), dtype=np.int64)
    r = np.array([[3.0, 100.0], [-4.0, 7.0]])
    active = np.array([[True, False], [True, False]])
    lr.update(s, a, r, s, m, active, done=False)
    assert lr.size() == 2
    assert lr.reward_rms() == pytest.approx(math.sqrt((9 + 16) / 2))
    assert lr.head.reward_scale == pytest.approx(1.0 / lr.reward_rms())
    none = DQNLearner("x", 2, 3, 4, {"hidden": [8], "reward_scale": 2.0, "reward_norm": "none"})
    none.update(s, a, r, s, m, active, done=False)
    assert none.reward_scale() == 2.0


def test_checkpoint_round_trip_gives_identical_q_values_and_actions() -> None:
    sim = Simulator(Scenario(T=10), batch_size=2, seed=5)
    d = decisions_of(sim)["ft"]
    fac = make_dqn_factory(SMALL, seed=0, device="cpu")
    coord = Coordinator(
        sim, {k: ("learn" if k == "ft" else "random") for k in DECISIONS}, fac,
        rng=np.random.default_rng(1), state_fn=fac.state_fn,
    )  # fmt: skip
    for _ in _rollout(sim, coord, 10, epsilons=(0.5,)):
        pass
    a = coord.learners["ft"]
    assert a.head.n_updates > 0
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    b = make_dqn_factory(SMALL, seed=99, device="cpu")(d, sim)  # different init, then loaded
    b.load_state_dict(torch.load(buf, weights_only=False))
    obs = sim.observe()
    state = fac.state_fn(obs, sim)["ft"]
    mask = obs["mask_ft"]
    np.testing.assert_array_equal(a.q_values(state, mask), b.q_values(state, mask))
    for eps in (0.0, 0.5, 1.0):
        np.testing.assert_array_equal(a.act(state, mask, eps), b.act(state, mask, eps))
    assert a.size() == b.size() and a.reward_rms() == b.reward_rms()
    # the resumed learner continues the same run: same sampled batches, same parameters
    act = a.act(state, mask, 0.0)
    reward = np.random.default_rng(0).random(act.shape)
    active = np.ones(act.shape, dtype=bool)
    ma = a.update(state, act, reward, state, mask, active, done=False)
    mb = b.update(state, act, reward, state, mask, active, done=False)
    assert ma == mb and "loss" in ma and ma["replay"] == a.size()
    for pa, pb in zip(a.head.net.parameters(), b.head.net.parameters()):
        assert torch.equal(pa, pb)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_device_is_honoured() -> None:
    sim = Simulator(Scenario(T=8), batch_size=2, seed=2)
    fac = make_dqn_factory(SMALL, seed=0, device="cuda")
    coord = Coordinator(
        sim, {d: "learn" for d in DECISIONS}, fac, rng=np.random.default_rng(0),
        state_fn=fac.state_fn,
    )  # fmt: skip
    for obs, actions in _rollout(sim, coord, 8):
        for d in coord.learners:
            assert isinstance(actions[d], np.ndarray)
            chosen = np.take_along_axis(obs[f"mask_{d}"], actions[d][..., None], axis=2)
            assert chosen.all()
    lr = coord.learners["ft"]
    assert next(lr.head.net.parameters()).device.type == "cuda" and lr.head.n_updates > 0
    other = make_dqn_factory(SMALL, seed=5, device="cuda")(decisions_of(sim)["ft"], sim)
    other.load_state_dict(lr.state_dict())
    obs = sim.observe()
    state = fac.state_fn(obs, sim)["ft"]
    np.testing.assert_array_equal(
        lr.q_values(state, obs["mask_ft"]), other.q_values(state, obs["mask_ft"])
    )


def test_checkpoint_refuses_another_decision() -> None:
    sim = Simulator(Scenario(), seed=0)
    fac = make_dqn_factory(SMALL, seed=0, device="cpu")
    dec = decisions_of(sim)
    with pytest.raises(ValueError, match="decision"):
        fac(dec["ft"], sim).load_state_dict(fac(dec["td"], sim).state_dict())


def test_decision_seeds_differ_and_are_reproducible() -> None:
    seeds = [decision_seed(0, d) for d in DECISIONS]
    assert len(set(seeds)) == len(seeds)
    assert seeds == [decision_seed(0, d) for d in DECISIONS]
    assert decision_seed(1, "er") != seeds[0]
    # pinned: the values every recorded DQN run was trained with (seed 3)
    pinned = [1576890651, 457190280, 960329833, 4253259675, 2746448868, 3746004709, 2942699056]
    assert [decision_seed(3, d) for d in (*DECISIONS, "xx")] == pinned


# ----------------------------------------------------------------------------- end to end


def _cfg(overrides: list[str]):
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    import rldc.cli.train  # noqa: F401  (registers the schemas and the output-path resolver)

    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


BASE = [
    "learner=dqn", "train.episodes=1", "train.slots=5", "eval.episodes=1",
    "learner.warmup=50", "learner.batch_size=32", "learner.buffer_size=1000",
    "learner.hidden=[32,32]", "tensorboard=false", "progress=off", "device=cpu",
]  # fmt: skip


def test_every_tag_a_run_writes_is_named_in_metrics(tmp_path: Path) -> None:
    """DQN heads report quantities (loss, q, ...); the tags are rldc.run.metrics' names."""
    import re

    from rldc.run import metrics as M
    from rldc.run.experiment import train
    from rldc.run.writers import read_metrics_csv

    train(_cfg([*BASE, "train.slots=10", "learner.warmup=8", "eval.every=1"]), tmp_path)
    tags = set(read_metrics_csv(tmp_path))
    d = "(er|ap|lt|dc|ft|td)"
    fixed = {M.EE_EPISODE, M.EE_SUM, M.EPSILON, M.GUIDE, M.SPS, M.EVAL_EE, M.HPARAM_EVAL_EE}
    named = [re.escape(t).replace(re.escape("{d}"), d) for t in M.DECISION_TAGS.values()]
    named += ["record/.+", f"{M.UNSEEN}/\\w+_{d}"]

    def is_named(tag: str) -> bool:
        tag = tag.removeprefix(M.EVAL)
        return tag in fixed or any(re.fullmatch(p, tag) for p in named)

    assert [t for t in sorted(tags) if not is_named(t)] == []
    for q in ("reward", "executed", "replay", "grad_steps", "loss", "q", "grad_norm"):
        assert M.decision_tag(q, "er") in tags, q
    assert M.decision_tag("table_size", "er") not in tags  # a tabular learner's tag


@pytest.mark.parametrize(
    "extra", [["env=large"], ["algo=fixed_swarm"], ["algo=no_swarm"]], ids=lambda e: e[0]
)
def test_train_end_to_end(tmp_path: Path, extra: list[str]) -> None:
    from rldc.run.experiment import train

    summary = train(_cfg(BASE + extra), tmp_path)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["learner"] == "dqn" and on_disk["train_slots"] == 5
    assert len(on_disk["eval_ee"]) == 1 and all(math.isfinite(x) for x in on_disk["eval_ee"])
    assert math.isfinite(summary["eval_ee_mean"]) and summary["eval_ee_mean"] >= 0
    sizes = on_disk["table_sizes"]
    learned = {"algo=fixed_swarm": 5, "algo=no_swarm": 1}.get(extra[0], 6)  # no_swarm: FT (D15)
    assert len(sizes) == learned and all(v > 0 for k, v in sizes.items() if k != "ap")
    assert (tmp_path / "checkpoint.pt").exists()


def test_resumed_dqn_run_matches_an_uninterrupted_one(tmp_path: Path) -> None:
    from rldc.run.experiment import train

    # eval.every=1: both runs evaluate after episode 1 (evaluation draws from the same streams)
    over = [o for o in BASE if not o.startswith(("train.episodes", "learner.warmup"))]
    # A constant epsilon: the decay schedule is fixed by the budget a run starts with, so only
    # then is extending a 1-episode run the same as a 2-episode run.
    over += ["eval.every=1", "learner.warmup=20", "learner.explore.decay=0"]
    full = train(_cfg(over + ["train.episodes=2"]), tmp_path / "full")
    train(_cfg(over + ["train.episodes=1"]), tmp_path / "part")
    resumed = train(
        _cfg(over + ["train.episodes=2", f"train.resume={tmp_path / 'part'}"]), tmp_path / "part"
    )
    assert resumed["eval_ee"] == full["eval_ee"]
    assert resumed["table_sizes"] == full["table_sizes"]
    from rldc.run.checkpoint import load_checkpoint

    _, a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    _, b = load_checkpoint(tmp_path / "part" / "checkpoint.pt")
    for d in ("ft", "td", "dc"):
        ha, hb = a["coordinator"]["learners"][d]["head"], b["coordinator"]["learners"][d]["head"]
        assert ha["counters"] == hb["counters"] and ha["counters"]["n_updates"] > 0
        for k, v in ha["net"].items():
            assert torch.equal(v, hb["net"][k])


def test_lean_checkpoint_omits_the_replay(make_cfg, tmp_path) -> None:
    """learner.checkpoint_replay=false: networks and counters saved, replay contents not."""
    import torch

    from rldc.run.checkpoint import load_checkpoint
    from rldc.run.experiment import train

    common = (
        "learner=dqn",
        "learner.warmup=20",
        "learner.batch_size=16",
        "learner.buffer_size=500",
    )
    train(make_cfg(*common), tmp_path / "full")
    train(make_cfg(*common, "learner.checkpoint_replay=false"), tmp_path / "lean")
    full = (tmp_path / "full" / "checkpoint.pt").stat().st_size
    lean = (tmp_path / "lean" / "checkpoint.pt").stat().st_size
    assert lean < full
    _, a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    _, b = load_checkpoint(tmp_path / "lean" / "checkpoint.pt")
    for d, la in a["coordinator"]["learners"].items():
        lb = b["coordinator"]["learners"][d]
        for k, v in la["head"]["net"].items():
            assert torch.equal(v, lb["head"]["net"][k])  # same training, same weights
