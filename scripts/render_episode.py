"""Render one episode of the PettingZoo env to PNG frames or a GIF.

Examples:
  python scripts/render_episode.py --out runs/frames --slots 50 --seed 3
  python scripts/render_episode.py --out runs/ep.gif --set K=1000 --set v=30

Frame 0 is the state after reset; frame i (1..slots) is drawn after slot i. A directory out path
gets ``frame_0000.png`` ...; an out path ending in ``.gif`` gets one GIF.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from rldc.cli.evaluate import env_overrides
from rldc.envs.pettingzoo import RLDCParallelEnv, random_actions
from rldc.envs.render import write_frames
from rldc.model.scenario import Scenario

POLICIES = ("random",)


def parse_overrides(items: list[str]) -> dict[str, object]:
    """``["K=1000", "v=30"]`` -> ``{"K": 1000, "v": 30.0}``, typed as rldc-eval types ``env.*``."""
    pairs = []
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        pairs.append((key, raw))
    return env_overrides(pairs, where="--set ")


def main(argv: list[str] | None = None) -> list[Path]:
    """Run the CLI; returns the paths written."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", required=True, help="output directory, or a file ending in .gif")
    ap.add_argument("--slots", type=int, default=None, help="slots to play (default: T)")
    ap.add_argument("--seed", type=int, default=0, help="episode and policy seed")
    ap.add_argument("--policy", choices=POLICIES, default="random", help="action source")
    ap.add_argument("--fps", type=float, default=4.0, help="GIF frames per second")
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override"
    )
    args = ap.parse_args(argv)
    try:
        sc = Scenario.from_dict(parse_overrides(args.set))
        env = RLDCParallelEnv(sc, render_mode="rgb_array", seed=args.seed)
    except ValueError as e:
        ap.error(str(e))
    slots = sc.T if args.slots is None else args.slots
    if not 1 <= slots <= sc.T:
        ap.error(f"--slots={slots}: must be in [1, T={sc.T}] (raise T with --set T=...)")
    if args.fps <= 0:
        ap.error(f"--fps={args.fps}: must be > 0")

    rng = np.random.default_rng(args.seed)
    obs, _ = env.reset(seed=args.seed)
    frames = [env.render()]
    for _ in range(slots):
        obs, *_ = env.step(random_actions(env, obs, rng))
        frames.append(env.render())
    env.close()

    out = Path(args.out)
    written = write_frames(frames, out, args.fps)
    if out.suffix.lower() == ".gif":
        print(f"wrote {out} ({len(frames)} frames, {slots} slots)")
    else:
        print(f"wrote {len(written)} frames to {out}/frame_0000.png ... {written[-1].name}")
    return written


if __name__ == "__main__":
    main(sys.argv[1:])
