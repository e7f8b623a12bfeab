"""Tables of ``learner=expert`` runs: one row a seed (docs/figures/expert_*.csv) and the rounds'
curve (the ratio to greedy against rounds, env-slots and wall time), with Student-t intervals
over seeds for the recipe and over episodes for each seed; and :func:`refit_pooled`, one head
fitted on the labels of several runs (what more layouts buy, without collecting them again)."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rldc.run.stats import mean_ci

__all__ = [
    "COLUMNS", "DQFD_COLUMNS", "dqfd_rows", "expert_rows", "export_start", "recipe_line",
    "TARGETS", "off_rule", "rechoose_margins", "refit_pooled", "round_rows", "write_csv",
]  # fmt: skip

#: Per-seed columns: bit/J means over the evaluation episodes; ``ratio`` the mean of per-episode
#: ratios to greedy on the same episodes (``ratio_ci95`` over episodes), ``ratio_of_means`` the
#: ratio of the two means; ``wall_s`` the whole run, collection included.
COLUMNS = ("seed", "expert", "greedy", "ratio", "ratio_ci95", "ratio_of_means", "better_in",
           "episodes", "rounds", "margin", "wall_s", "env_slots", "planner_slots",
           "command")  # fmt: skip


def _read(run: str | Path, what: str = "not a finished run") -> dict[str, Any]:
    """A run's summary.json; ValueError naming the run (and ``what`` it then is not)."""
    path = Path(run) / "summary.json"
    if not path.is_file():
        raise ValueError(f"{run}: no summary.json ({what})")
    return json.loads(path.read_text())


def _rounds(run: str | Path) -> list[dict[str, dict[str, np.ndarray]]]:
    """The label rows of every round in a ``learner=expert`` run's checkpoint."""
    from rldc.run.checkpoint import load_checkpoint
    from rldc.run.rundir import CHECKPOINT

    return load_checkpoint(Path(run) / CHECKPOINT)[1]["expert"]["rounds"]


def _summary(run: Path) -> dict[str, Any]:
    s = _read(run)
    if s.get("learner") != "expert" or "greedy_ee" not in s:
        raise ValueError(f"{run}: not an evaluated learner=expert run")
    return s


