"""Tests for rldc.sim.simulator.Simulator: hand-computed slots, rules, batching, determinism.

The hand-computed slots use one or two leaders on a 3 x 3 lattice of large grids (W = 900 m,
l = 300 m, q = 100 m), devices placed with ``set_devices``, requests given with ``requests=`` and
actions chosen by hand. Every field of the slot record is worked out below from the formulas of
``shared/design/model-spec.md``, written out with ``math`` (no simulator or physics call).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rldc.algos.rules import ap_popularity, random_actions
from rldc.model.scenario import Scenario
from rldc.sim.simulator import MOVES, Simulator
from tests.oracles.reference import reference_from_record

# --------------------------------------------------------------------------- hand physics
C_LIGHT = 299_792_458.0
V = 20.0
TAU = 30.0
NOISE = 10 ** ((-174.0 - 30.0) / 10.0) * 10e6  # N0 * B in W
XI, F_L, F_F, P_I, P_F, BW = 1e-18, 2e6, 2e6, 0.2, 0.2, 10e6
E_MAX = 300e3
PX, MX, PY, MY = 0, 1, 2, 3  # moves +x, -x, +y, -y


def power(v: float) -> float:
    """Rotary-wing propulsion power (Zeng, Xu, Zhang 2019), spec section 5."""
    blade = 79.86 * (1 + 3 * v * v / 120.0**2)
    induced = 88.63 * math.sqrt(math.sqrt(1 + v**4 / (4 * 4.03**4)) - v * v / (2 * 4.03**2))
    return blade + induced + 0.5 * 0.6 * 1.225 * 0.05 * 0.503 * v**3


P_FLY, P_HOV = power(V), power(0.0)


def fspl(d: float) -> float:
    return 20 * math.log10(4 * math.pi * d * 3e9 / C_LIGHT)


def gain_ground(h: float, H: float = 120.0) -> float:
    """IoT -> UAV gain, Al-Hourani urban LoS model at horizontal distance h, altitude H."""
    theta = math.degrees(math.atan2(H, h))
    p_los = 1 / (1 + 9.61 * math.exp(-0.16 * (theta - 9.61)))
    return 10 ** (-(fspl(math.hypot(h, H)) + p_los * 1.0 + (1 - p_los) * 20.0) / 10)


def rate_of(sinr: float) -> float:
    return BW * math.log2(1 + sinr)


def uplink(devs: list[tuple[float, float]], uav: tuple[float, float], H: float = 120.0):
    """Eq. (1), (3): rates of the requesting devices of one cell, each interfering with the rest."""
    rx = [P_I * gain_ground(math.dist(d, uav), H) for d in devs]
    out = []
    for k, r in enumerate(rx):
        interference = sum(x for i, x in enumerate(rx) if i != k)
        out.append(rate_of(r / (interference + NOISE)))
    return out


def dele_rate(f_xy: tuple[float, float], l_xy: tuple[float, float]) -> float:
    """Eq. (2): follower -> leader free-space link, 30 m vertical separation."""
    g = 10 ** (-fspl(math.hypot(math.dist(f_xy, l_xy), 30.0)) / 10)
    return rate_of(P_F * g / NOISE)


def hover(d: float) -> float:
    return max(0.0, TAU - d / V)


def e_pro(d: float) -> float:
    return P_FLY * d / V + P_HOV * hover(d)


def e_comp(bits: float) -> float:
    return XI * 2e6**2 * bits  # 4e-6 J/bit


def centre(cell: tuple[int, int], side: float = 100.0) -> tuple[float, float]:
    return ((cell[0] + 0.5) * side, (cell[1] + 0.5) * side)


# --------------------------------------------------------------------------- set-up helpers
BASE = dict(W=900.0, M=1, N=2, K=4, C=4, S_L=2, S_F=2)


def make(
    *,
    leaders: list[tuple[int, int]],
    offsets: list[tuple[int, int]],
    leader_of: list[int],
    omega_L: list[set[int]],
    omega_F: list[set[int]],
    devices: list[tuple[float, float]],
    energy: list[float] | None = None,
    **scenario: object,
) -> Simulator:
    """A B = 1 simulator put by hand into the given state (masks refreshed)."""
    kw = {**BASE, "M": len(leaders), "N": len(offsets), "K": len(devices), **scenario}
    sim = Simulator(Scenario(**kw), batch_size=1, seed=0)
    sc = sim.sc
    sim.set_devices(np.array([devices], dtype=np.float64))
    sim.leader_cell = np.array([leaders], dtype=np.int64)
    sim.follower_off = np.array([offsets], dtype=np.int64)
    sim.leader_of = np.array([leader_of], dtype=np.int64)
    rows = [np.isin(np.arange(sc.C), sorted(s)) for s in omega_L]
    sim.placement_L = np.array(
        [[int(np.flatnonzero((sim.placements == r).all(axis=1))[0]) for r in rows]]
    )
    sim.omega_L = sim.placements[sim.placement_L]
    sim.omega_F = np.array([[np.isin(np.arange(sc.C), sorted(s)) for s in omega_F]])
    if energy is not None:
        sim.energy = np.array([energy], dtype=np.float64)
    sim.refresh()
    return sim


def act(sim: Simulator, *, er=None, ap=None, lt=None, dc=None, ft=None, td=None):
    M, N = sim.M, sim.N

    def arr(x, n, fill):
        return np.array([x if x is not None else [fill] * n], dtype=np.int64)

    return {
        "er": arr(er, M, 0),
        "ap": arr(ap, M, 0),
        "lt": arr(lt, M, 0),
        "dc": arr(dc, N, 0) if dc is not None else sim.leader_of.copy(),
        "ft": arr(ft, N, 0),
        "td": arr(td, N, 0),
    }


def placement_index(sim: Simulator, types: set[int]) -> int:
    row = np.isin(np.arange(sim.C), sorted(types))
    return int(np.flatnonzero((sim.placements == row).all(axis=1))[0])


def quiet_record(M: int, N: int, K: int, C: int) -> dict[str, object]:
    """The counts / extras of a slot with nothing dropped, refused or switched."""
    return {
        "drop_unserved": 0,
        "drop_lost": 0,
        "drop_no_app": 0,
        "drop_leader_no_app": 0,
        "overflow_L": [0.0] * M,
        "overflow_F": [0.0] * N,
        "forced_return": [False] * M,
        "n_forced_returns": 0,
        "refused": 0,
        "conflicts": 0,
        "dc_switch": [False] * N,
        "t_dele": np.zeros((N, C)),
        "e_tx_F": [0.0] * N,
        "e_ret_L": [0.0] * M,
        "qos_violated": True,
        # every chosen action took effect (no placement is installed without a return)
        "executed_er": [True] * M,
        "executed_ap": [False] * M,
        "executed_lt": [True] * M,
        "executed_dc": [True] * N,
        "executed_ft": [True] * N,
        "executed_td": [True] * N,
        "bits_to_L": [0.0] * N,
    }


def check_record(rec: dict[str, np.ndarray], exp: dict[str, object]) -> None:
    """Every field of the (B = 1) record equals the hand value (rtol 1e-9)."""
    assert set(rec) == set(exp), f"fields not worked out: {set(rec) ^ set(exp)}"
    for key, want in exp.items():
        got = np.asarray(rec[key])[0]
        want = np.asarray(want)
        assert got.shape == want.shape, f"{key}: shape {got.shape} != {want.shape}"
        if got.dtype == bool or want.dtype == bool:
            np.testing.assert_array_equal(got, want, err_msg=key)
        else:
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=key)


def bools(M: int, N: int, C: int, on: list[tuple[int, int, int]]) -> np.ndarray:
    phi = np.zeros((M, N, C), dtype=bool)
    for m, n, c in on:
        phi[m, n, c] = True
    return phi


def types_mask(C: int, sets: list[set[int]]) -> np.ndarray:
    return np.array([[c in s for c in range(C)] for s in sets])


# --------------------------------------------------------------------------- hand slots
def test_hand_slot_service_interference_and_delegation():
    """Leader moves +x; two followers move; SINR with interference; one delegation; unserved."""
    devices = [(620.0, 430.0), (680.0, 490.0), (760.0, 540.0), (100.0, 100.0)]
    sim = make(
        leaders=[(1, 1)],
        offsets=[(0, 0), (2, 2)],
        leader_of=[0, 0],
        omega_L=[{1, 2}],
        omega_F=[{0, 3}, {2, 3}],
        devices=devices,
    )
    rec = sim.step(act(sim, lt=[PX], ft=[PY, MX], td=[1, 0]), requests=np.array([[0, 1, 2, 0]]))

    # Positions: leader grid (1,1) -> (2,1); f0 offset (0,0) -> (0,1); f1 (2,2) -> (1,2).
    L = centre((2, 1), 300.0)  # (750, 450)
    f0_old, f0 = centre((3, 3)), centre((6, 4))  # (350, 350) -> (650, 450)
    f1_old, f1 = centre((5, 5)), centre((7, 5))  # (550, 550) -> (750, 550)
    d_f = [math.dist(f0_old, f0), math.dist(f1_old, f1)]  # sqrt(300^2 + 100^2), 200
    assert d_f[0] == pytest.approx(math.sqrt(1e5)) and d_f[1] == pytest.approx(200.0)
    t_hov_L, t_hov_F = TAU - 300.0 / V, [hover(d) for d in d_f]  # 15 s; 14.19 s, 20 s
    # d0, d1 share f0's cell and interfere; d2 is alone under f1; d3 lies in no follower's cell.
    r0, r1 = uplink([devices[0], devices[1]], f0)
    (r2,) = uplink([devices[2]], f1)
    t_off = [10e6 / r0, 10e6 / r1, 10e6 / r2]
    assert max(t_off[:2]) < t_hov_F[0] and t_off[2] < t_hov_F[1]  # all received
    # f0 holds type 0 (d0); type 1 (d1) it lacks and delegates (td = 1) to the leader, who holds 1.
    task_F0 = min(10e6, F_F * (t_hov_F[0] - min(t_off[0], t_off[1])))
    task_F1 = min(10e6, F_F * (t_hov_F[1] - t_off[2]))
    t_dele = 10e6 / dele_rate(f0, L)  # horizontal 100 m, vertical 30 m
    task_L = min(10e6, F_L * (t_hov_L - t_dele))
    assert task_F0 == task_F1 == task_L == 10e6  # no cap binds here
    e_pro_L = P_FLY * 300 / V + P_HOV * t_hov_L
    e_pro_F = [P_FLY * d / V + P_HOV * t for d, t in zip(d_f, t_hov_F)]
    energy = e_comp(task_L) + e_pro_L + e_comp(task_F0) + e_comp(task_F1) + sum(e_pro_F)
    tasks = task_L + task_F0 + task_F1

    exp = quiet_record(1, 2, 4, 4)
    exp.update(
        device_pos=devices,
        requests=[0, 1, 2, 0],
        served_by=[0, 0, 1, -1],
        leader_pos=[L],
        follower_pos=[f0, f1],
        delta=[[True, True]],
        eps=[False],
        phi=bools(1, 2, 4, [(0, 0, 1)]),
        omega_L=types_mask(4, [{1, 2}]),
        omega_F=types_mask(4, [{0, 3}, {2, 3}]),
        dist_L=[300.0],
        dist_F=d_f,
        t_hov_L=[t_hov_L],
        t_hov_F=t_hov_F,
        task_L=[task_L],
        task_F=[task_F0, task_F1],
        e_comp_L=[40.0],
        e_pro_L=[e_pro_L],
        e_comp_F=[40.0, 40.0],
        e_pro_F=e_pro_F,
        ee=tasks / energy,
        drop_unserved=1,
        t_dele=[[0.0, t_dele, 0.0, 0.0], [0.0] * 4],
        e_tx_F=[P_F * t_dele, 0.0],
        bits_to_L=[10e6, 0.0],  # d1's type 1, which the leader holds
        tasks=tasks,
        energy=energy,
        E_remain=[E_MAX - 40.0 - e_pro_L],
    )
    check_record(rec, exp)
    # The state moved on: positions committed, battery spent, one slot played.
    assert sim.t == 1
    np.testing.assert_array_equal(sim.leader_cell, [[[2, 1]]])
    np.testing.assert_array_equal(sim.follower_off, [[[0, 1], [1, 2]]])
    np.testing.assert_allclose(sim.energy, [[E_MAX - 40.0 - e_pro_L]], rtol=1e-12)


def test_hand_slot_capacity_caps_of_follower_and_leader():
    """Six requests in one cell: the follower's and the leader's capacity caps both bind."""
    c = (650.0, 450.0)  # f0's cell centre after the move
    devices = [
        (c[0] + dx, c[1] + dy)
        for dx, dy in [(5, 0), (-5, 3), (0, -8), (20, 20), (-30, 10), (10, -40)]
    ]
    requests = [0, 0, 0, 2, 2, 3]  # f0 holds 0 (30 Mbit); lacks 2 and 3 (the leader holds both)
    sim = make(
        leaders=[(1, 1)],
        offsets=[(0, 0)],
        leader_of=[0],
        omega_L=[{2, 3}],
        omega_F=[{0, 1}],
        devices=devices,
    )
    rec = sim.step(act(sim, lt=[PX], ft=[PY], td=[1]), requests=np.array([requests]))
    L = centre((2, 1), 300.0)
    d_f = math.dist(centre((3, 3)), c)
    t_hov_F, t_hov_L = hover(d_f), hover(300.0)
    rates = uplink(devices, c)  # six-way interference
    t_off = [10e6 / r for r in rates]
    assert max(t_off) < t_hov_F
    own = 3 * 10e6
    cap_F = F_F * (t_hov_F - min(t_off))
    assert cap_F < own  # the follower's cap binds
    r_mn = dele_rate(c, L)
    t_dele = [0.0, 0.0, 2 * 10e6 / r_mn, 10e6 / r_mn]  # type 2: two tasks, type 3: one
    vol_L = 3 * 10e6
    cap_L = F_L * (t_hov_L - min(t_dele[2], t_dele[3]))
    assert cap_L < vol_L  # the leader's cap binds
    e_pro_L, e_pro_F = e_pro(300.0), e_pro(d_f)
    energy = e_comp(cap_L) + e_pro_L + e_comp(cap_F) + e_pro_F

    exp = quiet_record(1, 1, 6, 4)
    exp.update(
        device_pos=devices,
        requests=requests,
        served_by=[0] * 6,
        leader_pos=[L],
        follower_pos=[c],
        delta=[[True]],
        eps=[False],
        phi=bools(1, 1, 4, [(0, 0, 2), (0, 0, 3)]),
        omega_L=types_mask(4, [{2, 3}]),
        omega_F=types_mask(4, [{0, 1}]),
        dist_L=[300.0],
        dist_F=[d_f],
        t_hov_L=[t_hov_L],
        t_hov_F=[t_hov_F],
        task_L=[cap_L],
        task_F=[cap_F],
        e_comp_L=[e_comp(cap_L)],
        e_pro_L=[e_pro_L],
        e_comp_F=[e_comp(cap_F)],
        e_pro_F=[e_pro_F],
        ee=(cap_L + cap_F) / energy,
        overflow_L=[vol_L - cap_L],
        overflow_F=[own - cap_F],
        t_dele=[t_dele],
        e_tx_F=[P_F * sum(t_dele)],
        bits_to_L=[vol_L],  # all three delegated tasks are of types the leader holds
        tasks=cap_L + cap_F,
        energy=energy,
        E_remain=[E_MAX - e_comp(cap_L) - e_pro_L],
    )
    check_record(rec, exp)


def test_hand_slot_lost_request_and_drops():
    """kappa = 80 Mbit: a corner device's offload outlasts the hover time and is lost; a type the
    leader lacks is delegated and dropped there; a follower with td = 0 drops what it lacks."""
    kappa = 80e6
    c0, c1 = (650.0, 450.0), (750.0, 550.0)
    devices = [(653.0, 452.0), (652.0, 454.0), (602.0, 402.0), (745.0, 560.0)]
    requests = [0, 3, 1, 2]
    sim = make(
        leaders=[(1, 1)],
        offsets=[(0, 0), (2, 2)],
        leader_of=[0, 0],
        omega_L=[{1, 2}],
        omega_F=[{0, 1}, {0, 1}],
        devices=devices,
        kappa=kappa,
    )
    rec = sim.step(act(sim, lt=[PX], ft=[PY, MX], td=[1, 0]), requests=np.array([requests]))
    L = centre((2, 1), 300.0)
    d_f = [math.dist(centre((3, 3)), c0), math.dist(centre((5, 5)), c1)]
    t_hov_F, t_hov_L = [hover(d) for d in d_f], hover(300.0)
    rates = uplink(devices[:3], c0)
    t_off = [kappa / r for r in rates]
    assert t_off[0] < t_hov_F[0] and t_off[1] < t_hov_F[0] < t_off[2]  # d2 (corner) is lost
    (r3,) = uplink(devices[3:], c1)
    assert kappa / r3 < t_hov_F[1]  # d3 reaches f1, which lacks type 2 and does not delegate
    # f0 keeps type 0 (d0) and delegates type 3 (d1); the leader lacks 3, so it is dropped there.
    task_F0 = min(kappa, F_F * (t_hov_F[0] - min(t_off[0], t_off[1])))
    assert task_F0 < kappa  # the cap binds with 80 Mbit tasks
    t_dele = kappa / dele_rate(c0, L)
    e_pro_L, e_pro_F = e_pro(300.0), [e_pro(d) for d in d_f]
    energy = e_pro_L + e_comp(task_F0) + sum(e_pro_F)

    exp = quiet_record(1, 2, 4, 4)
    exp.update(
        device_pos=devices,
        requests=requests,
        served_by=[0, 0, 0, 1],
        leader_pos=[L],
        follower_pos=[c0, c1],
        delta=[[True, True]],
        eps=[False],
        phi=bools(1, 2, 4, [(0, 0, 3)]),
        omega_L=types_mask(4, [{1, 2}]),
        omega_F=types_mask(4, [{0, 1}, {0, 1}]),
        dist_L=[300.0],
        dist_F=d_f,
        t_hov_L=[t_hov_L],
        t_hov_F=t_hov_F,
        task_L=[0.0],
        task_F=[task_F0, 0.0],
        e_comp_L=[0.0],
        e_pro_L=[e_pro_L],
        e_comp_F=[e_comp(task_F0), 0.0],
        e_pro_F=e_pro_F,
        ee=task_F0 / energy,
        drop_lost=1,
        drop_no_app=1,
        drop_leader_no_app=1,
        overflow_F=[kappa - task_F0, 0.0],
        t_dele=[[0.0, 0.0, 0.0, t_dele], [0.0] * 4],
        e_tx_F=[P_F * t_dele, 0.0],
        tasks=task_F0,
        energy=energy,
        E_remain=[E_MAX - e_pro_L],
    )
    check_record(rec, exp)


def test_hand_slot_return_recharge_and_placement_next_slot():
    """eps = 1: fly home (E_ret), no service by the leader, recharge, AP effective at t + 1."""
    c0 = (350.0, 450.0)  # f0: offset (0,0) -> (0,1) under the leader at grid (1,1)
    devices = [(360.0, 440.0), (340.0, 470.0), (800.0, 800.0), (355.0, 845.0)]
    requests = [0, 3, 1, -1]
    sim = make(
        leaders=[(1, 1)],
        offsets=[(0, 0), (2, 2)],
        leader_of=[0, 0],
        omega_L=[{1, 2}],
        omega_F=[{0, 1}, {1, 2}],
        devices=devices,
        energy=[123456.0],
    )
    new_p = placement_index(sim, {0, 3})
    a = act(sim, er=[1], ap=[new_p], lt=[PX], ft=[PY, MY], td=[1, 1])
    rec = sim.step(a, requests=np.array([requests]))
    L_old = centre((1, 1), 300.0)  # (450, 450): the leader's grid, held by its followers
    d_ret = math.dist(L_old, (450.0, 0.0))  # the depot is the middle of the y = 0 edge
    assert d_ret == 450.0
    f1 = centre((5, 4))  # offset (2,2) -> (2,1)
    d_f = [100.0, 100.0]  # the swarm does not translate: each follower moves one cell
    t_hov_F = [hover(d) for d in d_f]
    r0, r1 = uplink(devices[:2], c0)
    assert 10e6 / r1 < t_hov_F[0]
    task_F0 = min(10e6, F_F * (t_hov_F[0] - min(10e6 / r0, 10e6 / r1)))
    e_ret = P_FLY * d_ret / V
    e_pro_F = [e_pro(d) for d in d_f]
    energy = e_ret + e_comp(task_F0) + sum(e_pro_F)

    exp = quiet_record(1, 2, 4, 4)
    exp.update(
        device_pos=devices,
        requests=requests,
        served_by=[0, 0, -1, -1],
        leader_pos=[L_old],
        follower_pos=[c0, f1],
        delta=[[True, True]],
        eps=[True],
        phi=np.zeros((1, 2, 4), dtype=bool),  # the leader is away: nobody can delegate
        omega_L=types_mask(4, [{1, 2}]),  # the old placement serves (or not) this slot
        omega_F=types_mask(4, [{0, 1}, {1, 2}]),
        dist_L=[d_ret],
        dist_F=d_f,
        t_hov_L=[0.0],
        t_hov_F=t_hov_F,
        task_L=[0.0],
        task_F=[task_F0, 0.0],
        e_comp_L=[0.0],
        e_pro_L=[0.0],
        e_ret_L=[e_ret],
        e_comp_F=[e_comp(task_F0), 0.0],
        e_pro_F=e_pro_F,
        ee=task_F0 / energy,
        drop_unserved=1,
        drop_no_app=1,  # d1's type 3: f0 lacks it and cannot delegate while the leader is away
        tasks=task_F0,
        energy=energy,
        qos_violated=True,  # no hovering leader at all
        E_remain=[E_MAX],
        executed_ap=[True],  # the new placement is installed
        executed_lt=[False],  # a returning leader does not move
        executed_td=[False, False],  # the leader is away: TD has no effect
    )
    check_record(rec, exp)
    # Recharged, back on its grid, and the new placement is in force for the next slot.
    np.testing.assert_array_equal(sim.energy, [[E_MAX]])
    np.testing.assert_array_equal(sim.leader_cell, [[[1, 1]]])
    assert sim.placement_L[0, 0] == new_p
    np.testing.assert_array_equal(sim.omega_L, types_mask(4, [{0, 3}])[None])
    np.testing.assert_array_equal(sim.observe()["energy_level"], [[10]])

    # Next slot: the leader flies +y to grid (1,2), f0 steps +y to offset (0,2), cell (3,8); the
    # leader now holds type 3 and computes d3's delegated task.
    rec2 = sim.step(act(sim, lt=[PY], ft=[PY, MY], td=[1, 1]), requests=np.array([[-1, -1, -1, 3]]))
    assert rec2["refused"][0] == 0 and not rec2["eps"][0, 0]
    np.testing.assert_array_equal(rec2["omega_L"][0], types_mask(4, [{0, 3}]))
    assert rec2["served_by"][0].tolist() == [-1, -1, -1, 0]
    t_dele = 10e6 / dele_rate(centre((3, 8)), centre((1, 2), 300.0))
    assert rec2["t_dele"][0, 0, 3] == pytest.approx(t_dele, rel=1e-9)
    assert rec2["task_L"][0, 0] == pytest.approx(min(10e6, F_L * (15.0 - t_dele)), rel=1e-12)
    assert rec2["dist_L"][0, 0] == 300.0 and rec2["dist_F"][0, 0] == pytest.approx(400.0)


def test_return_round_trip_doubles_the_home_leg():
    kw = dict(
        leaders=[(2, 2)],
        offsets=[(0, 0)],
        leader_of=[0],
        omega_L=[{0, 1}],
        omega_F=[{0, 1}],
        devices=[(10.0, 10.0)],
    )
    d_ret = math.dist(centre((2, 2), 300.0), (450.0, 0.0))
    for round_trip, factor in [(False, 1.0), (True, 2.0)]:
        sim = make(**kw, return_round_trip=round_trip)
        rec = sim.step(act(sim, er=[1]), requests=np.array([[-1]]))
        assert rec["e_ret_L"][0, 0] == pytest.approx(factor * P_FLY * d_ret / V, rel=1e-12)
        assert rec["dist_L"][0, 0] == pytest.approx(d_ret)
        assert rec["E_remain"][0, 0] == E_MAX


def forced_threshold(leader: tuple[int, int]) -> float:
    """Energy below which a leader must return (spec 6): one more slot, then fly home."""
    e_slot = P_FLY * 15.0 + P_HOV * 15.0 + XI * F_L**2 * F_L * TAU
    d_next = math.dist(centre(leader, 300.0), (450.0, 0.0)) + 300.0
    return e_slot + P_FLY * d_next / V


def test_forced_return_at_low_energy():
    need = forced_threshold((1, 2))
    kw = dict(
        leaders=[(1, 2)],
        offsets=[(1, 1)],
        leader_of=[0],
        omega_L=[{0, 1}],
        omega_F=[{2, 3}],
        devices=[(10.0, 10.0)],
    )
    # Just above the threshold: free to stay.
    sim = make(**kw, energy=[need + 1.0])
    assert sim.masks["mask_er"][0, 0].tolist() == [True, True]
    # Just below: "stay" is masked; choosing it is refused, counted, and the leader goes home.
    sim = make(**kw, energy=[need - 1.0])
    assert sim.masks["mask_er"][0, 0].tolist() == [False, True]
    rec = sim.step(act(sim, er=[0], lt=[MY], ft=[PX]), requests=np.array([[-1]]))
    d_ret = math.dist(centre((1, 2), 300.0), (450.0, 0.0))  # 750 m
    assert rec["eps"][0, 0] and rec["forced_return"][0, 0]
    assert rec["n_forced_returns"][0] == 1
    assert rec["refused"][0] == 1
    assert rec["e_ret_L"][0, 0] == pytest.approx(P_FLY * d_ret / V, rel=1e-12)
    assert rec["e_ret_L"][0, 0] < need - 1.0  # the battery covered the way home
    assert not rec["executed_er"][0, 0] and rec["executed_ap"][0, 0]  # forced: ER overridden
    assert rec["E_remain"][0, 0] == E_MAX
    np.testing.assert_array_equal(rec["leader_pos"][0], [centre((1, 2), 300.0)])
    # Choosing to return while forced is no refusal and no forced-return count.
    sim = make(**kw, energy=[need - 1.0])
    rec = sim.step(act(sim, er=[1], ft=[PX]), requests=np.array([[-1]]))
    assert rec["eps"][0, 0] and not rec["forced_return"][0, 0] and rec["refused"][0] == 0


@pytest.mark.parametrize("motion", ["physical", "literal"])
def test_hand_slot_dc_switch_both_follower_motion_modes(motion):
    """M = 2: f1 switches from leader 0 to leader 1 while both leaders move +y."""
    devices = [(340.0, 360.0), (250.0, 420.0), (560.0, 340.0)]
    requests = [0, 1, -1]
    sim = make(
        leaders=[(0, 0), (1, 0)],
        offsets=[(1, 1), (0, 0), (2, 2)],
        leader_of=[0, 0, 1],
        omega_L=[{1, 2}, {0, 3}],
        omega_F=[{0, 3}, {0, 3}, {1, 2}],
        devices=devices,
        follower_motion=motion,
    )
    assert sim.masks["mask_dc"][0, 1].tolist() == [True, True]  # swarm 0 has 2: f1 may leave
    rec = sim.step(
        act(sim, lt=[PY, PY], dc=[0, 1, 1], ft=[PX, PX, MY], td=[1, 1, 1]),
        requests=np.array([requests]),
    )
    L0, L1 = centre((0, 1), 300.0), centre((1, 1), 300.0)  # (150, 450), (450, 450)
    f0_old, f0 = centre((1, 1)), centre((2, 4))  # swarm 0 translates +y, then f0 +x
    f1_old, f1 = centre((0, 0)), centre((3, 3))  # f1 keeps offset (0,0) in swarm 1
    f2_old, f2 = centre((5, 2)), centre((5, 4))  # swarm 1 translates +y, then f2 -y
    if motion == "physical":
        d_f = [math.dist(f0_old, f0), math.dist(f1_old, f1), math.dist(f2_old, f2)]
        assert d_f == pytest.approx([math.sqrt(1e5), math.sqrt(18e4), 200.0])
    else:  # eq. (8) as printed: q, plus d_mn on a switch (old position to the new leader)
        d_f = [100.0, 100.0 + math.dist(f1_old, L1), 100.0]
    t_hov_F = [hover(d) for d in d_f]
    # d0 sits in f1's new cell (type 0, held); d1 in f0's cell (type 1, lacked: delegated to
    # leader 0, who holds it); d2 is idle.
    (r0,) = uplink([devices[0]], f1)
    (r1,) = uplink([devices[1]], f0)
    received0 = 10e6 / r0 <= t_hov_F[1]
    assert received0 == (motion == "physical")  # literal: f1 flies 666 m and never hovers
    task_F1 = min(10e6, F_F * (t_hov_F[1] - 10e6 / r0)) if received0 else 0.0
    t_dele = 10e6 / dele_rate(f0, L0)
    t_hov_L = hover(300.0)
    task_L0 = min(10e6, F_L * (t_hov_L - t_dele))
    e_pro_F = [P_FLY * d / V + P_HOV * t for d, t in zip(d_f, t_hov_F)]
    e_pro_L = P_FLY * 300 / V + P_HOV * t_hov_L
    tasks = task_L0 + task_F1
    energy = e_comp(task_L0) + 2 * e_pro_L + e_comp(task_F1) + sum(e_pro_F)

    exp = quiet_record(2, 3, 3, 4)
    exp.update(
        device_pos=devices,
        requests=requests,
        served_by=[1, 0, -1],
        leader_pos=[L0, L1],
        follower_pos=[f0, f1, f2],
        delta=[[True, False, False], [False, True, True]],
        eps=[False, False],
        phi=bools(2, 3, 4, [(0, 0, 1)]),
        omega_L=types_mask(4, [{1, 2}, {0, 3}]),
        omega_F=types_mask(4, [{0, 3}, {0, 3}, {1, 2}]),
        dist_L=[300.0, 300.0],
        dist_F=d_f,
        t_hov_L=[t_hov_L, t_hov_L],
        t_hov_F=t_hov_F,
        task_L=[task_L0, 0.0],
        task_F=[0.0, task_F1, 0.0],
        e_comp_L=[e_comp(task_L0), 0.0],
        e_pro_L=[e_pro_L, e_pro_L],
        e_ret_L=[0.0, 0.0],
        e_comp_F=[0.0, e_comp(task_F1), 0.0],
        e_pro_F=e_pro_F,
        ee=tasks / energy,
        drop_lost=0 if received0 else 1,
        dc_switch=[False, True, False],
        t_dele=[[0.0, t_dele, 0.0, 0.0], [0.0] * 4, [0.0] * 4],
        bits_to_L=[10e6, 0.0, 0.0],  # d1's type 1 to leader 0, who holds it
        e_tx_F=[P_F * t_dele, 0.0, 0.0],
        overflow_L=[0.0, 0.0],
        forced_return=[False, False],
        executed_ft=[True, False, True],  # f1's switch skips its FT
        qos_violated=False,  # {1, 2} | {0, 3} covers all four types
        tasks=tasks,
        energy=energy,
        E_remain=[E_MAX - e_comp(task_L0) - e_pro_L, E_MAX - e_pro_L],
    )
    check_record(rec, exp)
    np.testing.assert_array_equal(sim.leader_of, [[0, 1, 1]])
    np.testing.assert_array_equal(sim.follower_off, [[[2, 1], [0, 0], [2, 1]]])


def test_count_delegation_tx_with_service():
    kw = dict(
        leaders=[(1, 1)],
        offsets=[(1, 1)],
        leader_of=[0],
        omega_L=[{2, 3}],
        omega_F=[{0, 1}],
        devices=[(355.0, 745.0)],  # in cell (3, 7), the follower's cell after the moves
    )
    recs = []
    for flag in (False, True):
        sim = make(**kw, count_delegation_tx=flag)
        recs.append(sim.step(act(sim, lt=[PY], ft=[MX], td=[1]), requests=np.array([[2]])))
    off, on = recs
    t_dele = 10e6 / dele_rate(centre((3, 7)), centre((1, 2), 300.0))
    assert off["served_by"][0, 0] == 0
    assert off["t_dele"][0, 0, 2] == pytest.approx(t_dele, rel=1e-9)
    assert off["e_tx_F"][0, 0] == pytest.approx(P_F * t_dele, rel=1e-9)
    assert on["energy"][0] == pytest.approx(off["energy"][0] + P_F * t_dele, rel=1e-12)
    assert on["ee"][0] == pytest.approx(on["tasks"][0] / on["energy"][0], rel=1e-12)
    assert on["ee"][0] < off["ee"][0]


# --------------------------------------------------------------------------- rules
def test_masked_actions_are_refused_and_counted():
    sim = make(
        leaders=[(0, 1)],  # on the -x edge
        offsets=[(0, 0), (1, 0)],
        leader_of=[0, 0],
        omega_L=[{0, 1}],
        omega_F=[{0, 1}, {0, 1}],
        devices=[(10.0, 10.0)],
    )
    m = sim.masks
    assert m["mask_lt"][0, 0].tolist() == [True, False, True, True]
    assert m["mask_ft"][0, 0].tolist() == [False, False, True, False]  # +x taken by f1, -x/-y off
    assert m["mask_ft"][0, 1].tolist() == [True, False, True, False]
    assert m["mask_dc"][0].tolist() == [[True], [True]]
    rec = sim.step(act(sim, lt=[MX], ft=[PX, MX]), requests=np.array([[-1]]))
    assert rec["refused"][0] == 3  # the leader's -x, f0's +x (occupied), f1's -x (occupied)
    assert rec["conflicts"][0] == 0
    # Nothing refused took effect: no LT, no FT; DC (stay) and TD (no delegation) did.
    assert rec["executed_lt"][0].tolist() == [False]
    assert rec["executed_ft"][0].tolist() == [False, False]
    assert rec["executed_dc"][0].tolist() == [True, True]
    assert rec["executed_td"][0].tolist() == [True, True]
    np.testing.assert_array_equal(sim.leader_cell, [[[0, 1]]])
    np.testing.assert_array_equal(sim.follower_off, [[[0, 0], [1, 0]]])
    # A refused leader hovers the whole slot.
    assert rec["dist_L"][0, 0] == 0.0 and rec["t_hov_L"][0, 0] == TAU
    assert rec["e_pro_L"][0, 0] == pytest.approx(P_HOV * TAU, rel=1e-12)
    assert rec["dist_F"][0].tolist() == [0.0, 0.0] and rec["t_hov_F"][0].tolist() == [TAU, TAU]


def test_leader_conflict_lowest_index_wins():
    sim = make(
        leaders=[(0, 1), (2, 1)],
        offsets=[(1, 1), (1, 1)],
        leader_of=[0, 1],
        omega_L=[{0, 1}, {2, 3}],
        omega_F=[{0, 1}, {2, 3}],
        devices=[(10.0, 10.0)],
    )
    rec = sim.step(act(sim, lt=[PX, MX], ft=[PX, PX]), requests=np.array([[-1]]))
    assert rec["conflicts"][0] == 1 and rec["refused"][0] == 0
    assert rec["executed_lt"][0].tolist() == [True, False]  # leader 1 lost the grid
    np.testing.assert_array_equal(sim.leader_cell, [[[1, 1], [2, 1]]])
    assert rec["dist_L"][0].tolist() == [300.0, 0.0]
    np.testing.assert_allclose(rec["t_hov_L"][0], [15.0, 30.0])
    np.testing.assert_allclose(rec["e_pro_L"][0], [e_pro(300.0), P_HOV * TAU], rtol=1e-12)
    # f0 rides along with leader 0 (+300 m) and steps +x: sqrt(400^2) = 400 m in a straight line.
    np.testing.assert_allclose(rec["dist_F"][0], [400.0, 100.0])
    np.testing.assert_allclose(rec["follower_pos"][0], [centre((5, 4)), centre((8, 4))])


def test_follower_conflict_lowest_index_wins_and_arrivals_first():
    # Two followers of one swarm aim at the same free cell (1,1): f0 wins.
    sim = make(
        leaders=[(1, 1)],
        offsets=[(0, 1), (2, 1)],
        leader_of=[0, 0],
        omega_L=[{0, 1}],
        omega_F=[{0, 1}, {0, 1}],
        devices=[(10.0, 10.0)],
    )
    rec = sim.step(act(sim, lt=[PX], ft=[PX, MX]), requests=np.array([[-1]]))
    assert rec["conflicts"][0] == 1 and rec["refused"][0] == 0
    assert rec["executed_ft"][0].tolist() == [True, False]  # f1 lost the cell
    np.testing.assert_array_equal(sim.follower_off, [[[1, 1], [2, 1]]])
    # An arriving follower (DC switch) claims its cell before a local FT move: f1 switches to
    # swarm 1 keeping its offset (0,1); f2 in swarm 1 tries to step -x from (1,1) onto (0,1).
    sim = make(
        leaders=[(0, 1), (2, 1)],
        offsets=[(1, 1), (0, 1), (1, 1)],
        leader_of=[0, 0, 1],
        omega_L=[{0, 1}, {2, 3}],
        omega_F=[{0, 1}, {0, 1}, {0, 1}],
        devices=[(10.0, 10.0)],
    )
    rec = sim.step(act(sim, lt=[PY, PY], dc=[0, 1, 1], ft=[PX, PX, MX]), requests=np.array([[-1]]))
    assert rec["dc_switch"][0].tolist() == [False, True, False]
    assert rec["conflicts"][0] == 1  # f2's -x onto (0,1) loses to the arrival f1
    assert rec["executed_dc"][0].tolist() == [True, True, True]
    assert rec["executed_ft"][0].tolist() == [True, False, False]  # f1 switched, f2 lost
    np.testing.assert_array_equal(sim.leader_of, [[0, 1, 1]])
    np.testing.assert_array_equal(sim.follower_off, [[[2, 1], [0, 1], [1, 1]]])


def test_dc_refusals_constraint_10():
    # A swarm with one follower cannot lose it: the DC choice is masked and refused.
    sim = make(
        leaders=[(0, 1), (2, 1)],
        offsets=[(1, 1), (0, 0), (2, 2)],
        leader_of=[0, 1, 1],
        omega_L=[{0, 1}, {2, 3}],
        omega_F=[{0, 1}] * 3,
        devices=[(10.0, 10.0)],
    )
    assert sim.masks["mask_dc"][0].tolist() == [[True, False], [True, True], [True, True]]
    rec = sim.step(act(sim, dc=[1, 1, 1], lt=[PY, PY], ft=[PX, PX, MX]), requests=np.array([[-1]]))
    assert rec["refused"][0] == 1 and not rec["dc_switch"][0].any()
    assert rec["executed_dc"][0].tolist() == [False, True, True]  # f0's switch was refused
    assert rec["executed_ft"][0].tolist() == [False, True, True]  # and skipped its FT
    np.testing.assert_array_equal(sim.leader_of, [[0, 1, 1]])
    # Both members of a two-follower swarm try to leave: the highest-index leaver is kept.
    sim = make(
        leaders=[(0, 1), (2, 1)],
        offsets=[(1, 1), (0, 0), (2, 2)],
        leader_of=[0, 1, 1],
        omega_L=[{0, 1}, {2, 3}],
        omega_F=[{0, 1}] * 3,
        devices=[(10.0, 10.0)],
    )
    rec = sim.step(act(sim, dc=[0, 0, 0], lt=[PY, PY], ft=[PX, PX, MX]), requests=np.array([[-1]]))
    assert rec["dc_switch"][0].tolist() == [False, True, False]
    assert rec["conflicts"][0] == 1 and rec["refused"][0] == 0
    assert rec["executed_dc"][0].tolist() == [True, True, False]  # f2 was kept (constraint 10)
    assert rec["executed_ft"][0].tolist() == [True, False, False]  # f0 (1,1) -> (2,1) only
    np.testing.assert_array_equal(sim.leader_of, [[0, 0, 1]])
    # f1 kept its offset (0,0) in swarm 0; f2 stayed in swarm 1 and, having attempted a switch,
    # skips its FT move.
    np.testing.assert_array_equal(sim.follower_off, [[[2, 1], [0, 0], [2, 2]]])
    # A switch onto an occupied offset is masked (f1's (0,0) is taken in swarm 0 below).
    sim = make(
        leaders=[(0, 1), (2, 1)],
        offsets=[(0, 0), (0, 0), (2, 2)],
        leader_of=[0, 1, 1],
        omega_L=[{0, 1}, {2, 3}],
        omega_F=[{0, 1}] * 3,
        devices=[(10.0, 10.0)],
    )
    assert sim.masks["mask_dc"][0, 1].tolist() == [False, True]


def test_requests_override_and_action_validation():
    sim = Simulator(Scenario(), batch_size=2, seed=3)
    good = {
        k: np.zeros((2, sim.M if k in ("er", "ap", "lt") else sim.N), np.int64)
        for k in ("er", "ap", "lt", "dc", "ft", "td")
    }
    good["dc"] = sim.leader_of.copy()
    with pytest.raises(ValueError, match=r"missing key\(s\) \['td'\]"):
        sim.step({k: v for k, v in good.items() if k != "td"})
    with pytest.raises(ValueError, match=r"action 'lt' has shape"):
        sim.step({**good, "lt": np.zeros((2, 2), np.int64)})
    with pytest.raises(ValueError, match=r"action 'ft' must hold integers"):
        sim.step({**good, "ft": np.zeros((2, sim.N))})
    with pytest.raises(ValueError, match=r"action 'ap'=210 is outside its space \[0, 209\]"):
        sim.step({**good, "ap": np.full((2, sim.M), 210)})
    with pytest.raises(ValueError, match=r"requests must be an integer array of shape"):
        sim.step(good, requests=np.zeros((2, 3), np.int64))
    with pytest.raises(ValueError, match=r"task types in \[0, 9\] or -1"):
        sim.step(good, requests=np.full((2, sim.K), 10))
    with pytest.raises(ValueError, match=r"device positions"):
        sim.set_devices(np.full((2, sim.K, 2), 2500.0))
    rec = sim.step(good, requests=np.full((2, sim.K), -1))
    assert rec["tasks"].tolist() == [0.0, 0.0] and (rec["requests"] == -1).all()
    assert rec["ee"].tolist() == [0.0, 0.0]  # energy is spent, no task: 0 bit/J


def test_a_requests_override_advances_the_generator_unless_told_not_to():
    """The same slots with the same given requests: identical records either way; the generator
    advances past each slot's draw by default (later episodes' draws unchanged) and stays put
    with ``draw_under_override = False`` (the rollout planner's batch)."""
    a, b = Simulator(Scenario(), batch_size=2, seed=3), Simulator(Scenario(), batch_size=2, seed=3)
    b.draw_under_override = False
    start = b.rng.bit_generator.state
    req = np.random.default_rng(0).integers(-1, a.C, size=(3, 2, a.K))
    for t in range(3):
        acts = random_actions(a, np.random.default_rng(t))
        ra, rb = a.step(acts, requests=req[t]), b.step(acts, requests=req[t])
        for k in ra:
            np.testing.assert_array_equal(ra[k], rb[k], err_msg=k)
    assert b.rng.bit_generator.state == start
    assert a.rng.bit_generator.state != start


def test_ap_popularity_installs_a_valid_placement_covering_most_of_last_slots_requests() -> None:
    """Oracle: per environment, the requests per type counted with a loop, each placement's
    coverage recomputed; the rule's pick (every leader's) is valid and reaches the best valid
    coverage. Requests of -1 (none) must not count as a type."""
    sim = Simulator(Scenario(M=2, N=4, K=60, W=900.0, T=6), batch_size=5, seed=0)
    obs = sim.reset(seed=4)
    rng = np.random.default_rng(2)
    req = rng.integers(-1, sim.C, size=(5, sim.K))
    req[0] = -1  # nothing requested: every valid placement ties
    req[1, : sim.K // 2] = -1
    sim.slot_record = {"requests": req}
    pick = ap_popularity(sim, obs, np.random.default_rng(0))
    for b in range(5):
        counts = np.zeros(sim.C)
        for r in req[b]:
            if r >= 0:
                counts[r] += 1
        cover = np.array([counts[list(np.nonzero(p)[0])].sum() for p in sim.placements])
        for m in range(sim.M):
            valid = obs["mask_ap"][b, m]
            assert valid[pick[b, m]], (b, m)
            assert cover[pick[b, m]] == cover[valid].max(), (b, m)


def test_no_devices_runs():
    sim = Simulator(Scenario(K=0), batch_size=2, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        rec = sim.step(random_actions(sim, rng))
        assert rec["served_by"].shape == (2, 0) and (rec["tasks"] == 0).all()
        assert np.isfinite(rec["ee"]).all() and (rec["ee"] == 0).all()


# --------------------------------------------------------------------------- stuck agents
def test_stuck_follower_stays():
    # f0 in the corner (0,0) with both in-lattice neighbours taken: stuck.
    sim = make(
        leaders=[(1, 1)],
        offsets=[(0, 0), (1, 0), (0, 1)],
        leader_of=[0, 0, 0],
        omega_L=[{0, 1}],
        omega_F=[{0, 1}] * 3,
        devices=[(10.0, 10.0)],
    )
    assert sim.masks["mask_ft"][0, 0].all()  # "no legal move: stays whatever it picks"
    sim.step(act(sim, lt=[PX], ft=[PX, MX, MY]), requests=np.array([[-1]]))
    off = sim.follower_off[0].tolist()
    assert len(set(map(tuple, off))) == 3, f"two followers share a cell: {off}"


def test_stuck_leaders_stay():
    sim = make(
        W=600.0,
        leaders=[(0, 1), (0, 0), (1, 0), (1, 1)],  # 2 x 2 lattice, all grids taken
        offsets=[(0, 0), (0, 0), (0, 0), (0, 0)],
        leader_of=[0, 1, 2, 3],
        omega_L=[{0, 1}] * 4,
        omega_F=[{0, 1}] * 4,
        devices=[(10.0, 10.0)],
    )
    assert sim.masks["mask_lt"][0].all()
    sim.step(act(sim, lt=[PX] * 4, ft=[PX] * 4), requests=np.array([[-1]]))
    cells = sim.leader_cell[0].tolist()
    assert len(set(map(tuple, cells))) == 4, f"two leaders share a grid: {cells}"


# --------------------------------------------------------------------------- batteries
def test_leader_never_spends_more_than_its_battery_at_low_speed():
    sc = Scenario(v=5.0)
    sim = Simulator(sc, batch_size=1, seed=0)
    sim.leader_cell = np.array([[[3, 6], [0, 0], [7, 0]]])
    sim.refresh()
    p5 = power(5.0)
    d = math.dist(((3 + 0.5) * 300, (6 + 0.5) * 300), (1250.0, 0.0))
    # One slot's budget: a full move (P(v) l/v = 60 s of flight at 5 m/s) or a slot of hovering
    e_slot = max(p5 * 300.0 / 5.0, power(0.0) * TAU) + XI * F_L**2 * F_L * TAU
    sim.energy = np.array([[e_slot + p5 * (d + 300) / 5.0 + 1.0, E_MAX, E_MAX]])
    sim.refresh()
    assert sim.masks["mask_er"][0, 0, 0]  # still allowed to stay one more slot
    sim.energy = sim.energy - 2.0
    sim.refresh()
    assert not sim.masks["mask_er"][0, 0, 0]  # 1 J short of the budget: forced home
    sim.energy = sim.energy + 2.0
    sim.refresh()
    a = {
        "er": np.zeros((1, 3), np.int64),
        "ap": np.zeros((1, 3), np.int64),
        "lt": np.array([[PY, PX, PX]]),
        "dc": sim.leader_of.copy(),
        "ft": sim.masks["mask_ft"].argmax(-1),
        "td": np.zeros((1, 9), np.int64),
    }
    sim.step(a, requests=np.full((1, sc.K), -1))
    left = float(sim.energy[0, 0])
    a["er"] = np.array([[1, 0, 0]])
    a["ft"] = sim.masks["mask_ft"].argmax(-1)
    rec = sim.step(a, requests=np.full((1, sc.K), -1))
    assert rec["e_ret_L"][0, 0] <= left, f"needs {rec['e_ret_L'][0, 0]:.0f} J, has {left:.0f} J"


# --------------------------------------------------------------------------- batch, seeds


def test_same_seed_same_batch_and_independent_envs():
    sc = Scenario()
    a, b = Simulator(sc, batch_size=4, seed=11), Simulator(sc, batch_size=4, seed=11)
    ra, rb = np.random.default_rng(5), np.random.default_rng(5)
    for _ in range(20):
        rec_a = a.step(random_actions(a, ra))
        rec_b = b.step(random_actions(b, rb))
        for key in rec_a:
            np.testing.assert_array_equal(rec_a[key], rec_b[key], err_msg=key)
    # The four environments differ (their own devices and UAVs) ...
    assert len({a.device_pos[i].tobytes() for i in range(4)}) == 4
    # ... and each env's slot stands on its own: it equals the loop reference computed from
    # that env alone.
    acts = random_actions(a, ra)
    rec = a.step(acts)
    for env in range(4):
        ref = reference_from_record(sc, rec, acts["td"], env)
        np.testing.assert_allclose(rec["task_F"][env], ref["task_F"], rtol=1e-9)
        np.testing.assert_allclose(rec["ee"][env], ref["ee"], rtol=1e-9)
    # A different seed gives a different episode.
    c = Simulator(sc, batch_size=4, seed=12)
    assert not np.array_equal(c.device_pos, a.device_pos)


def test_env_b_does_not_depend_on_other_envs_actions():
    """Changing env 0's actions leaves env 1's slot untouched (given the same requests)."""
    sc = Scenario()
    recs = []
    for variant in range(2):
        sim = Simulator(sc, batch_size=2, seed=4)
        rng = np.random.default_rng(9)
        acts = random_actions(sim, rng)
        if variant:
            acts["lt"][0] = (acts["lt"][0] + 1) % 4
            acts["er"][0] = 1
        recs.append(sim.step(acts))
    for key, val in recs[0].items():
        np.testing.assert_array_equal(val[1], recs[1][key][1], err_msg=key)


def test_determinism_200_slots():
    sc = Scenario()

    def run() -> list[dict]:
        sim = Simulator(sc, batch_size=2, seed=2024)
        rng = np.random.default_rng(77)
        out = []
        for _ in range(200):
            if sim.done:
                sim.reset()
            out.append({k: v.copy() for k, v in sim.step(random_actions(sim, rng)).items()})
        return out

    first, second = run(), run()
    for t, (x, y) in enumerate(zip(first, second)):
        for key in x:
            np.testing.assert_array_equal(x[key], y[key], err_msg=f"slot {t} {key}")
    # Something happened: tasks were computed and some leader returned.
    assert sum(r["tasks"].sum() for r in first) > 0
    assert any(r["eps"].any() for r in first)


def test_reset_with_seed_reproduces_episode():
    sim = Simulator(Scenario(), batch_size=3, seed=1)
    obs1 = {k: v.copy() for k, v in sim.reset(seed=99).items()}
    pos1 = sim.device_pos.copy()
    sim.step(random_actions(sim, np.random.default_rng(0)))
    obs2 = sim.reset(seed=99)
    np.testing.assert_array_equal(sim.device_pos, pos1)
    for key in obs1:
        np.testing.assert_array_equal(obs1[key], obs2[key], err_msg=key)
    assert sim.t == 0 and not sim.done


def test_episode_length_and_popularity_shift():
    sim = Simulator(Scenario(T=12, shift_every=5), batch_size=2, seed=0)
    rng = np.random.default_rng(0)
    pops = [sim.popularity.copy()]
    for _ in range(12):
        assert not sim.done
        sim.step(random_actions(sim, rng))
        pops.append(sim.popularity.copy())
    assert sim.done and sim.t == 12
    changed = [t for t in range(1, 13) if not np.array_equal(pops[t], pops[t - 1])]
    assert changed == [5, 10]


# --------------------------------------------------------------------------- reference
@pytest.mark.parametrize(
    "kwargs",
    [
        dict(),
        dict(follower_motion="literal", count_delegation_tx=True),
        dict(p_request=0.95, K=4000, layout="hotspot"),
        dict(M=2, N=5, K=300, W=900.0, C=4, S_L=2, S_F=1, return_round_trip=True),
        dict(q=50.0, l_over_q=4, N=12, kappa=40e6),
        dict(no_swarm=True, no_swarm_mode="every_uav"),
        dict(no_swarm=True, no_swarm_mode="every_uav", M=2, N=3, K=2000, W=1000.0, p_request=0.9),
        dict(no_swarm=True, K=2000, p_request=0.9),
        dict(no_swarm=True, no_swarm_mode="swarm_geometry", K=2000, p_request=0.9),
        dict(tile="centred", K=2000, W=2550.0),
        dict(no_swarm=True, no_swarm_mode="every_uav", tile="centred", W=2550.0, K=2000),
    ],
    ids=[
        "paper",
        "literal+tx",
        "dense-hotspot",
        "small",
        "q50",
        "no_swarm",
        "no_swarm-dense",
        "followers_only",
        "swarm_geometry",
        "centred",
        "every_uav-centred",
    ],  # fmt: skip
)
def test_simulator_equals_loop_reference(kwargs):
    sc = Scenario(**kwargs)
    sim = Simulator(sc, batch_size=3, seed=7)
    rng = np.random.default_rng(1)
    keys = [
        "served_by", "task_L", "task_F", "overflow_L", "overflow_F", "e_comp_L", "e_pro_L",
        "e_ret_L", "e_comp_F", "e_pro_F", "e_tx_F", "t_dele", "tasks", "energy", "ee",
        "drop_unserved", "drop_lost", "drop_no_app", "drop_leader_no_app",
    ]  # fmt: skip
    served = 0
    for _ in range(25):
        acts = random_actions(sim, rng, p_return=0.1)
        rec = sim.step(acts)
        for env in range(3):
            ref = reference_from_record(sc, rec, acts["td"], env)
            for key in keys:
                np.testing.assert_allclose(
                    np.asarray(rec[key][env], dtype=float),
                    np.asarray(ref[key], dtype=float),
                    rtol=1e-9,
                    atol=1e-12,
                    err_msg=key,
                )
            np.testing.assert_array_equal(rec["phi"][env].any(axis=0), ref["phi"])
            served += sum(ref["received"])
    assert served > 0


def test_reference_matches_hand_sinr():
    """The loop reference's own SINR for the first hand slot, by hand."""
    devices = [(620.0, 430.0), (680.0, 490.0), (760.0, 540.0), (100.0, 100.0)]
    sim = make(
        leaders=[(1, 1)],
        offsets=[(0, 0), (2, 2)],
        leader_of=[0, 0],
        omega_L=[{1, 2}],
        omega_F=[{0, 3}, {2, 3}],
        devices=devices,
    )
    acts = act(sim, lt=[PX], ft=[PY, MX], td=[1, 0])
    rec = sim.step(acts, requests=np.array([[0, 1, 2, 0]]))
    ref = reference_from_record(sim.sc, rec, acts["td"])
    g = [gain_ground(math.dist(d, (650.0, 450.0))) for d in devices[:2]]
    assert ref["sinr"][0] == pytest.approx(P_I * g[0] / (P_I * g[1] + NOISE), rel=1e-12)
    assert ref["sinr"][1] == pytest.approx(P_I * g[1] / (P_I * g[0] + NOISE), rel=1e-12)
    assert ref["received"] == [True, True, True, False]


# --------------------------------------------------------------------------- no_swarm
def test_no_swarm_basics():
    sc = Scenario(
        no_swarm=True, no_swarm_mode="every_uav", W=1000.0, M=2, N=3, K=4, C=4, S_L=2, S_F=2
    )
    sim = Simulator(sc, batch_size=1, seed=0)
    # Hand state: leaders at small cells (2,2), (7,7); followers at (4,4), (5,5), (0,9).
    sim.leader_cell = np.array([[[2, 2], [7, 7]]])
    sim.follower_off = np.array([[[4, 4], [5, 5], [0, 9]]])
    sim.placement_L = np.array([[0, 5]])  # {0,1}, {2,3}
    sim.omega_L = sim.placements[sim.placement_L]
    sim.omega_F = np.array([[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]], dtype=bool)
    sim.set_devices(np.array([[[350.0, 240.0], [550.0, 650.0], [650.0, 550.0], [20.0, 930.0]]]))
    sim.refresh()
    assert not sim.masks["mask_td"][..., 1].any()  # nobody may delegate
    assert (sim.masks["mask_dc"].sum(-1) == 1).all()  # nobody may change leader
    # Leader 0 +x -> (3,2); leader 1 returns; f0 +y -> (4,5); f1 +x -> (6,5); f2 -x: off-region.
    acts = {
        "er": np.array([[0, 1]]),
        "ap": np.array([[0, 3]]),
        "lt": np.array([[PX, PX]]),
        "dc": np.array([[0, 1, 1]]),
        "ft": np.array([[PY, PX, MX]]),
        "td": np.array([[1, 0, 0]]),  # refused
    }
    rec = sim.step(acts, requests=np.array([[0, 1, 2, 2]]))
    assert not rec["delta"].any() and not rec["phi"].any()
    # leader_of is round-robin [0, 1, 0]. One refusal per follower with a masked action: f0's
    # td = 1, and f2 (its dc = 1 switch and its -x off the region count once).
    assert rec["refused"][0] == 2
    np.testing.assert_allclose(rec["leader_pos"][0], [centre((3, 2)), centre((7, 7))])
    np.testing.assert_allclose(
        rec["follower_pos"][0], [centre((4, 5)), centre((6, 5)), centre((0, 9))]
    )
    assert rec["dist_L"][0, 0] == 100.0  # a no_swarm leader moves one small cell
    assert rec["dist_L"][0, 1] == pytest.approx(math.dist(centre((7, 7)), (500.0, 0.0)))
    # d0 (350,240) is under leader 0 at H_L; d1 (550,650) under nobody after f1 moved; d2
    # (650,550) under f1; d3 (20,930) under f2.
    assert rec["served_by"][0].tolist() == [0, -1, 2 + 1, 2 + 2]
    # Leader 0 computes d0's type 0 at H_L = 150 m, alone in its cell.
    rate = rate_of(P_I * gain_ground(math.dist((350.0, 240.0), centre((3, 2))), 150.0) / NOISE)
    t_hov = hover(100.0)
    assert rec["task_L"][0, 0] == pytest.approx(min(10e6, F_L * (t_hov - 10e6 / rate)))
    assert rec["task_L"][0, 1] == 0.0 and rec["e_ret_L"][0, 1] > 0
    # f1 lacks type 2 (dropped, no delegation); f2 holds it.
    assert rec["task_F"][0].tolist() == [0.0, 0.0, 10e6]
    assert rec["drop_no_app"][0] == 1 and rec["drop_unserved"][0] == 1
    # The returning leader's cell serves nobody, and leaders keep distinct cells.
    cells = np.concatenate([sim.leader_cell[0], sim.follower_off[0]])
    assert len({tuple(c) for c in cells}) == 5


def test_no_swarm_returning_leader_serves_nobody():
    sc = Scenario(
        no_swarm=True, no_swarm_mode="every_uav", W=1000.0, M=1, N=1, K=1, C=4, S_L=2, S_F=2
    )
    sim = Simulator(sc, batch_size=1, seed=0)
    sim.leader_cell = np.array([[[2, 2]]])
    sim.follower_off = np.array([[[6, 6]]])
    sim.set_devices(np.array([[[250.0, 250.0]]]))
    sim.omega_L = np.ones((1, 1, 4), dtype=bool)
    sim.refresh()
    acts = {k: np.zeros((1, 1), np.int64) for k in ("er", "ap", "lt", "dc", "ft", "td")}
    acts["er"][:] = 1
    rec = sim.step(acts, requests=np.array([[0]]))
    assert rec["served_by"][0, 0] == -1 and rec["drop_unserved"][0] == 1


# ---------------------------------------------------- readings: no_swarm_mode (D15), tile (D16)
def _flat_sim(mode: str) -> Simulator:
    """1 leader at small cell (2,2), 1 follower at (3,2) holding {0}; d0 in (2,2), d1 in (8,8)."""
    sc = Scenario(no_swarm=True, no_swarm_mode=mode, W=1000.0, M=1, N=1, K=2, C=4, S_L=2, S_F=2)
    sim = Simulator(sc, batch_size=1, seed=0)
    sim.leader_cell = np.array([[[2, 2]]])
    sim.follower_off = np.array([[[3, 2]]])
    sim.set_devices(np.array([[[250.0, 250.0], [850.0, 850.0]]]))
    sim.omega_L = np.ones((1, 1, 4), dtype=bool)
    sim.omega_F = np.array([[[True, False, False, False]]])
    sim.refresh()
    return sim


def test_followers_only_leaders_are_absent():
    """D15 followers_only: the leader serves nobody, never moves or returns, spends 0 J; its
    cell is free, so the follower moves into it and serves d0 there."""
    sim = _flat_sim("followers_only")
    assert not sim.masks["mask_er"][..., 1].any()  # no return
    assert sim.masks["mask_ft"][0, 0, MX]  # the leader's cell (2,2) is free
    acts = {k: np.zeros((1, 1), np.int64) for k in ("er", "ap", "lt", "dc", "ft", "td")}
    acts["er"][:] = 1  # refused
    acts["lt"][:] = PX
    acts["ft"][:] = MX  # (3,2) -> (2,2)
    rec = sim.step(acts, requests=np.array([[0, 0]]))
    assert rec["served_by"][0].tolist() == [1, -1]  # the follower (row M + 0) serves d0
    assert not rec["eps"].any() and rec["refused"][0] == 1
    for key in ("dist_L", "t_hov_L", "e_comp_L", "e_pro_L", "e_ret_L", "task_L"):
        assert rec[key][0, 0] == 0.0, key
    assert sim.leader_cell[0].tolist() == [[2, 2]] and rec["E_remain"][0, 0] == E_MAX
    rate = rate_of(P_I * gain_ground(0.0) / NOISE)  # d0 sits at the cell's centre
    task = min(10e6, F_F * (hover(100.0) - 10e6 / rate))
    assert rec["task_F"][0, 0] == pytest.approx(task, rel=1e-12)
    assert rec["energy"][0] == pytest.approx(e_pro(100.0) + e_comp(task), rel=1e-12)
    assert rec["ee"][0] == pytest.approx(task / (e_pro(100.0) + e_comp(task)), rel=1e-12)
    assert rec["drop_unserved"][0] == 1


def test_every_uav_leader_serves_and_blocks():
    """D15 every_uav (the former no_swarm): the same slot, but the leader serves d0 from (2,2)
    at H_L and its cell is occupied (the follower's -x is masked)."""
    sim = _flat_sim("every_uav")
    assert not sim.masks["mask_ft"][0, 0, MX]
    acts = {k: np.zeros((1, 1), np.int64) for k in ("er", "ap", "lt", "dc", "ft", "td")}
    acts["lt"][:] = MY  # (2,2) -> (2,1): d0 (250, 250) is left behind
    acts["ft"][:] = MX  # refused: still occupied at the start of the slot
    rec = sim.step(acts, requests=np.array([[0, 0]]))
    assert rec["served_by"][0].tolist() == [-1, -1] and rec["refused"][0] == 1
    assert rec["e_pro_L"][0, 0] == pytest.approx(e_pro(100.0), rel=1e-12)
    sim = _flat_sim("every_uav")
    acts["lt"][:] = PY  # (2,2) -> (2,3); the follower stays at (3,2)
    acts["ft"][:] = PY  # (3,2) -> (3,3)
    sim.set_devices(np.array([[[250.0, 350.0], [850.0, 850.0]]]))  # d0 in (2,3)
    sim.refresh()
    rec = sim.step(acts, requests=np.array([[0, 0]]))
    assert rec["served_by"][0].tolist() == [0, -1]  # the leader (row 0) serves d0
    rate = rate_of(P_I * gain_ground(0.0, 150.0) / NOISE)
    task = min(10e6, F_L * (hover(100.0) - 10e6 / rate))
    assert rec["task_L"][0, 0] == pytest.approx(task, rel=1e-12)
    assert rec["energy"][0] == pytest.approx(2 * e_pro(100.0) + e_comp(task), rel=1e-12)


def test_swarm_geometry_flies_swarms_without_delegation():
    """D15 swarm_geometry: the hand slot of the swarm system (a 3 x 3 grid), but DC may only
    stay and TD = 1 is refused: the lacked type is dropped, not delegated."""
    kw = dict(
        leaders=[(1, 1)],
        offsets=[(0, 0), (2, 2)],
        leader_of=[0, 0],
        omega_L=[{1, 2}],
        omega_F=[{0, 3}, {2, 3}],
        devices=[(320.0, 320.0), (100.0, 100.0), (120.0, 880.0), (880.0, 120.0)],
    )
    sim = make(**kw, no_swarm=True, no_swarm_mode="swarm_geometry")
    assert not sim.sc.flat and sim.sc.n_serving == 2
    assert not sim.masks["mask_td"][..., 1].any() and (sim.masks["mask_dc"].sum(-1) == 1).all()
    acts = act(sim, lt=[PX], ft=[PY, MX], td=[1, 1])
    rec = sim.step(acts, requests=np.array([[1, 0, 0, 0]]))
    # Leader (1,1) -> (2,1); f0 offset (0,0) -> (0,1): cell (6,4); d0 (320, 320) is in (3,3),
    # no follower's cell; nobody else requests inside a follower's cell either.
    assert rec["refused"][0] == 2 and not rec["phi"].any() and rec["task_L"][0, 0] == 0.0
    assert (rec["t_dele"] == 0).all() and (rec["e_tx_F"] == 0).all()
    assert not rec["executed_td"].any()
    same = make(**kw)
    rec2 = same.step(acts, requests=np.array([[1, 0, 0, 0]]))
    np.testing.assert_array_equal(rec["follower_pos"], rec2["follower_pos"])  # same geometry
    np.testing.assert_array_equal(rec["leader_pos"], rec2["leader_pos"])


def test_swarm_geometry_drops_what_swarms_delegate():
    """A follower lacking its device's type: the swarm delegates it (TD = 1), swarm_geometry
    drops it as ``drop_no_app``."""
    kw = dict(
        leaders=[(1, 1)],
        offsets=[(1, 1), (2, 2)],
        leader_of=[0, 0],
        omega_L=[{1, 2}],
        omega_F=[{0, 3}, {2, 3}],
        devices=[(450.0, 550.0), (100.0, 100.0), (120.0, 880.0), (880.0, 120.0)],
    )
    acts_kw = dict(lt=[PX], ft=[PY, MX], td=[1, 0])  # leader -> (2,1): f0 (1,1)->(1,2) = (7,5)
    for geo in (False, True):
        extra = dict(no_swarm=True, no_swarm_mode="swarm_geometry") if geo else {}
        sim = make(**kw, **extra)
        dev = [(750.0, 550.0), (100.0, 100.0), (120.0, 880.0), (880.0, 120.0)]
        sim.set_devices(np.array([dev]))
        sim.refresh()
        rec = sim.step(act(sim, **acts_kw), requests=np.array([[1, -1, -1, -1]]))
        assert rec["served_by"][0, 0] == 0  # f0 at cell (7,5) holds d0 (750, 550)
        if geo:
            assert rec["drop_no_app"][0] == 1 and rec["task_L"][0, 0] == 0.0
        else:
            assert rec["drop_no_app"][0] == 0 and rec["phi"][0, 0, 0, 1]


def test_tile_centred_shifts_the_lattice():
    """D16: W = 1000, l = 300: G = 3 grids cover 900 m; centred, the lattice starts at 50 m."""
    for tile, o in (("origin", 0.0), ("centred", 50.0)):
        sim = make(
            leaders=[(0, 0)],
            offsets=[(0, 0), (1, 1)],
            leader_of=[0, 0],
            omega_L=[{1, 2}],
            omega_F=[{0, 3}, {0, 3}],
            devices=[(20.0, 20.0), (60.0, 60.0), (960.0, 960.0), (155.0, 155.0)],
            W=1000.0,
            tile=tile,
        )
        assert sim.sc.lattice_origin == o
        np.testing.assert_allclose(sim.leader_xy()[0], [[o + 150.0, o + 150.0]])
        np.testing.assert_allclose(sim.follower_xy()[0], [[o + 50.0] * 2, [o + 150.0] * 2])
        # Device cells: origin: (0,0), (0,0), (9,9), (1,1); centred: outside, (0,0), (9,9), (1,1).
        want = [0, 0, 99, 11] if tile == "origin" else [-1, 0, 99, 11]
        assert sim.device_cell[0].tolist() == want
        acts = act(sim, lt=[PX], ft=[PY, PY])
        rec = sim.step(acts, requests=np.array([[0, 0, 0, 0]]))
        # The leader flew from grid (0,0) to (1,0); the depot distance of its grid changed too.
        np.testing.assert_allclose(rec["leader_pos"][0], [[o + 450.0, o + 150.0]])
        d_home = sim.tab.dret[0]
        assert d_home == pytest.approx(math.dist((o + 150.0, o + 150.0), (500.0, 0.0)))


# ------------------------------------------------- stay actions (D17, beyond the paper)
def test_stay_actions_hand_slot():
    """leader_stay + follower_stay: LT / FT = 4 stays (hovers the whole slot, executed); a
    follower boxed in by the lattice's edge and its swarm gets only "stay" (not D4's all-true)."""
    kw = dict(
        leaders=[(1, 1)],
        offsets=[(0, 0), (1, 0), (0, 1)],
        leader_of=[0, 0, 0],
        omega_L=[{1, 2}],
        omega_F=[{0, 3}, {2, 3}, {0, 1}],
        devices=[(350.0, 350.0), (100.0, 100.0), (120.0, 880.0), (880.0, 120.0)],
    )
    sim = make(**kw, leader_stay=True, follower_stay=True)
    assert sim.sc.action_counts["lt"] == 5 and sim.sc.action_counts["ft"] == 5
    assert sim.masks["mask_lt"].shape == (1, 1, 5) and sim.masks["mask_ft"].shape == (1, 3, 5)
    assert sim.masks["mask_ft"][0, 0].tolist() == [False, False, False, False, True]  # boxed in
    assert sim.masks["mask_ft"][0, :, 4].all() and sim.masks["mask_lt"][0, 0, 4]
    acts = act(sim, lt=[4], ft=[4, 4, PY])  # f2 (0,1) -> (0,2)
    rec = sim.step(acts, requests=np.array([[0, -1, -1, -1]]))
    assert rec["dist_L"][0, 0] == 0.0 and rec["t_hov_L"][0, 0] == TAU
    assert rec["e_pro_L"][0, 0] == pytest.approx(P_HOV * TAU, rel=1e-12)
    assert rec["dist_F"][0].tolist() == [0.0, 0.0, 100.0]
    assert rec["e_pro_F"][0, 0] == pytest.approx(P_HOV * TAU, rel=1e-12)
    assert rec["executed_lt"][0, 0] and rec["executed_ft"][0].all()
    assert rec["refused"][0] == 0 and rec["conflicts"][0] == 0
    assert sim.follower_off[0].tolist() == [[0, 0], [1, 0], [0, 2]]
    # d0 (350, 350) lies in f0's cell (3,3): served from there with the whole slot's hover time
    rate = rate_of(P_I * gain_ground(0.0) / NOISE)
    assert rec["task_F"][0, 0] == pytest.approx(min(10e6, F_F * (TAU - 10e6 / rate)), rel=1e-12)
    # Only leaders stay: FT keeps 4 moves (4 is outside its space), a boxed-in follower D4's mask.
    lead = make(**kw, leader_stay=True)
    assert lead.masks["mask_ft"].shape == (1, 3, 4) and lead.masks["mask_ft"][0, 0].all()
    with pytest.raises(ValueError, match=r"action 'ft'=4 is outside its space \[0, 3\]"):
        lead.step(act(lead, lt=[4], ft=[4, 0, 0]))
    plain = make(**kw)
    with pytest.raises(ValueError, match=r"action 'lt'=4 is outside its space \[0, 3\]"):
        plain.step(act(plain, lt=[4]))


def test_stay_through_the_coordinator_and_plan():
    """The decisions' sizes come from Scenario.action_counts; greedy and learned (tabular) LT /
    FT act within the 5-wide masks; a staying leader's plan is its own grid (code 4)."""
    from rldc.algos.coordinator import Coordinator
    from rldc.model.decisions import decisions_of
    from rldc.run.experiment import make_learner_factory, run_episode
    from rldc.sim.plan import leader_next_cell, planned_cells, with_plan

    sc = Scenario(M=2, N=4, K=60, W=900.0, T=8, leader_stay=True, follower_stay=True)
    sim = Simulator(sc, batch_size=2, seed=3)
    d = decisions_of(sim)
    assert (d["lt"].n_actions, d["ft"].n_actions, d["er"].n_actions) == (5, 5, 2)
    obs = sim.reset(seed=3)
    lt = np.full((2, 2), 4)
    nxt = leader_next_cell(obs, np.zeros((2, 2), np.int64), lt, sc.G)
    np.testing.assert_array_equal(nxt, obs["leader_cell"])
    plan, cell = planned_cells(with_plan(obs, nxt), sim.L)
    assert (plan == 4).all() and (cell == obs["follower_cell"]).all()
    greedy = {"er": "threshold", "ap": "popularity", "lt": "greedy", "dc": "stay", "ft": "greedy",
              "td": "greedy"}  # fmt: skip
    coord = Coordinator(sim, greedy, None, rng=np.random.default_rng(0))
    recs: list = []
    run_episode(sim, coord, seed=5, epsilon=0.0, learn=False, on_record=recs.append)
    assert all(r["refused"].sum() == 0 for r in recs)
    cfg = {"learner": {"kind": "tabular", "beta": 0.1, "sigma": 0.9, "q_over": "independent",
                       "state": "printed"}}  # fmt: skip
    fac = make_learner_factory(cfg, np.random.default_rng(1), "cpu")
    learned = Coordinator(
        sim, {k: "learn" for k in greedy}, fac, rng=np.random.default_rng(2), state_fn=fac.state_fn
    )
    run_episode(sim, learned, seed=6, epsilon=0.5, learn=True)
    assert learned.learners["ft"].q.n_actions == 5 and learned.learners["lt"].q.n_actions == 5


def test_move_constants():
    assert MOVES.tolist() == [[1, 0], [-1, 0], [0, 1], [0, -1]]


@pytest.mark.parametrize(
    "over", [{}, {"no_swarm": True}, {"no_swarm": True, "no_swarm_mode": "every_uav"}]
)
def test_record_holds_exactly_the_documented_fields_with_their_shapes(over) -> None:
    from rldc.model.record import FIELDS, shape_of

    sc = Scenario(**over)
    sim = Simulator(sc, batch_size=2, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        obs = sim.observe()
        rec = sim.step({k: (rng.random(obs[f"mask_{k}"].shape) * obs[f"mask_{k}"]).argmax(-1)
                        for k in ("er", "ap", "lt", "dc", "ft", "td")})  # fmt: skip
        assert set(rec) == set(FIELDS)
        for name, v in rec.items():
            assert np.shape(v) == (2, *shape_of(name, sc.M, sc.N, sc.K, sc.C)), name
