"""The sensitivity study: fixed swarm against no swarm under the readings the paper leaves open
(``scripts/sensitivity.py`` writes ``docs/sensitivity.md`` and its CSV from it).

Reads every run (summary.json, :func:`rldc.analysis.sweeps.load_runs`) of the given sweeps and
splits them into no-swarm runs (``algo.no_swarm=true``, one per ``env.no_swarm_mode``) and swarm
system runs (``algo.no_swarm=false``; the mode is ignored there). A no-swarm run is matched to
the swarm run with the same reading: the same resolved config except the mode and the no-swarm
switch (demand regime K / p_request, ``env.follower_motion``, ``env.l_over_q``, policy, budget,
seed). Matched runs are evaluated on the same common evaluation seeds (episode i of every run
plays environment seed ``eval_seed(i)``), so their episodes are paired.

Ratio swarm / no swarm of a reading: per seed, the ratio of the two runs' evaluation means, then
the mean over seeds with a Student-t 95% interval (``mean_ci``). Fixed policies learn nothing and
their evaluation does not depend on the training seed, so several seeds repeat one number: the
interval over seeds is then zero width and says nothing. The page therefore also gives the
interval over the paired evaluation episodes (ratio of means, delta method, Student t with
episodes - 1 degrees of freedom) and the verdict uses it whenever the seeds do not vary.
A claim is "held" when the interval lies above 1, "not held" below 1, "inconclusive" when it
covers 1 (or no interval exists).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rldc.analysis.sweeps import Run, load_runs, sweep_meta
from rldc.run.stats import Estimate, mean_ci, t975

# Keys that never distinguish readings (bookkeeping), or that only say which system a run is.
BOOKKEEPING = frozenset(
    {
        "name", "progress", "tensorboard", "device", "threads", "train.resume", "train.overwrite",
        "train.checkpoint_every", "train.log_every",
    }
)  # fmt: skip
SYSTEM_KEYS = frozenset({"algo.no_swarm", "env.no_swarm", "env.no_swarm_mode"})
REGIMES = {(500, 0.5): "paper", (5000, 1.0): "capacity_bound"}
MODES = ("followers_only", "every_uav", "swarm_geometry")
CLAIM = "fixed swarm > no swarm"


# --------------------------------------------------------------------------------------------
# statistics


def ratio_ci(num: Sequence[float], den: Sequence[float]) -> Estimate:
    """mean(num) / mean(den) over paired samples, with a delta-method Student-t 95% half-width.

    The linearised ratio d_i = (num_i - R den_i) / mean(den) has mean 0 and the ratio's
    variance; the half-width is t(n-1) sd(d) / sqrt(n) (nan for n < 2 or a zero denominator).
    """
    a, b = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    if a.size == 0 or a.size != b.size or b.mean() == 0:
        return Estimate(math.nan, math.nan, math.nan, int(min(a.size, b.size)))
    r = float(a.mean() / b.mean())
    if a.size < 2:
        return Estimate(r, math.nan, math.nan, 1)
    d = (a - r * b) / b.mean()
    sd = float(d.std(ddof=1))
    return Estimate(r, t975(a.size - 1) * sd / math.sqrt(a.size), sd, int(a.size))


def verdict(est: Estimate, threshold: float = 1.0) -> str:
    """'held' (interval above threshold), 'not held' (below), else 'inconclusive (...)'."""
    if not math.isfinite(est.mean):
        return "inconclusive (no data)"
    if not math.isfinite(est.ci95):
        return "inconclusive (no interval)"
    if est.low > threshold:
        return "held"
    if est.high < threshold:
        return "not held"
    return f"inconclusive (interval covers {threshold:g})"


def fmt_est(est: Estimate, digits: int = 3, none: str = "no interval") -> str:
    """'m [lo, hi]' or 'm (none)'; never NaN."""
    if not math.isfinite(est.mean):
        return "n/a"
    if not math.isfinite(est.ci95):
        return f"{est.mean:.{digits}f} ({none})"
    return f"{est.mean:.{digits}f} [{est.low:.{digits}f}, {est.high:.{digits}f}]"


# --------------------------------------------------------------------------------------------
# readings and matching


def regime(flat: Mapping[str, Any]) -> str:
    """Demand regime name of a run (env=paper / env=capacity_bound), else 'K=.., p=..'."""
    k, p = int(flat.get("env.K", 0)), float(flat.get("env.p_request", math.nan))
    return REGIMES.get((k, p), f"K={k}, p_request={p:g}")


def is_swarm(run: Run) -> bool:
    """True for a swarm system run (the no-swarm mode is then ignored)."""
    return not bool(run.flat.get("algo.no_swarm", run.flat.get("env.no_swarm", False)))


def reading_key(run: Run) -> tuple:
    """Everything of the resolved config that defines the reading, bar the system and the seed."""
    return tuple(
        sorted(
            (k, v)
            for k, v in run.flat.items()
            if k not in BOOKKEEPING and k not in SYSTEM_KEYS and k != "seed"
        )
    )


@dataclass
class Pair:
    """The no-swarm and swarm runs of one reading and seed."""

    no_swarm: Run
    swarm: Run

    @property
    def ratio(self) -> float:
        return self.swarm.value / self.no_swarm.value if self.no_swarm.value else math.nan

    def episodes(self) -> tuple[list[float], list[float]]:
        """Paired per-episode evaluation values (swarm, no swarm) on the common eval seeds."""
        s, n = list(self.swarm.summary["eval_ee"]), list(self.no_swarm.summary["eval_ee"])
        if len(s) != len(n):
            raise ValueError(
                f"{self.swarm.path} and {self.no_swarm.path}: {len(s)} vs {len(n)} eval episodes"
            )
        return s, n


@dataclass
class Row:
    """One reading (mode x regime x motion x l/q x policy): its pairs over seeds."""

    mode: str
    regime: str
    motion: str
    l_over_q: Any
    policy: str
    extra: str  # any other key that differs between readings (e.g. env.tile=centred)
    pairs: dict[int, Pair] = field(default_factory=dict)

    @property
    def seeds(self) -> list[int]:
        return sorted(self.pairs)

    @property
    def seed_est(self) -> Estimate:
        """Mean over seeds of the per-seed ratio, Student t over seeds."""
        return mean_ci(self.pairs[s].ratio for s in self.seeds)

    @property
    def seeds_vary(self) -> bool:
        vals = [(p.swarm.value, p.no_swarm.value) for p in self.pairs.values()]
        return len(set(vals)) > 1

    @property
    def episode_est(self) -> Estimate:
        """Ratio of means over the paired evaluation episodes of the lowest seed."""
        s, n = self.pairs[self.seeds[0]].episodes()
        return ratio_ci(s, n)

    @property
    def basis(self) -> str:
        """Which interval the verdict reads: 'seeds' if they vary, else 'episodes'."""
        return "seeds" if len(self.pairs) > 1 and self.seeds_vary else "episodes"

    @property
    def est(self) -> Estimate:
        return self.seed_est if self.basis == "seeds" else self.episode_est

    @property
    def verdict(self) -> str:
        return verdict(self.est)

    def mean(self, system: str) -> float:
        return float(np.mean([getattr(p, system).value for p in self.pairs.values()]))


def _extra(key: tuple, shown: Iterable[str], differing: set[str]) -> str:
    skip = set(shown)
    return ", ".join(f"{k}={v}" for k, v in key if k in differing and k not in skip)


SHOWN = ("env.K", "env.p_request", "env.follower_motion", "env.l_over_q", "algo.name")


def match(runs: Sequence[Run]) -> tuple[list[Row], list[str]]:
    """Rows of matched pairs, and warnings (unmatched runs, duplicates)."""
    warnings: list[str] = []
    swarm: dict[tuple, Run] = {}
    for r in runs:
        if is_swarm(r):
            k = (reading_key(r), r.seed)
            if k in swarm:
                if swarm[k].summary["eval_ee"] != r.summary["eval_ee"]:
                    warnings.append(f"two different swarm runs for one reading: {r.path}")
                continue
            swarm[k] = r
    no_swarm = [r for r in runs if not is_swarm(r)]
    keys = {reading_key(r) for r in no_swarm}
    differing = {  # keys that split readings beyond the shown factors (algo.* follow the policy)
        k
        for k in {k for key in keys for k, _ in key}
        if not k.startswith("algo.") and len({dict(key).get(k) for key in keys}) > 1
    }
    rows: dict[tuple, Row] = {}
    used: set[tuple] = set()
    for r in no_swarm:
        rk = reading_key(r)
        s = swarm.get((rk, r.seed))
        if s is None:
            warnings.append(f"no swarm run matches {r.path.name} (seed {r.seed})")
            continue
        used.add((rk, r.seed))
        f = r.flat
        mode = str(f.get("env.no_swarm_mode", "followers_only"))
        row_key = (mode, rk)
        if row_key not in rows:
            rows[row_key] = Row(
                mode, regime(f), str(f.get("env.follower_motion")), f.get("env.l_over_q"),
                str(f.get("algo.name")), _extra(rk, SHOWN, differing),
            )  # fmt: skip
        rows[row_key].pairs[r.seed] = Pair(r, s)
    for k, s in swarm.items():
        if k not in used:
            warnings.append(f"swarm run {s.path.name} (seed {s.seed}) matches no no-swarm run")
    order = {m: i for i, m in enumerate(MODES)}
    out = sorted(
        rows.values(),
        key=lambda w: (order.get(w.mode, 99), w.mode, w.regime, w.policy, w.motion,
                       str(w.l_over_q), w.extra),
    )  # fmt: skip
    return out, warnings


# --------------------------------------------------------------------------------------------
# Fig. 4 (order of l/q) and Fig. 2 (K)


@dataclass
class Trend:
    """Efficiency of one system at each level of a factor, other factors fixed."""

    label: str
    levels: list[Any]
    values: list[Estimate]  # mean over episodes (lowest seed), Student t
    diff: Estimate  # last level - first level, paired over episodes

    @property
    def order(self) -> str:
        ranked = sorted(zip(self.levels, self.values), key=lambda lv: lv[1].mean)
        return " < ".join(f"{lv[0]}" for lv in ranked)

    @property
    def answer(self) -> str:
        means = [v.mean for v in self.values]
        inc = all(b > a for a, b in zip(means, means[1:]))
        dec = all(b < a for a, b in zip(means, means[1:]))
        sig = verdict(self.diff, 0.0)
        if inc and sig == "held":
            return "grows"
        if dec and sig == "not held":
            return "falls"
        if sig == "held":
            return "higher at the top level, not monotone"
        if sig == "not held":
            return "lower at the top level, not monotone"
        return "no clear order (interval of the difference covers 0)"


def trends(runs: Sequence[Run], factor: str, label_of) -> list[Trend]:
    """Group runs by everything but ``factor`` and the seed; one trend per group with >1 level."""
    groups: dict[tuple, dict[Any, Run]] = {}
    for r in runs:
        key = tuple((k, v) for k, v in reading_key(r) if k != factor)
        key += (("mode", None if is_swarm(r) else r.flat.get("env.no_swarm_mode")),)
        lvl = r.flat.get(factor)
        g = groups.setdefault(key, {})
        if lvl not in g or r.seed < g[lvl].seed:  # the lowest seed (fixed policies: all equal)
            g[lvl] = r
    out = []
    for g in groups.values():
        if len(g) < 2:
            continue
        levels = sorted(g)
        first, last = g[levels[0]].summary["eval_ee"], g[levels[-1]].summary["eval_ee"]
        diff = mean_ci(b - a for a, b in zip(first, last)) if len(first) == len(last) else (
            Estimate(math.nan, math.nan, math.nan, 0))  # fmt: skip
        out.append(
            Trend(
                label_of(g[levels[0]]),
                levels,
                [mean_ci(g[lv].summary["eval_ee"]) for lv in levels],
                diff,
            )
        )
    return sorted(out, key=lambda t: t.label)


def _label(r: Run, with_lq: bool = True) -> str:
    f = r.flat
    system = "swarm" if is_swarm(r) else f"no swarm, {f.get('env.no_swarm_mode')}"
    parts = [system, regime(f), str(f.get("algo.name")), str(f.get("env.follower_motion"))]
    if with_lq:
        parts.append(f"l/q={f.get('env.l_over_q')}")
    return ", ".join(parts)


# --------------------------------------------------------------------------------------------
# the page


def _num(x: float) -> str:
    return f"{x:,.0f}" if math.isfinite(x) else "n/a"


def _seed_cell(row: Row) -> str:
    n = len(row.pairs)
    if n == 1:
        return "1 seed, no interval"
    if not row.seeds_vary:
        return f"{row.seed_est.mean:.3f} (identical over {n} seeds)"
    return fmt_est(row.seed_est)


def _fmt_e(e: Estimate) -> str:
    if not math.isfinite(e.mean):
        return "n/a"
    if not math.isfinite(e.ci95):
        return f"{e.mean:,.0f}"
    return f"{e.mean:,.0f} ± {e.ci95:,.0f}"


def render(sweeps: Sequence[str], runs: Sequence[Run], rows: Sequence[Row],
           warnings: Sequence[str], deep: Sequence[str] = (),
           deep_runs: Sequence[Run] = ()) -> str:  # fmt: skip
    """The markdown page (with the deep RLDC arm when ``deep_runs`` are given)."""
    lines = _intro(sweeps, deep, bool(deep_runs)) + _sweeps_table(sweeps, runs)
    lines += _pairing_note(runs, warnings) + _ratio_table(rows) + _verdict_table(rows)
    lines += _lq_section(runs) + _k_section(runs)
    if deep_runs:
        lines += deep_section(deep_runs)
    return "\n".join(lines) + "\n"


def _intro(sweeps: Sequence[str], deep: Sequence[str], with_deep: bool) -> list[str]:
    lines = ["# Sensitivity: fixed swarm vs no swarm under the open readings", ""]
    return lines + [
        "Generated by `python scripts/sensitivity.py "
        + " ".join(sweeps)
        + "".join(f" --deep {d}" for d in deep)
        + " --out "
        "docs/sensitivity.md --csv docs/figures/sensitivity.csv` (per-run numbers in "
        "`docs/figures/sensitivity.csv`). Readings: docs/model.md D10, D15 (`env.no_swarm_mode`), "
        'D16 and "Demand regimes"; presets: docs/experiments.md.',
        "",
        'In the factorial below "fixed swarm" is the swarm system (`algo.no_swarm=false`) '
        "played by a fixed policy (`algo=greedy` or `algo=random`), compared with the no-swarm "
        "system played by the same policy; learned policies are in the last section (the deep "
        "RLDC arm, at the cells that matter)."
        if with_deep
        else "**RLDC (learned) is not in these tables** (no `--deep` sweep given). "
        '"Fixed swarm" is '
        "the swarm system (`algo.no_swarm=false`) played by a fixed policy (`algo=greedy` or "
        "`algo=random`), compared with the no-swarm system played by the same policy.",
        "",
    ]


def _sweeps_table(sweeps: Sequence[str], runs: Sequence[Run]) -> list[str]:
    lines = [
        "## Sweeps",
        "",
        "| sweep directory | runs | system | budget (train episodes x slots) | eval episodes |"
        " seeds | sweep wall (s) | command |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for sweep in sweeps:
        sr = [r for r in runs if Path(sweep).resolve() in r.path.resolve().parents]
        if not sr:
            continue
        m = sweep_meta(sweep, sr)
        systems = sorted({"swarm" if is_swarm(r) else "no swarm" for r in sr})
        b = m.budget
        cmd = m.command
        default_dir = Path("runs/sweeps") / str(m.name)
        if cmd and Path(sweep).resolve() != default_dir.resolve():
            cmd += f" hydra.sweep.dir={sweep}"
        cmd = f"`{cmd}`" if cmd else "unknown (no multirun.yaml)"
        wall = f"{m.sweep_wall_s:.0f}" if m.sweep_wall_s else "unknown"
        lines.append(
            f"| `{sweep}` | {m.n_runs} | {', '.join(systems)} | {b['train.episodes']} x "
            f"{b['train.slots']} | {b['eval.episodes']} | {','.join(map(str, b['seeds']))} | "
            f"{wall} | {cmd} |"
        )
    return lines


def _pairing_note(runs: Sequence[Run], warnings: Sequence[str]) -> list[str]:
    revs = sorted({str(r.summary.get("git_revision", "unknown"))[:7] for r in runs})
    seeds = sorted({r.seed for r in runs})
    lines = [
        "",
        f"Code revision(s): {', '.join(revs)}. Fixed policies learn nothing: a run plays its "
        "training episode(s), then greedy evaluation episodes on the evaluation seeds shared by "
        "every run (common random numbers; episode i of each run plays the same environment "
        "seed and re-seeds the policy's generators), so a swarm run and a no-swarm run of one "
        "reading are paired episode by episode. The evaluation does not depend on the training "
        + (
            f"seed: seeds {','.join(map(str, seeds))} repeat one number per reading, and an "
            "interval over seeds is zero width (shown as 'identical over n seeds'). "
            if len(seeds) > 1
            else f"seed, and these sweeps hold one seed ({seeds[0]}): no interval over seeds. "
        )
        + "The interval that counts "
        "is over the paired evaluation episodes: ratio of the means, delta method, Student t "
        "(episodes - 1 degrees of freedom). It measures the evaluation sample, not a training "
        "seed spread (there is none for fixed policies).",
        "",
    ]
    if warnings:
        lines += ["Matching warnings:", ""] + [f"- {w}" for w in warnings[:20]]
        if len(warnings) > 20:
            lines.append(f"- ... and {len(warnings) - 20} more")
        lines.append("")
    return lines


def _ratio_table(rows: Sequence[Row]) -> list[str]:
    lines = [
        "## Swarm over no swarm, per reading",
        "",
        "E^effi in bit/J (evaluation mean); ratio = fixed swarm / no swarm, 95% intervals in "
        "brackets. `l_over_q` and `follower_motion` change nothing in the no-swarm system under "
        "`followers_only` and `every_uav` (no large grids), only its swarm reference; under "
        "`swarm_geometry` both systems move. Table I's l/q is 3 (l = 300 m, q = 100 m).",
        "",
        "| no_swarm_mode | regime | policy | motion | l/q | no swarm | swarm | ratio (episodes) |"
        " ratio (seeds) | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for w in rows:
        extra = f" ({w.extra})" if w.extra else ""
        lines.append(
            f"| {w.mode}{extra} | {w.regime} | {w.policy} | {w.motion} | {w.l_over_q} | "
            f"{_num(w.mean('no_swarm'))} | {_num(w.mean('swarm'))} | {fmt_est(w.episode_est)} | "
            f"{_seed_cell(w)} | {w.verdict} |"
        )
    return lines


def _verdict_table(rows: Sequence[Row]) -> list[str]:
    lines = [
        "",
        f'## Verdict: "{CLAIM}"',
        "",
        "Per no-swarm reading and policy, over the motion x l/q cells (each cell: the verdict "
        "above; ratio range in brackets).",
        "",
        "| no_swarm_mode | regime | policy | held | not held | inconclusive | ratio range |"
        " overall |",
        "|---|---|---|---|---|---|---|---|",
    ]
    groups: dict[tuple, list[Row]] = {}
    for w in rows:
        groups.setdefault((w.mode, w.extra, w.regime, w.policy), []).append(w)
    for (mode, extra, reg, pol), ws in groups.items():
        v = [w.verdict for w in ws]
        held = sum(x == "held" for x in v)
        nh = sum(x == "not held" for x in v)
        inc = len(v) - held - nh
        lo = min(w.est.mean for w in ws)
        hi = max(w.est.mean for w in ws)
        rng = f"{lo:.2f}" if abs(hi - lo) < 5e-3 else f"{lo:.2f}-{hi:.2f}"
        overall = (
            "held" if held == len(v) else "not held" if nh == len(v)
            else "inconclusive" if inc == len(v) else "mixed"
        )  # fmt: skip
        lines.append(
            f"| {mode}{f' ({extra})' if extra else ''} | {reg} | {pol} | {held} | {nh} | {inc} | "
            f"{rng} | {overall} |"
        )
    held_all = [k for k, ws in groups.items() if all(w.verdict == "held" for w in ws)]
    return lines + ["", _summary_sentence(groups, held_all), ""]


def _trend_rows(tr: Sequence[Trend]) -> list[str]:
    out = []
    for t in tr:
        vals = ", ".join(f"{lv}: {_fmt_e(e)}" for lv, e in zip(t.levels, t.values))
        out.append(f"| {t.label} | {vals} | {t.order} | {_fmt_e(t.diff)} | {t.answer} |")
    return out


def _lq_section(runs: Sequence[Run]) -> list[str]:
    """Fig. 4's question: the order of l/q."""
    lines = [
        "## Fig. 4's question: the order of l/q (q relative to l)",
        "",
        "E^effi (bit/J, mean ± Student-t 95% over evaluation episodes, lowest seed) at each "
        "l/q = l / q (q fixed, larger large grids); 'grows' / 'falls' need a monotone order and a "
        "paired interval of E(top l/q) - E(bottom l/q) that excludes 0. The swarm system, and the "
        "no-swarm `swarm_geometry` reading (the only no-swarm reading with large grids).",
        "",
        "| system, regime, policy, motion | E^effi per l/q | order (low to high) | "
        "E(top) - E(bottom) | does efficiency grow with l/q? |",
        "|---|---|---|---|---|",
    ]
    lq_runs = [
        r for r in runs if is_swarm(r) or r.flat.get("env.no_swarm_mode") == "swarm_geometry"
    ]
    tr = trends(lq_runs, "env.l_over_q", lambda r: _label(r, with_lq=False))
    tr.sort(key=lambda t: (not t.label.startswith("swarm"), t.label))
    lines += _trend_rows(tr)
    if not tr:
        lines.append("| (the sweeps hold one l/q only) | | | | |")
    return lines


