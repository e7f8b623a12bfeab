"""learner=expert (rldc.learners.expert, rldc.algos.labels): labels relative to greedy's action,
the same for any split of the collection, acting that reads the observation only, the fit that
never sees its held-out rows, argmax acting, exact resume mid-round, bad settings in one line."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.labels import COLS, ShardJob, collect_shard, join_rows, relative_to_rule
from rldc.algos.rollout import STATE, RolloutPlanner
from rldc.envs.features import FeatureEncoder
from rldc.learners import expert as X
from rldc.learners.distilled import AdvantageHead
from rldc.model.scenario import Scenario
from rldc.run import seeds as S
from rldc.run.config import ConfigError
from rldc.sim.simulator import Simulator

from .conftest import REPO

SC = Scenario(M=2, N=4, K=60, W=900.0, T=8)


# ----------------------------------------------------------------------------- labels
def test_gains_relative_to_the_rule_by_hand() -> None:
    """g[a] - g[rule]; the SE of a difference bounded by the sum of the two SEs; 0 at the rule."""
    mean = np.array([[0.0, 5.0, np.nan, -2.0], [3.0, 0.0, 1.0, np.nan]])
    se = np.array([[0.0, 1.0, np.nan, 0.5], [0.25, 0.0, 2.0, np.nan]])
    g, s = relative_to_rule(mean, se, np.array([1, 1]))
    np.testing.assert_array_equal(g, [[-5.0, 0.0, np.nan, -7.0], [3.0, 0.0, 1.0, np.nan]])
    np.testing.assert_array_equal(s, [[1.0, 0.0, np.nan, 1.5], [0.25, 0.0, 2.0, np.nan]])


def _job(episodes: list[int], decisions: tuple[str, ...] = ("lt", "ft"), build=None) -> ShardJob:
    return ShardJob(SC, 0, episodes, [S.train_seed(0, e) for e in episodes],
                    [S.collect_rules_rng(0, e) for e in episodes], list(decisions), 2, 3, 2,
                    "estimated", "cell", build)  # fmt: skip


def test_labels_are_the_planners_gains_over_greedys_action() -> None:
    """Each labelled agent-slot: 0 at greedy's action (the rule column), the masked actions 0
    and unmasked, greedy's action the argmax of the rule block; the mask is the observation's."""
    out = collect_shard(_job([0]))
    for d, cols in out["rows"].items():
        a = cols["a"]
        np.testing.assert_array_equal(cols["r"][..., :-1].argmax(-1), a)
        np.testing.assert_array_equal(np.take_along_axis(cols["g"], a[..., None], -1), 0.0)
        assert (cols["g"][~cols["m"].astype(bool)] == 0.0).all(), d
        assert cols["m"][np.arange(len(a))[:, None], np.arange(a.shape[1]), a].all(), d
        assert (cols["s"] >= 0).all() and (cols["g"] != 0).any(), d
    # the episode stops after its last labelled slot (2 of T = 8, drawn from [0, 0, 5107])
    last = np.sort(np.random.default_rng([0, 0, 5107]).choice(SC.T, 2, replace=False))[-1]
    assert out["env_slots"] == last + 1
    assert out["planner_slots"] > out["env_slots"] > 0


def test_labels_identical_for_any_split_of_the_episodes() -> None:
    """Every stream is the episode's: one shard of episodes 0-2, or shards {0} and {1, 2}, or
    the two-process engine, give the same rows bit for bit."""
    whole = collect_shard(_job([0, 1, 2]))
    parts = [collect_shard(_job([0])), collect_shard(_job([1, 2]))]
    joined = join_rows([p["rows"] for p in parts], ["lt", "ft"])
    pooled = X._Engine("local", 2).map([_job([0]), _job([1, 2])])
    for other in (joined, join_rows([p["rows"] for p in pooled], ["lt", "ft"])):
        for d in ("lt", "ft"):
            for c in COLS:
                np.testing.assert_array_equal(whole["rows"][d][c], other[d][c], err_msg=d + c)
    assert whole["env_slots"] == sum(p["env_slots"] for p in parts)
    assert whole["planner_slots"] == sum(p["planner_slots"] for p in pooled)


def _dying_once(job: ShardJob) -> dict:
    """collect_shard, except that the first worker given episode 1 dies (SIGKILL) before
    labelling; a marker file (``RLDC_TEST_DIED``) says it died, so the retry labels."""
    marker = Path(os.environ["RLDC_TEST_DIED"])
    if 1 in job.episodes and not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    return collect_shard(job)


def test_ray_gives_the_same_labels_and_retries_a_worker_killed_mid_shard(
    tmp_path: Path, monkeypatch
) -> None:
    """learner.engine=ray (the ``[ray]`` extra, in ``dev``; skipped without it): the shards as
    Ray tasks on a local two-CPU instance, the worker labelling one of them killed; Ray runs
    that shard again and the rows are the one-process rows bit for bit (the local engine stops
    the run instead: below)."""
    ray = pytest.importorskip("ray")
    whole = collect_shard(_job([0, 1, 2]))
    marker = tmp_path / "died"
    monkeypatch.setenv("RLDC_TEST_DIED", str(marker))
    monkeypatch.setattr(X, "collect_shard", _dying_once)
    try:
        pooled = X._Engine("ray", 2).map([_job([0]), _job([1, 2])])
    finally:
        ray.shutdown()
    assert marker.exists()  # a worker did die
    joined = join_rows([p["rows"] for p in pooled], ["lt", "ft"])
    for d in ("lt", "ft"):
        for c in COLS:
            np.testing.assert_array_equal(whole["rows"][d][c], joined[d][c], err_msg=d + c)


def test_the_futures_are_drawn_per_episode_and_per_future() -> None:
    sim = Simulator(SC, batch_size=1, seed=0)
    sim.reset(seed=3)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(1))
    pl = RolloutPlanner(sim, greedy, horizon=4, mc=3)
    req, _ = pl._futures(sim, 4)
    assert not np.array_equal(req[0], req[1]) and not np.array_equal(req[1], req[2])
    pl.episode = 11
    a, _ = pl._futures(sim, 4)
    pl.episode = 12
    b, _ = pl._futures(sim, 4)
    assert not np.array_equal(a, b) and not np.array_equal(a, req)


def test_the_futures_ranking_shifts_when_the_simulators_does() -> None:
    """shift_every inside the horizon: the planner's futures redraw the ranking after the same
    slots as the simulator, and each slot's requests follow the ranking in force during it
    (a Zipf exponent of 8 makes rank 0 nearly every request)."""
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=12, shift_every=3, zipf_s=8.0, p_request=1.0)
    sim = Simulator(sc, batch_size=1, seed=0)
    obs = sim.reset(seed=3)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(1))
    sim.step(greedy.act(obs, 0.0)[0])  # t = 1: the boundaries at h = 1, 4, 7
    H = 8
    pl = RolloutPlanner(sim, greedy, horizon=H, mc=2, popularity="known")
    req, pop = pl._futures(sim, H)
    real = Simulator(sc, batch_size=1, seed=5)
    from rldc.algos.rollout import load_state

    load_state(real, sim)
    ranks = [real.popularity[0].copy()]
    for _ in range(H):
        real.step(greedy.on(real).act(real.observe(), 0.0)[0])
        ranks.append(real.popularity[0].copy())
    real_shift = [h for h in range(H) if not np.array_equal(ranks[h + 1], ranks[h])]
    assert real_shift == [1, 4, 7]
    for j in range(2):
        before = [sim.popularity[0], *pop[j, :-1]]  # the ranking in force during slot h
        shift = [h for h in range(H) if not np.array_equal(pop[j, h], before[h])]
        assert shift == real_shift, j
        for h in range(H):
            types, counts = np.unique(req[j, h][req[j, h] >= 0], return_counts=True)
            assert types[counts.argmax()] == before[h][0], (j, h)


# ----------------------------------------------------------------------------- acting
def _heads(sim: Simulator, decisions: tuple[str, ...], seed: int = 0) -> dict:
    enc = FeatureEncoder(sim)
    n = sim.sc.action_counts
    out = {d: AdvantageHead(enc.dims[d] + n[d] + 1, n[d], 16, seed=seed + i, rule=True)
           for i, d in enumerate(decisions)}  # fmt: skip
    for h in out.values():
        h.scale = 300.0  # predicted gains of tens of bit/J: margins 0 and 30 both deviate
    return out


def _hidden_twin(sim: Simulator, seed: int) -> Simulator:
    """A simulator whose observation equals ``sim``'s and whose hidden state does not: the true
    ranking permuted, every device moved inside its small cell, another generator (so other
    future requests), no slot record but last slot's requests."""
    twin = Simulator(sim.sc, batch_size=1, seed=seed)
    rng = np.random.default_rng(seed)
    cell = sim.device_cell[0]
    ij = np.stack(np.divmod(np.maximum(cell, 0), sim.Gc), axis=-1)
    inside = (cell >= 0)[:, None]
    moved = sim.o + (ij + np.minimum(rng.random(ij.shape), 1 - 1e-9)) * sim.sc.q
    twin.set_devices(np.where(inside, moved, sim.device_pos[0])[None])
    for name in STATE:
        setattr(twin, name, getattr(sim, name).copy())
    twin.popularity = rng.permutation(sim.C)[None]
    # last slot's requests (types) were received by the UAVs: observed (the AP rule reads them);
    # nothing else of the slot record is carried over
    twin.slot_record = {"requests": sim.slot_record["requests"].copy()} if sim.slot_record else {}
    twin.t = sim.t
    twin.refresh()
    return twin


