"""Reading sweeps back: the runs of a sweep, the swept parameter, points and series, CSV tables,
ablation rows and the sweep's metadata (budget, wall time, regenerating command).

A *sweep directory* is any directory holding run directories (each with a ``summary.json``
written by :func:`rldc.run.experiment.train`), usually a Hydra multirun directory
``runs/sweeps/<name>``. Nothing here assumes how or where the runs were launched.

A point (one series at one value of the swept parameter) is the mean over training seeds of
each run's greedy evaluation efficiency (``eval_ee_mean``, itself a mean over evaluation episodes
on seeds shared by every run), with its 95% Student-t interval over seeds (undefined for one
seed; :mod:`rldc.run.stats`).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rldc.model.decisions import DECISIONS
from rldc.run.callbacks import TIMING
from rldc.run.config import upgrade
from rldc.run.experiment import SUMMARY, flatten
from rldc.run.stats import Estimate, mean_ci, paired

# Config keys that never define a point of a figure.
IGNORED_KEYS = frozenset(
    {
        "seed", "name", "progress", "tensorboard", "device", "threads", "train.resume",
        "train.checkpoint_every", "train.log_every", "env.T", "env.no_swarm",
    }
)  # fmt: skip
X_PREFERENCE = ("env.K", "env.v", "env.S_L")
FIGURES = {"env.K": "fig2", "env.v": "fig3", "env.S_L": "fig4"}
AXIS_LABELS = {
    "env.K": "Number of IoT devices",
    "env.v": "UAV velocity (m/s)",
    "env.S_L": "Storage capacity of each leader UAV",
    "env.q": "Small grid side q (m)",
}
ALGO_LABELS = {
    "rldc": "RLDC",
    "fixed_swarm": "Fixed swarm",
    "no_swarm": "No swarm",
    "greedy": "Greedy",
    "random": "Random",
}
ALGO_ORDER = ("rldc", "fixed_swarm", "no_swarm", "greedy", "random")
FULL_LABEL = "full RLDC"


@dataclass
class Run:
    """One finished run: its directory, summary.json and flattened resolved config."""

    path: Path
    summary: dict[str, Any]
    flat: dict[str, Any]

    @property
    def value(self) -> float:
        return float(self.summary["eval_ee_mean"])

    @property
    def seed(self) -> int:
        return int(self.flat.get("seed", self.summary.get("seed", 0)))


def load_runs(sweep_dir: str | Path) -> list[Run]:
    """Every run under ``sweep_dir`` (recursively) that has a readable summary.json."""
    root = Path(sweep_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root} is not a directory")
    runs = []
    for path in sorted(root.rglob(SUMMARY)):
        try:
            summary = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        cfg = summary.get("config")
        if cfg is None and (path.parent / "config.json").exists():
            cfg = json.loads((path.parent / "config.json").read_text())
        if not isinstance(cfg, Mapping) or "eval_ee_mean" not in summary:
            continue
        runs.append(Run(path.parent, summary, flatten(upgrade(dict(cfg)))))
    return runs


def sort_key(v: Any) -> tuple:
    """Order of swept values: numbers by value, then everything else by text."""
    return (0, float(v), "") if isinstance(v, int | float) and not isinstance(v, bool) else (
        1, 0.0, str(v))  # fmt: skip


def _varying(runs: Sequence[Run], keys: Iterable[str] | None = None) -> list[str]:
    keys = sorted(set().union(*(r.flat for r in runs))) if keys is None else list(keys)
    return [k for k in keys if len({_hashable(r.flat.get(k)) for r in runs}) > 1]


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, list) else v


def decision_label(flat: Mapping[str, Any]) -> str:
    """Which decisions an algorithm does not learn, e.g. 'er=threshold'; FULL_LABEL if none."""
    fixed = [f"{d}={flat.get(f'algo.{d}')}" for d in DECISIONS if flat.get(f"algo.{d}") != "learn"]
    if flat.get("algo.no_swarm"):
        fixed.insert(0, "no_swarm")
    return ", ".join(fixed) if fixed else FULL_LABEL


@dataclass
class SweepInfo:
    """What a sweep varied: the x axis, the keys splitting series, and the figure it makes."""

    kind: str  # fig2 | fig3 | fig4 | ablation | sweep | single
    x_key: str | None
    series_keys: list[str]  # non-algo keys that split series (e.g. env.q in Fig. 4)
    label_keys: list[str]  # algo./learner. keys varying within one algorithm or learner kind
    varying: list[str]

    @property
    def x_label(self) -> str:
        return AXIS_LABELS.get(self.x_key or "", self.x_key or "")


def infer_sweep(runs: Sequence[Run]) -> SweepInfo:
    """Infer the swept parameter from the configs: the keys that vary besides seed and algo."""
    if not runs:
        raise ValueError("no finished runs (summary.json) found")
    varying = _varying(runs)
    swept = [
        k for k in varying if k not in IGNORED_KEYS and not k.startswith(("algo.", "learner."))
    ]
    x_key = next((k for k in X_PREFERENCE if k in swept), None)
    if x_key is None and swept:
        x_key = max(swept, key=lambda k: (len({_hashable(r.flat.get(k)) for r in runs}), k))
    series_keys = [k for k in swept if k != x_key]
    label_keys: list[str] = []
    for prefix, by in (("algo.", "algo.name"), ("learner.", "learner.kind")):
        groups: dict[Any, list[Run]] = {}
        for r in runs:
            groups.setdefault(r.flat.get(by), []).append(r)
        keys = [k for k in varying if k.startswith(prefix) and k not in (by, "algo.no_swarm")]
        label_keys += [k for k in keys if any(_varying(g, [k]) for g in groups.values())]
    if x_key is not None:
        kind = FIGURES.get(x_key, "sweep")
    elif any(k.startswith("algo.") for k in varying):
        kind = "ablation"
    else:
        kind = "single"
    return SweepInfo(kind, x_key, series_keys, label_keys, varying)


@dataclass
class Point:
    """One series at one x: per-seed values and their estimate."""

    series: tuple
    label: str
    algo: str
    learner: str
    extra: dict[str, Any]
    x: Any
    values: dict[int, float] = field(default_factory=dict)
    runs: list[Path] = field(default_factory=list)

    @property
    def est(self) -> Estimate:
        return mean_ci(self.values.values())


def _extra_label(key: str, value: Any) -> str:
    short = key.split(".")[-1]
    if key == "env.q":
        return f"q = {value:g} m"
    return f"{short} = {value}"


def series_of(run: Run, info: SweepInfo) -> tuple[tuple, str]:
    """(sort key, legend label) of the series a run belongs to."""
    f = run.flat
    algo = str(f.get("algo.name", "rldc"))
    kind_varies = "learner.kind" in info.varying
    if info.kind == "ablation":
        label = decision_label(f)
        fixed = [i for i, d in enumerate(DECISIONS) if f.get(f"algo.{d}") != "learn"]
        base: tuple = (min(fixed) + 1 if fixed else 0, label)
    else:
        label = ALGO_LABELS.get(algo, algo)
        rank = ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER)
        base = (rank, algo)
    parts = [label]
    if kind_varies:
        parts[0] += " (DQN)" if f.get("learner.kind") == "dqn" else " (tabular)"
    if info.kind != "ablation":
        parts += [f"{k.split('.', 1)[1]}={f.get(k)}" for k in info.label_keys]
    parts += [_extra_label(k, f.get(k)) for k in info.series_keys]
    key = (
        *base,
        str(f.get("learner.kind")) if kind_varies else "",
        *(str(f.get(k)) for k in info.label_keys if info.kind != "ablation"),
        *(sort_key(f.get(k)) for k in info.series_keys),
    )
    return key, ", ".join(parts)


def aggregate(runs: Sequence[Run], info: SweepInfo) -> list[Point]:
    """Group runs into points (series, x); per seed the run's eval_ee_mean (last run wins)."""
    points: dict[tuple, Point] = {}
    for r in runs:
        skey, label = series_of(r, info)
        x = r.flat.get(info.x_key) if info.x_key else None
        key = (skey, sort_key(x) if x is not None else None)
        if key not in points:
            points[key] = Point(
                skey, label, str(r.flat.get("algo.name")), str(r.flat.get("learner.kind")),
                {k: r.flat.get(k) for k in info.series_keys}, x,
            )  # fmt: skip
        points[key].values[r.seed] = r.value
        points[key].runs.append(r.path)
    return [points[k] for k in sorted(points, key=lambda k: (k[0], k[1] or ()))]


