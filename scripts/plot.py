"""Plot a sweep: ``python scripts/plot.py <sweep dir> [--out DIR] [--name NAME]``.

Reads every run's summary.json under the sweep directory, infers the swept parameter from the
configs (the keys that vary besides seed and algo), groups the runs by algorithm, swept value and
any further swept key (Fig. 4: q), and writes ``<NAME>.png`` (mean over seeds with a 95% CI band,
the paper's axes and legend names) and ``<NAME>.csv`` (the numbers) into ``--out`` (default: the
sweep directory). An ablation sweep (only algo.* varies) gives a bar chart of the change vs full
RLDC. NAME defaults to the runs' ``name`` (e.g. fig2).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).absolute().parent.parent))

from rldc.analysis import plots, sweeps  # noqa: E402


def plot_sweep(sweep_dir: str | Path, out: str | Path | None = None, name: str | None = None):
    """Write the PNG and CSV of a sweep; return (png, csv, info, points, runs)."""
    runs = sweeps.load_runs(sweep_dir)
    if not runs:
        raise SystemExit(f"plot.py: no finished runs (summary.json) under {sweep_dir}")
    info = sweeps.infer_sweep(runs)
    points = sweeps.aggregate(runs, info)
    out_dir = Path(out) if out else Path(sweep_dir)
    stem = name or sweeps.sweep_meta(sweep_dir, runs).name
    png, csv = out_dir / f"{stem}.png", out_dir / f"{stem}.csv"
    if info.kind == "ablation":
        rows = sweeps.ablation_rows(points)
        sweeps.write_ablation_csv(rows, csv)
        plots.plot_ablation(rows, png)
    elif info.x_key is None:
        raise SystemExit(f"plot.py: nothing varies across the runs under {sweep_dir}")
    else:
        sweeps.write_points_csv(points, info, csv)
        plots.plot_points(points, info, png)
    return png, csv, info, points, runs


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_dir", help="a directory holding run directories (summary.json)")
    p.add_argument("--out", help="output directory (default: the sweep directory)")
    p.add_argument("--name", help="file stem (default: the runs' config name)")
    a = p.parse_args(argv)
    png, csv, info, points, runs = plot_sweep(a.sweep_dir, a.out, a.name)
    swept = info.x_key or "algo.*"
    print(
        f"{len(runs)} runs, {info.kind}: swept {swept}"
        + (f", series by {', '.join(info.series_keys)}" if info.series_keys else "")
    )
    print(f"wrote {png}\nwrote {csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
