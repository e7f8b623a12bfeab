"""Write docs/results.md: per sweep the figure, its table, budget, wall time, command, and the
paper's claims checked against the numbers.

    python scripts/report.py [SWEEP_DIR ...] [--deviation JSON ...] [--out docs/results.md]
                             [--figures docs/figures]

Each SWEEP_DIR (default: whichever of runs/sweeps/{fig2,fig3,fig4,ablation} exist, else their
_quick variants) is read with rldc.analysis.sweeps: the figure kind (Fig. 2/3/4, ablation) is
inferred from what the runs' configs vary. Figures and CSVs go to --figures; the markdown links
them relatively. Claims are marked **held** / **not held** from the point estimates, with a
separate significance column (95% intervals over training seeds; see rldc/analysis/claims.py for
each criterion). The page is :func:`rldc.analysis.report.build_report`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rldc.analysis.report import build_report, default_sweeps


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("sweeps", nargs="*", type=Path, help="sweep directories")
    p.add_argument("--deviation", nargs="*", type=Path, default=[], help="deviation.json files")
    p.add_argument("--out", type=Path, default=Path("docs/results.md"))
    p.add_argument("--figures", type=Path, default=None, help="default: <out dir>/figures")
    a = p.parse_args(argv)
    sweep_dirs = a.sweeps or default_sweeps()
    if not sweep_dirs and not a.deviation:
        raise SystemExit("report.py: no sweep directories given and none under runs/sweeps")
    fig_dir = a.figures or a.out.parent / "figures"
    try:
        build_report(sweep_dirs, a.deviation, a.out, fig_dir, argv)
    except ValueError as err:
        raise SystemExit(f"report.py: {err}") from None
    print(f"wrote {a.out} ({len(sweep_dirs)} sweeps, {len(a.deviation)} deviation studies)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
