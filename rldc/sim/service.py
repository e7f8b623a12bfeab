"""Service phase: who serves whom, eqs. (1)-(6) and the slot's energies and E^effi.

``serve``: each requesting device is served by the UAV whose small cell holds it; eq. (1) SINR
with every requesting device of the cell interfering, eq. (3) T^off, requests slower than the
hover time lost, eq. (5) Task^F (in ``flat`` no-swarm mode: every serving UAV).
``delegate``: TD = 1 sends the requested types a follower lacks to its (hovering) leader: eq. (2)
rate (tabulated), eq. (4) T^dele, eq. (6) Task^L. ``energies``: E^comp, E^pro, E^ret, the system
energy and eq. E^effi. Every equation is a ``rldc.model.physics`` function.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rldc.model import physics
from rldc.sim.motion import Flights, Moves

if TYPE_CHECKING:
    from rldc.sim.simulator import Simulator
    from rldc.sim.state import StepState

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]


@dataclass(slots=True)
class Service:
    """Serving and local processing of one slot (leading batch axis; S servers)."""

    served_by: IntArray  # (B, K) server of each device (-1: outside every UAV's cell)
    active: BoolArray  # (B, K) requesting and served
    n_active: IntArray  # (B,)
    all_received: bool  # no request lost to the hover time anywhere
    cnt: IntArray  # (B, S, C) received requests per server and type
    held: IntArray  # (B, S, C) of those, the types the server holds
    local_bits: FloatArray  # (B, S) received bits of held types
    task_srv: FloatArray  # (B, S) eq. (5): bits computed per server


def serve(
    sim: Simulator, st: StepState, mv: Moves, fl: Flights, requests: IntArray, requesting: BoolArray
) -> Service:
    """Association, eq. (1) SINR, eq. (3) T^off, the hover-time cut and eq. (5) per server."""
    sc, B, M, C, k, tab = sim.sc, sim.B, sim.M, sim.C, st.k, sim.tab
    n_srv = st.n_srv
    cellmap = st.cellmap0.copy()  # flat (B, Gc^2 + 1), -1; last column: outside devices
    if sc.flat:
        f_cell, l_cell = mv.new_fpos, mv.new_key[:, :M]
        if B > 1:
            f_cell, l_cell = f_cell + st.boff_map, l_cell + st.boff_map
        cellmap[f_cell] = M + st.iN
        if not st.absent_L:  # every_uav: hovering leaders serve their cells too
            cellmap[l_cell] = np.where(mv.eps, -1, st.iM)
    else:
        f_cell = tab.fflat[mv.new_fpos]
        cellmap[f_cell if B == 1 else f_cell + st.boff_map] = st.iN
    served_by = cellmap[st.dev_map].reshape(B, sim.K)
    active = requesting & (served_by >= 0)
    act = active.ravel().nonzero()[0]  # flat (env, device) indices of the served requests
    srv = served_by.ravel()[act]
    if B > 1:
        srv += st.boff_K[act]  # flat (env, server) index
    if sc.flat:
        rx = np.where(served_by < M, st.rx_L, st.rx_F).ravel()[act]
        t_hov_srv = np.concatenate([fl.t_hov_L, fl.t_hov_F], axis=1)
        omega_srv = np.concatenate([sim.omega_L, sim.omega_F], axis=1)
    else:
        rx = st.rx_F.ravel()[act]
        t_hov_srv = fl.t_hov_F
        omega_srv = sim.omega_F
    # Eq. (1): all requesting devices of G_n interfere, each with its own gain.
    total = np.bincount(srv, weights=rx, minlength=B * n_srv)
    gamma = physics.sinr(rx, total[srv] - rx, k.noise_w)
    t_off = physics.offload_time(k.kappa, physics.shannon_rate(k.bandwidth, gamma))  # eq. (3)
    received = t_off <= t_hov_srv.ravel()[srv]  # a request slower than the hover time is lost
    req = requests.ravel()[act]
    all_received = bool(received.all())
    if not all_received:
        srv, t_off, req = srv[received], t_off[received], req[received]
    # min T_off over the received requests of each server; inf (not the spec's 0) for a server
    # that received nothing: its capacity is then 0 instead of f T_hov, and its task is
    # min(0 bits, capacity) = 0 either way.
    min_t_off = st.inf_srv.copy()
    np.minimum.at(min_t_off, srv, t_off)
    min_t_off = min_t_off.reshape(B, n_srv)
    cnt = np.bincount(srv * k.C + req, minlength=B * n_srv * C).reshape(B, n_srv, C)
    held = cnt * omega_srv
    local_bits = held.sum(axis=2) * k.kappa
    cap_srv = tab.cap_srv if sc.flat else k.f_F
    task_srv = physics.processed_bits(local_bits, cap_srv, t_hov_srv, min_t_off)  # eq. (5)
    if B == 1:  # one environment: a plain count
        n_active = np.array([act.size])
    else:
        n_active = active.sum(axis=1)
    return Service(served_by, active, n_active, all_received, cnt, held, local_bits, task_srv)


@dataclass(slots=True)
class Delegation:
    """What followers delegated and what leaders computed (leading batch axis)."""

    task_L: FloatArray  # (B, M) eq. (6); 0 for a returning leader
    task_F: FloatArray  # (B, N) eq. (5)
    overflow_L: FloatArray  # (B, M) bits beyond the computing capacity
    overflow_F: FloatArray  # (B, N)
    phi_nc: BoolArray  # (B, N, C) follower n delegates type c
    phi_any: bool
    delta: BoolArray  # (B, M, N) membership after the slot
    t_dele: FloatArray  # (B, N, C) eq. (4)
    bits_to_L: FloatArray  # (B, N) delegated bits the leader can compute
    drop_no_app: IntArray  # (B,) requests of types nobody holds (and not delegated)
    drop_leader_no_app: IntArray  # (B,) delegated requests the leader cannot compute
    executed_td: BoolArray  # (B, N) TD had an effect (the leader hovers)


def delegate(sim: Simulator, st: StepState, mv: Moves, fl: Flights, sv: Service) -> Delegation:
    """TD: eq. (2) rate (tabulated per leader grid and follower offset), eq. (4) T^dele and
    eq. (6) Task^L; in ``flat`` mode the leaders' own service instead (no delegation)."""
    sc, B, M, N, C, k, tab = sim.sc, sim.B, sim.M, sim.N, sim.C, st.k, sim.tab
    eps, ret = mv.eps, mv.ret
    task_srv, local_bits, cnt, held = sv.task_srv, sv.local_bits, sv.cnt, sv.held
    if sc.flat:
        executed_td = mv.a_td == 0  # TD = 1 is refused without swarms
        phi_nc = np.zeros((B, N, C), dtype=bool)
        phi_any = False
        t_dele = np.zeros((B, N, C))
        drop_leader_no_app = np.zeros(B, dtype=np.int64)
        task_L = np.where(eps, 0.0, task_srv[:, :M])
        overflow_L = local_bits[:, :M] - task_srv[:, :M]
        task_F = task_srv[:, M:]
        overflow_F = local_bits[:, M:] - task_F
        drop_no_app = (cnt * ~np.concatenate([sim.omega_L, sim.omega_F], axis=1)).sum(axis=(1, 2))
        return Delegation(task_L, task_F, overflow_L, overflow_F, phi_nc, phi_any,
                          np.zeros((B, M, N), dtype=bool), t_dele, np.zeros((B, N)), drop_no_app,
                          drop_leader_no_app, executed_td)  # fmt: skip
    task_F = task_srv
    overflow_F = local_bits - task_F
    n_lack = cnt - held  # requests of types the follower lacks
    hovers = ~eps.ravel()[st.lo2] if ret else np.ones((B, N), dtype=bool)
    # TD matters only while the (new) leader hovers; without delegation (D15) TD = 0.
    executed_td = mv.a_td == 0 if st.no_dele else hovers
    tdok = mv.td & hovers if ret else mv.td  # TD = 1 and the leader hovers
    phi_nc = n_lack.astype(bool) & tdok[..., None]
    delta = sim.leader_of[:, None, :] == st.arM3  # (B, M, N)
    phi_any = bool(phi_nc.any())
    bits_to_L = np.zeros((B, N))
    if phi_any:
        n_dele = n_lack * phi_nc
        dele_bits = n_dele * k.kappa
        r_mn = tab.rmn[mv.new_fpos][..., None]  # eq. (2) rate, tabulated
        t_dele = physics.transfer_time(dele_bits, r_mn, where=phi_nc)  # eq. (4)
        omega_of = sim.omega_L.reshape(B * M, C).take(st.lo2, axis=0)
        n_to_L = n_dele * omega_of  # delegated requests the leader can compute
        bits_to_L = (n_to_L * k.kappa).sum(axis=2)  # = (dele_bits * omega_of).sum(2)
        drop_leader_no_app = (n_dele - n_to_L).sum(axis=(1, 2))
        drop_no_app = (n_lack - n_dele).sum(axis=(1, 2))
        vol_L = np.bincount(st.flat_lo, weights=bits_to_L.ravel(), minlength=B * M).reshape(B, M)
        min_td_n = t_dele.min(axis=2, where=phi_nc, initial=np.inf)
        # min T_dele per leader; inf (not the spec's 0) without delegations, as for T_off: the
        # leader's capacity is then 0, and so is its task (no volume).
        min_td = st.inf_M.copy()
        np.minimum.at(min_td, st.flat_lo, min_td_n.ravel())
        task_L = physics.processed_bits(vol_L, k.f_L, fl.t_hov_L, min_td.reshape(B, M))  # eq. (6)
        overflow_L = vol_L - task_L
        if ret:
            task_L = np.where(eps, 0.0, task_L)
            overflow_L = np.where(eps, 0.0, vol_L - task_L)
    else:  # nothing delegated: no T_dele and no leader task (what the above gives)
        t_dele = np.zeros((B, N, C))
        drop_leader_no_app = np.zeros(B, dtype=np.int64)
        drop_no_app = n_lack.sum(axis=(1, 2))
        task_L = np.zeros((B, M))
        overflow_L = np.zeros((B, M))
    return Delegation(task_L, task_F, overflow_L, overflow_F, phi_nc, phi_any, delta, t_dele,
                      bits_to_L, drop_no_app, drop_leader_no_app, executed_td)  # fmt: skip


