"""Experiment presets, launchers, sweeps read back (plot.py, report.py, ablate.py), TensorBoard
hparams of sweep runs, and the deviation study. Tiny budgets: the *_ci presets (seconds each)."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

import rldc
from rldc.analysis.claims import claims_for
from rldc.analysis.deviation import DeviationLearner
from rldc.analysis.sweeps import (
    FULL_LABEL,
    TIMING,
    aggregate,
    infer_sweep,
    load_runs,
    read_points_csv,
)
from rldc.cli.train import CONFIG_DIR
from rldc.run.stats import mean_ci, paired, spearman, t975

ROOT = Path(rldc.__file__).absolute().parent.parent  # the tree under test (also for subprocesses)
SCRIPTS = ROOT / "scripts"
PY = sys.executable

# The documented sweeps of every preset (conf/experiment/*.yaml, docs/experiments.md).
FIG2_K = "1900,1600,1300,1000,700,400,100"
ALGOS = "rldc,fixed_swarm,no_swarm"
EXPECTED = {
    "fig2": {"env.K": FIG2_K, "algo": ALGOS, "seed": "0,1,2"},
    "fig3": {"env.K": 500, "env.v": "10,15,20,25,30,40,50", "algo": ALGOS, "seed": "0,1,2"},
    "fig4": {
        "env.K": 500,
        "env.q": "25,50,75",
        "env.S_L": "1,2,3,4,5,6,7,8,9,10",
        "algo": "rldc",
        "seed": "0,1,2",
    },
    "fig2_quick": {"env.K": "1900,1300,700,100", "algo": ALGOS, "seed": "0,1"},
    "fig3_quick": {"env.K": 500, "env.v": "10,15,20,30,50", "algo": ALGOS, "seed": "0,1"},
    "fig4_quick": {
        "env.K": 500,
        "env.q": "25,50,75",
        "env.S_L": "1,4,7,10",
        "algo": "rldc",
        "seed": "0,1",
    },
    "fig2_ci": {"env.K": "400,100", "algo": ALGOS, "seed": "0,1"},
    "fig3_ci": {"env.K": 500, "env.v": "10,20,50", "algo": ALGOS, "seed": "0"},
    "fig4_ci": {"env.K": 500, "env.q": "25,50,75", "env.S_L": "1,10", "algo": "rldc", "seed": 0},
}
SENS = {
    "env": "paper,capacity_bound",
    "env.no_swarm_mode": "followers_only,every_uav,swarm_geometry",
    "algo": "random,greedy",
    "env.follower_motion": "physical,literal",
    "env.l_over_q": "2,3,4",
}
EXPECTED.update({
    "sensitivity": {**SENS, "seed": "0,1,2"},
    "sensitivity_quick": {**SENS, "seed": 0},
    "sensitivity_ci": {**SENS, "env.follower_motion": "physical", "env.l_over_q": 3, "seed": 0},
})  # fmt: skip
ABLATION_VARIANTS = [
    {"name": "rldc"},
    {"name": "er_threshold", "er": "threshold"},
    {"name": "ap_popularity", "ap": "popularity"},
    {"name": "lt_random", "lt": "random"},
    {"name": "dc_stay", "dc": "stay"},
    {"name": "ft_random", "ft": "random"},
    {"name": "td_always", "td": "always"},
    {"name": "td_never", "td": "never"},
]
BUDGETS = {  # name: (train.episodes, train.slots, eval.episodes)
    "fig2": (150, 100, 5),
    "fig3": (150, 100, 5),
    "fig4": (100, 100, 5),
    "ablation": (300, 100, 5),
    "fig2_quick": (100, 100, 5),
    "fig3_quick": (100, 100, 5),
    "fig4_quick": (100, 100, 5),
    "ablation_quick": (150, 100, 5),
    "fig2_ci": (2, 10, 2),
    "fig3_ci": (2, 10, 2),
    "fig4_ci": (2, 10, 2),
    "ablation_ci": (2, 10, 2),
    "sensitivity": (1, 100, 10),
    "sensitivity_quick": (1, 50, 5),
}


def _compose(overrides: list[str], hydra: bool = True):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=hydra)


def _norm(v) -> str:
    return str(v).replace(" ", "").replace("\n", "")


def _budget_applies() -> None:
    """The presets' own values must win over conf/config.yaml's (the defaults-list order)."""
    cfg = _compose(["experiment=fig2_ci"])
    if cfg.train.episodes != 2 or cfg.name != "fig2_ci":
        pytest.fail(
            "experiment presets do not override conf/config.yaml (train.episodes="
            f"{cfg.train.episodes}, name={cfg.name}): list `_self_` before "
            "`optional experiment: null` in conf/config.yaml's defaults"
        )


# ------------------------------------------------------------------------------- compose


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_preset_sweeps_as_documented(name):
    cfg = _compose([f"experiment={name}"])
    params = {k: _norm(v) for k, v in cfg.hydra.sweeper.params.items()}
    assert params == {k: _norm(v) for k, v in EXPECTED[name].items()}
    assert cfg.name == name
    assert cfg.hydra.sweep.dir == f"runs/sweeps/{name}"
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher")
    assert cfg.hydra.launcher.n_jobs == 2 and cfg.threads == 1
    assert cfg.hydra.callbacks.sweep_timer._target_ == "rldc.run.callbacks.SweepTimer"


@pytest.mark.parametrize("name", ["ablation", "ablation_quick", "ablation_ci"])
def test_ablation_sweep_variants(name):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    cfg = _compose([f"experiment={name}"])
    params = dict(cfg.hydra.sweeper.params)
    assert set(params) == {"env.K", "algo", "++algo", "seed"}
    assert _norm(params["seed"]) == {"ablation": "0,1,2", "ablation_quick": "0,1"}.get(name, "0")
    (ov,) = OverridesParser.create().parse_overrides([f"++algo={params['++algo']}"])
    assert [dict(v) for v in ov.sweep_iterator()] == ABLATION_VARIANTS
    assert cfg.name == name


@pytest.mark.parametrize("name", sorted(BUDGETS))
def test_preset_budgets(name):
    _budget_applies()
    cfg = _compose([f"experiment={name}"])
    assert (cfg.train.episodes, cfg.train.slots, cfg.eval.episodes) == BUDGETS[name]
    assert cfg.env.T == cfg.train.slots and cfg.env.W == 2500.0


def test_preset_overrides_compose():
    """learner=dqn, other launchers and a swept value can be added on the command line."""
    cfg = _compose(["experiment=fig2", "learner=dqn"])
    assert cfg.learner.kind == "dqn" and cfg.hydra.sweeper.params["env.K"] == FIG2_K
    slurm = _compose(["experiment=fig3", "hydra/launcher=slurm"])
    assert slurm.hydra.launcher._target_.endswith("SlurmLauncher")
    assert slurm.hydra.launcher.cpus_per_task == 1 and "n_jobs" not in slurm.hydra.launcher
    local = _compose(["experiment=fig4", "hydra/launcher=submitit_local"])
    assert local.hydra.launcher._target_.endswith("LocalLauncher")
    fig4 = _compose(["experiment=fig4", "env.q=25"])
    assert (fig4.env.q, fig4.env.l_over_q, fig4.env.W) == (25.0, 3, 2500.0)  # l = 3q = 75 m


def test_capacity_bound_binds():
    """env=capacity_bound (K = 5,000, p_request = 1): greedy followers overflow their computing
    capacity (f_F T_hov < 8 requests a cell), the paper's demand almost never does."""
    from rldc.run.config import validate
    from rldc.run.experiment import build, run_episode

    over = {}
    for env in ("paper", "capacity_bound"):
        cfg = _compose([f"env={env}", "algo=greedy", "train.slots=10"], False)
        c = validate(cfg)
        assert c["env"]["K"] == {"paper": 500, "capacity_bound": 5000}[env]
        sim, coord, _ = build(c)
        res = run_episode(sim, coord, seed=3, epsilon=0.0, learn=False)
        over[env] = res["record"]["record/overflow_tasks"]
    assert over["capacity_bound"] > 10 and over["paper"] < 1


