"""Compare algorithms across sweep directories: one markdown row per (algo, learner, setting).

    python scripts/compare.py runs/sweeps/baselines runs/sweeps/dqn_paper [...]

Each row: evaluation E^effi mean ± 95% CI over seeds (Student t), the seeds, the training slot
budget per run, mean wall time and training throughput. Settings that differ from the defaults
(learner.state, env.follower_motion, env size) are shown in the "setting" column.
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from rldc.analysis.sweeps import load_runs
from rldc.run.stats import mean_ci

SETTING_KEYS = ("env.M", "env.K", "learner.state", "env.follower_motion", "train.batch_envs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", nargs="+")
    args = ap.parse_args()
    groups: dict[tuple, list] = defaultdict(list)
    for sweep in args.sweeps:
        for run in load_runs(sweep):
            f = run.flat
            setting = ", ".join(f"{k.split('.')[-1]}={f[k]}" for k in SETTING_KEYS if k in f)
            groups[(f["algo.name"], f["learner.kind"], setting)].append(run)
    print(
        "| algo | learner | setting | eval E^effi (bit/J) | seeds | slots/run | wall (s) "
        "| slots/s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for (algo, kind, setting), runs in sorted(groups.items(), key=lambda kv: kv[0]):
        est = mean_ci(r.value for r in runs)
        seeds = ",".join(str(r.seed) for r in sorted(runs, key=lambda r: r.seed))
        slots = runs[0].summary["train_slots"]
        wall = np.mean([r.summary["wall_s"] for r in runs])
        sps = np.mean([r.summary["slots_per_s"] for r in runs])
        print(f"| {algo} | {kind} | {setting} | {est.fmt()} | {seeds} | {slots} | {wall:.0f} | "
              f"{sps:.0f} |")  # fmt: skip


if __name__ == "__main__":
    main()
