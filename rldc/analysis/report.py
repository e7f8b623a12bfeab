"""The results page (``scripts/report.py`` writes docs/results.md) and the figure and CSV of a
sweep (``scripts/plot.py``): per sweep the figure, its table, budget, wall time, command, and the
paper's claims checked against the numbers (:mod:`rldc.analysis.claims`).
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import shlex
from pathlib import Path

from rldc.analysis import plots, sweeps
from rldc.analysis.claims import claims_for
from rldc.analysis.deviation import deviation_markdown
from rldc.analysis.sweeps import (
    FULL_LABEL,
    SUMMARY,
    SweepMeta,
    ablation_rows,
    series_map,
    sort_key,
    sweep_meta,
)


def plot_sweep(sweep_dir: str | Path, out: str | Path | None = None, name: str | None = None):
    """Write the PNG and CSV of a sweep into ``out`` (default: the sweep directory); return (png,
    csv, info, points, runs). A ValueError when no run finished or nothing varies."""
    runs = sweeps.load_runs(sweep_dir)
    if not runs:
        raise ValueError(f"no finished runs (summary.json) under {sweep_dir}")
    info = sweeps.infer_sweep(runs)
    points = sweeps.aggregate(runs, info)
    out_dir = Path(out) if out else Path(sweep_dir)
    stem = name or sweeps.sweep_meta(sweep_dir, runs).name
    png, csv = out_dir / f"{stem}.png", out_dir / f"{stem}.csv"
    if info.kind == "ablation":
        rows = sweeps.ablation_rows(points)
        sweeps.write_ablation_csv(rows, csv)
        plots.plot_ablation(rows, png)
    elif info.x_key is None:
        raise ValueError(f"nothing varies across the runs under {sweep_dir}")
    else:
        sweeps.write_points_csv(points, info, csv)
        plots.plot_points(points, info, png)
    return png, csv, info, points, runs


HEADINGS = {
    "fig2": "Fig. 2: energy efficiency vs the number of IoT devices",
    "fig3": "Fig. 3: energy efficiency vs the UAV velocity",
    "fig4": "Fig. 4: energy efficiency vs the storage capacity of each leader UAV",
    "ablation": "Ablations: each learned decision replaced by a fixed rule",
    "sweep": "Sweep",
}
CRITERIA = """\
How claims are judged (numbers: greedy evaluation E^effi in bit/J, mean over training seeds, 95%
Student-t intervals over seeds; every run is evaluated on the same evaluation seeds):
- *rises with x*: Spearman ρ of the point means over x is at least 0.8 and the last point exceeds
  the first; significant when Welch's 95% interval of (last - first) excludes 0.
- *rises then falls*: the maximum of the point means is at an interior x; significant when the
  maximum exceeds both end points with Welch intervals excluding 0.
- *A > B*: A's mean exceeds B's at every common x; significant when the 95% intervals do not
  overlap at every point (overlapping intervals: "not significant").