def test_acting_reads_the_observation_only() -> None:
    """At every slot of an episode the expert policy (heads of LT, DC, FT, margin 0 and 30)
    acts the same on a twin whose hidden state differs (true ranking, positions inside the
    cells, generator, future requests) and whose observation is the same."""
    sim = Simulator(SC, batch_size=1, seed=0)
    heads = _heads(sim, ("lt", "dc", "ft"))
    sources = X.learned_sources({"name": "rldc"}, ["lt", "dc", "ft"])
    obs = sim.reset(seed=4)
    deviated = 0
    for t in range(SC.T):
        twin = _hidden_twin(sim, 100 + t)
        tobs = twin.observe()
        assert not np.array_equal(twin.device_pos, sim.device_pos)
        for k in obs:
            np.testing.assert_array_equal(tobs[k], obs[k], err_msg=k)
        g, _ = X.make_policy(sim, {}, sources, 0.0, np.random.default_rng(t)).act(obs, 0)
        for margin in (30.0, 0.0):
            a, _ = X.make_policy(sim, heads, sources, margin, np.random.default_rng(t)).act(obs, 0)
            b, _ = X.make_policy(twin, heads, sources, margin, np.random.default_rng(t)).act(
                tobs, 0
            )
            for d in a:
                np.testing.assert_array_equal(a[d], b[d], err_msg=f"{d} at slot {t}")
            deviated += sum(int((a[d] != g[d]).sum()) for d in ("lt", "dc", "ft"))
        sim.step(a)
        obs = sim.observe()
    assert deviated > 0  # the heads act: the probe is not greedy against greedy


