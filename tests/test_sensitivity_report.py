"""rldc.analysis.sensitivity and scripts/sensitivity.py on hand-made sweeps: matching, ratios,
intervals, verdicts, the page."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from rldc.analysis import sensitivity as S
from rldc.analysis.sweeps import load_runs
from rldc.run.stats import t975

from .conftest import load_script


def _run(root: Path, tag: str, *, swarm: bool, ee: list[float], seed: int = 0,
         mode: str = "followers_only", algo: str = "greedy", lq: int = 3,
         motion: str = "physical", K: int = 500, p: float = 0.5) -> None:  # fmt: skip
    """One fake run directory with the summary.json keys load_runs and the script read."""
    cfg = {
        "env": {"K": K, "p_request": p, "follower_motion": motion, "l_over_q": lq, "T": 10,
                "no_swarm": not swarm, "no_swarm_mode": mode},
        "algo": {"name": algo, "no_swarm": not swarm},
        "train": {"episodes": 1, "slots": 10, "batch_envs": 1, "checkpoint_every": 0},
        "eval": {"episodes": len(ee), "every": 1},
        "learner": {"kind": "tabular"},
        "seed": seed, "name": "fake", "progress": "off",
    }  # fmt: skip
    d = root / tag
    d.mkdir(parents=True)
    summary = {
        "eval_ee_mean": sum(ee) / len(ee), "eval_ee": ee, "eval_ee_ci95": 0.0,
        "eval_episodes": len(ee), "train_slots": 10, "wall_s": 0.1, "seed": seed,
        "git_revision": "abcdef0123", "config": cfg,
    }  # fmt: skip
    (d / "summary.json").write_text(json.dumps(summary))


@pytest.fixture
def sweeps(tmp_path: Path) -> tuple[Path, Path]:
    ns, sw = tmp_path / "noswarm", tmp_path / "swarm"
    # Every run has 4 evaluation episodes (a different count would be another reading).
    # A: one seed, paired episodes; ratio of means 300 / 200 = 1.5, episode interval covers 1.
    _run(ns, "a", swarm=False, ee=[100.0, 300.0, 100.0, 300.0])
    _run(sw, "a", swarm=True, ee=[300.0] * 4)
    # The same swarm run serves a second no-swarm mode: ratio 300 / 400 = 0.75.
    _run(ns, "a2", swarm=False, ee=[400.0] * 4, mode="every_uav")
    # B: three seeds that differ (as learned policies would): ratios 1.5, 1.4, 1.6.
    for s, v in zip((0, 1, 2), (150.0, 140.0, 160.0)):
        _run(ns, f"b{s}", swarm=False, ee=[100.0] * 4, seed=s, lq=4)
        _run(sw, f"b{s}", swarm=True, ee=[v] * 4, seed=s, lq=4)
    # C: random policy, ratio 0.55 below 1, over 4 paired episodes.
    _run(ns, "c", swarm=False, ee=[100.0] * 4, algo="random")
    _run(sw, "c", swarm=True, ee=[50.0, 60.0, 50.0, 60.0], algo="random")
    # D: two seeds that repeat one evaluation (fixed policies): the interval is over episodes.
    for s in (0, 1):
        _run(ns, f"d{s}", swarm=False, ee=[100.0, 100.0, 100.0, 100.0], seed=s, lq=2)
        _run(sw, f"d{s}", swarm=True, ee=[150.0, 160.0, 150.0, 160.0], seed=s, lq=2)
    # Unmatched: a no-swarm seed without a swarm run, and a swarm run of another regime.
    _run(ns, "lonely", swarm=False, ee=[1.0, 2.0, 1.0, 2.0], seed=7)
    _run(sw, "other", swarm=True, ee=[1.0, 2.0, 1.0, 2.0], K=5000, p=1.0)
    return ns, sw


def _rows(ns: Path, sw: Path):
    runs = load_runs(ns) + load_runs(sw)
    rows, warnings = S.match(runs)
    return runs, {(w.mode, w.policy, w.l_over_q): w for w in rows}, warnings


def test_matching_ratios_and_intervals(sweeps: tuple[Path, Path]) -> None:
    ns, sw = sweeps
    _, rows, warnings = _rows(ns, sw)
    assert set(rows) == {
        ("followers_only", "greedy", 3), ("every_uav", "greedy", 3),
        ("followers_only", "greedy", 4), ("followers_only", "random", 3),
        ("followers_only", "greedy", 2),
    }  # fmt: skip
    assert len(warnings) == 2
    assert any("lonely" in w and "seed 7" in w for w in warnings)
    assert any("other" in w for w in warnings)

    a = rows[("followers_only", "greedy", 3)]
    assert a.seeds == [0] and a.regime == "paper" and a.basis == "episodes"
    assert a.pairs[0].ratio == pytest.approx(1.5)
    # d_i = (s_i - 1.5 n_i) / 200 = +-0.75: sd sqrt(4 0.75^2 / 3), half-width t(3) sd / sqrt(4)
    half = 3.182 * math.sqrt(4 * 0.75**2 / 3) / 2
    assert a.est.mean == pytest.approx(1.5)
    assert a.est.ci95 == pytest.approx(half)
    assert a.est.low < 1 < a.est.high
    assert a.verdict == "inconclusive (interval covers 1)"
    assert S._seed_cell(a) == "1 seed, no interval"
    assert rows[("every_uav", "greedy", 3)].pairs[0].swarm is a.pairs[0].swarm
    assert rows[("every_uav", "greedy", 3)].est.mean == pytest.approx(0.75)
    assert rows[("every_uav", "greedy", 3)].verdict == "not held"

    b = rows[("followers_only", "greedy", 4)]
    assert b.seeds == [0, 1, 2] and b.basis == "seeds"
    assert [b.pairs[s].ratio for s in b.seeds] == pytest.approx([1.5, 1.4, 1.6])
    assert b.est.mean == pytest.approx(1.5)
    assert b.est.ci95 == pytest.approx(t975(2) * 0.1 / math.sqrt(3))
    assert b.verdict == "held"

    c = rows[("followers_only", "random", 3)]
    assert c.est.mean == pytest.approx(0.55)
    sd = math.sqrt(4 * 0.05**2 / 3)
    assert c.est.ci95 == pytest.approx(3.182 * sd / 2)
    assert c.verdict == "not held"

    d = rows[("followers_only", "greedy", 2)]
    assert d.seeds == [0, 1] and not d.seeds_vary and d.basis == "episodes"
    assert d.est.mean == pytest.approx(1.55) and d.est.low > 1
    assert d.verdict == "held"
    assert S._seed_cell(d) == "1.550 (identical over 2 seeds)"


def test_verdict_wording() -> None:
    E = S.Estimate
    assert S.verdict(E(1.2, 0.1, 0.0, 3)) == "held"
    assert S.verdict(E(0.8, 0.1, 0.0, 3)) == "not held"
    assert S.verdict(E(1.05, 0.1, 0.0, 3)) == "inconclusive (interval covers 1)"
    assert S.verdict(E(1.5, math.nan, math.nan, 1)) == "inconclusive (no interval)"
    assert S.fmt_est(E(1.5, math.nan, math.nan, 1)) == "1.500 (no interval)"
    assert S.fmt_est(E(1.5, 0.25, 0.0, 3)) == "1.500 [1.250, 1.750]"


def test_page_and_csv(sweeps: tuple[Path, Path], tmp_path: Path) -> None:
    ns, sw = sweeps
    out, table = tmp_path / "page.md", tmp_path / "runs.csv"
    assert (
        load_script("sensitivity").main([str(ns), str(sw), "--out", str(out), "--csv", str(table)])
        == 0
    )
    page = out.read_text()
    assert "nan" not in page.lower()
    assert "RLDC (learned) is not in these tables" in page
    assert "1 seed, no interval" in page
    assert "| followers_only | paper | greedy | physical | 4 | 100 | 150 |" in page
    assert "1.500 [1.252, 1.748]" in page  # B, interval over seeds
    assert "| held | not held | inconclusive |" in page
    assert "Fig. 2's question" in page and "Skipped: the sweeps hold no K sweep" in page
    assert "Fig. 4's question" in page
    # swarm, paper, greedy, physical, lowest seed: l/q 2, 3, 4 give 155 ± 9, 300, 150; the
    # paired difference E(4) - E(2) = 0, -10, 0, -10 is -5 ± 9: no order.
    assert (
        "| swarm, paper, greedy, physical | 2: 155 ± 9, 3: 300 ± 0, 4: 150 ± 0 | 4 < 2 < 3 | "
        "-5 ± 9 | no clear order (interval of the difference covers 0) |"
    ) in page
    with open(table, newline="") as f:
        lines = list(csv.DictReader(f))
    assert len(lines) == len(load_runs(ns)) + len(load_runs(sw))
    a = next(r for r in lines if r["run"].endswith("noswarm/a"))
    assert a["system"] == "no_swarm" and float(a["ratio"]) == pytest.approx(1.5)
    assert a["verdict"] == "inconclusive (interval covers 1)"


def test_deep_arm_pairs_learned_systems_by_training_seed(tmp_path: Path) -> None:
    """RLDC / fixed swarm per seed: 330/300 = 1.1, 360/300 = 1.2, 390/300 = 1.3: mean 1.2,
    half-width t(2) * 0.1 / sqrt(3) = 4.303 * 0.0577 = 0.248 -> [0.952, 1.448] covers 1;
    fixed / no swarm: 300/200 = 1.5 for every seed: zero width, 'held'."""
    deep = tmp_path / "deep"
    for s, v in zip((0, 1, 2), (330.0, 360.0, 390.0)):
        _run(deep, f"r{s}", swarm=True, ee=[v] * 2, seed=s, algo="rldc")
        _run(deep, f"f{s}", swarm=True, ee=[300.0] * 2, seed=s, algo="fixed_swarm")
        _run(deep, f"n{s}", swarm=False, ee=[200.0] * 2, seed=s, algo="no_swarm")
    _run(deep, "r9", swarm=True, ee=[999.0] * 2, seed=9, algo="rldc")  # no partner: unpaired
    text = "\n".join(S.deep_section(load_runs(deep)))
    assert "| paper | rldc | 4 |" in text  # the system means use every seed
    assert "| paper | RLDC > fixed swarm | 3 | 1.200 [0.952, 1.448] | inconclusive" in text
    assert "| paper | fixed swarm > no swarm | 3 | 1.500 [1.500, 1.500] | held |" in text
