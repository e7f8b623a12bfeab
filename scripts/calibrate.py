"""Demand calibration: time-average E^effi of the fixed policies against the demand parameters.

    python scripts/calibrate.py [--episodes 20] [--p 0.1 0.25 0.5 1.0]

Prints the markdown table of :func:`rldc.analysis.calibration.table` (docs/model.md, "Demand
calibration").
"""

from __future__ import annotations

import argparse
import time

from rldc.analysis.calibration import table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--p", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0])
    args = ap.parse_args()
    if args.episodes < 1 or not all(0.0 < p <= 1.0 for p in args.p):
        raise SystemExit("calibrate: --episodes must be >= 1 and every --p in (0, 1]")
    t0 = time.perf_counter()
    print(table(args.p, args.episodes))
    print(f"\n{args.episodes} episodes x 100 slots per cell; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