def expert_rows(runs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """One row per run (:data:`COLUMNS`), in the order given."""
    rows = []
    for run in runs:
        s = _summary(Path(run))
        v, g = np.asarray(s["eval_ee"]), np.asarray(s["greedy_ee"])
        r = v / g
        rows.append({
            "seed": s["seed"], "expert": float(v.mean()), "greedy": float(g.mean()),
            "ratio": float(r.mean()), "ratio_ci95": mean_ci(r.tolist()).ci95 if r.size > 1 else "",
            "ratio_of_means": float(v.mean() / g.mean()), "better_in": int((v > g).sum()),
            "episodes": int(v.size), "rounds": s["rounds"], "margin": s["margin"],
            "wall_s": float(s["wall_s"]), "env_slots": int(s["env_slots"]),
            "planner_slots": int(s["planner_slots"]), "command": s.get("command", ""),
        })  # fmt: skip
    return rows


def recipe_line(rows: list[dict[str, Any]]) -> str:
    """The recipe over seeds: mean +- Student-t 95% half-width of the per-seed ratios."""
    n = len(rows)
    a = mean_ci([r["ratio"] for r in rows])
    b = mean_ci([r["ratio_of_means"] for r in rows])
    w = max(r["wall_s"] for r in rows) / 60.0
    if n < 2:
        return (f"1 seed: mean of per-episode ratios {a.mean:.3f}, ratio of means {b.mean:.3f} "
                f"(no interval over seeds); run {w:.1f} min")  # fmt: skip
    return (f"{n} seeds: mean of per-episode ratios {a.mean:.3f} +- {a.ci95:.3f}, ratio of "
            f"means {b.mean:.3f} +- {b.ci95:.3f} (95% Student-t over seeds); longest run "
            f"{w:.1f} min")  # fmt: skip


def round_rows(runs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The rounds' curve: per run and round, env-slots and wall time so far and the ratios."""
    out = []
    for run in runs:
        s = _summary(Path(run))
        slots = {int(r): int(n) for r, _, n in s["eval_history"]}
        for h in s["history"]:
            k = int(h["round"])
            out.append({"seed": s["seed"], "round": k, "env_slots": slots.get(k, 0),
                        "wall_s": float(h["wall_s"]), "ratio": h["eval/ratio_greedy"],
                        "ratio_of_means": h["eval/ratio_of_means"],
                        "margin": h["expert/margin"]})  # fmt: skip
    return out


def write_csv(rows: list[dict[str, Any]], path: str | Path) -> None:
    """Rows as CSV (the keys of the first row as the header)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _shrunk(cols: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    g, se = cols["g"], cols["s"]
    ratio = np.divide(se**2, g**2, out=np.full(g.shape, np.inf, g.dtype), where=g != 0)
    keep = np.maximum(0.0, 1.0 - ratio)  # a zero gain stays zero
    return {**cols, "g": (g * keep).astype(cols["g"].dtype)}


#: refit_pooled's fit targets: the labels' columns -> the columns fitted.
TARGETS = {"gain": lambda cols: cols, "shrunk": _shrunk}


def refit_pooled(
    runs: Sequence[str | Path], *, decision: str = "lt", members: int = 1, hidden: int = 128,
    epochs: int = 30, margins: Sequence[float] = (0.0, 25.0, 50.0, 100.0), seed: int = 12345,
    validation_first: int = 1000, validation_episodes: int = 50, episodes: int = 200,
    target: str = "gain",
) -> dict[str, Any]:  # fmt: skip
    """Fit one ``decision`` head on every round's labels of ``runs`` (their checkpoints; the
    runs' layouts are disjoint when their seeds differ), choose the margin on the validation
    episodes and play the test episodes 0..``episodes``-1 against greedy on the same episodes.
    ``target``: ``gain`` fits the labels' gains, ``shrunk`` each gain shrunk towards 0 (greedy's
    action) by its SE bound ``s``, positive-part James-Stein per target: ``g max(0, 1 - s^2 /
    g^2)``; ``s`` bounds the SE from above (:func:`rldc.algos.labels.relative_to_rule`), so the
    shrinkage is conservative.
    Returns the rows and layouts pooled, the fit's (train, held-out) MSE, the validation mean
    E^effi per margin, the margin (:func:`rldc.learners.expert.choose_margin`, the learner's own
    choice), and the test's mean of per-episode ratios (with its interval over
    episodes), ratio of means, and the test values (bit/J)."""
    from rldc.learners.expert import (
        ExpertConfig,
        choose_margin,
        fit_heads,
        learned_sources,
        make_policy,
    )
    from rldc.run import seeds as S
    from rldc.run.config import scenario_from_cfg
    from rldc.run.evaluation import evaluate, run_config
    from rldc.sim.simulator import Simulator

    if target not in TARGETS:
        raise ValueError(f"target={target!r}: must be one of {list(TARGETS)}")
    if not runs:
        raise ValueError("refit_pooled: no runs given")
    configs = [run_config(r) for r in runs]
    if any(c["env"] != configs[0]["env"] or c["algo"] != configs[0]["algo"] for c in configs):
        raise ValueError("refit_pooled: the runs' env or algo differ; pool runs of one system")
    rows, layouts = [], 0
    for run, c in zip(runs, configs, strict=True):
        rounds = _rounds(run)
        if decision not in (rounds[0] if rounds else {}):
            raise ValueError(f"{run}: no {decision} labels (learner.decisions of the run)")
        rows += [{decision: TARGETS[target](r[decision])} for r in rounds]
        layouts += c["learner"]["layouts"] * len(rounds)
    cfg = ExpertConfig(decisions=[decision], members=members, hidden=hidden, epochs=epochs)
    cfg.validate()
    heads, mse = fit_heads(rows, [decision], cfg, {decision: seed})
    sim = Simulator(scenario_from_cfg(configs[0]), batch_size=1, seed=0)
    sources = learned_sources(configs[0]["algo"], [decision])

    def play(h: dict[str, Any], m: float, n: int, first: int) -> np.ndarray:
        rng = S.rules_rng(0)  # re-seeded every evaluation episode: any seed plays the same
        pol = make_policy(sim, h, sources, m, rng)
        return np.asarray(evaluate(sim, pol, n, {"rules": rng}, first))

    margin, val = choose_margin(
        lambda m: play(heads, m, validation_episodes, validation_first), list(margins)
    )
    v, g = play(heads, margin, episodes, 0), play({}, 0.0, episodes, 0)
    r = v / g
    return {"runs": len(runs), "rows": int(sum(x[decision]["x"].shape[0] for x in rows)),
            "layouts": layouts, "mse": mse[decision], "validation": val, "margin": margin,
            "ratio": float(r.mean()), "ratio_ci95": mean_ci(r.tolist()).ci95,
            "ratio_of_means": float(v.mean() / g.mean()), "values": v.tolist()}  # fmt: skip


def rechoose_margins(
    run: str | Path, values: Sequence[float], *, episodes: int | None = None,
    validation_episodes: int | None = None,
) -> dict[str, Any]:  # fmt: skip
    """A finished ``learner=expert`` run's heads with each head's margin chosen again among
    ``values`` (``learner.decision_margins``: the trainer's own search, from the run's joint
    margin, on the run's validation episodes), then played on the run's test episodes
    0..``episodes``-1 (default: all of them) against the run's greedy values there;
    ``validation_episodes`` replaces the run's count (from its ``validation_first``). Returns
    the joint margin, each head's, the run's own test ratio and the new one (mean of
    per-episode ratios, interval over episodes, ratio of means) and the test values."""
    from rldc.learners.distilled import load_heads
    from rldc.learners.expert import ExpertConfig, ExpertTrainer, make_policy
    from rldc.run import seeds as S
    from rldc.run.config import scenario_from_cfg
    from rldc.run.evaluation import evaluate, run_config
    from rldc.sim.simulator import Simulator

    s, c = _summary(Path(run)), run_config(run)
    g = np.asarray(s["greedy_ee"])
    n = g.size if episodes is None else int(episodes)
    if not 1 <= n <= g.size:
        raise ValueError(f"episodes={episodes!r}: must be in [1, {g.size}] (the run's test)")
    over = {"decision_margins": list(values)}
    if validation_episodes is not None:
        over["validation_episodes"] = validation_episodes
    cfg = ExpertConfig(**{**c["learner"], "kind": "expert", **over})
    cfg.validate()
    tr = ExpertTrainer(cfg, c, scenario_from_cfg(c), S)
    tr.esim = Simulator(scenario_from_cfg(c), batch_size=1, seed=0)

    class _Ctx:  # the run system's evaluation, as refit_pooled plays it
        @staticmethod
        def evaluate(pol: Any, rngs: dict, k: int, first: int) -> list[dict[str, float]]:
            return [{"ee_mean": x} for x in evaluate(tr.esim, pol, k, rngs, first)]

    heads = load_heads(run)
    per = tr._decision_margins(_Ctx, heads, float(s["margin"]))
    rng = S.rules_rng(tr.seed)
    v = np.asarray(evaluate(tr.esim, make_policy(tr.esim, heads, tr.sources, per, rng), n,
                            {"rules": rng}, 0))  # fmt: skip
    r, own = v / g[:n], np.asarray(s["eval_ee"])[:n] / g[:n]
    return {"run": str(run), "seed": s["seed"], "margin": s["margin"], "decision_margins": per,
            "own_ratio": float(own.mean()), "ratio": float(r.mean()),
            "ratio_ci95": mean_ci(r.tolist()).ci95,
            "ratio_of_means": float(v.mean() / g[:n].mean()), "episodes": n,
            "values": v.tolist()}  # fmt: skip


def export_start(run: str | Path, out: str | Path) -> Path:
    """A ``learner=dqfd`` start directory ``out`` from a ``learner=expert`` run: a copy of its
    ``heads.pt`` and its checkpoint's labels as ``labels.npz`` (for a run without a
    ``labels.npz``). ``out`` must not exist; the run is only read."""
    import shutil

    from rldc.learners.expert import HEADS, LABELS, save_labels

    run, out = Path(run), Path(out)
    _summary(run)
    if out.exists():
        raise ValueError(f"{out}: exists (a start directory is written once)")
    rounds = _rounds(run)
    out.mkdir(parents=True)
    try:
        shutil.copyfile(run / HEADS, out / HEADS)
        save_labels(rounds, out / LABELS)
    except BaseException:
        shutil.rmtree(out)
        raise
    return out


#: Per-seed columns of ``learner=dqfd`` runs: ``start`` is the evaluation before any training
#: (the expert heads' argmax), ``dqfd`` the last; ratios to greedy's values on the same episodes
#: (``ratio``: mean of per-episode ratios, ``ratio_ci95`` over episodes; ``start_ratio`` of the
#: means, the step-0 evaluation keeping only its mean); ``curve`` the ratio of means at each
#: evaluation, ``env-slots:ratio`` joined by spaces.
DQFD_COLUMNS = ("seed", "demo_weight", "lr", "start", "dqfd", "greedy", "start_ratio", "ratio",
                "ratio_ci95", "ratio_of_means", "better_in", "episodes", "env_slots", "wall_s",
                "curve", "command")  # fmt: skip


def dqfd_rows(runs: Sequence[str | Path], greedy: str | Path) -> list[dict[str, Any]]:
    """One row per ``learner=dqfd`` run (:data:`DQFD_COLUMNS`), paired with the greedy run
    ``greedy`` (an ``algo=greedy`` run evaluated on the same episodes: its ``eval_ee``)."""
    gs = _read(greedy, "the greedy run to pair with")
    if gs.get("algo") != "greedy" or "eval_ee" not in gs:
        raise ValueError(f"{greedy}: not an evaluated algo=greedy run")
    g = np.asarray(gs["eval_ee"])
    rows = []
    for run in runs:
        s = _read(run)
        if s.get("learner") != "dqfd" or not s.get("eval_history"):
            raise ValueError(f"{run}: not an evaluated learner=dqfd run")
        if s["config"]["env"] != gs["config"]["env"]:
            raise ValueError(f"{run}: another env than the greedy run's")
        v = np.asarray(s["eval_ee"])
        if v.size != g.size:
            raise ValueError(f"{run}: {v.size} evaluation episodes, the greedy run {g.size}")
        r = v / g
        hist = s["eval_history"]
        rows.append({
            "seed": s["seed"], "demo_weight": s["config"]["learner"]["demo_weight"],
            "lr": s["config"]["learner"]["lr"],
            "start": float(hist[0][1]), "dqfd": float(v.mean()), "greedy": float(g.mean()),
            "start_ratio": float(hist[0][1] / g.mean()), "ratio": float(r.mean()),
            "ratio_ci95": mean_ci(r.tolist()).ci95 if r.size > 1 else "",
            "ratio_of_means": float(v.mean() / g.mean()), "better_in": int((v > g).sum()),
            "episodes": int(v.size), "env_slots": int(s["train_slots"]),
            "wall_s": float(s["wall_s"]),
            "curve": " ".join(f"{int(n)}:{m / g.mean():.4f}" for _, m, n in hist),
            "command": s.get("command", ""),
        })  # fmt: skip
    return rows


#: The slot's quantities :func:`off_rule` reports besides E^effi (``record/...`` means).
OFF_RULE_RECORD = ("captured", "computed_tasks", "energy_J", "conflicts")


def off_rule(
    policy: str | Path, *, decision: str = "lt", episodes: int = 50, first: int = 0
) -> dict[str, float]:
    """Where a head-playing policy leaves greedy's rule, measured on evaluation episodes
    ``first``..: the share of ``decision``'s agent-slots off greedy's action when the policy
    plays its heads' argmax (a margin of 1e-9 bit/J: ties go to the rule), with the mean E^effi
    (bit/J) and the slot's :data:`OFF_RULE_RECORD` means. ``policy`` is a ``learner=dqfd`` run
    (its trained heads) or a ``learner=expert`` run or start directory (its ``heads.pt``, on
    the paper's scenario with ``algo=rldc``'s learned decisions)."""
    from rldc.learners.distilled import load_heads
    from rldc.learners.expert import learned_sources, make_policy
    from rldc.model.scenario import Scenario
    from rldc.run import seeds as S
    from rldc.run.config import scenario_from_cfg
    from rldc.run.evaluation import evaluate_episodes, load_run, run_config
    from rldc.run.rundir import CONFIG
    from rldc.sim.simulator import Simulator

    p = Path(policy)
    c = run_config(p) if (p / CONFIG).is_file() else None
    if c and c["learner"]["kind"] == "dqfd":
        run = load_run(p, anchor=1e-9)
        sim, coord, rngs = run.sim, run.coord, run.rngs
    else:
        heads = load_heads(p)
        sc = scenario_from_cfg(c) if c else Scenario()
        sim = Simulator(sc, batch_size=1, seed=0)
        rng = S.rules_rng(0)  # re-seeded every evaluation episode: any seed plays the same
        sources = learned_sources(c["algo"] if c else {}, sorted(heads))
        coord, rngs = make_policy(sim, heads, sources, 1e-9, rng), {"rules": rng}
    shares: list[float] = []

    def on_record(_: Any) -> None:
        shares.append(coord.off_rule[decision])

    res = evaluate_episodes(sim, coord, episodes, rngs, first, on_record=on_record)
    out = {"off_rule": float(np.mean(shares)),
           "ee": float(np.mean([r["ee_mean"] for r in res]))}  # fmt: skip
    for k in OFF_RULE_RECORD:
        out[k] = float(np.mean([r["record"][f"record/{k}"] for r in res]))
    return out