def _k_section(runs: Sequence[Run]) -> list[str]:
    """Fig. 2's question: efficiency against K."""
    lines = ["", "## Fig. 2's question: efficiency vs the number of devices K", ""]
    k_tr = trends(
        runs, "env.K", lambda r: _label(r) + f", p_request={r.flat.get('env.p_request'):g}"
    )
    if not k_tr:
        ks = sorted({(r.flat.get("env.K"), r.flat.get("env.p_request")) for r in runs})
        return lines + [
            "Skipped: the sweeps hold no K sweep. K changes only with the demand regime ("
            + ", ".join(f"K = {k} at p_request = {p:g}" for k, p in ks)
            + "), which changes the request probability at the same time. Sweep `env.K` within "
            "a regime to answer it."
        ]
    lines += [
        "| system, regime, policy, motion, l/q | E^effi per K | order | E(top) - E(bottom) |"
        " trend |",
        "|---|---|---|---|---|",
    ]
    return lines + _trend_rows(k_tr)


DEEP_SYSTEMS = ("rldc", "fixed_swarm", "no_swarm")
DEEP_CLAIMS = (("rldc", "fixed_swarm", "RLDC > fixed swarm"),
               ("fixed_swarm", "no_swarm", "fixed swarm > no swarm"),
               ("rldc", "no_swarm", "RLDC > no swarm"))  # fmt: skip


