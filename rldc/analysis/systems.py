"""The systems of Fig. 2 (RLDC, fixed swarm, no swarm) each played by the same strong player.

A run's *system* is its ``algo.name`` (``rollout`` is the RLDC system planned); its *player* is
``expert`` (``learner=expert``), ``planner`` (``algo.plan.decisions`` non-empty: the rollout
planner over the system's greedy rules) or ``greedy`` (the greedy rules an expert run was
paired with). Runs of one player are compared on the
evaluation episodes they share: per system the mean E^effi (bit/J) with its Student-t 95%
interval over seeds (one seed: over episodes), and per pair of systems the mean of per-episode
ratios, paired on the common episodes, with its interval over episodes. The paper's order
claims (RLDC > fixed swarm > no swarm, Fig. 2) are judged by
:func:`rldc.analysis.claims.order_claim` at the scenario's K, one point.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rldc.analysis.claims import Claim, order_claim
from rldc.analysis.sweeps import ALGO_LABELS, Point
from rldc.run.stats import mean_ci

__all__ = ["PAIRS", "SYSTEMS", "pair_rows", "system_claims", "system_rows"]

SYSTEMS = ("rldc", "fixed_swarm", "no_swarm")
#: (better, worse) as the paper orders them.
PAIRS = (("rldc", "fixed_swarm"), ("rldc", "no_swarm"), ("fixed_swarm", "no_swarm"))


def _describe(run: Path) -> dict[str, Any]:
    path = Path(run) / "summary.json"
    if not path.is_file():
        raise ValueError(f"{run}: no summary.json (not a finished run)")
    s = json.loads(path.read_text())
    algo = s["config"]["algo"]
    system = "rldc" if algo["name"] == "rollout" else algo["name"]
    if system not in SYSTEMS:
        raise ValueError(f"{run}: algo.name={algo['name']!r} is none of {list(SYSTEMS)}")
    if s.get("learner") == "expert":
        player = "expert"
    elif algo.get("plan", {}).get("decisions"):
        player = "planner"
    else:
        player = "greedy"
    return {"system": system, "player": player, "seed": int(s["seed"]),
            "ee": list(map(float, s["eval_ee"])), "K": int(s["config"]["env"].get("K", 500)),
            "greedy": list(map(float, s.get("greedy_ee", [])))}  # fmt: skip


def _all(runs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """The runs described, plus the greedy player of each system an expert run compared with
    (its ``greedy_ee``: the system's greedy rules on the same episodes and streams, the same in
    every seed's run)."""
    described = [_describe(Path(r)) for r in runs]
    seen = {d["system"] for d in described if d["player"] == "greedy"}
    for d in described:
        if d["player"] == "expert" and d["greedy"] and d["system"] not in seen:
            seen.add(d["system"])
            described.append({**d, "player": "greedy", "seed": 0, "ee": d["greedy"]})
    return described


def _by_player(runs: Sequence[str | Path]) -> Iterator[tuple[str, list[dict[str, Any]], int]]:
    """Per player with runs: (player, its runs described, their common number of episodes)."""
    described = _all(runs)
    for player in ("greedy", "expert", "planner"):
        mine = [d for d in described if d["player"] == player]
        if mine:
            yield player, mine, min(len(d["ee"]) for d in mine)


def system_rows(runs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Per (player, system): seeds, episodes (the common first ones of the player's runs), mean
    E^effi and its interval (over seeds, or over episodes for one seed), and, for the expert, the
    system's greedy heuristic on the same episodes."""
    out = []
    for player, mine, n in _by_player(runs):
        for system in SYSTEMS:
            rs = [d for d in mine if d["system"] == system]
            if not rs:
                continue
            per_seed = [float(np.mean(d["ee"][:n])) for d in rs]
            sample = per_seed if len(rs) > 1 else rs[0]["ee"][:n]  # what the interval is over
            est = mean_ci(sample)
            g = [d["greedy"][:n] for d in rs if len(d["greedy"]) >= n]
            out.append({
                "player": player, "system": system, "seeds": len(rs), "episodes": n,
                "K": rs[0]["K"], "ee": est.mean, "ci95": est.ci95,
                "over": "seeds" if len(rs) > 1 else "episodes",
                "greedy": float(np.mean(g[0])) if g else float("nan"),
                "per_seed": per_seed, "sample": sample,
            })  # fmt: skip
    return out


def pair_rows(runs: Sequence[str | Path]) -> list[dict[str, Any]]:
    """Per player and pair of systems (:data:`PAIRS`): the mean of per-episode ratios
    better / worse on the common episodes (each system's seeds averaged per episode first) and
    its Student-t 95% interval over episodes."""
    out = []
    for player, mine, n in _by_player(runs):
        per = {s: np.mean([d["ee"][:n] for d in mine if d["system"] == s], axis=0)
               for s in SYSTEMS if any(d["system"] == s for d in mine)}  # fmt: skip
        for hi, lo in PAIRS:
            if hi in per and lo in per:
                est = mean_ci((per[hi] / per[lo]).tolist())
                out.append({"player": player, "better": hi, "worse": lo, "episodes": n,
                            "ratio": est.mean, "ci95": est.ci95})  # fmt: skip
    return out


def system_claims(rows: list[dict[str, Any]]) -> list[Claim]:
    """The Fig. 2 order claims per player, at the one K of the rows (:func:`order_claim`)."""
    out = []
    for player in dict.fromkeys(r["player"] for r in rows):
        pts = {}
        for r in rows:
            if r["player"] != player:
                continue
            p = Point((r["system"],), ALGO_LABELS[r["system"]], r["system"], player, {}, r["K"])
            p.values = dict(enumerate(r["sample"]))  # one seed: its episodes stand in
            pts[r["system"]] = p
        for hi, lo in PAIRS:
            if hi in pts and lo in pts:
                c = order_claim(f"fig2 ({player})", ALGO_LABELS[hi], ALGO_LABELS[lo],
                                [pts[hi]], [pts[lo]], "K")  # fmt: skip
                out.append(c)
    return out