def test_act_is_the_argmax_of_the_valid_predicted_gains() -> None:
    head = AdvantageHead(3, 4, 8, seed=0, members=2)
    for net in head.nets:
        for p in net.parameters():
            torch.nn.init.zeros_(p)
    head.nets[0][-1].bias.data = torch.tensor([1.0, 4.0, 3.0, -1.0])
    head.nets[1][-1].bias.data = torch.tensor([1.0, 0.0, 3.0, 5.0])  # mean [1, 2, 3, 2]
    head.scale = 10.0
    x = np.zeros((2, 3), dtype=np.float32)
    mask = np.array([[True, True, True, True], [True, True, False, True]])
    np.testing.assert_array_equal(head.q_values(x, mask), [[10, 20, 30, 20], [10, 20, -np.inf, 20]])
    np.testing.assert_array_equal(head.act(x, mask), [2, 1])


def test_fit_never_reads_its_held_out_rows() -> None:
    """The last 10% of the rows are held out: whatever they hold, the fitted weights are the
    same; the held-out error is of those rows."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 5)).astype(np.float32)
    g = (x[:, :3] * 50).astype(np.float32)
    m = np.ones_like(g)
    a, b = AdvantageHead(5, 3, 8, seed=1), AdvantageHead(5, 3, 8, seed=1)
    g2, x2 = g.copy(), x.copy()
    g2[180:] = 1e4
    x2[180:] = 7.0
    b.scale = a.scale
    mse_a = a.fit(x, g, m, 3, seed=2)
    mse_b = b.fit(x2, g2, m, 3, seed=2)
    # the scale is set from every row; hold it equal so that only the training rows differ
    g3 = g.copy()
    g3[180:] *= -1.0  # same squares: same scale, other targets
    c = AdvantageHead(5, 3, 8, seed=1)
    mse_c = c.fit(x2, g3, m, 3, seed=2)
    for pa, pc in zip(a.net.parameters(), c.net.parameters(), strict=True):
        torch.testing.assert_close(pa, pc)
    assert mse_c[0] == pytest.approx(mse_a[0]) and mse_c[1] != pytest.approx(mse_a[1])
    assert mse_b[1] > 100 * mse_a[1]


# ----------------------------------------------------------------------------- the learner
EXPERT = {
    "env": {"M": 2, "N": 4, "K": 60, "W": 900.0},
    "train": {"slots": 8},
    "learner": {"kind": "expert", "rounds": 2, "layouts": 4, "shard": 2, "label_slots": 2,
                "mc": 2, "horizon": 3, "epochs": 2, "hidden": 16, "margins": [0.0, 20.0],
                "validation_episodes": 1, "decisions": ["lt", "ft"]},
    "eval": {"episodes": 2},
    "progress": "off",
    "tensorboard": True,
}  # fmt: skip


def test_a_run_logs_its_rounds_and_resumes_mid_round_exactly(tmp_path: Path, monkeypatch) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from rldc.run.experiment import Interrupted, train
    from rldc.run.metrics import EVAL_EE

    full = train(json.loads(json.dumps(EXPERT)), tmp_path / "full")
    assert full["rounds"] == 2 and full["env_slots"] == full["train_slots"] > 0
    assert full["planner_slots"] > full["env_slots"]
    v, g = np.array(full["eval_ee"]), np.array(full["greedy_ee"])
    assert full["ratio_greedy"] == pytest.approx(np.mean(v / g))
    assert full["ratio_of_means"] == pytest.approx(v.mean() / g.mean())
    assert full["history"][-1][X.T_RATIO_OF_MEANS] == pytest.approx(v.mean() / g.mean())
    assert full["history"][-1][X.T_RATIO] == pytest.approx(np.mean(v / g))
    assert set(full["wall_by_phase_s"]) == {"collect", "fit", "evaluate"}
    ev = EventAccumulator(str(tmp_path / "full")).Reload()
    tags = set(ev.Tags()["scalars"])
    assert X.EVAL_EE == EVAL_EE
    want = [EVAL_EE, X.T_RATIO, X.T_GREEDY, X.T_PLANNER, X.T_MARGIN, "losses/fit_lt"]
    want += ["expert/labelled_slots_ft", "expert/planner_gain_lt", "charts/wall_collect"]
    for tag in want:
        assert tag in tags, tag
    assert not any(t.startswith("tables/") for t in tags)
    assert len(ev.Scalars(EVAL_EE)) == 2

    real = X.ExpertTrainer._collect
    calls = {"n": 0}

    def collect(self, ctx, r, k):
        real(self, ctx, r, k)
        calls["n"] += 1
        if calls["n"] == 4:  # round 1, its first shard: mid-round
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(X.ExpertTrainer, "_collect", collect)
    cut = tmp_path / "cut"
    with pytest.raises(Interrupted):
        train(json.loads(json.dumps(EXPERT)), cut)
    monkeypatch.setattr(X.ExpertTrainer, "_collect", real)
    again = json.loads(json.dumps(EXPERT))
    again["train"]["resume"] = str(cut)
    resumed = train(again, cut)
    for key in ("eval_ee", "greedy_ee", "eval_history", "env_slots", "planner_slots", "margin"):
        assert resumed[key] == full[key], key


def _dying_collect(job: ShardJob) -> dict:
    """collect_shard, except that the worker given episode 5 dies (SIGKILL) before labelling."""
    if 5 in job.episodes:
        os.kill(os.getpid(), signal.SIGKILL)
    return collect_shard(job)


def test_a_killed_worker_stops_the_run_in_one_line_and_resume_continues(
    tmp_path: Path, monkeypatch
) -> None:
    """Two local workers; the one given episode 5 (round 1, its first shard) is killed: the run
    stops with a TrainerError naming train.resume (no hang), its checkpoint holds the complete
    shards, and the resumed run equals an uninterrupted one-process run."""
    import threading

    from rldc.learners.base import TrainerError
    from rldc.run.experiment import train

    full = train(json.loads(json.dumps(EXPERT)), tmp_path / "full")
    two = json.loads(json.dumps(EXPERT))
    two["learner"]["workers"] = 2
    monkeypatch.setattr(X, "collect_shard", _dying_collect)
    cut, caught = tmp_path / "cut", []

    def run() -> None:
        try:
            train(json.loads(json.dumps(two)), cut)
        except TrainerError as err:
            caught.append(str(err))

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(120)
    assert not worker.is_alive(), "the run hangs on a killed worker"
    assert len(caught) == 1 and "train.resume" in caught[0] and "\n" not in caught[0]
    from rldc.run.checkpoint import load_checkpoint

    _, state = load_checkpoint(cut / "checkpoint.pt")
    assert state["expert"]["unit"] == 3  # round 0's two shards and its fit
    monkeypatch.setattr(X, "collect_shard", collect_shard)
    two["train"]["resume"] = str(cut)
    resumed = train(two, cut)
    for key in ("eval_ee", "greedy_ee", "eval_history", "env_slots", "planner_slots", "margin"):
        assert resumed[key] == full[key], key


def test_a_window_fits_the_last_rounds_labels(tmp_path: Path, monkeypatch) -> None:
    """window=1: the second fit reads the second round's rows only (the same rows an all-rounds
    run collects in its second round: the first fits agree). Round 0 plays greedy, round 1 the
    heads of round 0's fit (the planner's base policy too)."""
    from rldc.run.checkpoint import load_checkpoint
    from rldc.run.experiment import train

    played = []
    real = X.collect_shard

    def collect(job):
        played.append(None if job.build_policy is None else job.build_policy.args[0])
        return real(job)

    monkeypatch.setattr(X, "collect_shard", collect)
    states = {}
    for w in (0, 1):
        c = json.loads(json.dumps(EXPERT))
        c["learner"].update(window=w, margins=[0.0])
        c["tensorboard"] = False
        train(c, tmp_path / str(w))
        states[w] = load_checkpoint(tmp_path / str(w) / "checkpoint.pt")[1]["expert"]["rounds"]
    assert len(states[0]) == 2 and len(states[1]) == 1
    assert played[:2] == [None, None] and all(p is not None for p in played[2:4])
    assert set(played[2]) == {"lt", "ft"}  # the fitted heads' state dicts
    for d in ("lt", "ft"):
        np.testing.assert_array_equal(states[1][0][d]["x"], states[0][1][d]["x"])
        assert not np.array_equal(states[0][0][d]["x"], states[0][1][d]["x"])


def test_the_margin_is_the_best_on_the_validation_episodes() -> None:
    """Each margin's policy is scored on the validation episodes (validation_first..); the best
    score's margin is kept (here a made-up score peaking at margin 10)."""
    cfg = X.ExpertConfig(decisions=["lt"], margins=[0.0, 10.0, 20.0], validation_episodes=3,
                         validation_first=7)  # fmt: skip
    tr = X.ExpertTrainer(cfg, {"threads": 1, "seed": 0, "algo": {"name": "rldc"}}, SC, S)
    tr.esim = Simulator(SC, batch_size=1, seed=0)
    asked = []

    class Ctx:
        def evaluate(self, pol, rngs, episodes, first):
            asked.append((episodes, first))
            return [{"ee_mean": -abs(pol.anchor - 10.0)}] * episodes

    assert tr._choose_margin(Ctx(), {}) == 10.0
    assert asked == [(3, 7)] * 3


