"""Sensitivity report: fixed swarm vs no swarm under the readings the paper leaves open.

    python scripts/sensitivity.py runs/sweeps/sensitivity runs/sweeps/sensitivity_swarm \
        --out docs/sensitivity.md --csv docs/figures/sensitivity.csv

The matching, the intervals and the page are :mod:`rldc.analysis.sensitivity`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rldc.analysis.sensitivity import report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweeps", nargs="+", help="sweep directories (no-swarm and swarm runs)")
    ap.add_argument("--out", default="docs/sensitivity.md", help="markdown page")
    ap.add_argument("--csv", default=None, help="per-run CSV (default: none)")
    ap.add_argument("--deep", action="append", default=[],
                    help="experiment=sensitivity_deep sweep (repeatable)")  # fmt: skip
    a = ap.parse_args(argv)
    try:
        print(report(a.sweeps, Path(a.out), Path(a.csv) if a.csv else None, a.deep))
    except ValueError as err:
        raise SystemExit(f"sensitivity.py: {err}") from None
    if a.csv:
        print(f"wrote {a.csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
