"""Time (and optionally line-profile) ``Simulator.step`` + ``observe`` under random valid actions.

Each configuration runs interleaved rounds; a round plays ``--slots`` slots and records the median
per-slot time of ``step(actions)`` + ``observe()`` (actions are drawn from the masks outside the
timer). Reported: the min over rounds of those medians, in microseconds per call, and the
environment-slots per second it implies (B / time). With ``--baseline PATH`` a second simulator
module (e.g. a copy of the old ``simulator.py``) is timed in the same process, interleaved with
the current one, so the two numbers are comparable on a noisy shared machine.

Configurations: ``paper`` (default ``Scenario()``: M=3, N=9, K=500) at B=1 and B=64, and
``large`` (M=30, N=270, K=50,000, W=25 km, l/q=4) at B=1.

Usage:
  python benchmarks/profile_step.py [--rounds 7] [--slots 100] [--baseline PATH]
  python benchmarks/profile_step.py --lines paper1   # line_profiler output of step and its helpers
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import time
from types import ModuleType

import numpy as np

from rldc.algos.rules import random_valid
from rldc.model.scenario import Scenario
from rldc.sim import simulator as current

CONFIGS = {
    "paper1": ({}, 1),
    "paper64": ({}, 64),
    "large1": ({"M": 30, "N": 270, "K": 50_000, "W": 25000.0, "l_over_q": 4}, 1),
}


def load_module(path: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location("simulator_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def random_actions(sim, obs: dict, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Uniform valid actions (``rules.random_valid``); ER = stay, AP uniform."""
    out = {"er": np.zeros((sim.B, sim.M), dtype=np.int64)}
    out["ap"] = rng.integers(0, len(sim.placements), size=(sim.B, sim.M))
    for key in ("lt", "dc", "ft", "td"):
        out[key] = random_valid(obs[f"mask_{key}"], rng)
    return out


def time_round(sim, rng: np.random.Generator, slots: int) -> float:
    """Median seconds of step + observe over ``slots`` slots (resets untimed)."""
    obs = sim.observe()
    times = []
    for _ in range(slots):
        if sim.done:
            obs = sim.reset()
        a = random_actions(sim, obs, rng)
        t0 = time.perf_counter()
        sim.step(a)
        obs = sim.observe()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench(mods: dict[str, ModuleType], rounds: int, slots: int, configs: list[str]) -> None:
    for name in configs:
        kw, B = CONFIGS[name]
        sc = Scenario(**kw)
        sims = {label: mod.Simulator(sc, batch_size=B, seed=0) for label, mod in mods.items()}
        rngs = {label: np.random.default_rng(1) for label in mods}
        best = {label: [] for label in mods}
        n = max(5, slots // 10) if name == "large1" else slots
        for _ in range(rounds):
            for label, sim in sims.items():  # interleaved: the same machine load for both
                best[label].append(time_round(sim, rngs[label], n))
        for label, ts in best.items():
            t = min(ts)
            print(
                f"{name:8s} {label:9s} {t * 1e6:10.1f} us/step  (median of rounds "
                f"{statistics.median(ts) * 1e6:.1f})  {B / t:12,.0f} env-slots/s"
            )


def line_profile(name: str, slots: int) -> None:
    from line_profiler import LineProfiler

    kw, B = CONFIGS[name]
    sim = current.Simulator(Scenario(**kw), batch_size=B, seed=0)
    lp = LineProfiler()
    from rldc.sim import demand, motion, service

    for name in ("step", "_check_actions", "_set_positions", "_record", "_end_slot", "observe"):
        lp.add_function(getattr(current.Simulator, name))
    for f in (motion.update_masks, motion.resolve, motion.flights, demand.draw, service.serve,
              service.delegate, service.energies):  # fmt: skip
        lp.add_function(f)
    rng = np.random.default_rng(1)
    obs = sim.observe()
    step = lp(sim.step)
    for _ in range(slots):
        if sim.done:
            obs = sim.reset()
        step(random_actions(sim, obs, rng))
        obs = sim.observe()
    lp.print_stats(output_unit=1e-6)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--slots", type=int, default=100)
    p.add_argument("--baseline", help="path of another simulator.py to time alongside")
    p.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    p.add_argument("--lines", choices=list(CONFIGS), help="line-profile one configuration")
    args = p.parse_args()
    if args.lines:
        line_profile(args.lines, args.slots)
        return
    mods = {"current": current}
    if args.baseline:
        mods = {"baseline": load_module(args.baseline), **mods}
    bench(mods, args.rounds, args.slots, args.configs)


if __name__ == "__main__":
    main()
