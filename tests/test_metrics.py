"""rldc.analysis.decomposition (hand-made records) and scripts/decompose.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rldc.analysis.decomposition import (
    ROLE_ROWS,
    RoleMeans,
    decomposition_markdown,
    role_decomposition,
)
from rldc.model.scenario import Scenario
from rldc.run.experiment import evaluate_run, train

from .conftest import load_script

KAPPA = 10e6
ADDITIVE = [k for k in ROLE_ROWS if k not in ("requests", "drop_unserved", "delegated_tasks")]


def swarm_record() -> dict[str, np.ndarray]:
    """B = 2 slots of a 1-leader, 2-follower swarm system, K = 3 (values chosen by hand)."""
    a = np.array
    rec = {
        "requests": a([[0, -1, 2], [1, 1, -1]]),
        "served_by": a([[0, -1, -1], [1, 0, 1]]),  # 2 requests each; captured: 1 and 2
        "task_L": a([[5e6], [0.0]]),
        "task_F": a([[10e6, 0.0], [10e6, 5e6]]),
        "overflow_L": a([[0.0], [0.0]]),
        "overflow_F": a([[0.0, 0.0], [0.0, 5e6]]),
        "bits_to_L": a([[10e6, 0.0], [0.0, 0.0]]),
        "drop_unserved": a([1, 0]),
        "drop_lost": a([0, 1]),
        "drop_no_app": a([1, 0]),
        "drop_leader_no_app": a([0, 0]),
        "dist_L": a([[300.0], [0.0]]),
        "dist_F": a([[100.0, 0.0], [100.0, 100.0]]),
        "t_hov_L": a([[15.0], [30.0]]),
        "t_hov_F": a([[25.0, 30.0], [25.0, 25.0]]),
        "e_comp_L": a([[20.0], [0.0]]),
        "e_pro_L": a([[5000.0], [4000.0]]),
        "e_ret_L": a([[0.0], [0.0]]),
        "e_comp_F": a([[40.0, 0.0], [40.0, 20.0]]),
        "e_pro_F": a([[5100.0, 4800.0], [5100.0, 5100.0]]),
        "e_tx_F": a([[1.0, 0.0], [0.0, 0.0]]),
    }
    rec["energy"] = a([20.0 + 5000 + 40 + 5100 + 4800, 4000.0 + 40 + 20 + 5100 + 5100])
    rec["tasks"] = a([15e6, 15e6])
    rec["ee"] = rec["tasks"] / rec["energy"]
    return rec


def test_roles_of_a_swarm_record_by_hand():
    sc = Scenario(M=1, N=2, K=3, W=900.0, C=4, S_L=2, S_F=2)
    d = role_decomposition(swarm_record(), sc)
    L, F, A = d["leader"], d["follower"], d["all"]
    assert (L["uavs"], F["uavs"], L["serving"], F["serving"]) == (1, 2, 0, 2)
    assert (L["captured"], F["captured"], A["captured"], A["requests"]) == (0, 1.5, 1.5, 2.0)
    assert (L["computed_tasks"], F["computed_tasks"]) == (0.25, 1.25)
    assert F["delegated_tasks"] == A["delegated_tasks"] == 0.5
    assert (F["overflow_tasks"], A["drop_unserved"], F["drop_lost"], F["drop_no_app"]) == (
        0.25, 0.5, 0.5, 0.5
    )  # fmt: skip
    assert (L["dist_m"], F["dist_m"], L["hover_s"], F["hover_s"]) == (150, 150, 22.5, 52.5)
    assert (L["energy_J"], F["energy_J"], A["energy_J"]) == (4510, 10100, 14610)
    assert F["e_tx_J"] == 0.5 and A["ee_slot_mean"] == pytest.approx(
        (15e6 / 14960 + 15e6 / 14260) / 2
    )
    for k in ADDITIVE:  # the roles add up to the record's totals
        assert L[k] + F[k] == pytest.approx(A[k]), k
    assert math.isnan(L["requests"]) and math.isnan(F["drop_unserved"])
    # With the transmit energy counted, it is the follower's, as in E^effi.
    tx = role_decomposition(swarm_record(), Scenario(M=1, N=2, K=3, W=900.0, C=4, S_L=2, S_F=2,
                                                     count_delegation_tx=True))  # fmt: skip
    assert tx["follower"]["energy_J"] == 10100.5


def test_role_means_recompute_ee():
    sc = Scenario(M=1, N=2, K=3, W=900.0, C=4, S_L=2, S_F=2)
    means = RoleMeans(sc)
    rec = swarm_record()
    means.add(rec)
    means.add(
        {**rec, "e_pro_L": rec["e_pro_L"] * 0, "energy": rec["energy"] - rec["e_pro_L"][:, 0]}
    )
    m = means.means()
    assert m["leader"]["energy_J"] == pytest.approx((4510 + 20 / 2) / 2)  # 2,260 J
    assert m["all"]["ee_bit_per_J"] == pytest.approx(1.5 * KAPPA / ((14610 + 10110) / 2))
    assert m["leader"]["ee_bit_per_J"] == pytest.approx(0.25 * KAPPA / 2260)
    table = decomposition_markdown(m, sc)
    assert "| energy_J | 2,260 | 2,260 | 10,100 | 5,050 | 12,360 | 4,120 |" in table


def test_flat_every_uav_splits_capture_not_drops():
    """every_uav: leader rows 0..M-1 capture; lost / no-app drops are not split per role."""
    sc = Scenario(no_swarm=True, no_swarm_mode="every_uav", M=1, N=2, K=3, W=900.0, C=4, S_L=2)
    rec = swarm_record()
    rec["served_by"] = np.array([[0, -1, 2], [1, 0, -1]])  # env 0: leader, follower 1; env 1: both
    d = role_decomposition(rec, sc)
    assert (d["leader"]["captured"], d["follower"]["captured"]) == (1.0, 1.0)
    assert d["leader"]["serving"] == 1 and d["all"]["serving"] == 3
    assert math.isnan(d["leader"]["drop_lost"]) and d["all"]["drop_lost"] == 0.5
    absent = role_decomposition(rec, Scenario(no_swarm=True, M=1, N=2, K=3, W=900.0, C=4, S_L=2))
    assert absent["leader"]["uavs"] == 0 and absent["follower"]["drop_lost"] == 0.5


def _script():
    return load_script("decompose")


def test_decompose_a_run_and_a_fixed_policy(make_cfg, tmp_path: Path, capsys):
    """A trained run's decomposition reads its checkpoint: its E^effi is the run's evaluation."""
    run = tmp_path / "run"
    train(make_cfg(), run)  # tabular RLDC, tiny scenario
    want = evaluate_run(run, episodes=2)["eval_ee"]
    mod = _script()
    _, sim, coord, rngs, _ = mod.load([str(run)])
    sc, means, ee = mod.decompose(sim, coord, rngs, episodes=2)
    assert ee == pytest.approx(want)
    assert means["all"]["ee_slot_mean"] == pytest.approx(np.mean(want))
    assert mod.main([str(run), "--episodes", "1", "--out", str(tmp_path / "t.md")]) == 0
    assert "| e_pro_J |" in (tmp_path / "t.md").read_text()
    mod.main(["algo=greedy", "env=tiny", "train.slots=5", "--episodes", "1"])
    assert "algo greedy" in capsys.readouterr().out
