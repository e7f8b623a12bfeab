"""The training system: learning on a known optimum, logging, resume, multirun, configs, eval."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra.errors import ConfigCompositionException
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from rldc.algos.coordinator import Coordinator
from rldc.learners.tabular import TabularLearner
from rldc.model.scenario import Scenario
from rldc.run.checkpoint import CheckpointError, load_checkpoint
from rldc.run.config import ConfigError, validate
from rldc.run.experiment import RunError, evaluate_run, train
from rldc.run.writers import read_metrics_csv
from rldc.sim.simulator import Simulator

from .conftest import REPO


# --------------------------------------------------------------------------- known optimum
def test_tabular_lt_finds_the_only_hotspot() -> None:
    """One leader on a 2x2 lattice of large grids (l = q, one follower under it), every device in
    grid (1, 1). A leader must move every slot, so the optimal LT policy enters (1, 1) from each
    neighbour: +x from (0, 1) and +y from (1, 0). Only LT learns; ER never returns."""
    sc = Scenario(M=1, N=1, K=20, C=1, S_L=1, S_F=1, W=200.0, q=100.0, l_over_q=1,
                  p_request=1.0, T=50)  # fmt: skip
    sim = Simulator(sc, seed=0)
    rng = np.random.default_rng(0)

    def factory(decision, sim):
        return TabularLearner(decision.n_agents, decision.n_actions, beta=0.2, sigma=0.9,
                              q_over="independent", rng=rng)  # fmt: skip

    sources = {"er": "never", "ap": "keep", "lt": "learn", "dc": "stay", "ft": "random",
               "td": "never"}  # fmt: skip
    coord = Coordinator(sim, sources, factory, rng=rng)
    hotspot = np.full((1, 20, 2), 150.0) + np.linspace(-40, 40, 20)[None, :, None]
    for episode in range(40):
        obs = sim.reset(seed=episode)
        sim.set_devices(hotspot)
        obs = sim.observe()
        coord.reset()
        for t in range(sc.T):
            actions, states = coord.act(obs, epsilon=0.3)
            record = sim.step(actions)
            nxt = sim.observe()
            coord.update(obs, states, actions, record, nxt, done=t == sc.T - 1)
            obs = nxt
    lt = coord.learners["lt"]
    for cell, best in (((0, 1), 0), ((1, 0), 2)):
        state = np.array([[[cell[0], cell[1], 0]]])
        q = lt.q.q_values(TabularLearner.keys(state)[0])[0]
        mask = np.array(
            [m for m in ((cell[0] + 1 < 2), (cell[0] > 0), (cell[1] + 1 < 2), (cell[1] > 0))]
        )
        assert np.argmax(np.where(mask, q, -np.inf)) == best, (cell, q)
        assert q[best] > 0.0


# --------------------------------------------------------------------------- logging
def test_tensorboard_and_csv_and_summary(make_cfg, tmp_path: Path) -> None:
    cfg = make_cfg("train.episodes=4", "eval.every=2")
    summary = train(cfg, tmp_path)
    files = sorted(tmp_path.glob("events.out.tfevents.*"))
    assert files
    acc = EventAccumulator(str(tmp_path))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for tag in ("charts/ee_episode", "charts/ee_sum", "charts/epsilon", "charts/sps", "eval/ee",
                "rewards/er", "rewards/lt", "rewards/dc", "rewards/ft", "rewards/td",
                "tables/lt", "tables/td"):  # fmt: skip
        assert tag in tags, tag
    csv = read_metrics_csv(tmp_path / "metrics.csv")
    tb = [(e.step, e.value) for e in acc.Scalars("charts/ee_episode")]
    assert [s for s, _ in tb] == [s for s, _ in csv["charts/ee_episode"]] == [10, 20, 30, 40]
    np.testing.assert_allclose(
        [v for _, v in tb], [v for _, v in csv["charts/ee_episode"]], rtol=1e-6
    )
    # eval/ee at episodes 2 and 4; the summary's mean is the last evaluation
    assert [s for s, _ in csv["eval/ee"]] == [0, 20, 40]  # 0: the untrained policy
    assert summary["eval_ee_mean"] == pytest.approx(csv["eval/ee"][-1][1])
    assert summary["eval_ee_mean"] == pytest.approx(np.mean(summary["eval_ee"]))
    assert summary["train_slots"] == 40 and summary["eval_episodes"] == 2
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for key in ("eval_ee_mean", "eval_ee_std", "eval_episodes", "train_slots", "wall_s",
                "slots_per_s", "config", "git_revision"):  # fmt: skip
        assert key in on_disk
    assert on_disk["config"]["env"]["M"] == 2 and on_disk["config"]["train"]["slots"] == 10
    assert "hparams" in acc.PluginTagToContent("hparams") or acc.PluginTagToContent("hparams")


def test_sum_is_T_times_mean_for_one_env(make_cfg, tmp_path: Path) -> None:
    train(make_cfg(), tmp_path)
    csv = read_metrics_csv(tmp_path / "metrics.csv")
    for (_, mean), (_, total) in zip(csv["charts/ee_episode"], csv["charts/ee_sum"]):
        assert total == pytest.approx(10 * mean)


# --------------------------------------------------------------------------- resume
def _run_cli(
    args: list[str], cwd: Path, env: dict | None = None, crash_after: int | None = None
) -> subprocess.CompletedProcess:
    """rldc-train; with ``crash_after=N`` killed right after episode N (tests/crash_train.py)."""
    full = {**os.environ, **(env or {})}
    cmd = ["-m", "rldc.cli.train"]
    if crash_after is not None:
        cmd = [str(REPO / "tests" / "crash_train.py"), str(crash_after)]
    return subprocess.run([sys.executable, *cmd, *args], cwd=cwd, env=full,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def test_resume_after_kill_equals_uninterrupted(tmp_path: Path) -> None:
    common = ["env=tiny", "train.episodes=6", "train.slots=10", "train.checkpoint_every=2",
              "eval.episodes=2", "eval.every=3", "progress=off", "seed=3"]  # fmt: skip
    full_dir, cut_dir = tmp_path / "full", tmp_path / "cut"
    r = _run_cli([*common, f"hydra.run.dir={full_dir}"], tmp_path)
    assert r.returncode == 0, r.stderr
    r = _run_cli([*common, f"hydra.run.dir={cut_dir}"], tmp_path, crash_after=3)
    assert r.returncode == 3, r.stderr  # killed after episode 3, checkpoint from episode 2
    _, partial = load_checkpoint(cut_dir / "checkpoint.pt")
    assert partial["state"]["episode"] == 2
    r = _run_cli([*common, f"hydra.run.dir={cut_dir}", f"train.resume={cut_dir}"], tmp_path)
    assert r.returncode == 0, r.stderr
    _, a = load_checkpoint(full_dir / "checkpoint.pt")
    _, b = load_checkpoint(cut_dir / "checkpoint.pt")
    for d, la in a["coordinator"]["learners"].items():
        tb = b["coordinator"]["learners"][d]["tables"]
        for ta, tb_ in zip(la["tables"], tb):
            assert ta.keys() == tb_.keys()
            for k in ta:
                np.testing.assert_array_equal(ta[k], tb_[k])
    sa = json.loads((full_dir / "summary.json").read_text())
    sb = json.loads((cut_dir / "summary.json").read_text())
    for key in ("eval_ee_mean", "eval_ee_std", "eval_ee", "eval_history", "train_slots",
                "table_sizes"):  # fmt: skip
        assert sa[key] == sb[key], key
    # the resumed run's CSV has each training episode exactly once
    steps = [s for s, _ in read_metrics_csv(cut_dir / "metrics.csv")["charts/ee_episode"]]
    assert steps == [10, 20, 30, 40, 50, 60]


def test_corrupt_or_mismatched_checkpoint_refused(make_cfg, tmp_path: Path) -> None:
    train(make_cfg(), tmp_path / "run")
    with pytest.raises(RunError, match=r"env\.K: 60 in the run, 61 now"):
        train(make_cfg("env.K=61", f"train.resume={tmp_path / 'run'}"), tmp_path / "run")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt|cannot be read|not an rldc"):
        train(make_cfg(f"train.resume={tmp_path / 'bad'}"), tmp_path / "bad")


# --------------------------------------------------------------------------- multirun
def test_multirun_joblib_four_runs(tmp_path: Path) -> None:
    r = _run_cli(["-m", "algo=rldc,fixed_swarm", "seed=0,1", "hydra/launcher=joblib",
                  "hydra.launcher.n_jobs=2", "env=tiny", "train.episodes=2", "train.slots=5",
                  "eval.episodes=1", "name=mr", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                 tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    summaries = sorted((tmp_path / "sweep").glob("*/summary.json"))
    assert len(summaries) == 4
    seen = {
        (json.loads(p.read_text())["algo"], json.loads(p.read_text())["seed"]) for p in summaries
    }
    assert seen == {("rldc", 0), ("rldc", 1), ("fixed_swarm", 0), ("fixed_swarm", 1)}
    names = sorted(p.parent.name for p in summaries)
    assert names[0].startswith("0_") and "algo-rldc" in names[0] and "seed-0" in names[0]
    assert not any(c in n for n in names for c in "=,")  # they paste unquoted into train.resume=


# --------------------------------------------------------------------------- configs
def test_default_config_is_the_paper_and_tabular_rldc(make_cfg) -> None:
    cfg = make_cfg(tiny=False)
    c = validate(cfg)
    assert c["env"]["M"] == 3 and c["env"]["N"] == 9 and c["env"]["K"] == 500
    assert c["algo"]["name"] == "rldc" and c["learner"]["kind"] == "tabular"
    assert all(c["algo"][d] == "learn" for d in ("er", "ap", "lt", "dc", "ft", "td"))
    assert c["env"]["T"] == c["train"]["slots"] == 100
    assert c["learner"]["beta"] == 0.1 and c["learner"]["sigma"] == 0.9


def test_reward_groups_compose(make_cfg) -> None:
    from rldc.model.rewards import GROUPS

    for group in ("paper", "aligned", "team"):
        c = validate(make_cfg(f"rewards={group}"))
        assert {d: c["rewards"][d] for d in GROUPS[group]} == GROUPS[group]
    c = validate(make_cfg("rewards=aligned", "rewards.td=swarm"))
    assert c["rewards"]["td"] == "swarm" and c["rewards"]["er"] == "swarm"


def test_bad_dqn_values_refused_with_the_key(make_cfg) -> None:
    with pytest.raises(ConfigError, match=r"learner\.replay_ratio=0\.0"):
        validate(make_cfg("learner=dqn", "learner.replay_ratio=0.0"))


@pytest.mark.parametrize(
    "override, match",
    [
        ("env.N=0", r"env\.N=0"),
        ("env.M=100", r"env\.M=100"),
        ("env.p_request=1.5", r"env\.p_request"),
        ("env.S_L=11", r"env\.S_L=11"),
        ("env.v=0", r"env\.v=0"),
        ("learner.beta=2.0", r"learner\.beta=2\.0"),
        ("learner.explore.epsilon=-0.1", r"learner\.explore\.epsilon"),
        ("train.episodes=0", r"train\.episodes=0"),
        ("eval.every=0", r"eval\.every=0"),
        ("algo.dc=teleport", r"algo\.dc='teleport'"),
        ("rewards.ap=weekly", r"rewards\.ap"),
        ("rewards.td=never", r"rewards\.td='never'"),
        ("rewards.er=team_spirit", r"rewards\.er='team_spirit'"),
        ("learner.explore.decay=1.5", r"learner\.explore\.decay=1\.5"),
        ("learner.explore.guide=-0.1", r"learner\.explore\.guide=-0\.1"),
        ("env.T=7", r"env\.T=7"),
        (
            "env.no_swarm_mode=all",
            r"env\.no_swarm_mode='all': must be one of \['followers_only', 'every_uav', 'swarm_ge",
        ),
        ("env.tile=corner", r"env\.tile='corner': must be one of \['origin', 'centred'\]"),
    ],
)
def test_bad_values_refused_with_the_key(make_cfg, override: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        validate(make_cfg(override))


@pytest.mark.parametrize("override", ["env.nonsense=1", "train.episodes=many", "learner.beta=x"])
def test_unknown_keys_and_wrong_types_refused_by_hydra(make_cfg, override: str) -> None:
    with pytest.raises(ConfigCompositionException):
        make_cfg(override)


def test_cli_prints_one_line_for_a_bad_value(tmp_path: Path) -> None:
    r = _run_cli(["env=tiny", "env.N=0", f"hydra.run.dir={tmp_path}"], tmp_path)
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [lines[-1]] and "env.N=0" in lines[-1]


def test_algorithms_compose(make_cfg) -> None:
    c = validate(make_cfg("algo=no_swarm"))
    assert c["env"]["no_swarm"] and c["algo"]["td"] == "never"
    assert validate(make_cfg("algo=fixed_swarm"))["algo"]["dc"] == "stay"
    assert validate(make_cfg("algo=greedy"))["algo"]["lt"] == "greedy"


def test_swarm_geometry_through_the_coordinator(make_cfg) -> None:
    """algo.no_swarm=true + env.no_swarm_mode=swarm_geometry: the swarm lattice, the coordinator
    fixes DC = stay and TD = never, and a greedy episode neither switches nor delegates."""
    from rldc.run.experiment import build, run_episode

    c = validate(make_cfg("algo=greedy", "algo.no_swarm=true", "env.no_swarm_mode=swarm_geometry"))
    sim, coord, _ = build(c)
    assert sim.sc.no_swarm and not sim.sc.flat and sim.masks["mask_lt"].shape[-1] == 4
    assert (coord.sources["dc"], coord.sources["td"], coord.sources["lt"]) == (
        "stay", "never", "greedy"
    )  # fmt: skip
    recs: list = []
    res = run_episode(sim, coord, seed=1, epsilon=0.0, learn=False, on_record=recs.append)
    assert len(recs) == c["train"]["slots"] and res["ee_mean"] > 0
    assert not any(r["phi"].any() or r["dc_switch"].any() or r["e_tx_F"].any() for r in recs)
    assert sum(int(r["drop_no_app"].sum()) for r in recs) > 0  # lacked types are dropped


# --------------------------------------------------------------------------- eval CLI
def test_rldc_eval_reads_a_saved_policy(make_cfg, tmp_path: Path) -> None:
    summary = train(make_cfg("algo=greedy"), tmp_path)
    res = evaluate_run(tmp_path, episodes=2)
    # a fixed policy on the same evaluation seeds reproduces the run's own evaluation
    assert res["eval_ee"] == pytest.approx(summary["eval_ee"])
    assert json.loads((tmp_path / "eval_episodes-2.json").read_text())["eval_episodes"] == 2
    r = subprocess.run([sys.executable, "-m", "rldc.cli.evaluate", f"run={tmp_path / 'nope'}"],
                       capture_output=True, text=True, cwd=REPO)  # fmt: skip
    assert r.returncode == 2 and "no checkpoint" in r.stderr


def test_rldc_eval_anchor_acts_as_the_heuristic_at_a_huge_margin(make_cfg, tmp_path: Path) -> None:
    """``anchor`` at evaluation: a margin no Q gap passes gives the greedy heuristic's episodes
    (the same rules streams); the default keeps the run's own margin (0: the learned policy)."""
    train(make_cfg("learner=dqn", "learner.hidden=[8]", "learner.warmup=8",
                   "learner.batch_size=8", "train.episodes=2"), tmp_path)  # fmt: skip
    greedy = train(make_cfg("algo=greedy"), tmp_path / "greedy")
    res = evaluate_run(tmp_path, episodes=2, anchor=1e12)
    assert res["eval_ee"] == pytest.approx(greedy["eval_ee"], rel=1e-12)
    assert res["anchor"] == 1e12 and Path(res["path"]).name == "eval_anchor-1e+12+episodes-2.json"
    own = evaluate_run(tmp_path, episodes=2)
    assert own["anchor"] == 0.0 and own["eval_ee"] != pytest.approx(greedy["eval_ee"])
    r = subprocess.run([sys.executable, "-m", "rldc.cli.evaluate", f"run={tmp_path}", "anchor=-1"],
                       capture_output=True, text=True, cwd=REPO)  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.strip() == "rldc-eval: anchor='-1': must be a finite number >= 0 (0: off)"


