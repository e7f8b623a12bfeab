"""Benchmark ``Simulator.step`` against the plain-loop reference of ``tests/oracles/reference.py``.

For each case the same run steps the batched core with random masked-valid actions, times every
``step`` call alone (actions are drawn outside the timed region), and, on a sample of those very
slots, recomputes the service part of the slot (serving, SINR, offloading, processing, every
energy, E^effi) for each environment with the Python-loop reference, checking it equals the
record (rtol 1e-9). The reference does strictly less work than ``step`` (no moves, no masks, no
demand draw), so the ratio understates the core's advantage.

Usage:
  python benchmarks/bench_env.py                 # full tables (about 30 s on 2 cores)
  python benchmarks/bench_env.py --quick         # fewer slots
  python benchmarks/bench_env.py --write docs/performance.md --profile
--profile adds the hottest lines of ``Simulator.step`` at paper scale, B = 1 and B = 64 (with
line_profiler, when it is installed). The exit status is 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import inspect
import linecache
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rldc.algos.rules import random_actions as _random_actions  # noqa: E402
from rldc.model.scenario import Scenario  # noqa: E402
from rldc.sim.simulator import Simulator  # noqa: E402
from tests.oracles.reference import reference_from_record  # noqa: E402

CHECK_KEYS = (
    "served_by", "task_L", "task_F", "e_comp_L", "e_pro_L", "e_ret_L", "e_comp_F", "e_pro_F",
    "e_tx_F", "t_dele", "tasks", "energy", "ee", "drop_unserved", "drop_lost", "drop_no_app",
    "drop_leader_no_app",
)  # fmt: skip

TARGET_B1_US = 150.0
TARGET_B64_RATE = 20_000.0
TARGET_RATIO = 20.0


@dataclass
class Row:
    name: str
    B: int
    M: int
    N: int
    K: int
    step_us: float  # median wall time of one step call
    rate: float  # env-slots per second
    ref_us: float  # median reference time per env-slot (nan when not run)
    equal: bool | None

    @property
    def per_env_us(self) -> float:
        return self.step_us / self.B

    @property
    def ratio(self) -> float:
        return self.ref_us / self.per_env_us if self.ref_us == self.ref_us else float("nan")


def random_actions(sim: Simulator, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return _random_actions(sim, rng, p_return=0.05)


def check_equal(sc: Scenario, rec: dict[str, Any], td: np.ndarray, b: int, ref: dict) -> bool:
    for key in CHECK_KEYS:
        got = np.asarray(rec[key][b], dtype=np.float64)
        want = np.asarray(ref[key], dtype=np.float64)
        if got.shape != want.shape or not np.allclose(got, want, rtol=1e-9, atol=1e-12):
            print(f"  MISMATCH {key} env {b}", file=sys.stderr)
            return False
    return True


def bench(
    name: str,
    sc: Scenario,
    B: int,
    slots: int,
    ref_slots: int,
    ref_envs: int = 1,
    seed: int = 0,
) -> Row:
    """Median step time over ``slots`` slots; the reference on ``ref_slots`` of them."""
    sim = Simulator(sc, batch_size=B, seed=seed)
    rng = np.random.default_rng(seed)
    warm = min(10, slots)
    times: list[float] = []
    ref_times: list[float] = []
    equal: bool | None = None if ref_slots == 0 else True
    ref_every = max(1, slots // max(1, ref_slots))
    for t in range(warm + slots):
        if sim.done:
            sim.reset()
        acts = random_actions(sim, rng)
        t0 = time.perf_counter()
        rec = sim.step(acts)
        dt = time.perf_counter() - t0
        if t < warm:
            continue
        times.append(dt)
        if ref_slots and (t - warm) % ref_every == 0 and len(ref_times) < ref_slots * ref_envs:
            for b in range(min(ref_envs, B)):
                t0 = time.perf_counter()
                ref = reference_from_record(sc, rec, acts["td"], b)
                ref_times.append(time.perf_counter() - t0)
                equal = equal and check_equal(sc, rec, acts["td"], b, ref)
    # Median per block, best block: robust to other processes sharing the 2 cores.
    blocks = 5 if len(times) >= 50 else 1
    size = len(times) // blocks
    step = min(statistics.median(times[i * size : (i + 1) * size]) for i in range(blocks))
    ref_us = min(ref_times) * 1e6 if ref_times else float("nan")  # each sample is long
    return Row(name, B, sc.M, sc.N, sc.K, step * 1e6, B / step, ref_us, equal)


def linear_fit(xs: list[float], ys: list[float]) -> tuple[float, float, float]:
    """Least-squares y = a + b x; returns (a, b, R^2)."""
    x, y = np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)
    b, a = np.polyfit(x, y, 1)
    resid = y - (a + b * x)
    r2 = 1.0 - float(resid @ resid) / float(((y - y.mean()) ** 2).sum())
    return float(a), float(b), r2


def growth_line(rows: list[Row], what: str, attr: str) -> str:
    a, b, r2 = linear_fit([getattr(r, attr) for r in rows], [r.step_us for r in rows])
    return f"Linear fit: step = {a:,.0f} us + {b:,.3f} us per {what} (R^2 = {r2:.4f}).\n"


def fmt_table(rows: list[Row]) -> str:
    head = (
        "| case | B | M | N | K | step (us) | us / env-slot | env-slots/s | "
        "loop ref (us / env-slot) | ref / core | equal |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n"
    )
    lines = []
    for r in rows:
        ref = "-" if r.ref_us != r.ref_us else f"{r.ref_us:,.0f}"
        ratio = "-" if r.ratio != r.ratio else f"{r.ratio:,.0f}x"
        eq = "-" if r.equal is None else ("yes" if r.equal else "**NO**")
        lines.append(
            f"| {r.name} | {r.B} | {r.M} | {r.N} | {r.K:,} | {r.step_us:,.0f} | "
            f"{r.per_env_us:,.1f} | {r.rate:,.0f} | {ref} | {ratio} | {eq} |"
        )
    return head + "\n".join(lines) + "\n"


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, "
        f"numpy {np.__version__}, {platform.system()} {platform.release()}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer slots per case")
    ap.add_argument("--write", type=Path, default=None, help="write the tables to this markdown")
    ap.add_argument("--profile", action="store_true", help="line-profile step (line_profiler)")
    args = ap.parse_args(argv)
    q = args.quick
    paper = Scenario()
    large = Scenario(M=30, N=270, K=50_000, W=25_000.0)

    print(f"machine: {machine()}")
    main_rows = [
        bench("paper", paper, 1, 300 if q else 2000, 30 if q else 200),
        bench("paper", paper, 64, 60 if q else 300, 3 if q else 10, ref_envs=64),
        bench("large", large, 1, 10 if q else 40, 2 if q else 5),
    ]
    print(fmt_table(main_rows))
    k_rows = [
        bench(f"paper, K={k:,}", Scenario(K=k), 1, 100 if q else 300, 5 if q else 20)
        for k in (500, 5_000, 50_000)
    ]
    print(fmt_table(k_rows) + growth_line(k_rows, "device", "K"))
    n_rows = [
        bench(
            f"large, N={n}",
            Scenario(M=30, N=n, K=5_000, W=25_000.0),
            1,
            60 if q else 200,
            5 if q else 10,
        )
        for n in (30, 90, 180, 270)
    ]
    print(fmt_table(n_rows) + growth_line(n_rows, "follower", "N"))

    b1, b64, big = main_rows
    verdicts = [
        (f"paper B=1 core step <= {TARGET_B1_US:.0f} us", b1.step_us <= TARGET_B1_US,
         f"{b1.step_us:,.0f} us"),
        (f"paper B=64 >= {TARGET_B64_RATE:,.0f} env-slots/s", b64.rate >= TARGET_B64_RATE,
         f"{b64.rate:,.0f} env-slots/s"),
        (f">= {TARGET_RATIO:.0f}x the loop reference (paper B=1)", b1.ratio >= TARGET_RATIO,
         f"{b1.ratio:,.0f}x"),
        (f">= {TARGET_RATIO:.0f}x the loop reference (paper B=64)", b64.ratio >= TARGET_RATIO,
         f"{b64.ratio:,.0f}x"),
        (f">= {TARGET_RATIO:.0f}x the loop reference (large)", big.ratio >= TARGET_RATIO,
         f"{big.ratio:,.0f}x"),
        ("core equals the loop reference on every checked slot",
         all(r.equal is not False for r in main_rows + k_rows + n_rows), ""),
    ]  # fmt: skip
    verdict_md = "".join(
        f"| {what} | {got} | {'met' if ok else '**missed**'} |\n" for what, ok, got in verdicts
    )
    print("targets:\n" + verdict_md)
    prof_md = ""
    if args.profile:
        prof_md = "".join(profile_step(paper, B, 400 if q else 2000 // B + 100) for B in (1, 64))
        print(prof_md)
    if args.write:
        cmd = "python benchmarks/bench_env.py" + (" --quick" if q else "")
        cmd += f" --write {args.write}" + (" --profile" if args.profile else "")
        args.write.write_text(
            render_doc(cmd, machine(), main_rows, k_rows, n_rows, verdict_md, prof_md),
            encoding="utf-8",
        )
        print(f"wrote {args.write}")
    return 0 if all(ok for _, ok, _ in verdicts) else 1


def profile_step(sc: Scenario, B: int, slots: int, top: int = 15) -> str:
    """Markdown table of the hottest lines of ``Simulator.step`` and its helpers."""
    try:
        from line_profiler import LineProfiler
    except ImportError:
        return f"\n(line_profiler is not installed: no line profile for B = {B})\n"
    from rldc.sim import demand, motion, service

    sim = Simulator(sc, batch_size=B, seed=0)
    rng = np.random.default_rng(0)
    lp = LineProfiler()
    funcs = [
        Simulator.step, Simulator._check_actions, Simulator._record, Simulator._end_slot,
        motion.update_masks, motion.move_mask, motion.resolve, motion.flights, motion.lost_claims,
        demand.draw, service.serve, service.delegate, service.energies,
    ]  # fmt: skip
    for f in funcs:
        lp.add_function(f)
    step = lp(sim.step)
    for _ in range(slots):
        step(random_actions(sim, rng))
    stats = lp.get_stats()
    entries = []
    total_step = 0.0
    for (fname, _start, func), lines in stats.timings.items():
        for lineno, hits, t in lines:
            us = t * stats.unit * 1e6 / slots
            if func.split(".")[-1] == "step":
                total_step += us
            src = linecache.getline(fname, lineno).strip()
            entries.append((us, func, lineno, hits / slots, src))
    entries.sort(reverse=True)
    path = inspect.getsourcefile(Simulator)
    rel = os.path.relpath(path, ROOT) if path else "simulator.py"
    out = [
        f"\n### B = {B}: {total_step:,.0f} us per step under the profiler ({slots} slots)\n\n",
        f"Lines of `{rel}`; a line that calls a helper includes the helper's time.\n\n",
        "| us / slot | function | line | calls / slot | source |\n|---:|---|---:|---:|---|\n",
    ]
    for us, func, lineno, hits, src in entries[:top]:
        src = src.replace("|", "\\|")
        if len(src) > 90:
            src = src[:87] + "..."
        out.append(f"| {us:,.1f} | {func} | {lineno} | {hits:g} | `{src}` |\n")
    return "".join(out)


def render_doc(
    cmd: str,
    mach: str,
    main_rows: list[Row],
    k_rows: list[Row],
    n_rows: list[Row],
    verdicts: str,
    profile: str = "",
) -> str:
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    prof = ""
    if profile:
        prof = (
            "\n## Where the time goes (line profile)\n\n"
            "Measured with line_profiler, whose per-line overhead inflates the totals; the "
            "ranking is what matters. The core is a sequence of ~150 small numpy calls on "
            "(B, N) and (B, K) arrays: at B = 1 each costs a few microseconds of fixed "
            "overhead, so no single line dominates.\n" + profile
        )
    return f"""# Simulator performance