@dataclass(slots=True)
class Energies:
    """The slot's energies (J) and efficiency (bit/J), leading batch axis."""

    e_comp_L: FloatArray  # (B, M)
    e_ret_L: FloatArray  # (B, M)
    e_comp_F: FloatArray  # (B, N)
    e_tx_F: FloatArray  # (B, N) p^F T^dele (in ``energy`` only with count_delegation_tx)
    tasks: FloatArray  # (B,) bits computed
    energy: FloatArray  # (B,) system energy
    ee: FloatArray  # (B,) E^effi


def energies(sim: Simulator, st: StepState, mv: Moves, fl: Flights, dl: Delegation) -> Energies:
    """E^comp (``physics.computing_energy``), E^ret (tabulated ``physics.return_energy``), the
    system energy and E^effi (``physics.energy_efficiency``); task_L is 0 for a returning leader."""
    sc, B, M, N, k, tab = sim.sc, sim.B, sim.M, sim.N, st.k, sim.tab
    e_comp_L = physics.computing_energy(sc.xi, sc.f_L, dl.task_L)
    e_ret_L = np.where(mv.eps, tab.eret[mv.old_key[:, :M]], 0.0) if mv.ret else np.zeros((B, M))
    e_comp_F = physics.computing_energy(sc.xi, sc.f_F, dl.task_F)
    e_tx_F = k.p_F * dl.t_dele.sum(axis=2) if dl.phi_any else np.zeros((B, N))
    tasks = dl.task_L.sum(axis=1) + dl.task_F.sum(axis=1)
    e_L = e_comp_L + fl.e_pro_L + e_ret_L if mv.ret else e_comp_L + fl.e_pro_L
    energy = e_L.sum(axis=1) + (e_comp_F + fl.e_pro_F).sum(axis=1)
    if sc.count_delegation_tx:
        energy = energy + e_tx_F.sum(axis=1)
    ee = physics.energy_efficiency(tasks, energy)
    return Energies(e_comp_L, e_ret_L, e_comp_F, e_tx_F, tasks, energy, ee)
