"""The simulator against the independent slot oracle (``tests/oracles/slot.py``).

Each slot starts from a state the test puts the simulator in (random positions, uneven swarms,
batteries near the forced-return threshold, placements, devices crowded into the UAVs' cells),
or from where the previous slot left it; the actions are drawn from the whole action space on
some slots (masked choices included) and among the valid ones on others. The oracle recomputes,
from the state before the slot and the actions only, every field of the slot record, the masks
published before the slot and the state after it; everything must agree.
"""

from __future__ import annotations

import numpy as np
import pytest

from rldc.algos.rules import random_actions
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator
from tests.oracles.slot import Geometry, SlotState, forced_threshold, oracle_masks, oracle_slot

ACTION_LEN = {"er": "M", "ap": "M", "lt": "M", "dc": "N", "ft": "N", "td": "N"}


def any_actions(sim: Simulator, rng: np.random.Generator, p_return: float) -> dict:
    """Uniform over each decision's whole range (masked choices included); ER = 1 with
    probability ``p_return`` (uniform ER would send half the leaders home every slot)."""
    n = sim.sc.action_counts
    out = {
        d: rng.integers(0, n[d], size=(sim.B, getattr(sim, ACTION_LEN[d])))
        for d in ("ap", "lt", "dc", "ft", "td")
    }
    out["er"] = (rng.random((sim.B, sim.M)) < p_return).astype(np.int64)
    return out


def put_random_state(sim: Simulator, rng: np.random.Generator, p_low: float = 0.3) -> None:
    """Put every environment of ``sim`` into a random legal state and refresh its masks."""
    sc, B, M, N, C = sim.sc, sim.B, sim.M, sim.N, sim.C
    g = Geometry.of(sc)
    lc = np.zeros((B, M, 2), np.int64)
    fo = np.zeros((B, N, 2), np.int64)
    lo = np.zeros((B, N), np.int64)
    pos = np.zeros((B, sc.K, 2))
    for b in range(B):
        if g.flat:
            cells = rng.permutation(g.Gc * g.Gc)[: M + N]
            xy = np.stack(np.divmod(cells, g.Gc), axis=-1)
            lc[b], fo[b] = xy[:M], xy[M:]
            lo[b] = np.arange(N) % M
            anchors = (xy + rng.integers(-1, 2, size=xy.shape)).clip(0, g.Gc - 1) * sc.q
            side = sc.q
        else:
            grids = rng.permutation(g.G * g.G)[:M]
            lc[b] = np.stack(np.divmod(grids, g.G), axis=-1)
            L2 = g.L * g.L
            # uneven swarms: one follower per swarm, the rest anywhere with room
            lo_b = list(rng.permutation(M))
            while len(lo_b) < N:
                m = int(rng.integers(M))
                if lo_b.count(m) < L2:
                    lo_b.append(m)
            lo[b] = rng.permutation(lo_b)
            for m in range(M):
                members = np.flatnonzero(lo[b] == m)
                offs = rng.permutation(L2)[: len(members)]
                fo[b, members] = np.stack(np.divmod(offs, g.L), axis=-1)
            anchors = lc[b] * sc.l
            side = sc.l
        # Devices: most of them crowd the UAVs' grids (so that cells hold several requests).
        crowd = rng.random(sc.K) < 0.7
        which = rng.integers(0, len(anchors), size=sc.K)
        p = g.o + anchors[which] + rng.random((sc.K, 2)) * side
        p = np.where(crowd[:, None], p, rng.random((sc.K, 2)) * sc.W)
        pos[b] = np.clip(p, 0.0, np.nextafter(sc.W, 0.0))
    sim.leader_cell, sim.follower_off, sim.leader_of = lc, fo, lo
    energy = np.full((B, M), float(sc.E_max))
    if not g.absent:  # absent leaders (D15) never run low
        for b in range(B):
            for m in range(M):
                need = forced_threshold(sc, g, (int(lc[b, m, 0]), int(lc[b, m, 1])))
                if rng.random() < p_low:
                    energy[b, m] = min(sc.E_max, need * rng.uniform(0.97, 1.03))
                else:
                    energy[b, m] = rng.uniform(min(need * 1.03, sc.E_max), sc.E_max)
    sim.energy = energy
    sim.placement_L = rng.integers(0, len(sim.placements), size=(B, M))
    sim.omega_L = sim.placements[sim.placement_L]
    omega_F = np.zeros((B, N, C), bool)
    for b in range(B):
        for n in range(N):
            omega_F[b, n, rng.permutation(C)[: sc.S_F]] = True
    sim.omega_F = omega_F
    sim.set_devices(pos)
    sim.refresh()


def compare(name: str, got, want) -> None:
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, f"{name}: shape {got.shape} != {want.shape}"
    if got.dtype == bool or want.dtype == bool:
        np.testing.assert_array_equal(got, want, err_msg=name)
    else:
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=name)


def check_masks(sim: Simulator, b: int, mk) -> None:
    for d in ("er", "ap", "lt", "dc", "ft", "td"):
        compare(f"mask_{d}", sim.masks[f"mask_{d}"][b], getattr(mk, d))


def check_state(sim: Simulator, b: int, st: SlotState) -> None:
    compare("leader_cell", sim.leader_cell[b], st.leader_cell)
    compare("follower_off", sim.follower_off[b], st.follower_off)
    compare("leader_of", sim.leader_of[b], st.leader_of)
    compare("energy", sim.energy[b], st.energy)
    compare("placement_L", sim.placement_L[b], st.placement_L)
    compare("omega_L", sim.omega_L[b], sim.placements[sim.placement_L[b]])


