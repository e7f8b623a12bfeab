"""Compare this tree's simulator with another git revision's: records bit-identical, speed ratios.

The other revision is checked out into a temporary git worktree; both trees run the same worker
(this file, ``--worker``) in subprocesses, interleaved round by round so that both see the same
load. The worker steps each benchmark scenario with actions drawn from the WHOLE action space
(masked choices included, so refusals, conflicts, returns and switches all occur), saves every
slot record, and times ``Simulator.step`` (B = 1 and B = 16 at paper scale) and tabular and DQN
training (``bench_train``-style: B = 16). Exit status 1 when a record differs.

Usage:
  python benchmarks/bench_revisions.py --against HEAD~1           # records + speed (about 2 min)
  python benchmarks/bench_revisions.py --against 1de8b82 --rounds 5
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# name -> Scenario overrides; seeds and slots are fixed so both revisions see the same inputs.
SCENARIOS: dict[str, dict] = {
    "paper": {},
    "tiny": dict(M=2, N=4, K=60, W=600.0, C=4, S_L=3, S_F=2, T=20),
    "followers_only": dict(no_swarm=True),
    "every_uav": dict(no_swarm=True, no_swarm_mode="every_uav"),
    "swarm_geometry": dict(no_swarm=True, no_swarm_mode="swarm_geometry"),
    "literal_tx_roundtrip": dict(
        follower_motion="literal", count_delegation_tx=True, return_round_trip=True
    ),
    "stay_centred_hotspot": dict(
        leader_stay=True, follower_stay=True, tile="centred", layout="hotspot"
    ),
    "low_energy": dict(E_max=60e3, E_unit=6e3),
    "large": dict(M=10, N=90, K=10000, W=11200.0, l_over_q=4),
}
SLOTS = 60


def _imports():
    # An editable install's import hook would fill modules missing from an old tree with this
    # tree's: drop it, so that each worker imports only the tree on its PYTHONPATH.
    sys.meta_path[:] = [
        f
        for f in sys.meta_path
        if "editable" not in getattr(f, "__name__", type(f).__name__).lower()
    ]
    for name in [m for m in sys.modules if m == "rldc" or m.startswith("rldc.")]:
        del sys.modules[name]
    try:  # this layout
        from rldc.model.scenario import Scenario
        from rldc.sim.simulator import Simulator
    except ImportError:  # before the model/sim split
        from rldc.envs.simulator import Simulator
        from rldc.scenario import Scenario
    tree = Path(os.environ["PYTHONPATH"].split(os.pathsep)[0]).resolve()
    where = Path(sys.modules[Simulator.__module__].__file__).resolve()
    if tree not in where.parents:
        raise SystemExit(f"worker imported {where}, outside the tree {tree}")
    return Scenario, Simulator


def _any_actions(rng: np.random.Generator, sim, n: dict) -> dict:
    """Uniform over each decision's whole range (masks ignored)."""
    B, M, N = sim.B, sim.M, sim.N
    return {k: rng.integers(0, n[k], size=(B, M if k in ("er", "ap", "lt") else N)) for k in n}


def _counts(sim) -> dict:
    n = getattr(sim, "_action_n", None)
    return dict(n) if n is not None else dict(sim.sc.action_counts)


def worker_records(out: Path) -> None:
    Scenario, Simulator = _imports()
    arrays = {}
    for name, over in SCENARIOS.items():
        for B in (1, 4):
            if name == "large" and B == 4:
                continue
            sim = Simulator(Scenario(**over), batch_size=B, seed=7)
            n = _counts(sim)
            rng = np.random.default_rng(11)
            obs = sim.reset(seed=3)
            for t in range(SLOTS if name != "large" else 15):
                if t % 3 == 2:  # every third slot: masked-valid actions (fewer refusals)
                    act = {}
                    for k in n:
                        m = obs[f"mask_{k}"]
                        g = rng.random(m.shape) * m
                        act[k] = g.argmax(axis=-1)
                else:
                    act = _any_actions(rng, sim, n)
                rec = sim.step(act)
                for f, v in rec.items():
                    arrays[f"{name}/B{B}/{t}/{f}"] = np.asarray(v)
                obs = sim.observe()
                if sim.done:
                    obs = sim.reset()
    np.savez_compressed(out, **arrays)