def test_sensitivity_ci_runs_the_factorial(tmp_path):
    """sensitivity_ci through the CLI: 3 modes x 2 regimes x 2 policies, all without swarms."""
    sweep = _multirun(tmp_path, "sensitivity_ci")
    s = _summaries(sweep)
    got = {
        (
            x["config"]["env"]["no_swarm_mode"],
            x["config"]["env"]["p_request"],
            x["config"]["algo"]["name"],
        )
        for x in s
    }
    assert len(s) == 12 and got == {
        (m, p, a)
        for m in ("followers_only", "every_uav", "swarm_geometry")
        for p in (0.5, 1.0)
        for a in ("random", "greedy")
    }
    assert all(x["config"]["env"]["no_swarm"] and x["config"]["env"]["K"] == 60 for x in s)
    assert all(math.isfinite(x["eval_ee_mean"]) and x["eval_ee_mean"] > 0 for x in s)


def test_fig4_storage_masks():
    """Every S_L of Fig. 4 gives C(C, S_L) placements, all valid, and a learnable episode."""
    from rldc.run.config import validate
    from rldc.run.experiment import build, run_episode

    _budget_applies()
    for q in (25.0, 75.0):
        for s in range(1, 11):
            cfg = _compose([f"env.S_L={s}", f"env.q={q}", "train.slots=3", "env.K=200"], False)
            sim, coord, _ = build(validate(cfg))
            obs = sim.reset(seed=s)
            assert obs["mask_ap"].shape == (1, 3, math.comb(10, s)) and obs["mask_ap"].all()
            res = run_episode(sim, coord, seed=s, epsilon=0.5, learn=True)
            assert math.isfinite(res["ee_mean"])


