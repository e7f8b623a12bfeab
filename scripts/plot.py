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

from rldc.analysis.report import plot_sweep


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweep_dir", help="a directory holding run directories (summary.json)")
    p.add_argument("--out", help="output directory (default: the sweep directory)")
    p.add_argument("--name", help="file stem (default: the runs' config name)")
    a = p.parse_args(argv)
    try:
        png, csv, info, points, runs = plot_sweep(a.sweep_dir, a.out, a.name)
    except ValueError as err:
        raise SystemExit(f"plot.py: {err}") from None
    swept = info.x_key or "algo.*"
    print(
        f"{len(runs)} runs, {info.kind}: swept {swept}"
        + (f", series by {', '.join(info.series_keys)}" if info.series_keys else "")
    )
    print(f"wrote {png}\nwrote {csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