def series_map(points: Sequence[Point]) -> dict[str, list[Point]]:
    """label -> points sorted by x (insertion order of series follows their sort key)."""
    out: dict[str, list[Point]] = {}
    for p in points:
        out.setdefault(p.label, []).append(p)
    for pts in out.values():
        pts.sort(key=lambda p: sort_key(p.x))
    return out


# --------------------------------------------------------------------------------------------
# CSV


def write_points_csv(points: Sequence[Point], info: SweepInfo, path: str | Path) -> None:
    """One row per point: series, swept value, n seeds, mean, std, 95% CI and per-seed values."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = list(info.series_keys)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["kind", "series", "algo", "learner", *extra, "x_key", "x", "n", "mean",
                    "std", "ci95", "ci_low", "ci_high", "seeds", "values"])  # fmt: skip
        for p in points:
            e = p.est
            seeds = sorted(p.values)
            w.writerow([
                info.kind, p.label, p.algo, p.learner, *(p.extra.get(k) for k in extra),
                info.x_key or "", "" if p.x is None else p.x, e.n, _f(e.mean), _f(e.std),
                _f(e.ci95), _f(e.low), _f(e.high), " ".join(map(str, seeds)),
                " ".join(repr(p.values[s]) for s in seeds),
            ])  # fmt: skip


def _f(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else ""


def read_points_csv(path: str | Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


# --------------------------------------------------------------------------------------------
# ablations


@dataclass
class AblationRow:
    label: str
    est: Estimate
    delta: Estimate  # vs full RLDC (paired over seeds)
    runs: int

    @property
    def significant(self) -> bool:
        d = self.delta
        return math.isfinite(d.ci95) and (d.low > 0 or d.high < 0)


def ablation_rows(points: Sequence[Point]) -> list[AblationRow]:
    """Each variant's efficiency and its change vs the full RLDC (paired by seed)."""
    full = next((p for p in points if p.label.split(", (")[0] == FULL_LABEL
                 or p.label.startswith(FULL_LABEL)), None)  # fmt: skip
    rows = []
    for p in points:
        delta = (
            paired(p.values, full.values) if full is not None and p is not full
            else Estimate(0.0 if p is full else math.nan, math.nan, math.nan, 0)
        )  # fmt: skip
        rows.append(AblationRow(p.label, p.est, delta, len(p.runs)))
    return rows


