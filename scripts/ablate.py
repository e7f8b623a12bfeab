"""Ablations of RLDC: run (optionally) and summarise the ``experiment=ablation`` sweep.

    python scripts/ablate.py --run [--preset ablation_quick] [OVERRIDE ...]  # run, summarise
    python scripts/ablate.py runs/sweeps/ablation                             # summarise only

The sweep (conf/experiment/ablation.yaml) replaces each learned decision in turn by a fixed
rule
(er=threshold, ap=popularity, lt=random, dc=stay, ft=random, td=always, td=never) next to the
full RLDC, over training seeds. The summary is the change in efficiency vs the full RLDC, paired
over seeds with a 95% t interval: ``<name>.csv``, a bar chart ``<name>.png`` (into ``--out``,
default the sweep directory) and a markdown table on stdout. ``scripts/report.py`` includes the
same table in docs/results.md.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).absolute().parent.parent
sys.path.insert(0, str(ROOT))

from rldc.analysis import plots, sweeps  # noqa: E402


def summarise(sweep_dir: Path, out: Path | None = None) -> str:
    runs = sweeps.load_runs(sweep_dir)
    if not runs:
        raise SystemExit(f"ablate.py: no finished runs under {sweep_dir}")
    info = sweeps.infer_sweep(runs)
    if info.kind != "ablation":
        raise SystemExit(f"ablate.py: {sweep_dir} is a {info.kind} sweep, not an ablation")
    rows = sweeps.ablation_rows(sweeps.aggregate(runs, info))
    name = sweeps.sweep_meta(sweep_dir, runs).name
    out = out or sweep_dir
    sweeps.write_ablation_csv(rows, out / f"{name}.csv")
    plots.plot_ablation(rows, out / f"{name}.png")
    lines = ["| variant | E^effi (bit/J) | Δ vs full RLDC (paired, 95% CI) | significant |",
             "|---|---|---|---|"]  # fmt: skip
    for r in rows:
        full = r.label.startswith(sweeps.FULL_LABEL)
        lines.append(
            f"| {r.label} | {r.est.fmt()} | {'—' if full else r.delta.fmt()} | "
            f"{'—' if full else ('yes' if r.significant else 'no')} |"
        )
    return "\n".join(lines) + f"\n\nwrote {out / (name + '.csv')} and {out / (name + '.png')}\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_dir", nargs="?", type=Path, help="default: runs/sweeps/<preset>")
    p.add_argument("--preset", default="ablation", help="ablation | ablation_quick | ablation_ci")
    p.add_argument("--run", action="store_true", help="launch the sweep first (rldc-train -m)")
    p.add_argument("--out", type=Path, default=None)
    a, overrides = p.parse_known_args(argv)
    if a.sweep_dir is not None and "=" in str(a.sweep_dir):  # an override, not a directory
        overrides.insert(0, str(a.sweep_dir))
        a.sweep_dir = None
    sweep = a.sweep_dir or Path("runs/sweeps") / a.preset
    if a.run:
        cmd = [sys.executable, "-m", "rldc.cli.train", "-m", f"experiment={a.preset}",
               f"hydra.sweep.dir={sweep.resolve()}", *overrides]  # fmt: skip
        print("+", " ".join(cmd), flush=True)
        subprocess.run(cmd, check=True)
    elif overrides:
        raise SystemExit(f"ablate.py: unknown arguments {overrides} (overrides need --run)")
    print(summarise(sweep, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
