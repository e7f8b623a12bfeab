"""Plain Python-loop reference of the service part of one slot (spec sections 2, 4 and 5).

Given where every UAV is during the slot's service phase (after the moves), how far it flew, how
long it hovers, who returns, who delegates, the placements and the requests, ``reference_slot``
works out, one device and one UAV at a time, who serves whom, every SINR, offload time and
delegation time, the tasks computed by followers and leaders, every energy term and E^effi.

It is written from ``shared/design/model-spec.md`` with scalar ``math`` and no numpy
vectorisation, so that it shares no code (and no bug) with ``rldc/sim/simulator.py`` or
``rldc/model/physics.py``; tests and ``benchmarks/bench_env.py`` compare the two.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from rldc.model.scenario import Scenario

SPEED_OF_LIGHT = 299_792_458.0


def _power(sc: Scenario, V: float) -> float:
    """Rotary-wing propulsion power (W) at speed V (Zeng, Xu, Zhang 2019)."""
    blade = sc.P0 * (1.0 + 3.0 * V * V / (sc.U_tip * sc.U_tip))
    induced = sc.Pi * math.sqrt(
        math.sqrt(1.0 + V**4 / (4.0 * sc.v0**4)) - V * V / (2.0 * sc.v0 * sc.v0)
    )
    parasite = 0.5 * sc.d0 * sc.rho * sc.s * sc.A * V**3
    return blade + induced + parasite


def _fspl_db(sc: Scenario, d: float) -> float:
    return 20.0 * math.log10(4.0 * math.pi * d * sc.f_c / SPEED_OF_LIGHT)


def _ground_gain(sc: Scenario, horizontal: float, altitude: float) -> float:
    """Linear gain of the probabilistic-LoS IoT -> UAV channel."""
    theta = math.degrees(math.atan2(altitude, horizontal))
    p_los = 1.0 / (1.0 + sc.los_a * math.exp(-sc.los_b * (theta - sc.los_a)))
    d = math.sqrt(horizontal * horizontal + altitude * altitude)
    loss = _fspl_db(sc, d) + p_los * sc.eta_los_db + (1.0 - p_los) * sc.eta_nlos_db
    return 10.0 ** (-loss / 10.0)


def _air_gain(sc: Scenario, horizontal: float, vertical: float) -> float:
    """Linear gain of the free-space follower -> leader channel."""
    d = math.sqrt(horizontal * horizontal + vertical * vertical)
    return 10.0 ** (-_fspl_db(sc, d) / 10.0)


def _noise_w(sc: Scenario) -> float:
    return 10.0 ** ((sc.N0_dbm_hz - 30.0) / 10.0) * sc.B


def reference_slot(
    sc: Scenario,
    *,
    device_pos: Sequence[Sequence[float]],
    requests: Sequence[int],
    leader_pos: Sequence[Sequence[float]],
    follower_pos: Sequence[Sequence[float]],
    leader_of: Sequence[int],
    eps: Sequence[bool],
    td: Sequence[bool],
    omega_L: Sequence[Sequence[bool]],
    omega_F: Sequence[Sequence[bool]],
    dist_L: Sequence[float],
    dist_F: Sequence[float],
    t_hov_L: Sequence[float],
    t_hov_F: Sequence[float],
    d_ret: Sequence[float],
) -> dict[str, Any]:
    """Serve, process and account one slot of one environment with plain loops.

    Positions are horizontal (x, y) in m during the service phase; ``dist_L`` is the distance a
    non-returning leader flew (ignored when returning), ``d_ret`` a returning leader's distance to
    the depot (ignored otherwise). ``requests[k]`` is a task type or -1. In ``sc.flat`` (no-swarm)
    mode nobody delegates and ``served_by`` numbers leaders 0..M-1 and followers M..M+N-1; the
    hovering leaders serve from their own small cells at H_L only under ``every_uav``. Under
    ``swarm_geometry`` nobody delegates.

    Returns lists (per device, per leader, per follower) and scalars, named as in the slot record.
    """
    M, N, K, C = len(leader_pos), len(follower_pos), len(device_pos), sc.C
    q, kappa = sc.q, sc.kappa
    noise = _noise_w(sc)
    p_fly, p_hover = _power(sc, sc.v), _power(sc, 0.0)

    # --- the serving UAVs: (x, y, altitude, compute rate, hover time, placement).
    servers: list[tuple[float, float, float, float, float, Sequence[bool]]] = []
    if sc.flat:  # leader rows come first (they serve only under every_uav)
        for m in range(M):
            x, y = leader_pos[m]
            servers.append((x, y, sc.H_L, sc.f_L, t_hov_L[m], omega_L[m]))
    for n in range(N):
        x, y = follower_pos[n]
        servers.append((x, y, sc.H_F, sc.f_F, t_hov_F[n], omega_F[n]))
    n_srv = len(servers)
    first_follower = M if sc.flat else 0
    o = sc.lattice_origin  # the lattice's corner (tile, D16)
    cell_of_server: dict[tuple[int, int], int] = {}
    for j, (x, y, *_rest) in enumerate(servers):
        if sc.flat and j < M and (eps[j] or not sc.leaders_serve):
            continue  # a leader at the depot, or absent (followers_only), serves nobody
        cell_of_server[(int(math.floor((x - o) / q)), int(math.floor((y - o) / q)))] = j

    # --- who serves whom: the UAV whose small cell holds the device.
    served_by = [-1] * K
    for k in range(K):
        x, y = device_pos[k]
        cell = (int(math.floor((x - o) / q)), int(math.floor((y - o) / q)))
        served_by[k] = cell_of_server.get(cell, -1)

    # --- eq. (1) and (3): uplink SINR and offload time of every requesting, served device.
    members: list[list[int]] = [[] for _ in range(n_srv)]
    for k in range(K):
        if requests[k] >= 0 and served_by[k] >= 0:
            members[served_by[k]].append(k)
    rx = [0.0] * K
    for j in range(n_srv):
        sx, sy, alt = servers[j][0], servers[j][1], servers[j][2]
        for k in members[j]:
            h = math.hypot(device_pos[k][0] - sx, device_pos[k][1] - sy)
            rx[k] = sc.p_I * _ground_gain(sc, h, alt)
    sinr = [0.0] * K
    t_off = [math.inf] * K
    received = [False] * K
    for j in range(n_srv):
        for k in members[j]:
            interference = 0.0
            for i in members[j]:
                if i != k:
                    interference += rx[i]
            sinr[k] = rx[k] / (interference + noise)
            t_off[k] = kappa / (sc.B * math.log2(1.0 + sinr[k]))
            received[k] = t_off[k] <= servers[j][4]

    # --- received requests per server and type.
    count = [[0] * C for _ in range(n_srv)]
    min_t_off = [math.inf] * n_srv
    for j in range(n_srv):
        for k in members[j]:
            if received[k]:
                count[j][requests[k]] += 1
                min_t_off[j] = min(min_t_off[j], t_off[k])

    # --- eq. (5): what each server computes itself (types it holds; never delegated).
    task_srv = [0.0] * n_srv
    overflow_srv = [0.0] * n_srv
    for j in range(n_srv):
        own = 0.0
        for c in range(C):
            if servers[j][5][c]:
                own += count[j][c] * kappa
        if own > 0:
            capacity = servers[j][3] * max(0.0, servers[j][4] - min_t_off[j])
            task_srv[j] = min(own, capacity)
        overflow_srv[j] = own - task_srv[j]

    # --- eq. (2), (4), (6): delegation of the types a follower lacks to its hovering leader.
    phi = [[False] * C for _ in range(N)]
    t_dele = [[0.0] * C for _ in range(N)]
    task_L = [0.0] * M
    overflow_L = [0.0] * M
    drop_leader_no_app = 0
    drop_no_app = 0
    if sc.flat:
        for m in range(M):
            if not eps[m]:
                task_L[m] = task_srv[m]
                overflow_L[m] = overflow_srv[m]
        for j in range(n_srv):
            for c in range(C):
                if not servers[j][5][c]:
                    drop_no_app += count[j][c]
    else:
        volume_L = [0.0] * M
        min_t_dele = [math.inf] * M
        for n in range(N):
            m = leader_of[n]
            h = math.hypot(
                follower_pos[n][0] - leader_pos[m][0], follower_pos[n][1] - leader_pos[m][1]
            )
            snr = sc.p_F * _air_gain(sc, h, sc.H_L - sc.H_F) / noise
            r_mn = sc.B * math.log2(1.0 + snr)
            for c in range(C):
                if count[n][c] == 0 or omega_F[n][c]:
                    continue
                if td[n] and not eps[m] and not sc.no_swarm:  # swarm_geometry: nobody delegates
                    phi[n][c] = True
                    bits = count[n][c] * kappa
                    t_dele[n][c] = bits / r_mn
                    min_t_dele[m] = min(min_t_dele[m], t_dele[n][c])
                    if omega_L[m][c]:
                        volume_L[m] += bits
                    else:
                        drop_leader_no_app += count[n][c]
                else:
                    drop_no_app += count[n][c]
        for m in range(M):
            if eps[m] or volume_L[m] == 0:
                continue
            capacity = sc.f_L * max(0.0, t_hov_L[m] - min_t_dele[m])
            task_L[m] = min(volume_L[m], capacity)
            overflow_L[m] = volume_L[m] - task_L[m]
    task_F = [task_srv[first_follower + n] for n in range(N)]
    overflow_F = [overflow_srv[first_follower + n] for n in range(N)]

    # --- eq. (7), (8) and the text: energies.
    ret_factor = 2.0 if sc.return_round_trip else 1.0
    e_comp_L, e_pro_L, e_ret_L = [0.0] * M, [0.0] * M, [0.0] * M
    for m in range(M):
        if eps[m]:
            e_ret_L[m] = ret_factor * p_fly * d_ret[m] / sc.v
        else:
            e_comp_L[m] = sc.xi * sc.f_L**2 * task_L[m]
            e_pro_L[m] = p_fly * dist_L[m] / sc.v + p_hover * t_hov_L[m]
    e_comp_F, e_pro_F, e_tx_F = [0.0] * N, [0.0] * N, [0.0] * N
    for n in range(N):
        e_comp_F[n] = sc.xi * sc.f_F**2 * task_F[n]
        e_pro_F[n] = p_fly * dist_F[n] / sc.v + p_hover * t_hov_F[n]
        e_tx_F[n] = sc.p_F * sum(t_dele[n])
    tasks = sum(task_L) + sum(task_F)
    energy = sum(e_comp_L) + sum(e_pro_L) + sum(e_ret_L) + sum(e_comp_F) + sum(e_pro_F)
    if sc.count_delegation_tx:
        energy += sum(e_tx_F)
    ee = tasks / energy if energy > 0 else 0.0

    drop_unserved = sum(1 for k in range(K) if requests[k] >= 0 and served_by[k] < 0)
    drop_lost = sum(1 for j in range(n_srv) for k in members[j] if not received[k])
    return {
        "served_by": served_by,
        "sinr": sinr,
        "t_off": t_off,
        "received": received,
        "phi": phi,
        "t_dele": t_dele,
        "task_L": task_L,
        "task_F": task_F,
        "overflow_L": overflow_L,
        "overflow_F": overflow_F,
        "e_comp_L": e_comp_L,
        "e_pro_L": e_pro_L,
        "e_ret_L": e_ret_L,
        "e_comp_F": e_comp_F,
        "e_pro_F": e_pro_F,
        "e_tx_F": e_tx_F,
        "tasks": tasks,
        "energy": energy,
        "ee": ee,
        "drop_unserved": drop_unserved,
        "drop_lost": drop_lost,
        "drop_no_app": drop_no_app,
        "drop_leader_no_app": drop_leader_no_app,
    }


def reference_from_record(
    sc: Scenario, record: dict[str, Any], td: Sequence[Sequence[int]], b: int = 0
) -> dict[str, Any]:
    """``reference_slot`` of environment ``b`` of a simulator slot record.

    Only the inputs are read from the record (positions, eps, distances, hover times, placements,
    requests, delta); ``td`` is the TD action the slot was stepped with (B, N).
    """
    eps = [bool(e) for e in record["eps"][b]]
    dist = [float(d) for d in record["dist_L"][b]]
    delta = record["delta"][b]
    M, N = len(eps), len(record["follower_pos"][b])
    if sc.flat:
        leader_of = [0] * N
    else:
        leader_of = [next(m for m in range(M) if delta[m][n]) for n in range(N)]
    return reference_slot(
        sc,
        device_pos=record["device_pos"][b].tolist(),
        requests=[int(r) for r in record["requests"][b]],
        leader_pos=record["leader_pos"][b].tolist(),
        follower_pos=record["follower_pos"][b].tolist(),
        leader_of=leader_of,
        eps=eps,
        td=[bool(t) for t in td[b]],
        omega_L=record["omega_L"][b].tolist(),
        omega_F=record["omega_F"][b].tolist(),
        dist_L=[0.0 if e else d for e, d in zip(eps, dist)],
        dist_F=record["dist_F"][b].tolist(),
        t_hov_L=record["t_hov_L"][b].tolist(),
        t_hov_F=record["t_hov_F"][b].tolist(),
        d_ret=[d if e else 0.0 for e, d in zip(eps, dist)],
    )