Produced by `{cmd}` on {mach}.

`step` is the wall time of one `Simulator.step` call: the timed slots are cut into 5 blocks and
the lowest block median is shown, which keeps other processes on the shared cores out of the
numbers (actions are drawn outside the timed region; the first 10 slots are warm-up). Load
average when the run started: {load}. "loop ref" is the fastest time of
`tests/oracles/reference.py: reference_from_record` for one environment of the same slot, the plain
Python-loop reference of the service part of a slot (serving, SINR, offloading, processing, every
energy, E^effi); it does strictly less work than `step` (no moves, masks or demand draw), so the
ratio understates the core's advantage. "equal" says the reference reproduced the record (rtol
1e-9) on every slot where it ran. The large case is M = 30, N = 270, K = 50,000 on W = 25,000 m,
the paper's device density.

Reading the ratios: at the paper scale the loop reference is cheap (500 devices, each one floor
and one dict look-up, and only a handful of requests under the 9 followers' cells per slot),
while the core pays a fixed cost of roughly 150 small numpy calls per step, a few microseconds
each at B = 1 (see the line profile). The core pulls ahead only where per-element work dominates:
batching (B = 64) or many devices (K = 50,000).

## Paper scale and large scale

{fmt_table(main_rows)}
## Targets

| target | measured | verdict |
|---|---|---|
{verdicts}
## Time against K (paper scenario, B = 1)

{fmt_table(k_rows)}
{growth_line(k_rows, "device", "K")}
## Time against N (M = 30, K = 5,000, W = 25,000 m, B = 1)

{fmt_table(n_rows)}
{growth_line(n_rows, "follower", "N")}{prof}"""


if __name__ == "__main__":
    raise SystemExit(main())
