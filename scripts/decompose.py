"""Where the energy goes and what is served, per slot and per role (leader, follower, no-swarm
UAV), for a trained run or a fixed policy, evaluated greedily on the common evaluation seeds.

    python scripts/decompose.py runs/<run>                 # its config and final checkpoint
    python scripts/decompose.py algo=greedy                # a config (rldc-train overrides)
    python scripts/decompose.py algo=greedy algo.no_swarm=true env.no_swarm_mode=every_uav
    python scripts/decompose.py algo=greedy env=capacity_bound --episodes 10 --out table.md

Prints a markdown table (rldc.analysis.decomposition): requests, captured, computed, dropped by
cause, distance flown, hover time, each energy term and E^effi, per slot, per role and per UAV
of the role.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from rldc.algos.coordinator import Coordinator
from rldc.analysis.decomposition import decompose, decomposition_markdown
from rldc.cli.train import _plain, compose_config
from rldc.model.decisions import DECISIONS
from rldc.run.config import validate
from rldc.run.experiment import build, load_run
from rldc.sim.simulator import Simulator

__all__ = ["decompose", "load", "main"]


def load(target: list[str]) -> tuple[dict[str, Any], Simulator, Coordinator, dict, str]:
    """(validated config, simulator, policy, its generators, what) of a run directory (its
    trained policy) or of rldc-train overrides (a fixed policy)."""
    if len(target) == 1 and Path(target[0]).is_dir():
        run = load_run(target[0], device="cpu")
        return run.config, run.sim, run.coord, run.rngs, str(run.path)
    c = validate(_plain(compose_config(target)))
    learned = [d for d in DECISIONS if c["algo"][d] == "learn"]
    if learned:
        sys.exit(f"algo decisions {learned} are learned: give a run directory, or a fixed policy")
    return c, *build(c), " ".join(target)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("target", nargs="+", help="a run directory, or rldc-train overrides")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.first < 0:
        ap.error("--episodes must be >= 1 and --first >= 0")
    t0 = time.perf_counter()
    c, sim, coord, rngs, what = load(args.target)
    sc, means, ee = decompose(sim, coord, rngs, args.episodes, args.first)
    mean_ee = sum(ee) / len(ee)
    text = (
        f"Decomposition of `{what}` (algo {c['algo']['name']}; no_swarm={sc.no_swarm}, "
        f"no_swarm_mode={sc.no_swarm_mode}, tile={sc.tile}), {args.episodes} greedy evaluation "
        f"episodes of {sc.T} slots from {args.first}; time-average E^effi {mean_ee:.1f} bit/J; "
        f"{time.perf_counter() - t0:.0f} s\n\n" + decomposition_markdown(means, sc) + "\n"
    )
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