- *q = 50 m beats 25 m and 75 m*: at every S_L; significance as for A > B.
With one seed per point no interval exists and nothing is significant.
"""


def _fmt_s(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "unknown"
    return f"{s / 60:.1f} min" if s >= 60 else f"{s:.1f} s"


def _rel(path: Path, base: Path) -> str:
    return Path(os.path.relpath(path, base)).as_posix()


def _budget_line(meta: SweepMeta) -> str:
    b = meta.budget
    return (
        f"{meta.n_runs} runs; train.episodes={b['train.episodes']}, train.slots={b['train.slots']}"
        f", train.batch_envs={b['train.batch_envs']}, eval.episodes={b['eval.episodes']} "
        f"(every {b['eval.every']}), seeds {b['seeds']}, learner {b['learner.kind']}; "
        f"{b['train_slots_total']:,} training slots in total."
    )


def _wall_line(meta: SweepMeta) -> str:
    where = f" on `{meta.host}`" if meta.host else ""
    launcher = f", launcher `{meta.launcher}`" if meta.launcher else ""
    return (
        f"sum of the runs' wall_s {_fmt_s(meta.sum_wall_s)}; sweep wall clock "
        f"{_fmt_s(meta.sweep_wall_s)} (from {meta.wall_source}){where}{launcher}."
    )


def _points_table(points, info) -> list[str]:
    series = series_map(points)
    xs = sorted({sort_key(p.x): p.x for p in points}.items())
    labels = list(series)
    lines = [f"| {info.x_label} | " + " | ".join(labels) + " |",
             "|---" * (len(labels) + 1) + "|"]  # fmt: skip
    for key, x in xs:
        cells = []
        for lbl in labels:
            p = next((p for p in series[lbl] if sort_key(p.x) == key), None)
            cells.append(p.est.fmt() if p else "")
        lines.append(f"| {x:g} | " + " | ".join(cells) + " |" if isinstance(x, float)
                     else f"| {x} | " + " | ".join(cells) + " |")  # fmt: skip
    return lines


def _claims_table(claims) -> list[str]:
    lines = ["| claim | verdict | significance | evidence |", "|---|---|---|---|"]
    for c in claims:
        lines.append(f"| {c.claim} | {c.verdict} | {c.significance} | {c.evidence} |")
    return lines


def sweep_section(sweep_dir: Path, out_md: Path, fig_dir: Path) -> tuple[list[str], list]:
    png, csv, info, points, runs = plot_sweep(sweep_dir, fig_dir)
    meta = sweep_meta(sweep_dir, runs)
    base = out_md.parent
    title = HEADINGS.get(info.kind, "Sweep")
    lines = [f"## {title} (`{meta.name}`)", ""]
    lines += [f"![{meta.name}]({_rel(png, base)})", ""]
    claims: list = []
    if info.kind == "ablation":
        rows = ablation_rows(points)
        lines += [
            "Change in efficiency vs the full RLDC, paired over training seeds (95% t interval).",
            "",
            "| variant | E^effi (bit/J) | Δ vs full RLDC | significant |",
            "|---|---|---|---|",
        ]
        for r in rows:
            delta = "—" if r.label.startswith(FULL_LABEL) else r.delta.fmt()
            sig = "—" if r.label.startswith(FULL_LABEL) else ("yes" if r.significant else "no")
            lines.append(f"| {r.label} | {r.est.fmt()} | {delta} | {sig} |")
    else:
        lines += ["E^effi (bit/J), mean ± 95% CI over training seeds:", ""]
        lines += _points_table(points, info)
        claims = claims_for(points, info)
        for c in claims:
            c.figure = meta.name
    lines += [
        "",
        f"Numbers: [{csv.name}]({_rel(csv, base)}). Sweep directory: `{sweep_dir}`.",
        "",
        f"- Budget: {_budget_line(meta)}",
        f"- Wall time: {_wall_line(meta)}",
        f"- Code revision(s): {', '.join(f'`{r}`' for r in meta.revisions)}.",
    ]
    if meta.command:
        lines.append(f"- Regenerate: `{meta.command}`, then `python scripts/plot.py {sweep_dir}`.")
    if claims:
        lines += ["", "Paper's claims:", ""] + _claims_table(claims)
    lines.append("")
    return lines, claims


def deviation_section(paths: list[Path]) -> list[str]:
    lines = ["## Unilateral deviations (empirical gap to equilibrium)", ""]
    lines.append(
        "A gap near 0 (interval covering 0) means the re-learning agent found no profitable "
        "unilateral deviation from the trained joint policy; a significantly positive gap means "
        "it did (the trained policies are not an equilibrium at this budget)."
    )
    lines.append("")
    for p in paths:
        res = json.loads(Path(p).read_text())
        lines.append(deviation_markdown(res))
        lines.append(f"Command: `python scripts/deviation.py {res['run_dir']}` "
                     f"(--episodes {res['relearn_episodes']} --eval-episodes "
                     f"{res['eval_episodes']}); {_fmt_s(res.get('wall_s'))}.")  # fmt: skip
        lines.append("")
    return lines


def default_sweeps() -> list[Path]:
    root = Path("runs/sweeps")
    out = []
    for name in ("fig2", "fig3", "fig4", "ablation"):
        for cand in (root / name, root / f"{name}_quick"):
            if cand.is_dir() and any(cand.rglob(SUMMARY)):
                out.append(cand)
                break
    return out


def _learner_of(sweep: Path) -> str:
    """'tabular (printed states)' / 'dqn' ... of a sweep's first run (from its config.json)."""
    for cfg in sorted(sweep.rglob("config.json")):
        lr = json.loads(cfg.read_text()).get("learner", {})
        kind = lr.get("kind", "?")
        return f"{kind} ({lr['state']} states)" if kind == "tabular" and "state" in lr else kind
    return "?"


def build_report(sweep_dirs: list[Path], deviations: list[Path], out_md: Path, fig_dir: Path,
                 argv: list[str] | None = None) -> str:  # fmt: skip
    """Write the results page of the sweeps (and deviation studies) to ``out_md``, the figures
    and CSVs to ``fig_dir``; ``argv`` is the command line the page names. Returns the page."""
    sections, all_claims = [], []
    for s in sweep_dirs:
        lines, claims = sweep_section(s, out_md, fig_dir)
        sections += lines
        all_claims += claims
    cmd = "python scripts/report.py " + " ".join(shlex.quote(a) for a in (argv or []))
    learners = sorted({_learner_of(s) for s in sweep_dirs})
    head = [
        "# Results",
        "",
        f"Generated by `{cmd.strip()}` on {dt.datetime.now().strftime('%Y-%m-%d %H:%M')}. "
        "Do not edit by hand: rerun the sweeps and this script.",
        "",
        f"Learner in these sweeps: {', '.join(learners)}. Tabular RLDC with the paper's printed "
        "states barely learns at these budgets (almost every state it meets is new; at the paper "
        "scale 141 ± 8 bit/J after training against 110 untrained, docs/comparison.md), so the "
        "RLDC curves show the table's policy, not what learning dynamic clustering can do. "
        "Learners against the greedy heuristic: docs/comparison.md; the paper's three claims "
        'with deep learners on every side: docs/sensitivity.md ("Deep RLDC arm"). No swarm is '
        "read as `env.no_swarm_mode=followers_only` (docs/model.md D15).",
        "",
        CRITERIA,
    ]
    if all_claims:
        head += ["## Claims at a glance", ""]
        head += ["| sweep | claim | verdict | significance |", "|---|---|---|---|"]
        head += [f"| {c.figure} | {c.claim} | {c.verdict} | {c.significance} |" for c in all_claims]
        head.append("")
    text = "\n".join(head + sections + (deviation_section(deviations) if deviations else []))
    out_md.parent.mkdir(parents=True, exist_ok=True)
    out_md.write_text(text)
    return text
