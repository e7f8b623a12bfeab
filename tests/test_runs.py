"""Runs a researcher can trust, through the Python API: resume checks, overwrite, partial configs,
signals, disk errors, evaluation on other scenarios and seeds, the confidence interval."""

from __future__ import annotations

import errno
import json
import math
import os
import re
import signal
from pathlib import Path

import numpy as np
import pytest

from rldc.model.scenario import Scenario
from rldc.run import experiment as X
from rldc.run import loop as XL
from rldc.run import rundir as XD
from rldc.run.checkpoint import load_checkpoint
from rldc.run.config import Config, ConfigError, TrainConfig, complete, safe_name
from rldc.run.experiment import Interrupted, RunError, ci95, evaluate_run, train
from rldc.run.stats import mean_ci

from .conftest import REPO

TINY_ENV = {"M": 2, "N": 4, "K": 60, "W": 900.0}
TINY = {
    "env": TINY_ENV,
    "train": {"episodes": 3, "slots": 10},
    "eval": {"episodes": 2, "every": 2},
    "progress": "off",
    "tensorboard": False,
}


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def _with(base: dict, **train: object) -> dict:
    c = json.loads(json.dumps(base))
    c["train"].update(train)
    return c


# ------------------------------------------------------------------ item 1: resume checked first
def test_refused_resume_names_each_key_and_leaves_the_run_unchanged(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train(TINY, run)
    before = _snapshot(run)
    bad = _with(TINY, resume=str(run))
    bad["env"] = {**TINY_ENV, "K": 100}
    bad["learner"] = {"kind": "tabular", "beta": 0.2}
    with pytest.raises(RunError) as info:
        train(bad, run)
    msg = str(info.value)
    assert "\n" not in msg
    assert "env.K: 60 in the run, 100 now" in msg and "learner.beta: 0.1 in the run, 0.2 now" in msg
    assert "fingerprint" not in msg
    assert _snapshot(run) == before  # config.json included


def test_resume_may_extend_the_budget(tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert train(TINY, run)["train_budgets"] == [3]
    s = train(_with(TINY, episodes=5, resume=str(run)), run)
    assert s["train_episodes"] == 5
    assert json.loads((run / "config.json").read_text())["train"]["episodes"] == 5
    # the run says both budgets, the first one first; a resume within a budget adds none
    assert s["train_budgets"] == [3, 5] and s["train_unit"] == "episode"
    assert json.loads((run / "summary.json").read_text())["train_budgets"] == [3, 5]


# ------------------------------------------------------------------ item 2: no silent overwrite
def test_existing_run_refused_unless_overwrite(tmp_path: Path) -> None:
    run = tmp_path / "run"
    cfg = {**TINY, "tensorboard": True}
    train(cfg, run)
    before = _snapshot(run)
    with pytest.raises(RunError, match=r"already holds a run.*train\.resume=.*train\.overwrite"):
        train(cfg, run)
    assert _snapshot(run) == before
    (run / "notes.txt").write_text("mine")
    train(_with(cfg, overwrite=True), run)
    assert len(list(run.glob("events.out.tfevents.*"))) == 1  # old events removed, not stacked
    assert (run / "notes.txt").read_text() == "mine"  # only the run's own files go


# ------------------------------------------------------------------ item 4: names
@pytest.mark.parametrize(
    "text, name",
    [
        ("env-large+seed-1", "env-large+seed-1"),
        ("env=large,seed=1", "env-large-seed-1"),
        ("learner.hidden-[64,64]", "learner.hidden-64-64"),
        ("hydra/launcher-joblib", "hydra_launcher-joblib"),
        ("x-'a b'", "x-ab"),
    ],
)
def test_safe_names(text: str, name: str) -> None:
    assert safe_name(text) == name
    assert re.fullmatch(r"[A-Za-z0-9._+@-]+", safe_name(text))


def test_long_names_are_cut_with_a_digest_of_the_whole() -> None:
    """A long path among the overrides would exceed the file system's 255-byte name limit."""
    from rldc.run.config import NAME_MAX

    long_a = "learner.start=" + "runs/x/" * 60
    long_b = long_a[:-1] + "y"
    a, b = safe_name(long_a), safe_name(long_b)
    assert len(a) == len(b) == NAME_MAX and a != b and a == safe_name(long_a)
    assert a.startswith("learner.start-runs_x_") and re.fullmatch(r"[A-Za-z0-9._+@-]+", a)
    short = "seed=1," * 28  # NAME_MAX characters once made safe: kept whole
    assert safe_name(short) == short.replace("=", "-").replace(",", "-")
    from hydra.core.override_parser.overrides_parser import OverridesParser

    OverridesParser.create().parse_override(f"train.resume=runs/{a}")  # pastes unquoted


# ------------------------------------------------------------------ item 6: signals
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_checkpoints_and_resume_is_exact(tmp_path: Path, monkeypatch, sig) -> None:
    full = train(_with(TINY, episodes=4), tmp_path / "full")
    real = XL.run_episode
    calls = {"n": 0}

    def episode(*args, **kwargs):
        res = real(*args, **kwargs)
        if kwargs.get("learn"):
            calls["n"] += 1
            if calls["n"] == 2:
                os.kill(os.getpid(), sig)  # arrives mid-run, like Ctrl-C or Slurm's SIGTERM
        return res

    monkeypatch.setattr(XL, "run_episode", episode)
    cut = tmp_path / "cut"
    handlers = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    with pytest.raises(Interrupted) as info:
        train(_with(TINY, episodes=4, checkpoint_every=0), cut)
    assert info.value.exit_code == 128 + sig and info.value.episode == 2
    assert load_checkpoint(cut / "checkpoint.pt")[1]["state"]["episode"] == 2
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == handlers
    monkeypatch.setattr(XL, "run_episode", real)
    resumed = train(_with(TINY, episodes=4, checkpoint_every=0, resume=str(cut)), cut)
    for key in ("eval_ee", "eval_history", "train_slots", "table_sizes"):
        assert resumed[key] == full[key], key
    assert resumed["train_budgets"] == [4]  # resumed within its budget: one budget


# ------------------------------------------------------------------ item 7: one clear line
def test_full_disk_keeps_the_last_checkpoint(tmp_path: Path, monkeypatch) -> None:
    real = X.ckpt.save_checkpoint
    calls = {"n": 0}

    def save(path, payload, *, meta):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(path) + ".tmp")
        real(path, payload, meta=meta)

    monkeypatch.setattr(X.ckpt, "save_checkpoint", save)
    run = tmp_path / "run"
    with pytest.raises(RunError) as info:
        train(_with(TINY, episodes=4, checkpoint_every=2), run)
    msg = str(info.value)
    assert "no space left on device" in msg and "episode 2" in msg and "train.resume=" in msg
    assert "\n" not in msg
    assert load_checkpoint(run / "checkpoint.pt")[1]["state"]["episode"] == 2


def test_read_only_directory_is_one_line(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setattr(XD.os, "access", lambda path, mode: False)  # root ignores chmod
    with pytest.raises(RunError, match=r"cannot write to .*read-only"):
        train(TINY, tmp_path / "ro" / "run")
    assert not (tmp_path / "ro").exists()


def test_cuda_without_cuda_is_one_line(tmp_path: Path) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(ConfigError, match=r"device='cuda': CUDA is not available.*device=cpu"):
        train({**TINY, "device": "cuda"}, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    "cfg, hint",
    [
        ({"env": {"k": 5}}, "env.k (did you mean env.K?)"),
        ({"train": {"episode": 5}}, "train.episode (did you mean train.episodes?)"),
        (
            {"learner": {"kind": "dqn", "hiden": [8]}},
            "learner.hiden (did you mean learner.hidden?)",
        ),
    ],
)
def test_unknown_key_suggests_the_closest(cfg: dict, hint: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(hint)):
        complete(cfg)


# ------------------------------------------------------------------ item 9: evaluation
def test_evaluate_on_other_scenario_and_seeds_never_overwrites(tmp_path: Path) -> None:
    run = tmp_path / "run"
    greedy = {"name": "greedy", "er": "threshold", "ap": "popularity", "lt": "greedy", "dc": "stay",
              "ft": "greedy", "td": "greedy"}  # fmt: skip
    s = train({**TINY, "algo": greedy}, run)
    own = evaluate_run(run)
    assert own["eval_ee"] == pytest.approx(s["eval_ee"])  # the run's own seeds
    other = evaluate_run(run, 2, first=7, env={"K": 90, "v": 20.0})
    again = evaluate_run(run, 2, first=7)
    names = sorted(p.name for p in run.glob("eval_*.json"))
    assert names == [
        "eval_env.K-90+env.v-20.0+episodes-2+first-7.json",
        "eval_episodes-2+first-7.json",
        "eval_episodes-2.json",
    ]
    assert other["eval_ee"] != again["eval_ee"] != own["eval_ee"]
    assert json.loads((run / "eval_episodes-2.json").read_text())["eval_ee"] == own["eval_ee"]
    with pytest.raises(ConfigError, match=r"episodes=0: must be an integer >= 1"):
        evaluate_run(run, 0)
    with pytest.raises(ConfigError, match=r"env.N=1"):
        evaluate_run(run, 1, env={"N": 1})


# ------------------------------------------------------------------ item 11: one interval
def test_summary_interval_is_student_t(tmp_path: Path) -> None:
    v = [1.0, 2.0, 4.0, 8.0, 9.0]
    assert ci95(v) == pytest.approx(2.776 * np.std(v, ddof=1) / math.sqrt(5), rel=1e-3)
    assert ci95(v) == mean_ci(v).ci95 and ci95([3.0]) == 0.0
    s = train(_with({**TINY, "eval": {"episodes": 5, "every": 3}}, episodes=1), tmp_path / "r")
    assert s["eval_ee_ci95"] == pytest.approx(mean_ci(s["eval_ee"]).ci95)


def test_the_one_interval_against_hand_computed_student_t() -> None:
    """n = 5: sd = sqrt(2), t(0.975, 4) = 2.776; Welch with equal variances and sizes: df = 8."""
    import importlib.util

    import rldc.run.stats as RS

    assert importlib.util.find_spec("rldc.analysis.stats") is None  # one stats module
    assert X.ci95 is RS.ci95  # one definition
    e = RS.mean_ci([2.0, 4.0, 4.0, 4.0, 6.0])
    assert (e.mean, e.n) == (4.0, 5) and e.std == pytest.approx(math.sqrt(2.0), rel=1e-12)
    assert e.ci95 == pytest.approx(2.776 * math.sqrt(2.0) / math.sqrt(5.0), rel=1e-12)
    w = RS.welch([2.0, 4.0, 4.0, 4.0, 6.0], [0.0, 2.0, 2.0, 2.0, 4.0])
    assert w.mean == 2.0 and w.ci95 == pytest.approx(2.306 * math.sqrt(0.8), rel=1e-12)
    assert RS.paired({0: 3.0, 1: 5.0, 2: 4.0}, {0: 1.0, 1: 3.0, 2: 2.0}).ci95 == 0.0


# ------------------------------------------------------------------ loading a run back
def test_load_run_reproduces_the_runs_own_evaluation(tmp_path: Path) -> None:
    """B = 2 training environments: the rebuilt policy evaluates (B = 1) exactly as the run's
    final evaluation did, through load_run and through evaluate_run."""
    run = tmp_path / "r"
    s = train(_with(TINY, batch_envs=2), run)
    loaded = X.load_run(run)
    assert loaded.sim.B == 2 and loaded.state["episode"] == 3 and loaded.config == s["config"]
    values = X.evaluate(*loaded.evaluator(), 2, loaded.rngs)
    assert values == s["eval_ee"]
    assert evaluate_run(run)["eval_ee"] == s["eval_ee"]


def test_deviation_study_through_load_run(tmp_path: Path) -> None:
    """Before re-learning, the frozen policy is the run's: its evaluation is the run's own, and
    the share of evaluation decisions in states the tables hold is 1 - the run's final
    eval_unseen/unseen_<d>."""
    from rldc.analysis.deviation import deviation_study
    from rldc.run.writers import read_metrics_csv

    run = tmp_path / "r"
    s = train(_with(TINY, batch_envs=2), run)
    res = deviation_study(run, episodes=1, eval_episodes=2, decisions=["lt", "ft"])
    logged = read_metrics_csv(run)
    assert set(res["decisions"]) == {"lt", "ft"} and res["trained_episodes"] == 3
    for d, r in res["decisions"].items():
        assert r["ee_before_mean"] == pytest.approx(s["eval_ee_mean"], rel=1e-12), d
        unseen = logged[f"eval_unseen/unseen_{d}"][-1][1]
        assert r["eval_states_seen"] == pytest.approx(1.0 - unseen, abs=1e-12), d
    again = deviation_study(run, episodes=1, eval_episodes=2, decisions=["lt", "ft"])
    assert again["decisions"] == res["decisions"]  # deterministic; the run is left as it was


# ------------------------------------------------------------------ item 12: partial configs
def test_partial_mapping_and_dataclass_configs(tmp_path: Path) -> None:
    c = complete({"env": {"K": 70}})
    assert c["env"]["K"] == 70 and c["env"]["M"] == 3 and c["learner"]["kind"] == "tabular"
    assert c["env"]["T"] == c["train"]["slots"] == 100 and c["eval"]["episodes"] == 5
    assert complete({"learner": {"kind": "dqn"}})["learner"]["hidden"] == [256, 256]
    cfg = Config(
        env=Scenario(**TINY_ENV, T=5),
        train=TrainConfig(episodes=1, slots=5),
        progress="off",
        tensorboard=False,
    )
    cfg.learner = {"kind": "tabular"}
    s = train(cfg, tmp_path / "dc")
    assert s["train_slots"] == 5
    s = train({"env": TINY_ENV, "train": {"episodes": 1, "slots": 5}}, tmp_path / "map")
    assert s["train_episodes"] == 1 and s["config"]["eval"]["episodes"] == 5


def test_readme_python_example_runs(tmp_path: Path, monkeypatch) -> None:
    text = (REPO / "README.md").read_text()
    block = re.search(r"## Python API\n+```python\n(.*?)```", text, re.S)
    assert block, "README has a Python API example"
    monkeypatch.chdir(tmp_path)
    for _ in range(2):  # a second run of the snippet works too (it overwrites its own run)
        exec(compile(block.group(1), "README.md", "exec"), {})


def test_a_setting_added_at_its_old_behaviour_keeps_the_fingerprint() -> None:
    """A qmix run saved before learner.checkpoint_replay existed resumes: the key at its
    default leaves the fingerprint as it was, another value changes it."""
    from rldc.run.rundir import run_meta

    c = complete({"learner": {"kind": "qmix"}})
    old = {**c, "learner": {k: v for k, v in c["learner"].items() if k != "checkpoint_replay"}}
    lean = {**c, "learner": {**c["learner"], "checkpoint_replay": False}}
    assert c["learner"]["checkpoint_replay"] is True
    fp = [run_meta(x)["fingerprint"] for x in (c, old, lean)]
    assert fp[0] == fp[1] != fp[2]