def run_against_oracle(sc: Scenario, seed: int, B: int = 2, slots: int = 9) -> dict[str, int]:
    """Step ``slots`` random slots and compare each with the oracle; returns coverage counts."""
    sim = Simulator(sc, batch_size=B, seed=seed)
    rng = np.random.default_rng(seed + 100)
    seen = dict.fromkeys(
        ("refused", "conflicts", "switch", "c10", "returns", "forced", "served", "lost",
         "delegated", "moved_L"), 0,
    )  # fmt: skip
    for t in range(slots):
        if t % 3 == 0:
            put_random_state(sim, rng)
        before = [SlotState.of(sim, b) for b in range(B)]
        for b in range(B):  # the masks published for this slot
            check_masks(sim, b, oracle_masks(sc, before[b]))
        if t % 2 == 0:
            acts = any_actions(sim, rng, p_return=0.3)
        else:
            acts = random_actions(sim, rng, p_return=0.15)
        if t % 4 == 3:  # the simulator's own demand (the oracle takes it as an input)
            rec = sim.step(acts)
            requests = rec["requests"]
        else:
            requests = np.where(
                rng.random((B, sc.K)) < max(sc.p_request, 0.5),
                rng.integers(0, sc.C, size=(B, sc.K)),
                -1,
            )
            rec = sim.step(acts, requests=requests)
        for b in range(B):
            a = {d: [int(x) for x in acts[d][b]] for d in acts}
            want = oracle_slot(sc, before[b], a, [int(r) for r in requests[b]])
            missing = set(rec) - set(want)
            assert not missing, f"record fields the oracle does not work out: {missing}"
            for key in rec:
                compare(key, rec[key][b], want[key])
            check_state(sim, b, want["state"])
            seen["c10"] += want["n_constraint_10"]
            seen["moved_L"] += sum(want["executed_lt"])
            seen["delegated"] += int(np.asarray(want["phi"]).any())
        seen["refused"] += int(rec["refused"].sum())
        seen["conflicts"] += int(rec["conflicts"].sum())
        seen["switch"] += int(rec["dc_switch"].sum())
        seen["returns"] += int(rec["eps"].sum())
        seen["forced"] += int(rec["n_forced_returns"].sum())
        seen["served"] += int((rec["served_by"] >= 0).sum())
        seen["lost"] += int(rec["drop_lost"].sum())
    return seen


SCENARIOS = {
    "tiny": dict(M=2, N=4, K=60, W=900.0),
    "paper": dict(),
    "paper-stay": dict(leader_stay=True, follower_stay=True, K=300),
    "dense-4x20": dict(M=4, N=20, K=200, W=900.0, C=5, S_L=2, S_F=2),
    "6-leaders-literal": dict(
        M=6, N=15, K=150, W=1200.0, C=6, S_L=3, S_F=2, follower_motion="literal",
        return_round_trip=True, count_delegation_tx=True,
    ),
    "slow-big-tasks": dict(M=4, N=12, K=200, W=900.0, v=10.0, kappa=40e6, C=4, S_L=2, S_F=1),
    "q50-5-leaders": dict(M=5, N=30, K=200, W=1000.0, q=50.0, l_over_q=4, C=5, S_L=3, S_F=2),
    "every_uav": dict(
        no_swarm=True, no_swarm_mode="every_uav", M=4, N=8, K=150, W=600.0,
        follower_motion="literal", leader_stay=True,
    ),
    "followers_only": dict(no_swarm=True, M=4, N=14, K=100, W=600.0, follower_stay=True),
    "swarm_geometry": dict(no_swarm=True, no_swarm_mode="swarm_geometry", M=4, N=10, K=150,
                           W=900.0),
    "centred": dict(tile="centred", M=4, N=12, K=150, W=1050.0, C=4, S_L=2, S_F=2),
}  # fmt: skip


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_simulator_equals_slot_oracle(name: str) -> None:
    sc = Scenario(**SCENARIOS[name])
    seen = {}
    for seed in (0, 1, 2):
        for k, v in run_against_oracle(sc, seed).items():
            seen[k] = seen.get(k, 0) + v
    assert seen["refused"] > 0 and seen["served"] > 0, seen
    if not sc.leaders_absent:
        assert seen["returns"] > 0 and seen["forced"] > 0, seen


def test_oracle_coverage_of_the_rules() -> None:
    """The random slots above reach the rules the oracle re-implements (over the scenarios)."""
    total: dict[str, int] = {}
    for name in ("dense-4x20", "q50-5-leaders", "slow-big-tasks"):
        for k, v in run_against_oracle(Scenario(**SCENARIOS[name]), 3, slots=6).items():
            total[k] = total.get(k, 0) + v
    for k in ("conflicts", "switch", "c10", "forced", "lost", "delegated", "moved_L"):
        assert total[k] > 0, (k, total)


# ------------------------------------------------------------------ discrepancies found
def _absent_leader_return(lt: int) -> dict:
    """followers_only + leader_stay: one absent leader chooses ER = 1 (masked) with LT ``lt``."""
    sim = Simulator(Scenario(no_swarm=True, M=1, N=2, K=0, W=600.0, leader_stay=True), seed=0)
    ft = [int(np.argmax(sim.masks["mask_ft"][0, n])) for n in range(2)]
    z = np.zeros((1, 1), np.int64)
    acts = dict(er=z + 1, ap=z, lt=z + lt, dc=sim.leader_of.copy(), ft=np.array([ft]),
                td=np.zeros((1, 2), np.int64))  # fmt: skip
    return sim.step(acts)


def test_absent_leader_refused_once_per_agent() -> None:
    assert _absent_leader_return(lt=0)["refused"][0] == 1


def test_refused_absent_return_is_not_executed() -> None:
    rec = _absent_leader_return(lt=4)
    assert rec["refused"][0] == 1
    assert not rec["executed_er"][0, 0]
