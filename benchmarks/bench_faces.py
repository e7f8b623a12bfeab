"""Benchmark the environment faces against the bare batched simulator, in one process.

Prints ms per step (median over interleaved rounds of one episode each) for:

* ``sim``         -- ``Simulator.step`` + ``observe`` (B = 1), the bare numpy core;
* ``torchrl``     -- ``rldc.envs.torchrl.RLDCTorchEnv`` ``step`` + ``step_mdp`` (B = 1 and B = 16;
                     per batched step and per environment transition);
* ``pz-wrapper``  -- torchrl's ``PettingZooWrapper(use_mask=True)`` around
                     ``rldc.envs.parallel_env`` (skipped if that module does not import);
* ``pz-raw``      -- the bare PettingZoo ``ParallelEnv.step`` (same condition).

Column ``step`` times the step call alone, with the random valid actions sampled outside the
timer; column ``random loop`` times a whole random rollout step (sampling included: numpy
Gumbel-max on the flat masks for ``sim``, ``env.rollout`` for the TorchRL faces, ``random_actions``
for ``pz-raw``). Ratios are against ``sim`` (per transition). Resets are never timed.

Usage: python benchmarks/bench_faces.py [--rounds 5] [--threads 1] [--K 500] [--T 100]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from collections.abc import Callable

import numpy as np
import torch
from torchrl.envs.utils import step_mdp

from rldc.algos.rules import random_valid
from rldc.envs import spaces
from rldc.envs.torchrl import RLDCTorchEnv
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator

Bench = Callable[[], tuple[float, float]]  # one episode -> (step s/step, random-loop s/step)


def _flat_random(obs: dict[str, np.ndarray], P: int, rng: np.random.Generator) -> dict:
    """Uniform valid flat actions (``rules.random_valid`` on the flat masks), decoded."""
    out = {}
    for mask, decode in (
        (spaces.leader_mask(obs), lambda a: spaces.decode_leader(a, P)),
        (spaces.follower_mask(obs), spaces.decode_follower),
    ):
        out.update(decode(random_valid(mask, rng)))
    return out


def bench_sim(sc: Scenario, seed: int) -> Bench:
    sim = Simulator(sc, batch_size=1, seed=seed)
    rng = np.random.default_rng(seed)
    P = len(sim.placements)

    def episode() -> tuple[float, float]:
        obs = sim.reset()
        step_t = 0.0
        for _ in range(sc.T):
            a = _flat_random(obs, P, rng)
            t0 = time.perf_counter()
            sim.step(a)
            obs = sim.observe()
            step_t += time.perf_counter() - t0
        obs = sim.reset()
        t0 = time.perf_counter()
        for _ in range(sc.T):
            sim.step(_flat_random(obs, P, rng))
            obs = sim.observe()
        return step_t / sc.T, (time.perf_counter() - t0) / sc.T

    return episode


def bench_torchrl_env(env) -> Bench:
    """Works for any TorchRL env whose episode is T steps (RLDCTorchEnv, PettingZooWrapper)."""

    def episode() -> tuple[float, float]:
        td = env.reset()
        step_t, n = 0.0, 0
        while True:
            env.rand_action(td)
            t0 = time.perf_counter()
            td = env.step(td)
            done = bool(td["next", "done"].any())
            td = step_mdp(td)
            step_t += time.perf_counter() - t0
            n += 1
            if done:
                break
        t0 = time.perf_counter()
        r = env.rollout(10**6)  # stops at the episode end
        n_roll = r.shape[-1]
        return step_t / n, (time.perf_counter() - t0) / n_roll

    return episode


def bench_pz_raw(penv, random_actions) -> Bench:
    rng = np.random.default_rng(0)

    def episode() -> tuple[float, float]:
        obs, _ = penv.reset()
        step_t, n = 0.0, 0
        while penv.agents:
            a = random_actions(penv, obs, rng)
            t0 = time.perf_counter()
            obs, *_ = penv.step(a)
            step_t += time.perf_counter() - t0
            n += 1
        obs, _ = penv.reset()
        t0 = time.perf_counter()
        m = 0
        while penv.agents:
            obs, *_ = penv.step(random_actions(penv, obs, rng))
            m += 1
        return step_t / n, (time.perf_counter() - t0) / m

    return episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--K", type=int, default=500)
    ap.add_argument("--T", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    sc = Scenario(K=args.K, T=args.T)

    faces: dict[str, tuple[int, Bench]] = {  # name -> (B, bench)
        "sim": (1, bench_sim(sc, args.seed)),
        "torchrl": (1, bench_torchrl_env(RLDCTorchEnv(sc, batch_size=1, seed=args.seed))),
        "torchrl B=16": (16, bench_torchrl_env(RLDCTorchEnv(sc, batch_size=16, seed=args.seed))),
    }
    try:
        from rldc.envs import parallel_env
        from rldc.envs.pettingzoo import random_actions
    except ImportError as err:  # the PettingZoo face is written elsewhere; skip gracefully
        print(f"skipping PettingZoo faces: {err}")
    else:
        from torchrl.envs.libs.pettingzoo import PettingZooWrapper

        params = {"K": args.K, "T": args.T}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torchrl warns about untested pettingzoo versions
            wrapped = PettingZooWrapper(
                env=parallel_env(seed=args.seed, **params), use_mask=True, categorical_actions=True
            )
        faces["pz-wrapper"] = (1, bench_torchrl_env(wrapped))
        faces["pz-raw"] = (1, bench_pz_raw(parallel_env(seed=args.seed, **params), random_actions))

    for _, bench in faces.values():  # warm-up
        bench()
    times: dict[str, list[tuple[float, float]]] = {k: [] for k in faces}
    for _ in range(args.rounds):
        for name, (_, bench) in faces.items():
            times[name].append(bench())

    print(
        f"scenario M={sc.M} N={sc.N} K={sc.K} C={sc.C} T={sc.T}; torch threads={args.threads}; "
        f"median of {args.rounds} interleaved episodes; ms per step"
    )
    hdr = f"{'face':<14}{'B':>4}{'step':>10}{'/env':>10}{'x sim':>8}{'random loop':>14}"
    hdr += f"{'/env':>10}{'x sim':>8}"
    print(hdr)
    med = {k: [statistics.median(t[i] for t in v) * 1e3 for i in (0, 1)] for k, v in times.items()}
    base = med["sim"]
    for name, (B, _) in faces.items():
        s, r = med[name]
        print(
            f"{name:<14}{B:>4}{s:>10.3f}{s / B:>10.3f}{s / B / base[0]:>8.2f}"
            f"{r:>14.3f}{r / B:>10.3f}{r / B / base[1]:>8.2f}"
        )


if __name__ == "__main__":
    main()
