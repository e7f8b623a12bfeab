"""Tables of trained runs paired with greedy on the same evaluation episodes: one row a run
(docs/figures/marl_paper.csv), grouped by variant, with Student-t intervals over episodes for
each run and over seeds for a variant. Any run whose summary.json holds ``eval_ee`` and
``greedy_ee`` of the same episodes qualifies (``learner=mappo``, ``learner=qmix`` and
``learner=expert`` write both)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rldc.run.stats import mean_ci

__all__ = ["COLUMNS", "paired_rows", "variant", "variant_lines"]

#: Per-run columns. ``ee``, ``greedy``: bit/J, means over the evaluation episodes; ``ratio``: the
#: mean of per-episode ratios (``ratio_ci95`` its 95% half-width over episodes);
#: ``ratio_of_means``; ``better_in``: episodes above greedy; ``env_slots``: env-slots trained
#: on; ``slots_per_s``: of training (collection + updates, evaluation left out); ``captured``,
#: ``conflicts``: per slot on the evaluation episodes (greedy's in ``greedy_captured``).
COLUMNS = ("variant", "seed", "ee", "greedy", "ratio", "ratio_ci95", "ratio_of_means",
           "better_in", "episodes", "env_slots", "wall_s", "slots_per_s", "captured",
           "greedy_captured", "conflicts", "curve", "command")  # fmt: skip


def variant(summary: dict[str, Any]) -> str:
    """The learner and the keys that make it a different baseline: ``mappo`` by critic
    (centralised: MAPPO, decentralised: IPPO), ``qmix`` by mixer, either by face order."""
    lr = summary.get("config", {}).get("learner", {})
    kind = lr.get("kind", summary.get("learner", "?"))
    name = {
        "mappo": {"centralised": "MAPPO", "decentralised": "IPPO"}.get(lr.get("critic"), kind),
        "qmix": {"qmix": "QMIX", "vdn": "VDN"}.get(lr.get("mixer"), kind),
    }.get(kind, kind)
    order = lr.get("order", "simultaneous")
    env = summary.get("config", {}).get("env", {})
    scale = f" M={env['M']} N={env['N']} K={env['K']}" if {"M", "N", "K"} <= set(env) else ""
    return f"{name}{'' if order == 'simultaneous' else ' ' + order}{scale}"


def _slots(s: dict[str, Any]) -> int:
    return int(s.get("env_slots", s.get("train_slots", 0)))


def _summary(run: str | Path) -> dict[str, Any]:
    path = Path(run) / "summary.json"
    if not path.is_file():
        raise ValueError(f"{run}: no summary.json (not a finished run)")
    return json.loads(path.read_text())


def _first(s: dict[str, Any]) -> int:
    return int(s.get("config", {}).get("eval", {}).get("first", 0))


def paired_rows(
    runs: Sequence[str | Path], greedy: str | Path | None = None
) -> list[dict[str, Any]]:
    """One row per run (:data:`COLUMNS`), in the order given; ValueError naming a run that is
    not finished or not paired with greedy (different episode counts included). A run whose
    summary has no ``greedy_ee`` (a slot learner's, e.g. ``learner=dqn``) is paired with the
    ``eval_ee`` of ``greedy``, a finished ``algo=greedy`` run on the same evaluation episodes
    (the same ``eval.first`` and count; evaluation re-seeds greedy's tie-breaks per episode)."""
    ref = None
    if greedy is not None:
        ref = _summary(greedy)
        if ref.get("algo") != "greedy" or "eval_ee" not in ref:
            raise ValueError(f"{greedy}: not a finished algo=greedy run with eval_ee")
    rows = []
    for run in runs:
        s = _summary(run)
        if "greedy_ee" not in s and ref is not None and "eval_ee" in s:
            if _first(s) != _first(ref):
                raise ValueError(f"{run}: its evaluation episodes start at {_first(s)}, "
                                 f"{greedy}'s at {_first(ref)}")  # fmt: skip
            s = {**s, "greedy_ee": ref["eval_ee"]}
        if "greedy_ee" not in s or "eval_ee" not in s:
            raise ValueError(f"{run}: not paired with greedy (no eval_ee and greedy_ee)")
        v, g = np.asarray(s["eval_ee"], float), np.asarray(s["greedy_ee"], float)
        if v.shape != g.shape or v.size == 0:
            raise ValueError(f"{run}: eval_ee ({v.size}) and greedy_ee ({g.size}) differ")
        r = v / g
        walls = s.get("wall_by_phase_s", {})
        # the update phase is "update" (mappo, qmix) or "fit" (expert)
        train_wall = sum(float(walls.get(k, 0.0)) for k in ("collect", "update", "fit"))
        rec, grec = s.get("eval_record", {}), s.get("greedy_record", {})
        rows.append({
            "variant": variant(s), "seed": s.get("seed"), "ee": float(v.mean()),
            "greedy": float(g.mean()), "ratio": float(r.mean()),
            "ratio_ci95": mean_ci(r.tolist()).ci95 if r.size > 1 else "",
            "ratio_of_means": float(v.mean() / g.mean()), "better_in": int((v > g).sum()),
            "episodes": int(v.size), "env_slots": _slots(s), "wall_s": float(s.get("wall_s", 0)),
            "slots_per_s": _slots(s) / train_wall if train_wall > 0 else "",
            "captured": rec.get("record/captured", ""),
            "greedy_captured": grec.get("record/captured", ""),
            "conflicts": rec.get("record/conflicts", ""),
            "curve": " ".join(f"{h[1]:.0f}" for h in s.get("eval_history", [])),
            "command": s.get("command", ""),
        })  # fmt: skip
    return rows


def variant_lines(rows: list[dict[str, Any]]) -> list[str]:
    """Per variant and budget: E^effi and the paired ratio over seeds, mean +- Student-t 95%
    half-width (no interval for one seed)."""
    out = []
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["variant"], r["env_slots"]), []).append(r)
    for (name, slots), part in groups.items():
        ee, ratio = mean_ci([r["ee"] for r in part]), mean_ci([r["ratio"] for r in part])
        seeds = ", ".join(str(r["seed"]) for r in part)
        if len(part) < 2:
            ci = part[0]["ratio_ci95"]
            over = f" +- {ci:.3f} over episodes" if ci != "" else " (one episode, no interval)"
            out.append(
                f"{name} at {slots:,} env-slots, seed {seeds}: {ee.mean:.1f} bit/J, "
                f"ratio {ratio.mean:.3f}{over}"
            )
        else:
            out.append(f"{name} at {slots:,} env-slots, seeds {seeds}: {ee.mean:.1f} +- "
                       f"{ee.ci95:.1f} bit/J, ratio {ratio.mean:.3f} +- {ratio.ci95:.3f} "
                       "(95% Student-t over seeds)")  # fmt: skip
    return out
