"""Training throughput of RLDC, in environment-slots per second, against the bare simulator.

Cases (each in its own subprocess, so its peak RSS is its own):

* ``sim/<scale>``     the bare simulator: ``step`` + ``observe``, uniformly random valid actions;
* ``tabular/paper``   tabular RLDC (Algorithm 1: act, step, rewards, Q-table updates), at
                      B = 1 (the paper's setting) and B = 16 (``--tab-batch``);
* ``dqn/<scale>``     deep RLDC (features, six shared DQN heads, replay, gradient steps), B envs.

Every case runs ``--warm`` slots first (so the replay buffers are past ``warmup`` and gradient
steps run at their steady rate), then times ``--slots`` slots (episodes of ``--T`` slots; the
simulator resets between them). An env-slot is one slot of one of the B environments. Peak
memory is ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` of the case's process; replay bytes are
the preallocated storage of every head (capacity x row bytes, so it cannot grow past capacity:
the script checks the bytes do not change over the timed slots and fit the capacity bound).

Targets on the 2-core dev machine: tabular >= 2000 slots/s (paper), DQN >= 1000 env-slots/s
(paper), >= 100 (large).

The ratio column is against the bare simulator at the same scale and B, measured in this run.
Learner settings are the config defaults (conf/learner/*.yaml): DQN hidden (256, 256), batch
256, replay ratio 4 (gradient samples per stored transition, per head), warmup 1000, epsilon 0.1
here.

Usage: python benchmarks/bench_train.py [--batch 16,32] [--tab-batch 1,16] [--threads 1]
       [--scales paper,large,xlarge] [--slots 60] [--warm 40] [--buffer 100000] [--device cpu]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from dataclasses import asdict

import numpy as np

SCALES = {
    "paper": {},
    "large": {"M": 10, "N": 90, "K": 10000, "W": 11200.0, "l_over_q": 4},
    "xlarge": {"M": 30, "N": 270, "K": 50000, "W": 25000.0, "l_over_q": 4},
}
TARGETS = {"tabular/paper": 2000.0, "dqn/paper": 1000.0, "dqn/large": 100.0}


def _case(kind: str, scale: str, args: argparse.Namespace) -> dict:
    import torch

    from rldc.algos.coordinator import Coordinator
    from rldc.algos.rules import random_valid
    from rldc.learners.deep import DQNConfig
    from rldc.learners.tabular import TabularConfig
    from rldc.model.decisions import DECISIONS
    from rldc.model.scenario import Scenario
    from rldc.run.experiment import make_learner_factory
    from rldc.sim.simulator import Simulator

    torch.set_num_threads(args.threads)
    B = args.tab_batch if kind == "tabular" else args.batch
    sim = Simulator(Scenario(T=args.T, **SCALES[scale]), batch_size=B, seed=0)
    rng = np.random.default_rng(0)
    coord = None
    if kind != "sim":
        if kind == "tabular":
            lr = asdict(TabularConfig())
        else:
            lr = asdict(DQNConfig())
            lr["buffer_size"] = args.buffer
            lr["warmup"] = min(lr["warmup"], args.buffer)
        factory = make_learner_factory({"learner": lr, "seed": 0}, rng, args.device)
        coord = Coordinator(
            sim, {d: "learn" for d in DECISIONS}, factory, rng=np.random.default_rng(1),
            state_fn=factory.state_fn,
        )  # fmt: skip
    state = {"obs": sim.reset(seed=0), "episode": 0}
    if coord is not None:
        coord.reset()

    def slot() -> None:
        obs = state["obs"]
        if coord is None:
            actions = {d: random_valid(obs[f"mask_{d}"], rng) for d in DECISIONS}
            sim.step(actions)
            nxt = sim.observe()
        else:
            actions, states = coord.act(obs, 0.1)
            record = sim.step(actions)
            nxt = sim.observe()
            coord.update(obs, states, actions, record, nxt, done=sim.done)
        if sim.done:
            state["episode"] += 1
            nxt = sim.reset(seed=state["episode"])
            if coord is not None:
                coord.reset()
        state["obs"] = nxt

    def replay_bytes() -> dict[str, int]:
        if coord is None or kind != "dqn":
            return {}
        return {d: lr.replay_bytes() for d, lr in coord.learners.items()}

    for _ in range(args.warm):
        slot()
    bytes0 = replay_bytes()
    t0 = time.perf_counter()
    for _ in range(args.slots):
        slot()
    dt = time.perf_counter() - t0
    bytes1 = replay_bytes()
    rows = sum(lr.size() for lr in coord.learners.values()) if kind == "dqn" else 0
    # a head's storage is allocated once, at its first store, and never grows
    stable = all(bytes0[d] in (0, bytes1[d]) for d in bytes1)
    bound = 0
    if kind == "dqn":
        for lr in coord.learners.values():
            per_row = 4 * (2 * lr.obs_dim + 1) + 8 + lr.n_actions + 1  # obs, next, r, a, mask, done
            bound += lr.head.cfg.buffer_size * per_row
    updates = sum(lr.head.n_updates for lr in coord.learners.values()) if kind == "dqn" else 0
    return {
        "case": f"{kind}/{scale}",
        "B": B,
        "env_slots_per_s": args.slots * B / dt,
        "ms_per_slot": dt / args.slots * 1e3,
        "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "replay_mib": sum(bytes1.values()) / 2**20,
        "replay_bound_mib": bound / 2**20,
        "replay_rows": rows,
        "replay_stable": stable,
        "grad_steps": updates,
    }


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batch", default="16", help="B envs for the sim and DQN cases (list: 16,32)")
    p.add_argument("--tab-batch", default="1,16", help="B envs for tabular RLDC (list)")
    p.add_argument("--scales", default="paper,large,xlarge")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--slots", type=int, default=60, help="timed slots per case")
    p.add_argument("--warm", type=int, default=40, help="untimed slots first")
    p.add_argument("--T", type=int, default=100, help="slots per episode")
    p.add_argument("--buffer", type=int, default=100_000, help="replay capacity per head")
    p.add_argument("--device", default="cpu")
    p.add_argument("--case", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.case:
        kind, scale, B = args.case.split("/")
        args.batch = args.tab_batch = int(B)
        print(json.dumps(_case(kind, scale, args)))
        return
    scales = [s for s in args.scales.split(",") if s]
    batches, tab = _ints(args.batch), _ints(args.tab_batch)
    cases = [("sim", s, b) for s in scales for b in batches]
    cases += [("sim", "paper", b) for b in tab if b not in batches and "paper" in scales]
    cases += [("tabular", "paper", b) for b in tab]
    cases += [("dqn", s, b) for s in scales for b in batches]
    passthrough = sys.argv[1:]
    rows = []
    for kind, scale, B in cases:
        extra = []
        if scale == "xlarge" and kind != "sim":  # ~0.5 s per slot: fewer slots
            extra = ["--slots", str(min(args.slots, 20)), "--warm", str(min(args.warm, 10))]
        if kind == "tabular" or (kind == "sim" and B == 1):
            extra += ["--slots", str(max(args.slots, 1000)), "--warm", str(max(args.warm, 200))]
        out = subprocess.run(
            [sys.executable, __file__, *passthrough, *extra, "--case", f"{kind}/{scale}/{B}"],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        if out.returncode != 0:
            print(f"{kind}/{scale}/{B}: failed\n{out.stderr[-2000:]}", file=sys.stderr)
            continue
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    bare = {(r["case"], r["B"]): r["env_slots_per_s"] for r in rows if r["case"][:4] == "sim/"}
    print(
        f"{'case':<15}{'B':>4}{'env-slots/s':>13}{'ms/slot':>10}{'vs sim':>8}{'maxrss MiB':>12}"
        f"{'replay MiB':>12}{'bound MiB':>11}{'grad steps':>12}  target"
    )
    verdicts: dict[str, bool] = {}
    for r in rows:
        scale = r["case"].split("/")[1]
        base = bare.get((f"sim/{scale}", r["B"]))
        ratio = r["env_slots_per_s"] / base if base else float("nan")
        target = TARGETS.get(r["case"])
        verdict = ""
        if target is not None:
            ok = r["env_slots_per_s"] >= target
            verdicts[r["case"]] = verdicts.get(r["case"], False) or ok
            verdict = f">= {target:.0f}: {'met' if ok else 'NOT met'}"
        if r["case"].startswith("dqn/"):
            fits = r["replay_stable"] and r["replay_mib"] <= r["replay_bound_mib"] + 1e-9
            verdicts["replay bounded"] = verdicts.get("replay bounded", True) and fits
            verdict += f"; replay {'bounded' if fits else 'NOT bounded'}"
        print(
            f"{r['case']:<15}{r['B']:>4}{r['env_slots_per_s']:>13.0f}{r['ms_per_slot']:>10.2f}"
            f"{ratio:>8.2f}{r['maxrss_mib']:>12.0f}{r['replay_mib']:>12.1f}"
            f"{r['replay_bound_mib']:>11.1f}{r['grad_steps']:>12d}  {verdict}"
        )
    for k, ok in verdicts.items():
        print(f"{k}: {'met' if ok else 'NOT met'} (at some B)" if k in TARGETS else f"{k}: {ok}")


if __name__ == "__main__":
    main()
