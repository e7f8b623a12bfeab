"""The Fig. 2 systems (RLDC, fixed swarm, no swarm) each played by one strong player: per system
E^effi, per pair the paired ratio, and the paper's order claims (rldc.analysis.systems).

    python scripts/systems_table.py runs/expert_lt1/*/ runs/expert_fig2/*/ runs/fig2_planner/*/
"""

from __future__ import annotations

import argparse
import sys

from rldc.analysis.systems import pair_rows, system_claims, system_rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="finished runs (rldc, fixed_swarm, no_swarm, rollout)")
    args = ap.parse_args(argv)
    try:
        rows, pairs = system_rows(args.runs), pair_rows(args.runs)
    except ValueError as err:
        print(f"systems_table: {err}", file=sys.stderr)
        return 2
    print("| player | system | seeds | episodes | E^effi (bit/J) | 95% CI over | greedy (bit/J) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        g = f"{r['greedy']:.1f}" if r["greedy"] == r["greedy"] else "-"
        print(f"| {r['player']} | {r['system']} | {r['seeds']} | {r['episodes']} "
              f"| {r['ee']:.1f} +- {r['ci95']:.1f} | {r['over']} | {g} |")  # fmt: skip
    print("\n| player | better / worse | episodes | mean of per-episode ratios |")
    print("|---|---|---|---|")
    for p in pairs:
        print(f"| {p['player']} | {p['better']} / {p['worse']} | {p['episodes']} "
              f"| {p['ratio']:.3f} +- {p['ci95']:.3f} |")  # fmt: skip
    print("\n| claim | verdict | significance | evidence |")
    print("|---|---|---|---|")
    for c in system_claims(rows):
        print(f"| {c.figure}: {c.claim} | {c.verdict} | {c.significance} | {c.evidence} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
