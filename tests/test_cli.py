"""rldc-train / rldc-eval as a user types them (few, tiny subprocesses)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from rldc.run.checkpoint import load_checkpoint

from .conftest import REPO

CRASH = str(REPO / "tests" / "crash_train.py")
TINY = ["env=tiny", "train.slots=10", "eval.episodes=2", "eval.every=2", "progress=off"]


def _env(extra: dict | None = None) -> dict:
    path = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path, **(extra or {})}


def _train(
    args: list[str], cwd: Path, extra: dict | None = None, crash_after: int | None = None
) -> subprocess.CompletedProcess:
    """rldc-train; with ``crash_after=N`` killed right after episode N (tests/crash_train.py)."""
    cmd = ["-m", "rldc.cli.train"] if crash_after is None else [CRASH, str(crash_after)]
    return subprocess.run([sys.executable, *cmd, *args], cwd=cwd, env=_env(extra),
                          capture_output=True, text=True, timeout=300)  # fmt: skip


def _lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def test_run_lifecycle(tmp_path: Path) -> None:
    """Existing run refused; refused resume one line, run unchanged; resume alone continues with
    the saved config and writes only there; overwrite starts afresh; bad keys are one line."""
    args = [*TINY, "train.episodes=3", "train.checkpoint_every=1"]
    r = _train(args, tmp_path, crash_after=2)
    assert r.returncode == 3, r.stderr
    (run,) = (tmp_path / "runs" / "default").iterdir()
    assert "=" not in run.name and "," not in run.name
    assert load_checkpoint(run / "checkpoint.pt")[1]["state"]["episode"] == 2

    r = _train(args, tmp_path)  # the same command again
    assert r.returncode == 2 and len(_lines(r.stderr)) == 1 and "already holds a run" in r.stderr

    before = _snapshot(run)
    rel = f"runs/default/{run.name}"
    r = _train([f"train.resume={rel}", "env=tiny", "env.K=100", "env.S_L=1"], tmp_path)
    assert r.returncode == 2 and _lines(r.stderr) == [
        f"rldc-train: cannot resume {rel}: env.K: 60 in the run, 100 now; "
        "env.S_L: 6 in the run, 1 now"
    ], r.stderr
    assert _snapshot(run) == before

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = _train([f"train.resume={run}"], elsewhere)  # resume alone, from another directory
    assert r.returncode == 0, r.stderr
    assert list(elsewhere.iterdir()) == []  # no runs/default/default, no .hydra
    summary = json.loads((run / "summary.json").read_text())
    assert summary["train_episodes"] == 3 and summary["config"]["env"]["K"] == 60
    last = _lines(r.stdout + r.stderr)[-1]
    assert f"rldc-train train.resume={run}" in last and f"rldc-eval run={run}" in last

    r = _train([f"train.resume={tmp_path / 'nope'}"], elsewhere)
    assert r.returncode == 2 and len(_lines(r.stderr)) == 1 and "no such directory" in r.stderr
    assert not (tmp_path / "nope").exists() and list(elsewhere.iterdir()) == []

    r = _train([*args, "train.overwrite=true"], tmp_path)
    assert r.returncode == 0, r.stderr
    assert len(list(run.glob("events.out.tfevents.*"))) == 1

    r = _train(["env.k=5"], tmp_path)
    assert r.returncode == 2
    assert _lines(r.stderr) == ["rldc-train: config error: unknown config key env.k "
                                "(did you mean env.K?)"]  # fmt: skip


def test_sweep_validates_first_isolates_failures_and_reruns(tmp_path: Path) -> None:
    sweep = tmp_path / "sw"
    common = ["-m", *TINY, "train.episodes=2", f"hydra.sweep.dir={sweep}"]
    r = _train([*common, "env.S_L=11,1,2"], tmp_path)
    assert r.returncode == 2 and not sweep.exists(), r.stderr
    assert _lines(r.stderr)[-1].startswith("env.S_L=11: must be")

    r = _train([*common, "seed=0,1"], tmp_path)
    assert r.returncode == 0, r.stderr
    job0, job1 = sorted(p for p in sweep.iterdir() if p.is_dir())
    before = _snapshot(job0)
    (job1 / "summary.json").unlink()  # job 1 "was killed": its resume hits a corrupt checkpoint
    (job1 / "checkpoint.pt").write_bytes(b"garbage")

    r = _train([*common, "seed=0,1,2"], tmp_path)
    assert r.returncode == 1
    assert "finished earlier, skipped" in r.stdout + r.stderr

    def run_files(snap: dict) -> dict:  # Hydra's .hydra/ and log are rewritten per launch
        return {k: v for k, v in snap.items() if not k.startswith((".hydra", "train.log"))}

    assert run_files(_snapshot(job0)) == run_files(before)  # skipped: untouched
    assert "1 of 3 sweep jobs failed" in r.stderr and job1.name in r.stderr
    assert "corrupt" in r.stderr
    (job2,) = [p for p in sweep.iterdir() if p.name.startswith("2_")]
    assert (job2 / "summary.json").exists()  # the failure did not stop the next job
    table = (sweep / "sweep_table.md").read_text()  # printed and written at the end
    assert "| 1 | seed=1 | failed: " in table and table in r.stdout
    assert "| 0 | seed=0 | " in table and "| 2 | seed=2 | " in table
    assert table.count("bit/J over 2 episodes") == 2


def test_sigterm_checkpoints_and_prints_the_resume_command(tmp_path: Path) -> None:
    run = tmp_path / "run"
    args = [*TINY, "train.episodes=100000", "train.checkpoint_every=1000", f"hydra.run.dir={run}"]
    p = subprocess.Popen([sys.executable, "-m", "rldc.cli.train", *args], cwd=tmp_path, env=_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.time() + 120

    def logged() -> bool:  # a row past the header: the loop (and its signal handler) runs
        f = run / "metrics.csv"
        return f.exists() and len(f.read_text().splitlines()) > 1

    while not logged() and time.time() < deadline and p.poll() is None:
        time.sleep(0.2)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 143, err
    assert "Traceback" not in err and "continue with: rldc-train train.resume=run" in err
    episode = load_checkpoint(run / "checkpoint.pt")[1]["state"]["episode"]
    assert 0 < episode < 100000 and f"after episode {episode}" in err


def test_rldc_eval_cli(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "rldc.cli.evaluate", "--help"], env=_env(),
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0 and "env.<key>" in r.stdout and "first=" in r.stdout
    r = subprocess.run([sys.executable, "-m", "rldc.cli.evaluate", f"run={tmp_path}", "episodes=0"],
                       env=_env(), capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2 and _lines(r.stderr) == [
        "rldc-eval: episodes='0': must be an integer >= 1"
    ]


def test_wheel_ships_the_configs(tmp_path: Path) -> None:
    """The built wheel holds every config file (CI also installs it and trains from /tmp)."""
    pytest.importorskip("setuptools")
    src = tmp_path / "src"  # build from a copy: an in-tree build leaves build/ and *.egg-info
    for name in ("rldc", "conf"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, src / name)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-q", "-w", str(tmp_path), str(src)], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    if r.returncode != 0 and "No module named pip" in r.stderr:
        pytest.skip("pip is not available")
    assert r.returncode == 0, r.stderr
    (wheel,) = tmp_path.glob("rldc-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    conf = REPO / "conf"  # shipped as the package rldc.conf
    wanted = {f"rldc/conf/{p.relative_to(conf)}" for p in conf.rglob("*.yaml")}
    wanted |= {"rldc/py.typed", "rldc/conf/__init__.py"}
    assert wanted and wanted <= names, sorted(wanted - names)


def _main_train(args: list[str], capsys) -> tuple[int, str, str]:
    from rldc.cli import train as cli

    try:
        cli.main(args)
        code = 0
    except SystemExit as err:
        code = int(err.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_a_flat_exploration_key_is_refused_naming_its_group(tmp_path: Path, capsys) -> None:
    """The exploration settings live in learner.explore: a flat key is one line naming the key
    now, exit 2, nothing written (rldc-train and rldc-eval alike)."""
    from rldc.cli import evaluate

    out = tmp_path / "run"
    for old, now in [("learner.epsilon", "learner.explore.epsilon"),
                     ("learner.epsilon_start", "learner.explore.epsilon_start"),
                     ("learner.epsilon_decay", "learner.explore.decay"),
                     ("learner.guide", "learner.explore.guide"),
                     ("learner.anchor", "learner.explore.anchor")]:  # fmt: skip
        code, _, err = _main_train([*TINY, f"{old}=0.5", f"hydra.run.dir={out}"], capsys)
        assert code == 2 and _lines(err) == [f"rldc-train: config error: {old} is now {now}"]
    assert not out.exists()
    assert evaluate.main([f"run={out}", "learner.anchor=0.5"]) == 2
    assert _lines(capsys.readouterr().err) == [
        "rldc-eval: learner.anchor is now learner.explore.anchor"
    ]


def test_help_lists_groups_and_keys_without_torch() -> None:
    code = (
        "import sys; from rldc.cli.train import main; main(['-h']); print('torch' in sys.modules)"
    )
    r = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True,
                       timeout=60)  # fmt: skip
    assert r.returncode == 0, r.stderr
    *page, torch_loaded = r.stdout.splitlines()
    assert torch_loaded == "False"  # the page needs no torch (5 s of imports on 2 cores)
    text = "\n".join(page)
    for group, choices in [("env", "paper*, capacity_bound, large"), ("learner", "tabular*")]:
        assert any(ln.split()[:1] == [group] and choices in ln for ln in page), group
    for key in ("seed=", "train.episodes=", "train.resume=", "eval.episodes=", "env.<key>=",
                "learner.explore.<key>=", "threads="):  # fmt: skip
        assert f"\n  {key}" in text, key
    assert "_schema" not in text and "$" not in text


def test_multirun_cfg_prints_each_jobs_config(capsys) -> None:
    code, out, err = _main_train(["-m", "--cfg", "job", "seed=0,1", "env=tiny"], capsys)
    assert code == 0 and "Traceback" not in err, err
    _, job0, job1 = out.split("# job ")
    assert job0.startswith("0: seed=0 env=tiny\n") and job1.startswith("1: seed=1 env=tiny\n")
    import yaml

    assert yaml.safe_load(job1.split("\n", 1)[1])["seed"] == 1
    assert yaml.safe_load(job0.split("\n", 1)[1])["env"]["K"] == 60


def test_slurm_without_slurm_is_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))  # no sbatch, no srun
    code, out, err = _main_train(["-m", "seed=0,1", "hydra/launcher=slurm",
                                  f"hydra.sweep.dir={tmp_path / 'sw'}"], capsys)  # fmt: skip
    assert code == 2 and _lines(err) == [
        "rldc-train: config error: hydra/launcher=slurm needs Slurm's sbatch and srun on PATH "
        "(not found): run the sweep on a Slurm login node, or here with hydra/launcher=local"
    ]
    assert not (tmp_path / "sw").exists()


def test_local_launcher_runs_one_job_per_core_of_threads() -> None:
    from omegaconf import OmegaConf

    from rldc.cli.train import compose_config, usable_cpus

    for threads in (1, 2, 64):
        cfg = compose_config(["hydra/launcher=local", f"threads={threads}"])
        jobs = OmegaConf.select(cfg, "hydra.launcher.n_jobs")
        assert jobs == max(1, usable_cpus() // threads)


def test_sweep_table_names_each_job_and_its_interval(tmp_path: Path) -> None:
    from rldc.run.callbacks import TABLE, write_sweep_table

    jobs = [["env=tiny", "seed=0"], ["env=tiny", "seed=1"], ["env=tiny", "seed=2"]]
    for i, (job, result) in enumerate(zip(jobs, [(941.2, 12.3, 5), (900.0, 0.0, 1), None])):
        d = tmp_path / f"{i}_job"
        (d / ".hydra").mkdir(parents=True)
        (d / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in job))
        if result is None:
            (d / "failed.txt").write_text("env.K=0: must be >= 1\n")
        else:
            mean, half, n = result
            summary = {"eval_ee_mean": mean, "eval_ee_ci95": half, "eval_episodes": n}
            (d / "summary.json").write_text(json.dumps(summary))
    text = write_sweep_table(tmp_path, [*jobs, ["env=tiny", "seed=3"]])
    assert (tmp_path / TABLE).read_text() == text
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert rows == [
        "| 0 | seed=0 | 941.20 +- 12.30 bit/J over 5 episodes |",
        "| 1 | seed=1 | 900.00 bit/J, no interval (1 episode) |",
        "| 2 | seed=2 | failed: env.K=0: must be >= 1 |",
        "| 3 | seed=3 | no result (the job did not start) |",
    ]
    assert "every job: env=tiny" in text


def test_rldc_eval_takes_rldc_trains_grammar(tmp_path: Path, capsys) -> None:
    from rldc.cli import evaluate
    from rldc.run.experiment import train

    run = tmp_path / "run"
    tiny = {"M": 2, "N": 4, "K": 60, "W": 900.0}
    train({"env": tiny, "train": {"episodes": 1, "slots": 5}, "eval": {"episodes": 1},
           "progress": "off", "tensorboard": False}, run)  # fmt: skip
    capsys.readouterr()
    args = [f"run={run}", "eval.episodes=1", "learner.explore.anchor=0", "env=tiny"]
    assert evaluate.main(args) == 0
    out = capsys.readouterr().out
    assert "no interval (1 episode)" in out and "eval_anchor-0+episodes-1.json" in out
    assert evaluate.main([f"run={run}", "episodes=1", "anchor=0.0"]) == 0  # the same file
    assert f"{run}/eval_anchor-0+episodes-1.json" in capsys.readouterr().out
    assert evaluate.main([f"run={run}", "episodes=1", "env.v=30"]) == 0
    assert "eval_env.v-30.0+episodes-1.json" in capsys.readouterr().out
    for bad, line in [
        ("seed=1", "rldc-eval: unknown argument 'seed': use run=, eval.episodes= (episodes=), "
                   "first=, learner.explore.anchor= (anchor=), env=<choice> or env.<key>="),
        ("eval.episodes=1,2", "rldc-eval: eval.episodes=1,2: rldc-eval evaluates one setting "
                              "(sweep with a shell loop)"),
        ("env=nope", "rldc-eval: env=nope: no such option (available: capacity_bound, large, "
                     "paper, tiny, xlarge)"),
    ]:  # fmt: skip
        assert evaluate.main([f"run={run}", bad]) == 2
        assert _lines(capsys.readouterr().err) == [line]


@pytest.mark.parametrize(
    "override, line",
    [
        ("env.K=0", "env.K=0: must be an integer >= 1 in a run"),
        ("env.M=0", "env.M=0: must be an integer >= 1"),
        ("env.N=0", "env.N=0: must be an integer >= 1"),
        ("env.C=0", "env.C=0: must be an integer >= 1"),
        ("env.S_F=0", "env.S_F=0: must be an integer >= 1"),
        ("env.T=0", "env.T=0: must be left to train.slots=10"),
        ("train.slots=0", "train.slots=0: must be an integer >= 1"),
        ("env.W=0", "env.W=0.0: must be a finite number > 0"),
    ],
)
def test_degenerate_scenario_refused_in_one_line(
    override: str, line: str, tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    code, out, err = _main_train([*TINY, "train.episodes=1", override], capsys)
    assert code == 2 and len(_lines(err)) == 1, err
    assert err.startswith(f"rldc-train: config error: {line}"), err
    assert not list(tmp_path.rglob("summary.json")) and not list(tmp_path.rglob("checkpoint.pt"))
