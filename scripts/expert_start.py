"""learner=dqfd start directories from learner=expert runs (rldc.analysis.expert.export_start):
each run's heads.pt and its checkpoint's labels as labels.npz, in OUT/seed-<seed>.

    python scripts/expert_start.py runs/expert_lt1/*/ --out runs/dqfd_start
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rldc.analysis.expert import export_start


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories of learner=expert")
    ap.add_argument("--out", required=True, help="directory of the start directories")
    args = ap.parse_args(argv)
    try:
        for run in args.runs:
            seed = json.loads((Path(run) / "summary.json").read_text())["seed"]
            print(export_start(run, Path(args.out) / f"seed-{seed}"))
    except (ValueError, OSError, KeyError) as err:
        print(f"expert_start: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
