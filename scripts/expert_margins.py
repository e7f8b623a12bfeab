"""learner=expert runs' heads with each head's margin chosen again (learner.decision_margins, on
the run's validation episodes; rldc.analysis.expert.rechoose_margins), then their test episodes.

    python scripts/expert_margins.py runs/expert_ltft/*/ --values 0 25 50 100 200 300 400
"""

from __future__ import annotations

import argparse
import json
import sys

from rldc.analysis.expert import rechoose_margins


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="finished learner=expert run directories")
    ap.add_argument("--values", type=float, nargs="+", required=True,
                    help="each head's candidate margins (bit/J over the horizon)")  # fmt: skip
    ap.add_argument("--episodes", type=int, help="test episodes 0..N-1 (default: the run's)")
    ap.add_argument("--validation", type=int, help="validation episodes (default: the run's)")
    args = ap.parse_args(argv)
    for run in args.runs:
        try:
            out = rechoose_margins(
                run, args.values, episodes=args.episodes, validation_episodes=args.validation
            )
        except (ValueError, OSError) as err:
            print(f"expert_margins: {err}", file=sys.stderr)
            return 2
        out.pop("values")
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
