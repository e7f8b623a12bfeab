"""rldc.analysis.expert / scripts/expert_table.py: per-seed rows and the recipe over seeds from
hand-made summaries (hand-computed ratios and Student-t half-widths)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from rldc.analysis.expert import dqfd_rows, expert_rows, recipe_line, round_rows


def _run(root: Path, seed: int, ee: list[float], greedy: list[float]) -> Path:
    d = root / f"s{seed}"
    d.mkdir()
    hist = [{"round": 1, "wall_s": 5.0, "eval/ratio_greedy": 1.0, "eval/ratio_of_means": 1.0,
             "expert/margin": 25.0}]  # fmt: skip
    s = {"learner": "expert", "seed": seed, "eval_ee": ee, "greedy_ee": greedy, "rounds": 1,
         "margin": 25.0, "wall_s": 60.0 * (seed + 1), "env_slots": 10, "planner_slots": 99,
         "eval_history": [[1, 0.0, 10]], "history": hist, "command": "rldc-train x"}  # fmt: skip
    (d / "summary.json").write_text(json.dumps(s))
    return d


def test_rows_and_recipe_by_hand(tmp_path: Path) -> None:
    a = _run(tmp_path, 0, [110.0, 90.0], [100.0, 50.0])  # ratios 1.1, 1.8; of means 200 / 150
    b = _run(tmp_path, 1, [120.0, 240.0], [100.0, 200.0])  # ratios 1.2, 1.2
    ra, rb = expert_rows([a, b])
    assert ra["ratio"] == pytest.approx(1.45) and ra["ratio_of_means"] == pytest.approx(4 / 3)
    # half-width over the two episodes: t(0.975, 1) = 12.706 x sd 0.495 / sqrt(2)
    assert ra["ratio_ci95"] == pytest.approx(12.7062 * math.sqrt(0.245) / math.sqrt(2), rel=1e-4)
    assert (ra["better_in"], rb["better_in"]) == (2, 2)
    assert rb["ratio"] == pytest.approx(1.2) and rb["ratio_of_means"] == pytest.approx(1.2)
    line = recipe_line([ra, rb])  # over seeds: 1.45, 1.2: mean 1.325, 12.706 x 0.1768 / sqrt 2
    assert line.startswith("2 seeds: mean of per-episode ratios 1.325 +- 1.588, ratio of means")
    assert "ratio of means 1.267 +- 0.847 " in line  # 4/3 and 1.2
    assert "longest run 2.0 min" in line
    assert "nan" not in recipe_line([ra]) and "no interval" in recipe_line([ra])
    assert round_rows([a])[0] == {"seed": 0, "round": 1, "env_slots": 10, "wall_s": 5.0,
                                  "ratio": 1.0, "ratio_of_means": 1.0, "margin": 25.0}  # fmt: skip


def test_not_an_expert_run_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no summary.json"):
        expert_rows([tmp_path])
    (tmp_path / "summary.json").write_text(json.dumps({"learner": "dqn"}))
    with pytest.raises(ValueError, match="not an evaluated learner=expert run"):
        expert_rows([tmp_path])


def test_dqfd_rows_pair_with_the_greedy_run_by_hand(tmp_path: Path) -> None:
    (tmp_path / "g").mkdir()
    env = {"M": 3}
    g = {"algo": "greedy", "eval_ee": [100.0, 50.0], "config": {"env": env}}
    (tmp_path / "g" / "summary.json").write_text(json.dumps(g))
    d = tmp_path / "d"
    d.mkdir()
    s = {"learner": "dqfd", "seed": 3, "eval_ee": [90.0, 60.0], "train_slots": 800,
         "wall_s": 12.0, "eval_history": [[0, 150.0, 0], [8, 75.0, 800]], "command": "x",
         "config": {"learner": {"demo_weight": 1.0, "lr": 1e-4}, "env": env}}  # fmt: skip
    (d / "summary.json").write_text(json.dumps(s))
    (r,) = dqfd_rows([d], tmp_path / "g")
    assert r["ratio"] == pytest.approx(1.05) and r["ratio_of_means"] == pytest.approx(1.0)
    assert r["start"] == 150.0 and r["start_ratio"] == pytest.approx(2.0)  # 150 / 75
    assert r["curve"] == "0:2.0000 800:1.0000" and r["better_in"] == 1
    s["eval_ee"] = [1.0]
    (d / "summary.json").write_text(json.dumps(s))
    with pytest.raises(ValueError, match="1 evaluation episodes, the greedy run 2"):
        dqfd_rows([d], tmp_path / "g")
    with pytest.raises(ValueError, match="not an evaluated learner=dqfd run"):
        dqfd_rows([tmp_path / "g"], tmp_path / "g")
    with pytest.raises(ValueError, match="not an evaluated algo=greedy run"):
        dqfd_rows([d], d)
    s["eval_ee"], s["config"]["env"] = [90.0, 60.0], {"M": 4}
    (d / "summary.json").write_text(json.dumps(s))
    with pytest.raises(ValueError, match="another env than the greedy run's"):
        dqfd_rows([d], tmp_path / "g")
