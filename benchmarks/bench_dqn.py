"""Benchmark torchrl parts against the hand-written parts of rldc.learners.dqn.

Prints one table (ms per operation, median over interleaved rounds, same process and inputs):

* update step   -- torchrl ``DQNLoss`` (masked via ``QValueActor(action_mask_key)``) + Adam +
                   clipping + ``SoftUpdate`` vs the head's hand-written masked double-DQN step;
* target update -- torchrl ``SoftUpdate.step()`` vs ``torch._foreach_lerp_``;
* replay store / sample / store+sample -- ``TensorDictReplayBuffer(LazyTensorStorage)`` vs the
  hand-written ring buffer (plus ``LazyMemmapStorage`` for reference);
* head cycle    -- ``DQNHead.store`` + ``DQNHead.update`` with ``replay="torchrl"`` vs ``"ring"``.

Usage: python benchmarks/bench_dqn.py [--device cuda] [--threads 2] [--rounds 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rldc.learners.deep import DQNConfig  # noqa: E402
from rldc.learners.dqn import DQNHead  # noqa: E402
from tests.oracles.dqn_reference import torchrl_batch, torchrl_reference_loss  # noqa: E402


def _timer(fn: Callable[[], object], iters: int, device: torch.device) -> Callable[[], float]:
    def run() -> float:
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t0 = time.perf_counter()
        for _ in range(iters):
            fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return (time.perf_counter() - t0) / iters * 1e3

    return run


def _compare(
    fns: dict[str, Callable[[], object]], iters: int, rounds: int, device: torch.device
) -> dict[str, float]:
    """Median ms per call of each fn, rounds interleaved (after one warm-up round)."""
    timers = {k: _timer(f, iters, device) for k, f in fns.items()}
    for t in timers.values():
        t()
    samples: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, t in timers.items():
            samples[k].append(t())
    return {k: statistics.median(v) for k, v in samples.items()}


def _batch(g: torch.Generator, n: int, obs_dim: int, n_actions: int, device: torch.device):
    mask = torch.rand(n, n_actions, generator=g) < 0.6
    mask[:, 0] = True
    b = {
        "obs": torch.randn(n, obs_dim, generator=g),
        "action": torch.randint(0, n_actions, (n,), generator=g),
        "reward": torch.randn(n, generator=g),
        "next_obs": torch.randn(n, obs_dim, generator=g),
        "next_mask": mask,
        "discount": 0.9 * (torch.rand(n, generator=g) >= 0.1).float(),  # 0: a terminal
    }
    return {k: v.to(device) for k, v in b.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (optional)")
    p.add_argument("--obs-dim", type=int, default=32)
    p.add_argument("--n-actions", type=int, default=16)
    p.add_argument("--hidden", default="256,256")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--rows", type=int, default=64, help="transitions per store call")
    p.add_argument("--buffer", type=int, default=100_000)
    p.add_argument(
        "--replay-ratio", type=float, default=1.0, help="gradient samples per stored transition"
    )
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--iters", type=int, default=50, help="calls per round (x4 for cheap ops)")
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    dev = torch.device(a.device)
    hidden = [int(h) for h in a.hidden.split(",") if h]
    D, A, B = a.obs_dim, a.n_actions, a.batch
    g = torch.Generator().manual_seed(0)
    rows: list[tuple[str, float, float]] = []

    # ------------------------------------------------------------------ update step
    base = {"hidden": hidden, "batch_size": B, "buffer_size": a.buffer, "warmup": B}
    head = DQNHead(D, A, DQNConfig(**base), device=dev, seed=0)
    head.store(*_as_store(_batch(g, 4 * B, D, A, dev)))
    batch = head._replay.sample(B)
    ref_fn = torchrl_reference_loss(head)
    diff = abs(ref_fn(batch).item() - _hand_loss(head, batch).item())
    loss_mod = ref_fn.module  # type: ignore[attr-defined]
    from torchrl.objectives import SoftUpdate

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        soft = SoftUpdate(loss_mod, tau=head.cfg.target_tau)
    opt = torch.optim.Adam(loss_mod.parameters(), lr=head.cfg.lr)
    td = torchrl_batch(batch)

    def trl_step() -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loss = loss_mod(td.clone(False))["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(list(loss_mod.parameters()), head.cfg.grad_clip)
        opt.step()
        soft.step()

    r = _compare({"trl": trl_step, "hand": lambda: head._grad_step(batch)}, a.iters, a.rounds, dev)
    rows.append(("update step (loss+backward+Adam+target)", r["trl"], r["hand"]))

    tp, op = head._target_params, head._online_params

    def lerp() -> None:
        with torch.no_grad():
            torch._foreach_lerp_(tp, op, head.cfg.target_tau)

    r = _compare({"trl": soft.step, "hand": lerp}, 4 * a.iters, a.rounds, dev)
    rows.append(("target update (Polyak)", r["trl"], r["hand"]))

    # ------------------------------------------------------------------ replay
    data = [_batch(g, a.rows, D, A, dev) for _ in range(16)]
    heads = {
        name: DQNHead(D, A, DQNConfig(**base, **kw), device=dev, seed=0, replay=rep)
        for name, rep, kw in (
            ("trl", "torchrl", {}),
            ("hand", "ring", {}),
            ("mm", "torchrl", {"storage": "memmap"}),
        )
    }
    reps = {k: h._replay for k, h in heads.items()}
    for rep in reps.values():  # fill to 8 x batch so sampling is realistic
        for i in range(max(1, 8 * B // a.rows)):
            rep.add(data[i % 16])

    def adder(rep) -> Callable[[], None]:
        it = iter(range(10**12))
        return lambda: rep.add(data[next(it) % 16])

    def cycle(rep) -> Callable[[], None]:
        add = adder(rep)
        return lambda: (add(), rep.sample(B))

    r = _compare({k: adder(v) for k, v in reps.items()}, 4 * a.iters, a.rounds, dev)
    rows.append((f"replay store ({a.rows} rows)", r["trl"], r["hand"]))
    mm_store = r["mm"]
    r = _compare(
        {k: (lambda v=v: v.sample(B)) for k, v in reps.items()}, 4 * a.iters, a.rounds, dev
    )
    rows.append((f"replay sample ({B})", r["trl"], r["hand"]))
    mm_sample = r["mm"]
    r = _compare({k: cycle(v) for k, v in reps.items()}, 4 * a.iters, a.rounds, dev)
    rows.append(("replay store+sample", r["trl"], r["hand"]))
    mm_cycle = r["mm"]

    # ------------------------------------------------------------------ head cycle
    cyc_heads = {
        name: DQNHead(D, A, DQNConfig(**base, replay_ratio=a.replay_ratio), device=dev, replay=rep)
        for name, rep in (("trl", "torchrl"), ("hand", "ring"))
    }

    def head_cycle(h: DQNHead) -> Callable[[], None]:
        it = iter(range(10**12))

        def f() -> None:
            h.store(*_as_store(data[next(it) % 16]))
            h.update()

        return f

    r = _compare({k: head_cycle(h) for k, h in cyc_heads.items()}, 4 * a.iters, a.rounds, dev)
    rows.append((f"head store+update (replay ratio {a.replay_ratio})", r["trl"], r["hand"]))

    # ------------------------------------------------------------------ report
    print(
        f"device={dev} threads={torch.get_num_threads()} torch={torch.__version__} "
        f"obs_dim={D} n_actions={A} hidden={hidden} batch={B} rows/store={a.rows} "
        f"buffer={a.buffer} rounds={a.rounds} (median)"
    )
    print(f"torchrl DQNLoss vs hand-written loss on one batch: |diff| = {diff:.2e}")
    w = max(len(n) for n, _, _ in rows)
    print(f"{'operation':<{w}}  {'torchrl ms':>10}  {'hand ms':>9}  {'torchrl/hand':>12}")
    for name, t, h in rows:
        print(f"{name:<{w}}  {t:>10.4f}  {h:>9.4f}  {t / h:>12.2f}")
    print(
        f"memmap storage (torchrl LazyMemmapStorage): store {mm_store:.4f} ms, "
        f"sample {mm_sample:.4f} ms, store+sample {mm_cycle:.4f} ms"
    )


def _as_store(b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
    """A raw batch as DQNHead.store's positional arguments (done where the discount is 0)."""
    return b["obs"], b["action"], b["reward"], b["next_obs"], b["next_mask"], b["discount"] == 0


def _hand_loss(head: DQNHead, b: dict[str, torch.Tensor]) -> torch.Tensor:
    discount = (b["discount"] > 0).float() * head.cfg.sigma  # one-slot transitions
    y = head.td_target(b["reward"], b["next_obs"], b["next_mask"], discount)
    with torch.no_grad():
        q = head.net(b["obs"]).gather(1, b["action"][:, None]).squeeze(1)
    return torch.nn.functional.huber_loss(q, y, delta=head.cfg.huber_delta)


if __name__ == "__main__":
    main()