def deep_section(runs: Sequence[Run]) -> list[str]:
    """The deep RLDC arm: learners on every side (``experiment=sensitivity_deep``). Per demand
    regime, each system's mean over training seeds with its Student-t interval, and the paper's
    claims as ratios paired by training seed (the same seed's common evaluation episodes): the
    mean of the per-seed ratios with a Student-t interval over seeds."""
    by: dict[tuple[str, str], dict[int, float]] = {}
    budget: set[str] = set()
    for r in runs:
        name = str(r.flat.get("algo.name"))
        by.setdefault((regime(r.flat), name), {})[r.seed] = r.value
        slots = int(r.flat.get("train.episodes", 0)) * int(r.flat.get("train.slots", 0))
        budget.add(f"{slots * int(r.flat.get('train.batch_envs', 1)):,} env-slots "
                   f"({r.flat.get('train.batch_envs')} envs x {r.flat.get('train.episodes')} "
                   f"episodes x {r.flat.get('train.slots')} slots), "
                   f"{r.flat.get('eval.episodes')} evaluation episodes")  # fmt: skip
    walls = [float(r.summary.get("wall_s", 0.0)) for r in runs]
    revs = sorted({str(r.summary.get("git_revision", "unknown"))[:7] for r in runs})
    span = f"{min(walls):.0f}-{max(walls):.0f} s"
    out = ["", "## Deep RLDC arm: learners on every side", "",
           "`rldc-train -m experiment=sensitivity_deep` (the best deep RLDC configuration of "
           "docs/deep.md at a quick budget: " + "; ".join(sorted(budget)) + "). Under the default "
           "reading (followers_only, physical motion, l/q = 3): `algo=rldc` learns all six "
           "decisions, `algo=fixed_swarm` keeps every follower in its swarm (DC = stay) and "
           "learns the rest, `algo=no_swarm` learns without swarms. Means over training seeds "
           "with Student-t 95% intervals; a claim's ratio is paired by training seed (mean of "
           "the per-seed ratios, interval over seeds).", "",
           f"{len(runs)} runs, {span} of training wall time each (sum {sum(walls):,.0f} s), "
           f"code revision(s): {', '.join(revs)}.", "",
           "| regime | system | seeds | E^effi (bit/J) |", "|---|---|---|---|"]  # fmt: skip
    regimes = sorted({k[0] for k in by})
    for reg in regimes:
        for s in DEEP_SYSTEMS:
            vals = by.get((reg, s), {})
            if vals:
                out.append(f"| {reg} | {s} | {len(vals)} | {_fmt_e(mean_ci(vals.values()))} |")
    out += ["", "| regime | claim | seeds | ratio | verdict |", "|---|---|---|---|---|"]
    for reg in regimes:
        for a, b, claim in DEEP_CLAIMS:
            x, y = by.get((reg, a), {}), by.get((reg, b), {})
            common = sorted(set(x) & set(y))
            if not common:
                continue
            est = mean_ci([x[s] / y[s] for s in common])
            out.append(f"| {reg} | {claim} | {len(common)} | {fmt_est(est)} | {verdict(est)} |")
    return out