def test_the_greedy_round_is_greedy_and_decisions_off_the_algo_refused() -> None:
    from rldc.learners.base import LearnerConfig  # noqa: F401  (the registry's base)

    src = X.learned_sources({"name": "fixed_swarm", "dc": "fixed", "lt": "learn"}, ["lt", "dc"])
    assert src["lt"] == "learn" and src["dc"] == "fixed" and src["ft"] == GUIDE_RULES["ft"]
    cfg = X.ExpertConfig(decisions=["dc"])
    with pytest.raises(ValueError, match=r"^decisions=\['dc'\]: must be decisions that algo="):
        X.ExpertTrainer(cfg, {"threads": 1, "seed": 0, "algo": {"name": "x", "dc": "fixed"}},
                        SC, S)  # fmt: skip


def test_ray_without_ray_is_one_line(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    with pytest.raises(ValueError) as err:
        X.ExpertConfig(engine="ray")
    msg = str(err.value)
    assert msg.startswith("engine='ray': must be ") and "[ray]" in msg and "\n" not in msg


def test_cli_refuses_zero_rounds_in_one_line_and_writes_nothing(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.run(
        [sys.executable, "-m", "rldc.cli.train", "learner=expert", "learner.rounds=0",
         "env=tiny", "progress=off", f"hydra.run.dir={tmp_path}/out", "name=x"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and "learner.rounds=0: must be " in lines[0]
    assert not (tmp_path / "runs").exists()


def test_a_pooled_refit_of_one_run_replays_the_runs_own_fit(tmp_path: Path) -> None:
    """refit_pooled on one run, with the run's fit seed and margin, fits the same head and plays
    the run's own test values (an oracle: the run system's fit and evaluation); pooling the run
    twice doubles the rows; a decision the run did not learn is refused in one line."""
    from rldc.analysis.expert import refit_pooled
    from rldc.run.experiment import train

    c = json.loads(json.dumps(EXPERT))
    c["learner"].update(decisions=["lt"], rounds=1, margins=[20.0])
    run = train(c, tmp_path / "run")
    seed = S.decision_seed(0, "lt")  # round 0's fit
    kw = dict(hidden=16, epochs=2, margins=[20.0], seed=seed, validation_episodes=1, episodes=2)
    out = refit_pooled([tmp_path / "run"], **kw)
    assert out["values"] == run["eval_ee"] and out["margin"] == 20.0
    assert out["ratio"] == pytest.approx(run["ratio_greedy"])
    shrunk = refit_pooled([tmp_path / "run"], target="shrunk", **kw)  # other targets fitted
    assert shrunk["rows"] == out["rows"] and shrunk["mse"] != out["mse"]
    twice = refit_pooled([tmp_path / "run"] * 2, **kw)
    assert twice["rows"] == 2 * out["rows"] and twice["layouts"] == 2 * out["layouts"] == 8
    with pytest.raises(ValueError, match="no ft labels"):
        refit_pooled([tmp_path / "run"], decision="ft", **kw)


def test_rldc_eval_of_an_expert_run_plays_the_runs_own_evaluation(tmp_path: Path) -> None:
    """evaluate_run (rldc-eval run=) rebuilds the expert policy from the checkpoint and plays
    the run's own test values on the same episodes."""
    from rldc.run.evaluation import evaluate_run
    from rldc.run.experiment import train

    c = json.loads(json.dumps(EXPERT))
    c["learner"].update(rounds=1, margins=[20.0])
    run = train(c, tmp_path / "run")
    out = evaluate_run(tmp_path / "run")
    assert out["eval_ee"] == run["eval_ee"] and out["checkpoint_episode"] is None
    before = sorted(p.name for p in (tmp_path / "run").iterdir())
    with pytest.raises(ConfigError, match=r"^anchor=0\.3: only a slot learner's run"):
        evaluate_run(tmp_path / "run", anchor=0.3)  # the expert acts with its own margins
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == before


def test_choose_margin_takes_the_highest_mean_and_the_first_of_ties() -> None:
    """By hand: means 2, 3, 3, 1 over the validation episodes -> margin 25 (the first of the
    two best), and every margin's mean returned."""
    from rldc.learners.expert import choose_margin

    values = {0.0: [1.0, 3.0], 25.0: [2.0, 4.0], 50.0: [3.0, 3.0], 100.0: [0.0, 2.0]}
    margin, val = choose_margin(lambda m: values[m], [0, 25, 50, 100])
    assert margin == 25.0 and val == {0.0: 2.0, 25.0: 3.0, 50.0: 3.0, 100.0: 1.0}


@pytest.mark.parametrize(
    ("scores", "kept", "margin"),
    [
        # LT pays, FT does not (the rule ties it): FT dropped, the margin chosen again
        ({("ft", "lt"): 5.0, ("lt",): 5.0, ("ft",): 1.0, (): 0.0}, ["lt"], 20.0),
        # both pay: both kept, the margin as chosen
        ({("ft", "lt"): 6.0, ("lt",): 5.0, ("ft",): 4.0, (): 0.0}, ["lt", "ft"], 0.0),
        # neither beats greedy: no head left, greedy's rules (the margin unused)
        ({("ft", "lt"): -1.0, ("ft",): -0.5, ("lt",): -2.0, (): 0.0}, [], 0.0),
    ],
)  # fmt: skip
def test_prune_keeps_the_heads_that_pay_on_validation(scores, kept, margin) -> None:
    """learner.prune: each head in `decisions` order is dropped when the policy without it
    scores at least as well on the validation episodes; a drop chooses the margin again (here
    a made-up score: the heads' value from the table, margin 20 best once a head is gone)."""
    cfg = X.ExpertConfig(decisions=["lt", "ft"], margins=[0.0, 20.0], validation_episodes=2,
                         prune=True)  # fmt: skip
    tr = X.ExpertTrainer(cfg, {"threads": 1, "seed": 0, "algo": {"name": "rldc"}}, SC, S)
    tr.esim = Simulator(SC, batch_size=1, seed=0)
    heads = _heads(tr.esim, ("lt", "ft"))
    played = {}

    def validate(ctx, h, m):
        key = tuple(sorted(h))
        played[key, m] = True
        bonus = 0.1 if m == 20.0 and len(h) == 1 else 0.0
        return [scores[key] + bonus] * 2

    tr._validate = validate
    got, m, flags = tr._prune(None, heads, 0.0)
    assert sorted(got) == sorted(kept) and m == margin
    assert flags == {d: d in kept for d in ("lt", "ft")}
    assert all(got[d] is heads[d] for d in got)


def test_a_pruned_run_saves_and_plays_the_heads_it_kept(tmp_path: Path, monkeypatch) -> None:
    """A run with prune=true whose validation says LT's head pays and FT's does not (a made-up
    score): heads.pt holds LT's head only, the run's policy plays it with FT on greedy's rule,
    and the summary still points at the labels (every decision's)."""
    import torch

    from rldc.run.experiment import train

    monkeypatch.setattr(X.ExpertTrainer, "_validate",
                        lambda self, ctx, h, m: [1.0 if "lt" in h else 0.0])  # fmt: skip
    c = json.loads(json.dumps(EXPERT))
    c["learner"].update(rounds=1, prune=True)
    c["tensorboard"] = False
    s = train(c, tmp_path / "run")
    assert {d: s["history"][-1][f"{X.T_KEPT}_{d}"] for d in ("lt", "ft")} == {"lt": 1, "ft": 0}
    saved = torch.load(tmp_path / "run" / X.HEADS, weights_only=False)
    assert sorted(saved) == ["lt"] and s["heads"] == X.HEADS and s["labels"] == X.LABELS
    assert sorted(X.load_labels(tmp_path / "run" / X.LABELS)) == ["ft", "lt"]
    tr = X.ExpertTrainer(X.ExpertConfig(**c["learner"] | {"kind": "expert"}),
                         {"threads": 1, "seed": 0, "algo": {"name": "rldc"}}, SC, S)  # fmt: skip
    tr.state["heads"], tr.state["margin"] = saved, s["margin"]
    pol, _ = tr.policy(Simulator(SC, batch_size=1, seed=0))
    assert pol.sources["lt"] == "learn" and pol.sources["ft"] == GUIDE_RULES["ft"]


def test_prune_needs_validation_episodes() -> None:
    with pytest.raises(ValueError, match=r"^validation_episodes=0: must be >= 1 with prune=true"):
        X.ExpertConfig(prune=True, margins=[0.0], validation_episodes=0).validate()


def test_decision_margins_choose_each_heads_margin_on_validation() -> None:
    """learner.decision_margins: from the joint margin, each head's margin in `decisions` order
    among the values, the others fixed (a made-up score: LT best at the joint margin 50, FT
    at 200; a tie keeps the margin already chosen)."""
    cfg = X.ExpertConfig(decisions=["lt", "ft"], margins=[50.0], decision_margins=[0.0, 200.0],
                         validation_episodes=2)  # fmt: skip
    tr = X.ExpertTrainer(cfg, {"threads": 1, "seed": 0, "algo": {"name": "rldc"}}, SC, S)
    tr.esim = Simulator(SC, batch_size=1, seed=0)
    heads = _heads(tr.esim, ("lt", "ft"))
    lt = {0.0: 1.0, 50.0: 3.0, 200.0: 3.0}  # 200 ties 50: kept at 50
    ft = {0.0: 0.0, 50.0: 1.0, 200.0: 2.0}
    tried = []

    def validate(ctx, h, m):
        tried.append(dict(m))
        return [lt[m["lt"]] + ft[m["ft"]]] * 2

    tr._validate = validate
    assert tr._decision_margins(None, heads, 50.0) == {"lt": 50.0, "ft": 200.0}
    assert tried[0] == {"lt": 50.0, "ft": 50.0} and len(tried) == 5  # the start + 2 x 2


def test_decision_margins_skip_a_decision_the_scenario_fixes() -> None:
    """No swarm fixes DC to greedy's ``stay``: its head never acts, so its margin is not
    searched (no validation spent on it); FT's is."""
    sc = dataclasses.replace(SC, no_swarm=True)
    cfg = X.ExpertConfig(decisions=["dc", "ft"], margins=[50.0], decision_margins=[0.0, 200.0],
                         validation_episodes=2)  # fmt: skip
    tr = X.ExpertTrainer(cfg, {"threads": 1, "seed": 0, "algo": {"name": "rldc"}}, sc, S)
    tr.esim = Simulator(sc, batch_size=1, seed=0)
    heads = _heads(tr.esim, ("dc", "ft"))
    tried = []

    def validate(ctx, h, m):
        tried.append(dict(m))
        return [m["ft"] + m["dc"]] * 2  # would move DC to 200 were it searched

    tr._validate = validate
    assert tr._decision_margins(None, heads, 50.0) == {"dc": 50.0, "ft": 200.0}
    assert len(tried) == 3 and all(t["dc"] == 50.0 for t in tried)  # the start + FT's 2


def test_per_head_margins_skip_a_head_whose_decision_a_rule_plays() -> None:
    """Each head's margin with FT's decision given to greedy's rule (an evaluation's algo
    override): the FT head and its margin are unused, as with one margin for every head."""
    sim = Simulator(SC, batch_size=1, seed=0)
    heads = _heads(sim, ("lt", "ft"))
    sources = X.learned_sources({"name": "rldc", "ft": "greedy"}, ["lt", "ft"])
    pol = X.make_policy(sim, heads, sources, {"lt": 30.0, "ft": 0.0}, np.random.default_rng(0))
    assert pol.anchors == {"lt": 30.0} and pol.sources["ft"] == "greedy"


def test_a_run_with_decision_margins_plays_and_records_them(tmp_path: Path, monkeypatch) -> None:
    """A run with decision_margins (a made-up validation preferring FT's margin 0 and LT's 30):
    the summary and TensorBoard's expert/margin_<d> hold each head's margin, and the run's
    policy acts with them; bad values are refused in one line."""
    from rldc.run.experiment import train

    def validate(self, ctx, h, m):
        m = m if isinstance(m, dict) else {d: m for d in h}
        return [(m.get("lt") == 30.0) + (m.get("ft") == 0.0) * 0.5]

    monkeypatch.setattr(X.ExpertTrainer, "_validate", validate)
    c = json.loads(json.dumps(EXPERT))
    c["learner"].update(rounds=1, margins=[20.0], decision_margins=[0.0, 30.0])
    c["tensorboard"] = False
    s = train(c, tmp_path / "run")
    assert s["margin"] == 20.0 and s["decision_margins"] == {"lt": 30.0, "ft": 0.0}
    assert s["history"][-1][f"{X.T_MARGIN}_lt"] == 30.0
    tr = X.ExpertTrainer(X.ExpertConfig(**c["learner"] | {"kind": "expert"}),
                         {"threads": 1, "seed": 0, "algo": {"name": "rldc"}}, SC, S)  # fmt: skip
    tr.state.update(heads=torch.load(tmp_path / "run" / X.HEADS, weights_only=False),
                    margin=s["margin"], margins=s["decision_margins"])  # fmt: skip
    pol, _ = tr.policy(Simulator(SC, batch_size=1, seed=0))
    assert pol.anchors["lt"] == 30.0 and pol.anchors["ft"] == 0.0
    for bad in ([-1.0], "x", [float("nan")]):
        with pytest.raises(ValueError, match=r"^decision_margins="):
            X.ExpertConfig(decision_margins=bad).validate()


def test_rechoose_margins_replays_the_runs_own_evaluation(tmp_path: Path) -> None:
    """rechoose_margins with the run's own margin as the only value keeps it for every head
    and plays the run's own test values (an oracle: the run system's evaluation); a larger
    value than any gap turns a head into greedy's rule."""
    from rldc.analysis.expert import rechoose_margins
    from rldc.run.experiment import train

    c = json.loads(json.dumps(EXPERT))
    c["learner"].update(rounds=1, margins=[20.0])
    c["tensorboard"] = False
    s = train(c, tmp_path / "run")
    out = rechoose_margins(tmp_path / "run", [20.0])
    assert out["decision_margins"] == {"lt": 20.0, "ft": 20.0}
    assert out["values"] == s["eval_ee"] and out["ratio"] == pytest.approx(s["ratio_greedy"])
    with pytest.raises(ValueError, match=r"^episodes=99: must be in \[1, "):
        rechoose_margins(tmp_path / "run", [20.0], episodes=99)
