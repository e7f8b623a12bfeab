"""rldc.analysis.systems: the Fig. 2 systems under one player, from hand-made summaries."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rldc.analysis.systems import pair_rows, system_claims, system_rows


def _run(root: Path, name: str, algo: str, ee: list[float], *, seed: int = 0,
         expert: bool = False, plan: list[str] | None = None) -> Path:  # fmt: skip
    d = root / name
    d.mkdir()
    s = {
        "seed": seed,
        "eval_ee": ee,
        "learner": "expert" if expert else "tabular",
        "config": {"algo": {"name": algo, "plan": {"decisions": plan or []}}, "env": {"K": 500}},
    }
    if expert:
        s["greedy_ee"] = [100.0] * len(ee)
    (d / "summary.json").write_text(json.dumps(s))
    return d


def test_rows_pairs_and_claims_by_hand(tmp_path: Path) -> None:
    runs = [
        _run(tmp_path, "e0", "rldc", [120.0, 130.0, 999.0], expert=True),  # 3rd: not common
        _run(tmp_path, "e1", "rldc", [110.0, 140.0], seed=1, expert=True),
        _run(tmp_path, "n0", "no_swarm", [100.0, 100.0], expert=True),
        _run(tmp_path, "n1", "no_swarm", [90.0, 110.0], seed=1, expert=True),
        _run(tmp_path, "p0", "rollout", [150.0, 170.0, 160.0], plan=["lt"]),
        _run(tmp_path, "p1", "no_swarm", [160.0, 180.0, 200.0], plan=["lt"]),
    ]
    rows = {(r["player"], r["system"]): r for r in system_rows(runs)}
    e = rows["expert", "rldc"]
    assert (e["episodes"], e["seeds"], e["over"]) == (2, 2, "seeds")
    assert e["ee"] == pytest.approx(125.0)  # seeds 125 and 125
    assert e["greedy"] == 100.0
    p = rows["planner", "rldc"]
    assert (p["episodes"], p["seeds"], p["over"]) == (3, 1, "episodes")
    t = 4.302652729911275 * np.std([150, 170, 160], ddof=1) / np.sqrt(3)  # t_0.975(2)
    assert p["ee"] == pytest.approx(160.0) and p["ci95"] == pytest.approx(t, rel=1e-3)
    pairs = {(r["player"], r["better"], r["worse"]): r for r in pair_rows(runs)}
    # per episode, seeds averaged first: rldc (115, 135), no swarm (95, 105)
    assert pairs["expert", "rldc", "no_swarm"]["ratio"] == pytest.approx(
        np.mean([115 / 95, 135 / 105])
    )
    assert pairs["planner", "rldc", "no_swarm"]["ratio"] == pytest.approx(
        np.mean([150 / 160, 170 / 180, 160 / 200])
    )
    assert ("expert", "rldc", "fixed_swarm") not in pairs  # no fixed-swarm run
    claims = {c.figure: c for c in system_claims(system_rows(runs))}
    assert claims["fig2 (expert)"].held is True
    assert claims["fig2 (planner)"].held is False  # the planned no swarm is ahead


def test_a_run_of_another_system_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="algo.name='greedy' is none of"):
        system_rows([_run(tmp_path, "g", "greedy", [1.0])])
    with pytest.raises(ValueError, match="no summary.json"):
        system_rows([tmp_path / "missing"])