def _summary_sentence(groups: Mapping[tuple, list[Row]], held_all: list[tuple]) -> str:
    if not groups:
        return "No matched readings."
    if not held_all:
        return f'"{CLAIM}" holds under no reading in every motion x l/q cell.'
    names = "; ".join(f"{m}{f' ({e})' if e else ''}, {r}, {p}" for m, e, r, p in held_all)
    return f'"{CLAIM}" holds in every motion x l/q cell of: {names}.'


def write_csv(rows: Sequence[Row], runs: Sequence[Run], path: Path) -> None:
    """One line per run: its reading, system, seed and evaluation numbers; no-swarm runs also
    carry their swarm reference, the ratio and the verdict of their reading."""
    by_run: dict[Path, tuple[Row, Pair]] = {}
    for w in rows:
        for p in w.pairs.values():
            by_run[p.no_swarm.path] = (w, p)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        wr = csv.writer(f)
        wr.writerow([
            "run", "system", "no_swarm_mode", "regime", "K", "p_request", "follower_motion",
            "l_over_q", "policy", "seed", "train_episodes", "train_slots", "eval_episodes",
            "eval_ee_mean", "eval_ee_ci95", "swarm_ee_mean", "ratio", "ratio_ci_low",
            "ratio_ci_high", "verdict",
        ])  # fmt: skip
        for r in sorted(runs, key=lambda r: (is_swarm(r), str(r.path))):
            fl = r.flat
            w_p = by_run.get(r.path)
            tail: list[Any] = ["", "", "", "", ""]
            if w_p is not None:
                w, p = w_p
                e = w.est
                tail = [
                    f"{p.swarm.value:.6g}", f"{p.ratio:.6g}",
                    f"{e.low:.6g}" if math.isfinite(e.ci95) else "",
                    f"{e.high:.6g}" if math.isfinite(e.ci95) else "", w.verdict,
                ]  # fmt: skip
            wr.writerow([
                f"{r.path.parent.name}/{r.path.name}", "swarm" if is_swarm(r) else "no_swarm",
                "" if is_swarm(r) else fl.get("env.no_swarm_mode"), regime(fl), fl.get("env.K"),
                fl.get("env.p_request"), fl.get("env.follower_motion"), fl.get("env.l_over_q"),
                fl.get("algo.name"), r.seed, fl.get("train.episodes"), fl.get("train.slots"),
                fl.get("eval.episodes"), f"{r.value:.6g}",
                f"{float(r.summary.get('eval_ee_ci95', 0.0)):.6g}", *tail,
            ])  # fmt: skip


def report(sweeps: Sequence[str], out: Path, csv_path: Path | None = None,
           deep: Sequence[str] = ()) -> str:  # fmt: skip
    """Read the sweeps (and the ``deep`` arm's), write the page to ``out`` and the per-run CSV to
    ``csv_path``; returns a one-line account. A ValueError names what is missing."""
    deep_runs = [r for s in deep for r in load_runs(s)]
    if deep and not deep_runs:
        raise ValueError(f"no finished runs under {list(deep)}")
    runs = [r for s in sweeps for r in load_runs(s)]
    if not runs:
        raise ValueError(f"no finished runs under {list(sweeps)}")
    rows, warnings = match(runs)
    if not rows:
        raise ValueError("no no-swarm run matches a swarm run")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(sweeps, runs, rows, warnings, deep, deep_runs), encoding="utf-8")
    if csv_path is not None:
        write_csv(rows, runs, csv_path)
    return f"{len(runs)} runs, {len(rows)} readings, {len(warnings)} warnings; wrote {out}"