def test_a_run_saved_with_flat_exploration_keys_evaluates_and_resumes(make_cfg, tmp_path):
    """A run whose saved config holds the exploration settings flat (learner.epsilon, ...,
    learner.anchor) is read with them in learner.explore: rldc-eval evaluates it and
    train.resume continues it (its checkpoint's fingerprint is the flat config's)."""
    from rldc.cli.train import _plain, compose_config, resume_config
    from rldc.run.checkpoint import config_fingerprint
    from rldc.run.config import complete
    from rldc.run.experiment import RESUMABLE_KEYS

    run = tmp_path / "run"
    summary = train(validate(make_cfg("train.episodes=2", "learner.explore.epsilon=0.3")), run)
    for name in ("config.json", "summary.json"):  # the settings as a flat-keyed run saved them
        data = json.loads((run / name).read_text())
        c = data if name == "config.json" else data["config"]
        ex = c["learner"].pop("explore")
        c["learner"].update(epsilon=ex["epsilon"], epsilon_start=ex["epsilon_start"],
                            epsilon_decay=ex["decay"], guide=ex["guide"],
                            anchor=ex["anchor"])  # fmt: skip
        (run / name).write_text(json.dumps(data))
    flat = json.loads((run / "config.json").read_text())
    meta, _ = load_checkpoint(run / "checkpoint.pt")
    assert meta["fingerprint"] == config_fingerprint(flat, ignore=RESUMABLE_KEYS)
    assert evaluate_run(run)["eval_ee"] == pytest.approx(summary["eval_ee"], rel=1e-12)
    over = [f"train.resume={run}", "train.episodes=3"]
    c = validate(complete(resume_config(_plain(compose_config(over)), over, run)))
    assert c["learner"]["explore"]["epsilon"] == 0.3 and "epsilon" not in c["learner"]
    assert train(c, run)["train_episodes"] == 3
