"""rldc.analysis.paired and scripts/marl_table.py: per-run rows paired with greedy, by hand."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rldc.analysis.paired import paired_rows, variant, variant_lines

ROOT = Path(__file__).resolve().parents[1]


def _run(tmp: Path, name: str, ee: list[float], greedy: list[float], seed: int = 0,
         learner: dict | None = None, **extra) -> Path:  # fmt: skip
    d = tmp / name
    d.mkdir()
    s = {"eval_ee": ee, "greedy_ee": greedy, "seed": seed, "train_slots": 800,
         "wall_s": 12.0, "wall_by_phase_s": {"collect": 3.0, "update": 1.0},
         "eval_history": [[0, 100.0, 0], [10, 250.4, 800]],
         "eval_record": {"record/captured": 5.0, "record/conflicts": 2.0},
         "greedy_record": {"record/captured": 7.5},
         "config": {"learner": learner or {"kind": "qmix", "mixer": "vdn"},
                    "env": {"M": 3, "N": 9, "K": 500}}, **extra}  # fmt: skip
    (d / "summary.json").write_text(json.dumps(s))
    return d


def test_rows_by_hand(tmp_path: Path) -> None:
    a = _run(tmp_path, "a", [100.0, 300.0], [200.0, 100.0])
    (r,) = paired_rows([a])
    assert r["ee"] == 200.0 and r["greedy"] == 150.0
    assert r["ratio"] == pytest.approx((0.5 + 3.0) / 2)  # mean of per-episode ratios
    assert r["ratio_of_means"] == pytest.approx(200 / 150)
    assert r["better_in"] == 1 and r["episodes"] == 2
    (tie,) = paired_rows([_run(tmp_path, "tie", [5.0, 5.0], [5.0, 5.0])])
    assert tie["better_in"] == 0  # a tie is not better
    assert r["env_slots"] == 800 and r["slots_per_s"] == 200.0  # 800 / (3 + 1) s
    assert r["captured"] == 5.0 and r["greedy_captured"] == 7.5 and r["curve"] == "100 250"
    # t(0.975, 1) = 12.706; per-episode ratios 0.5 and 3.0: se = 2.5 / 2 = 1.25
    assert r["ratio_ci95"] == pytest.approx(12.706 * 1.25, rel=1e-3)
    walls = {"collect": 3.0, "fit": 5.0, "evaluate": 9.0}  # learner=expert's phases
    (ex,) = paired_rows([_run(tmp_path, "ex", [1.0], [1.0], wall_by_phase_s=walls)])
    assert ex["slots_per_s"] == 100.0  # 800 / (3 + 5) s: the fit trains, evaluation does not


def test_variant_names_and_lines(tmp_path: Path) -> None:
    runs = [_run(tmp_path, f"s{k}", [90.0 + k, 110.0], [100.0, 100.0], seed=k,
                 learner={"kind": "mappo", "critic": "decentralised", "order": "leaders_first"})
            for k in range(3)]  # fmt: skip
    rows = paired_rows(runs)
    assert {r["variant"] for r in rows} == {"IPPO leaders_first M=3 N=9 K=500"}
    (line,) = variant_lines(rows)
    # per-seed ratios 1.0, 1.005, 1.01: mean 1.005, sd 0.005, t(0.975, 2) 4.303
    assert "seeds 0, 1, 2" in line and "ratio 1.005 +- 0.012" in line
    assert variant({"config": {"learner": {"kind": "qmix", "mixer": "qmix"}}}) == "QMIX"
    assert variant({"config": {"learner": {"kind": "mappo", "critic": "centralised"}}}) == "MAPPO"
    assert variant({"learner": "expert", "config": {}}) == "expert"


def test_unpaired_or_unfinished_runs_fail_in_one_line(tmp_path: Path) -> None:
    bad = _run(tmp_path, "bad", [1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="differ"):
        paired_rows([bad])
    with pytest.raises(ValueError, match="no summary.json"):
        paired_rows([tmp_path / "missing"])
    p = subprocess.run([sys.executable, str(ROOT / "scripts/marl_table.py"), str(bad)],
                       capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 2 and p.stderr.strip().count("\n") == 0
    assert p.stderr.startswith("marl_table:") and "differ" in p.stderr


def test_cli_writes_the_csv(tmp_path: Path) -> None:
    a = _run(tmp_path, "a", [100.0, 300.0], [200.0, 200.0])
    out = tmp_path / "t.csv"
    p = subprocess.run([sys.executable, str(ROOT / "scripts/marl_table.py"), str(a), "--csv",
                        str(out)], capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "VDN M=3 N=9 K=500 at 800 env-slots, seed 0: 200.0 bit/J, ratio 1.000" in p.stdout
    head, row = out.read_text().splitlines()[:2]
    assert head.startswith("variant,seed,ee,greedy,ratio")
    assert row.startswith("VDN M=3 N=9 K=500,0,200.0")


def test_cli_sorts_runs_with_and_without_a_seed(tmp_path: Path) -> None:
    """A summary without a seed (None) sorts first among its variant's, not as a TypeError."""
    a = _run(tmp_path, "a", [100.0], [200.0], seed=1)
    b = _run(tmp_path, "b", [300.0], [200.0], seed=None)
    p = subprocess.run([sys.executable, str(ROOT / "scripts/marl_table.py"), str(a), str(b)],
                       capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 0, p.stderr
    table = [line for line in p.stdout.splitlines() if line.startswith("| VDN")]
    assert [line.split(" | ")[1] for line in table] == ["None", "1"]


def test_cli_merge_keeps_other_runs_rows_and_replaces_its_own(tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    script = [sys.executable, str(ROOT / "scripts/marl_table.py")]
    a = _run(tmp_path, "a", [100.0], [200.0], seed=0, command="rldc-train a")
    b = _run(tmp_path, "b", [300.0], [200.0], seed=0, command="rldc-train b")
    assert subprocess.run([*script, str(a), "--csv", str(out)]).returncode == 0
    (a / "summary.json").write_text((a / "summary.json").read_text().replace("100.0", "150.0"))
    p = subprocess.run([*script, str(b), str(a), "--csv", str(out), "--merge"],
                       capture_output=True, text=True)  # fmt: skip
    assert p.returncode == 0, p.stderr
    rows = out.read_text().splitlines()[1:]
    assert len(rows) == 2 and sorted(r.split(",")[2] for r in rows) == ["150.0", "300.0"]
    p = subprocess.run([*script, str(b), "--csv", str(out), "--merge"])
    assert p.returncode == 0 and len(out.read_text().splitlines()) == 3  # a's row kept
    p = subprocess.run([*script, str(b), "--merge"], capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr == "marl_table: --merge needs --csv\n"


def test_a_run_without_greedy_pairs_with_a_greedy_run(tmp_path: Path) -> None:
    """A slot learner's summary (no greedy_ee) takes an algo=greedy run's eval_ee of the same
    episodes; by hand: 300/200 and 100/400 -> ratio 0.875, ratio of means 400/600."""
    dqn = _run(tmp_path, "dqn", [300.0, 100.0], [0.0, 0.0], learner={"kind": "dqn"})
    s = json.loads((dqn / "summary.json").read_text())
    del s["greedy_ee"]
    (dqn / "summary.json").write_text(json.dumps(s))
    g = tmp_path / "greedy"
    g.mkdir()
    (g / "summary.json").write_text(json.dumps({"algo": "greedy", "eval_ee": [200.0, 400.0]}))
    (row,) = paired_rows([dqn], greedy=g)
    assert row["ratio"] == pytest.approx(0.875) and row["ratio_of_means"] == pytest.approx(
        400 / 600
    )
    with pytest.raises(ValueError, match="not paired with greedy"):
        paired_rows([dqn])
    with pytest.raises(ValueError, match="not a finished algo=greedy run"):
        paired_rows([dqn], greedy=dqn)
    s["config"]["eval"] = {"first": 100}
    (dqn / "summary.json").write_text(json.dumps(s))
    with pytest.raises(ValueError, match="evaluation episodes start at 100"):
        paired_rows([dqn], greedy=g)
