"""External baseline table: TorchRL IQL (examples/torchrl_iql.py) against rldc's DQN and greedy.

Every method gets the same env-slot budget (``slots`` per episode x ``episodes``) on the paper
scenario, ``seeds`` training seeds, and is evaluated greedily on the same ``eval`` episodes
(``rldc.run.seeds.eval_seed(i)``). Per method: mean over seeds of the seed's mean evaluation
E^effi (bit/J), with a Student-t 95% interval over seeds. Usage::

    python examples/compare_iql.py --episodes 100 --seeds 0 1 2 --out runs/compare_iql
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from torchrl_iql import config, train  # noqa: E402

from rldc.run.stats import mean_ci  # noqa: E402

IQL_VARIANTS = {
    "TorchRL IQL (features, team, factored)": ["env.obs=features", "env.reward=team"],
    "TorchRL IQL (features, decisions, factored)": ["env.obs=features", "env.reward=decisions"],
}


# rldc's own arms at the same budget: the default DQN, the best configuration of
# docs/comparison.md (scripts/comparison.sh's BEST) and the greedy heuristic.
RLDC_ARMS = (
    ("rldc DQN", ["learner=dqn"]),
    ("rldc DQN best", ["learner=dqn", "rewards=aligned", "learner.explore.guide=1.0",
                       "learner.explore.epsilon_start=0.3", "learner.sigma=0.5",
                       "learner.dueling=true"]),
    ("greedy", ["algo=greedy"]),
)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--slots", type=int, default=100)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--eval", type=int, default=10)
    ap.add_argument("--out", default="runs/compare_iql")
    ap.add_argument("--variants", nargs="*", default=list(IQL_VARIANTS))
    args = ap.parse_args()
    out = Path(args.out)
    budget = args.episodes * args.slots
    rows: dict[str, list[float]] = {}
    for seed in args.seeds:
        for label in args.variants:
            tag = label.split("(")[1][:-1].replace(", ", "_")
            ov = IQL_VARIANTS[label] + [
                f"seed={seed}", f"train.env_slots={budget}", f"train.slots={args.slots}",
                f"eval.episodes={args.eval}", f"out={out}/iql_{tag}_{seed}",
            ]  # fmt: skip
            rows.setdefault(label, []).append(train(config(ov))["eval_ee_mean"])
            print(label, seed, rows[label][-1], flush=True)
        for label, extra in RLDC_ARMS:
            run = out / f"{label.replace(' ', '_')}_{seed}"
            cmd = [
                sys.executable, "-m", "rldc.cli.train", *extra, f"seed={seed}",
                f"train.episodes={args.episodes}", f"train.slots={args.slots}",
                f"eval.episodes={args.eval}", f"eval.every={args.episodes}",
                "tensorboard=false", "progress=off", f"hydra.run.dir={run}",
            ]  # fmt: skip
            subprocess.run(cmd, check=True, env={**os.environ})
            rows.setdefault(label, []).append(
                json.loads((run / "summary.json").read_text())["eval_ee_mean"]
            )
            print(label, seed, rows[label][-1], flush=True)
    lines = [
        f"| method | eval E^effi (bit/J), mean ± 95% t-CI, {len(args.seeds)} seeds | per seed |",
        "| --- | --- | --- |",
    ]
    for label, v in rows.items():
        lines.append(f"| {label} | {mean_ci(v).fmt(1)} | {', '.join(f'{x:.1f}' for x in v)} |")
    table = "\n".join(lines)
    (out / "table.md").write_text(table + "\n")
    (out / "results.json").write_text(json.dumps({"budget_env_slots": budget, "rows": rows}))
    print(table)


if __name__ == "__main__":
    main()