def write_ablation_csv(rows: Sequence[AblationRow], path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["variant", "n", "mean", "ci95", "delta", "delta_ci95", "delta_low",
                    "delta_high", "significant"])  # fmt: skip
        for r in rows:
            w.writerow([r.label, r.est.n, _f(r.est.mean), _f(r.est.ci95), _f(r.delta.mean),
                        _f(r.delta.ci95), _f(r.delta.low), _f(r.delta.high),
                        r.significant])  # fmt: skip


# --------------------------------------------------------------------------------------------
# sweep metadata (budget, wall time, command)


def _load_yaml(path: Path) -> dict[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return {}
    return data if isinstance(data, dict) else {}


@dataclass
class SweepMeta:
    name: str
    n_runs: int
    budget: dict[str, Any]
    sum_wall_s: float
    sweep_wall_s: float | None
    wall_source: str
    command: str | None
    launcher: str | None
    revisions: list[str]
    host: str | None


def _unique(values: Iterable[Any]) -> Any:
    u = sorted({_hashable(v) for v in values}, key=sort_key)
    return u[0] if len(u) == 1 else u


def sweep_meta(sweep_dir: str | Path, runs: Sequence[Run]) -> SweepMeta:
    """Budget, wall times and the regenerating command of a sweep directory."""
    root = Path(sweep_dir)
    budget = {
        k: _unique(r.flat.get(k) for r in runs)
        for k in (
            "train.episodes",
            "train.slots",
            "train.batch_envs",
            "eval.episodes",
            "eval.every",
            "learner.kind",
        )  # fmt: skip
    }
    budget["seeds"] = sorted({r.seed for r in runs})
    budget["train_slots_total"] = int(sum(r.summary.get("train_slots", 0) for r in runs))
    sum_wall = float(sum(r.summary.get("wall_s", 0.0) for r in runs))
    timing = {}
    if (root / TIMING).exists():
        try:
            timing = json.loads((root / TIMING).read_text())
        except (OSError, json.JSONDecodeError):
            timing = {}
    if timing.get("wall_s"):
        sweep_wall, source = float(timing["wall_s"]), "sweep_timing.json"
    else:
        starts = [p.stat().st_mtime for p in root.rglob(".hydra/config.yaml")]
        ends = [(r.path / SUMMARY).stat().st_mtime for r in runs]
        first = min(starts) if starts else None
        if first is not None and ends:
            sweep_wall, source = max(ends) - first, "file times"
        else:
            sweep_wall, source = None, "unknown"
    mr = _load_yaml(root / "multirun.yaml")
    command, launcher = None, timing.get("launcher")
    hydra = mr.get("hydra", {}) if isinstance(mr.get("hydra"), dict) else {}
    ov = hydra.get("overrides", {}) or {}
    if ov:
        task = list(ov.get("task") or [])
        hyd = [o for o in (ov.get("hydra") or [])
               if not o.split("=")[0].lstrip("+~").startswith(("hydra.sweep.dir", "hydra.run.dir",
                                                              "hydra.mode"))]  # fmt: skip
        command = "rldc-train -m " + " ".join(_quote(o) for o in hyd + task)
        choices = (hydra.get("runtime") or {}).get("choices") or {}
        launcher = choices.get("hydra/launcher", launcher)
    name = str(_unique(r.flat.get("name") for r in runs)) if runs else root.name
    revisions = sorted({str(r.summary.get("git_revision", "unknown")) for r in runs})
    return SweepMeta(name, len(runs), budget, sum_wall, sweep_wall, source, command, launcher,
                     revisions, timing.get("host"))  # fmt: skip


def _quote(s: str) -> str:
    import shlex

    return shlex.quote(s)