def worker_speed(out: Path) -> None:
    Scenario, Simulator = _imports()
    res = {}
    for B, slots in ((1, 3000), (16, 600)):
        sim = Simulator(Scenario(), batch_size=B, seed=0)
        rng = np.random.default_rng(0)
        n = _counts(sim)
        obs = sim.reset(seed=0)
        times = []
        for _ in range(slots):
            act = {}
            for k in n:
                m = obs[f"mask_{k}"]
                act[k] = (rng.random(m.shape) * m).argmax(axis=-1)
            t0 = time.perf_counter()
            sim.step(act)
            times.append(time.perf_counter() - t0)
            obs = sim.observe()
            if sim.done:
                obs = sim.reset()
        res[f"step_B{B}_us"] = statistics.median(times[200:]) * 1e6
    res["tabular_slots_per_s"] = _training_speed("tabular", 6)
    res["dqn_slots_per_s"] = _training_speed("dqn", 2)
    out.write_text(json.dumps(res))


def _training_speed(learner: str, episodes: int) -> float:
    """Training env-slots/s of ``learner`` (RLDC, all six decisions learned, B = 16, the paper
    scenario), as the run's own summary reports it (``slots_per_s``), through the CLI of the
    checked-out revision (tabular: printed states, shared tables; dqn: its defaults, 1 thread)."""
    with tempfile.TemporaryDirectory() as tmp:
        mod = "rldc.cli.train" if Path("rldc/cli/train.py").exists() else "rldc.train"
        over = [f"learner={learner}", "train.batch_envs=16", f"train.episodes={episodes}",
                "eval.every=100", "eval.episodes=1", "progress=off", "tensorboard=false",
                f"hydra.run.dir={tmp}/run"]  # fmt: skip
        subprocess.run([sys.executable, "-m", mod, *over], check=True, capture_output=True)
        return float(json.loads((Path(tmp) / "run" / "summary.json").read_text())["slots_per_s"])


def _run_worker(tree: Path, kind: str, out: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(tree), OMP_NUM_THREADS="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", kind, "--out", str(out)]
    r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"worker {kind} in {tree} failed:\n{r.stderr[-3000:]}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--against", default="HEAD", help="git revision to compare with")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved speed rounds")
    ap.add_argument("--no-speed", action="store_true")
    ap.add_argument("--worker", choices=["records", "speed"], help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        (worker_records if a.worker == "records" else worker_speed)(a.out)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "worktree", "add", "--detach", str(old), a.against],
                       cwd=ROOT, check=True, capture_output=True)  # fmt: skip
        try:
            _run_worker(ROOT, "records", Path(tmp) / "new.npz")
            _run_worker(old, "records", Path(tmp) / "old.npz")
            new, prev = np.load(Path(tmp) / "new.npz"), np.load(Path(tmp) / "old.npz")
            keys_new, keys_old = set(new.files), set(prev.files)
            diff = [k for k in sorted(keys_new & keys_old)
                    if not np.array_equal(new[k], prev[k], equal_nan=True)
                    or new[k].dtype != prev[k].dtype]  # fmt: skip
            only = sorted(keys_new ^ keys_old)
            print(f"records: {len(keys_new & keys_old)} arrays compared over {len(SCENARIOS)} "
                  f"scenarios; {len(diff)} differ; {len(only)} in one revision only")  # fmt: skip
            for k in diff[:10] + only[:10]:
                print("  differs:" if k in diff else "  only in one:", k)
            if not a.no_speed:
                rows: dict[str, dict[str, list[float]]] = {"new": {}, "old": {}}
                for _ in range(a.rounds):
                    for tag, tree in (("new", ROOT), ("old", old)):
                        f = Path(tmp) / f"{tag}.json"
                        _run_worker(tree, "speed", f)
                        for k, v in json.loads(f.read_text()).items():
                            rows[tag].setdefault(k, []).append(v)
                print(f"speed against {a.against} (median of {a.rounds} interleaved rounds):")
                for k in rows["new"]:
                    n_, o_ = statistics.median(rows["new"][k]), statistics.median(rows["old"][k])
                    better = o_ / n_ if k.endswith("_us") else n_ / o_
                    print(f"  {k:>22}: this tree {n_:10.1f}   {a.against} {o_:10.1f}   "
                          f"speed-up x{better:.2f}")  # fmt: skip
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(old)], cwd=ROOT,
                           capture_output=True)  # fmt: skip
    return 1 if diff or only else 0


if __name__ == "__main__":
    sys.exit(main())