# ------------------------------------------------------------------------------- sweeps


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _multirun(tmp: Path, preset: str, *extra: str) -> Path:
    sweep = tmp / preset
    cmd = [
        PY,
        "-m",
        "rldc.cli.train",
        "-m",
        f"experiment={preset}",
        f"hydra.sweep.dir={sweep}",
        *extra,
    ]
    r = subprocess.run(cmd, cwd=tmp, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return sweep


def _script(name: str, *args: str, cwd: Path) -> str:
    r = subprocess.run(
        [PY, str(SCRIPTS / name), *map(str, args)],
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    """fig2_ci, fig3_ci, fig4_ci and ablation_ci through the CLI (joblib, 2 jobs)."""
    _budget_applies()
    tmp = tmp_path_factory.mktemp("sweeps")
    return tmp, {p: _multirun(tmp, p) for p in ("fig2_ci", "fig3_ci", "fig4_ci", "ablation_ci")}


def _summaries(sweep: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted(sweep.rglob("summary.json"))]


def test_multirun_layout_and_timing(sweeps):
    tmp, dirs = sweeps
    sweep = dirs["fig2_ci"]
    runs = sorted(p.parent for p in sweep.rglob("summary.json"))
    assert len(runs) == 12  # 2 K x 3 algorithms x 2 seeds
    assert all(r.parent == sweep for r in runs)
    assert not (tmp / "runs").exists() and not (tmp / "outputs").exists()
    s = _summaries(sweep)
    assert {x["config"]["name"] for x in s} == {"fig2_ci"}
    assert {x["train_slots"] for x in s} == {20}
    assert {(x["config"]["env"]["K"], x["algo"], x["seed"]) for x in s} == {
        (k, a, sd) for k in (100, 400) for a in ALGOS.split(",") for sd in (0, 1)
    }
    timing = json.loads((sweep / TIMING).read_text())
    assert timing["wall_s"] > 0 and "Joblib" in timing["launcher"]
    ab = _summaries(dirs["ablation_ci"])
    assert sorted(x["config"]["algo"]["name"] for x in ab) == sorted(
        v["name"] for v in ABLATION_VARIANTS
    )


def test_plot_fig2_csv_matches_summaries(sweeps):
    tmp, dirs = sweeps
    out = tmp / "plots"
    stdout = _script("plot.py", dirs["fig2_ci"], "--out", out, cwd=tmp)
    assert "swept env.K" in stdout
    png, csvf = out / "fig2_ci.png", out / "fig2_ci.csv"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = read_points_csv(csvf)
    assert len(rows) == 6 and {r["series"] for r in rows} == {"RLDC", "Fixed swarm", "No swarm"}
    row = next(r for r in rows if r["algo"] == "fixed_swarm" and r["x"] == "400")
    vals = [
        x["eval_ee_mean"]
        for x in _summaries(dirs["fig2_ci"])
        if x["algo"] == "fixed_swarm" and x["config"]["env"]["K"] == 400
    ]
    assert len(vals) == 2 and int(row["n"]) == 2
    assert float(row["mean"]) == pytest.approx(np.mean(vals), rel=1e-12)
    assert float(row["ci95"]) == pytest.approx(12.706 * np.std(vals, ddof=1) / math.sqrt(2))


def test_plot_infers_fig3_fig4_ablation(sweeps):
    tmp, dirs = sweeps
    out = tmp / "plots"
    assert "fig3: swept env.v" in _script("plot.py", dirs["fig3_ci"], "--out", out, cwd=tmp)
    s4 = _script("plot.py", dirs["fig4_ci"], "--out", out, cwd=tmp)
    assert "fig4: swept env.S_L, series by env.q" in s4
    rows = read_points_csv(out / "fig4_ci.csv")
    assert {r["series"] for r in rows} == {f"RLDC, q = {q} m" for q in (25, 50, 75)}
    assert "ablation" in _script("ablate.py", dirs["ablation_ci"], "--out", out, cwd=tmp)
    with open(out / "ablation_ci.csv") as f:
        abl = {r["variant"]: r for r in csv.DictReader(f)}
    assert set(abl) == {
        FULL_LABEL,
        "er=threshold",
        "ap=popularity",
        "lt=random",
        "dc=stay",
        "ft=random",
        "td=always",
        "td=never",
    }
    assert float(abl[FULL_LABEL]["delta"]) == 0.0
    for name in ("fig3_ci", "fig4_ci", "ablation_ci"):
        assert (out / f"{name}.png").stat().st_size > 1000


def test_report_claims_from_numbers(sweeps):
    tmp, dirs = sweeps
    md = tmp / "docs" / "results.md"
    _script("report.py", *dirs.values(), "--out", md, cwd=tmp)
    text = md.read_text()
    for name in dirs:
        assert (tmp / "docs" / "figures" / f"{name}.png").exists()
        assert f"](figures/{name}.png)" in text
        assert f"Regenerate: `rldc-train -m experiment={name}`" in text
    assert "Fig. 2" in text and "Fig. 3" in text and "Fig. 4" in text and "Ablations" in text
    assert "sweep wall clock" in text and "sum of the runs' wall_s" in text
    # The claims' verdicts follow from the numbers.
    runs = load_runs(dirs["fig2_ci"])
    info = infer_sweep(runs)
    claims = claims_for(aggregate(runs, info), info)
    assert len(claims) == 6  # 3 trends + 3 orderings
    by = {c.claim: c for c in claims}
    mean = {}
    for x in _summaries(dirs["fig2_ci"]):
        mean.setdefault((x["algo"], x["config"]["env"]["K"]), []).append(x["eval_ee_mean"])
    m = {k: np.mean(v) for k, v in mean.items()}
    expect = all(m[("rldc", k)] > m[("fixed_swarm", k)] for k in (100, 400))
    assert by["RLDC > Fixed swarm"].held == expect
    rises = bool(m[("no_swarm", 400)] > m[("no_swarm", 100)])
    assert by["E^effi of No swarm rises with K"].held == rises
    for c in claims:
        assert f"| {c.claim} | {c.verdict} |" in text
        assert c.verdict in ("**held**", "**not held**")
    assert "q = 50 m beats q = 25 m and q = 75 m" in text
    assert "rises then falls with v" in text


def test_sweep_runs_carry_hparams(sweeps):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    _, dirs = sweeps
    for run in sorted(p.parent for p in dirs["fig4_ci"].rglob("summary.json"))[:2]:
        acc = EventAccumulator(str(run))
        acc.Reload()
        content = acc.PluginTagToContent("hparams")
        assert "_hparams_/session_start_info" in content
        data = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
        hp = data.session_start_info.hparams
        assert hp["env.S_L"].number_value in (1.0, 10.0) and hp["algo"].string_value == "rldc"
        assert "custom_scalars__config__" in acc.PluginTagToContent("custom_scalars")
        assert "eval/ee" in acc.Tags()["scalars"]


def test_submitit_local_launcher(tmp_path):
    _budget_applies()
    sweep = _multirun(
        tmp_path,
        "fig2_ci",
        "hydra/launcher=submitit_local",
        "env.K=100",
        "algo=no_swarm",
        "seed=0,1",
        "hydra.launcher.timeout_min=5",
    )
    s = _summaries(sweep)
    assert sorted(x["seed"] for x in s) == [0, 1] and {x["algo"] for x in s} == {"no_swarm"}
    assert (sweep / ".submitit").is_dir()
    assert "LocalLauncher" in json.loads((sweep / TIMING).read_text())["launcher"]


# ------------------------------------------------------------------------------- deviation


def test_deviation_tiny_run(tmp_path):
    run = tmp_path / "run"
    cmd = [
        PY,
        "-m",
        "rldc.cli.train",
        "env=tiny",
        "train.episodes=3",
        "train.slots=12",
        "eval.episodes=3",
        f"hydra.run.dir={run}",
        "progress=off",
        "tensorboard=false",
    ]
    r = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "dev"
    _script("deviation.py", run, "--episodes", 3, "--eval-episodes", 3, "--out", out, cwd=tmp_path)
    res = json.loads((out / "deviation.json").read_text())
    assert set(res["decisions"]) == {"er", "ap", "lt", "dc", "ft", "td"}
    for d, v in res["decisions"].items():
        assert math.isfinite(v["gap_mean"]) and math.isfinite(v["gap_ci95"]), d
        assert v["gap_mean"] == pytest.approx(np.mean(v["after"]) - np.mean(v["before"]))
        assert len(v["before"]) == len(v["after"]) == 3
    # Before re-learning, the frozen policy is the trained one: its evaluation is the run's own.
    summary = json.loads((run / "summary.json").read_text())
    for v in res["decisions"].values():
        assert v["ee_before_mean"] == pytest.approx(summary["eval_ee_mean"], rel=1e-9)
    assert "| ER |" in (out / "deviation.md").read_text()


def test_deviation_wrapper_updates_only_its_agent():
    from rldc.learners.tabular import TabularLearner

    rng = np.random.default_rng(0)
    inner = TabularLearner(3, 2, beta=0.5, sigma=0.9, q_over="independent", rng=rng)
    w = DeviationLearner(inner)
    state = np.zeros((1, 3, 2), dtype=np.int64)
    mask = np.ones((1, 3, 2), dtype=bool)
    args = (
        state,
        np.array([[1, 1, 1]]),
        np.array([[1.0, 2.0, 3.0]]),
        state,
        mask,
        np.ones((1, 3), dtype=bool),
        False,
    )
    w.update(*args)  # frozen: nothing learns, nothing recorded
    assert inner.size() == 0 and w.active_slots == 0
    w.agent, w.learning, w.epsilon = 1, True, 1.0
    w.update(*args)
    assert [len(t) for t in inner.q._tables] == [0, 1, 0]
    assert w.reward_sum == 2.0 and w.active_slots == 1
    keys = TabularLearner.keys(state)[0]
    for i in (0, 2):  # the others prefer action 0 ...
        inner.q._tables[i][keys[i]] = np.array([1.0, 0.0])
    inner.q._tables[1][keys[1]] = np.array([1.0, 0.0])
    acts = np.array([w.act(state, mask, 0.0)[0] for _ in range(60)])
    assert (acts[:, [0, 2]] == 0).all()  # ... and play it greedily, whatever epsilon
    assert set(acts[:, 1]) == {0, 1}  # the deviating agent explores
    w.learning = False
    assert (np.array([w.act(state, mask, 1.0)[0] for _ in range(20)]) == 0).all()


def test_statistics_helpers():
    e = mean_ci([1.0, 2.0, 3.0])
    assert e.mean == 2.0 and e.ci95 == pytest.approx(4.303 * 1.0 / math.sqrt(3))
    assert math.isnan(mean_ci([5.0]).ci95)
    assert spearman([1, 2, 3, 4], [10, 20, 15, 40]) == pytest.approx(0.8)
    assert t975(2.5) > t975(3) and t975(1000) == pytest.approx(1.962, abs=0.01)
    d = paired({0: 3.0, 1: 5.0}, {0: 1.0, 1: 2.0})
    assert d.mean == 2.5 and d.n == 2
