"""Property tests (hypothesis): the paper's constraints hold at every slot of random episodes.

Random small scenarios are stepped with uniformly random actions drawn from the masks (returns
at random, forced returns obeyed), and every slot is checked against constraints (9), (10),
(12), (13), (15), (16), (17) of the paper, finite non-negative energies, E^effi consistency and
request conservation. Legality of moves is recomputed here from the pre-slot state, independently
of the simulator's masks.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rldc.algos.rules import random_actions as _random_actions
from rldc.model.scenario import Scenario
from rldc.sim.simulator import MOVES, STEPS, Simulator

SLOTS = 25
FIELDS_E = ("e_comp_L", "e_pro_L", "e_ret_L", "e_comp_F", "e_pro_F", "e_tx_F")


@st.composite
def scenarios(draw: st.DrawFn, no_swarm: bool = False) -> Scenario:
    L = draw(st.integers(2, 3))
    q = draw(st.sampled_from([50.0, 100.0]))
    G = draw(st.integers(2, 3))
    W = G * L * q + draw(st.sampled_from([0.0, q / 2, q]))  # a leftover strip sometimes
    C = draw(st.integers(2, 5))
    if no_swarm:
        M = draw(st.integers(1, 3))
        N = draw(st.integers(1, 6))
    else:
        M = draw(st.integers(1, min(3, G * G)))
        N = draw(st.integers(M, M * L * L))
    # no_swarm + swarm_geometry flies the swarms; otherwise the no-swarm readings (D15).
    mode = draw(st.sampled_from(["every_uav", "followers_only"]))
    geometry = not no_swarm and draw(st.booleans())
    return Scenario(
        M=M,
        N=N,
        K=draw(st.integers(0, 60)),
        C=C,
        S_L=draw(st.integers(1, C)),
        S_F=draw(st.integers(1, C)),
        W=W,
        q=q,
        l_over_q=L,
        v=draw(st.sampled_from([10.0, 15.0, 20.0, 30.0])),
        p_request=draw(st.floats(0.0, 1.0)),
        kappa=draw(st.sampled_from([2e6, 10e6, 40e6])),
        follower_motion=draw(st.sampled_from(["physical", "literal"])),
        count_delegation_tx=draw(st.booleans()),
        return_round_trip=draw(st.booleans()),
        layout=draw(st.sampled_from(["uniform", "hotspot"])),
        no_swarm=no_swarm or geometry,
        no_swarm_mode="swarm_geometry" if geometry else mode,
        tile=draw(st.sampled_from(["origin", "centred"])),
        leader_stay=draw(st.booleans()),
        follower_stay=draw(st.booleans()),
        E_max=draw(st.sampled_from([60e3, 300e3])),
        E_unit=10e3,
        T=SLOTS,
    )


def random_actions(sim: Simulator, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return _random_actions(sim, rng, p_return=0.1)


def legal_moves(cells: np.ndarray, occupied: set, side: int) -> np.ndarray:
    """(A, 5): the move lands inside a side x side lattice on a cell not in ``occupied``
    (column 4, the stay action of D17, never moves)."""
    out = np.zeros((len(cells), 5), dtype=bool)
    for a, c in enumerate(cells):
        for d, mv in enumerate(MOVES):
            t = (int(c[0] + mv[0]), int(c[1] + mv[1]))
            out[a, d] = 0 <= t[0] < side and 0 <= t[1] < side and t not in occupied
    return out


def check_common(sim: Simulator, rec: dict, E_before: np.ndarray) -> None:
    sc = sim.sc
    for key in FIELDS_E + ("task_L", "task_F", "t_hov_L", "t_hov_F", "dist_L", "dist_F"):
        assert np.isfinite(rec[key]).all(), key
        assert (rec[key] >= 0).all(), key
    assert (rec["t_hov_L"] <= sc.tau).all() and (rec["t_hov_F"] <= sc.tau).all()
    assert np.isfinite(rec["ee"]).all() and (rec["ee"] >= 0).all()
    energy = sum(rec[k].sum(axis=1) for k in FIELDS_E[:5])
    if sc.count_delegation_tx:
        energy = energy + rec["e_tx_F"].sum(axis=1)
    np.testing.assert_allclose(rec["energy"], energy, rtol=1e-12)
    tasks = rec["task_L"].sum(axis=1) + rec["task_F"].sum(axis=1)
    np.testing.assert_allclose(rec["tasks"], tasks, rtol=1e-12)
    np.testing.assert_allclose(rec["ee"] * rec["energy"], rec["tasks"], rtol=1e-9)
    assert (rec["ee"][rec["energy"] == 0] == 0).all()
    # Returning leaders spend only E_ret; hovering ones none.
    eps = rec["eps"]
    assert (rec["e_ret_L"][~eps] == 0).all() and (rec["e_pro_L"][eps] == 0).all()
    assert (rec["task_L"][eps] == 0).all() and (rec["t_hov_L"][eps] == 0).all()
    # Batteries: recharged on return, otherwise drawn down by exactly the leader's energy.
    spent = rec["e_comp_L"] + rec["e_pro_L"]
    np.testing.assert_allclose(
        rec["E_remain"], np.where(eps, sc.E_max, E_before - spent), rtol=1e-12
    )
    assert (rec["E_remain"] > 0).all() and (rec["E_remain"] <= sc.E_max).all()
    assert (rec["e_ret_L"] <= E_before + 1e-6).all()  # the way home was affordable
    # Request conservation: every request is dropped for one cause or lands in a volume.
    n_req = (rec["requests"] >= 0).sum(axis=1)
    drops = sum(rec[k] for k in ("drop_unserved", "drop_lost", "drop_no_app", "drop_leader_no_app"))
    volume = (rec["task_F"].sum(1) + rec["overflow_F"].sum(1) + rec["task_L"].sum(1)) + rec[
        "overflow_L"
    ].sum(1)
    np.testing.assert_allclose(n_req * sc.kappa, drops * sc.kappa + volume, rtol=1e-9)
    # The served device lies in its server's small cell.
    srv = rec["served_by"]
    pos = rec["device_pos"]
    servers = (
        np.concatenate([rec["leader_pos"], rec["follower_pos"]], axis=1)
        if sc.flat
        else rec["follower_pos"]
    )
    o = sc.lattice_origin
    for b in range(sim.B):
        for k in np.flatnonzero(srv[b] >= 0):
            cell = np.floor((pos[b, k] - o) / sc.q)
            np.testing.assert_array_equal(cell, np.floor((servers[b, srv[b, k]] - o) / sc.q))
    if sc.leaders_absent:  # D15 followers_only: leaders serve nobody and spend nothing
        assert not ((srv >= 0) & (srv < sc.M)).any()  # flat: leader rows 0..M-1 serve nobody
        for key in ("e_comp_L", "e_pro_L", "e_ret_L", "dist_L", "t_hov_L"):
            assert (rec[key] == 0).all(), key
        assert not rec["eps"].any()


def check_swarm_slot(sim: Simulator, pre: dict, acts: dict, rec: dict) -> None:
    sc, L, G = sim.sc, sim.L, sim.sc.G
    delta = rec["delta"]
    assert (delta.sum(axis=1) == 1).all()  # (9)
    assert (delta.sum(axis=2) >= 1).all()  # (10)
    for b in range(sim.B):
        lc0, off0, lo0 = pre["leader_cell"][b], pre["follower_off"][b], pre["leader_of"][b]
        lc1, off1, lo1 = sim.leader_cell[b], sim.follower_off[b], sim.leader_of[b]
        np.testing.assert_array_equal(lo1, np.argmax(delta[b], axis=0))
        # (16) distinct large grids; (15) distinct small cells; (17) inside the leader's grid.
        assert len({tuple(c) for c in lc1}) == sc.M
        cells = lc1[lo1] * L + off1
        assert len({tuple(c) for c in cells}) == sc.N
        assert ((off1 >= 0) & (off1 < L)).all()
        np.testing.assert_array_equal(cells // L, lc1[lo1])
        assert (lc1 >= 0).all() and (lc1 < G).all()
        xy = sc.lattice_origin + (cells + 0.5) * sc.q
        np.testing.assert_allclose(rec["follower_pos"][b], xy)
        if sc.no_swarm:  # swarm_geometry (D15): nobody switches or delegates
            assert not rec["dc_switch"][b].any() and not rec["phi"][b].any()
        # (13) a hovering leader moves exactly one large grid unless its move is illegal or a
        # lower-index legal mover claims the same grid.
        eps = rec["eps"][b]
        legal_L = legal_moves(lc0, {tuple(c) for c in lc0}, G)
        lt = acts["lt"][b]
        for m in range(sc.M):
            step = lc1[m] - lc0[m]
            if eps[m]:
                assert not step.any()
                continue
            target = tuple(lc0[m] + STEPS[lt[m]])
            ok = legal_L[m, lt[m]]
            beaten = any(
                not eps[j] and legal_L[j, lt[j]] and tuple(lc0[j] + STEPS[lt[j]]) == target
                for j in range(m)
            )
            if ok and not beaten:
                np.testing.assert_array_equal(step, STEPS[lt[m]])
                assert rec["dist_L"][b, m] == sc.l
            else:
                assert not step.any() and rec["dist_L"][b, m] == 0
        # (12) a follower that does not try to switch moves exactly one small cell inside its
        # swarm unless the move is illegal, or an arrival or a lower-index mover claims it.
        occupied = {(int(lo0[n]), int(off0[n][0]), int(off0[n][1])) for n in range(sc.N)}
        attempt = acts["dc"][b] != lo0
        switch = rec["dc_switch"][b]
        assert not (switch & ~attempt).any()
        arrivals = {(int(lo1[n]), int(off1[n][0]), int(off1[n][1])) for n in np.flatnonzero(switch)}
        ft = acts["ft"][b]

        targets = [(int(lo0[n]), *(int(x) for x in off0[n] + STEPS[ft[n]])) for n in range(sc.N)]
        legal = [0 <= t[1] < L and 0 <= t[2] < L and t not in occupied for t in targets]
        for n in range(sc.N):
            if attempt[n]:
                np.testing.assert_array_equal(off1[n], off0[n])  # FT skipped on a switch try
                assert lo1[n] == (acts["dc"][b, n] if switch[n] else lo0[n])
                continue
            assert lo1[n] == lo0[n]
            t = targets[n]
            beaten = t in arrivals or any(
                not attempt[j] and legal[j] and targets[j] == t for j in range(n)
            )
            if legal[n] and not beaten:
                np.testing.assert_array_equal(off1[n] - off0[n], STEPS[ft[n]])
            else:
                np.testing.assert_array_equal(off1[n], off0[n])
        # Physical motion: a follower pays for the straight line between old and new cells.
        if sc.follower_motion == "physical":
            old_cells = lc0[lo0] * L + off0
            d = np.hypot(*((cells - old_cells) * sc.q).T)
            np.testing.assert_allclose(rec["dist_F"][b], d, rtol=1e-12)
        else:
            assert (rec["dist_F"][b][~switch] == sc.q).all()
            assert (rec["dist_F"][b][switch] > sc.q).all()


def check_no_swarm_slot(sim: Simulator, pre: dict, acts: dict, rec: dict) -> None:
    sc, Gc = sim.sc, sim.Gc
    assert not rec["delta"].any() and not rec["phi"].any()
    assert (rec["e_tx_F"] == 0).all() and (rec["drop_leader_no_app"] == 0).all()
    for b in range(sim.B):
        before = np.concatenate([pre["leader_cell"][b], pre["follower_off"][b]])
        after = np.concatenate([sim.leader_cell[b], sim.follower_off[b]])
        first = sc.M if sc.leaders_absent else 0  # absent leaders occupy no cell (D15)
        assert len({tuple(c) for c in after[first:]}) == sc.M + sc.N - first  # one UAV a cell
        assert ((after >= 0) & (after < Gc)).all()
        steps = np.abs(after - before).sum(axis=1)
        assert (steps <= 1).all()
        assert (steps[: sc.M][rec["eps"][b]] == 0).all()
        if sc.leaders_absent:
            assert (steps[: sc.M] == 0).all()
        legal = legal_moves(before, {tuple(c) for c in before[first:]}, Gc)
        legal[:first] = False
        moves = np.concatenate([acts["lt"][b], acts["ft"][b]])
        movers = [
            u
            for u in range(sc.M + sc.N)
            if legal[u, moves[u]] and not (u < sc.M and rec["eps"][b, u])
        ]
        for u in range(sc.M + sc.N):
            if steps[u]:
                assert u in movers
                np.testing.assert_array_equal(after[u] - before[u], STEPS[moves[u]])


def run_episode(sc: Scenario, seed: int, B: int) -> None:
    sim = Simulator(sc, batch_size=B, seed=seed)
    rng = np.random.default_rng(seed + 1)
    for _ in range(SLOTS):
        pre = {
            "leader_cell": sim.leader_cell.copy(),
            "follower_off": sim.follower_off.copy(),
            "leader_of": sim.leader_of.copy(),
        }
        E_before = sim.energy.copy()
        acts = random_actions(sim, rng)
        rec = sim.step(acts)
        check_common(sim, rec, E_before)
        if sc.flat:
            check_no_swarm_slot(sim, pre, acts, rec)
        else:
            check_swarm_slot(sim, pre, acts, rec)


COMMON = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])


@settings(max_examples=150, **COMMON)
@given(sc=scenarios(), seed=st.integers(0, 2**31 - 1), B=st.integers(1, 3))
def test_constraints_hold_every_slot(sc: Scenario, seed: int, B: int) -> None:
    run_episode(sc, seed, B)


@settings(max_examples=60, **COMMON)
@given(sc=scenarios(no_swarm=True), seed=st.integers(0, 2**31 - 1), B=st.integers(1, 2))
def test_no_swarm_invariants_every_slot(sc: Scenario, seed: int, B: int) -> None:
    run_episode(sc, seed, B)


@settings(max_examples=10, **COMMON)
@given(seed=st.integers(0, 2**31 - 1))
def test_paper_scenario_constraints(seed: int) -> None:
    run_episode(Scenario(T=SLOTS), seed, 4)


@settings(max_examples=5, **COMMON)
@given(seed=st.integers(0, 2**31 - 1))
def test_full_swarms_constraints(seed: int) -> None:
    """Every swarm full (N = M (l/q)^2): every follower is stuck at every slot."""
    run_episode(Scenario(M=2, N=18, K=100, W=900.0, T=SLOTS), seed, 2)
