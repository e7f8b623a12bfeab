"""One head fitted on the pooled labels of several learner=expert runs (rldc.analysis.expert):
the margin chosen on validation episodes, then the test episodes against greedy.

    python scripts/expert_refit.py runs/expert_lt1/*/ [--members 1] [--hidden 128] [--epochs 30]
        [--target gain]
"""

from __future__ import annotations

import argparse
import json
import sys

from rldc.analysis.expert import refit_pooled


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories of learner=expert (one system)")
    ap.add_argument("--decision", default="lt")
    ap.add_argument("--members", type=int, default=1)
    ap.add_argument("--hidden", type=int, default=128)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--margins", type=float, nargs="+", default=[0.0, 25.0, 50.0, 100.0])
    ap.add_argument("--episodes", type=int, default=200, help="test episodes 0..N-1")
    ap.add_argument(
        "--target",
        default="gain",
        choices=["gain", "shrunk"],
        help="fit the gains, or the gains shrunk towards 0 by their SE",
    )
    args = ap.parse_args(argv)
    try:
        out = refit_pooled(args.runs, decision=args.decision, members=args.members,
                           hidden=args.hidden, epochs=args.epochs, margins=args.margins,
                           episodes=args.episodes, target=args.target)  # fmt: skip
    except (ValueError, OSError) as err:
        print(f"expert_refit: {err}", file=sys.stderr)
        return 2
    out.pop("values")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
