"""Per-scenario lookup tables over cells, built once by calling the physics functions on every cell.

What depends only on a cell is tabulated here so that a slot is a handful of gathers: leader
positions, depot distances, the forced-return threshold and E^ret (eq. E^ret); follower positions
and the eq. (2) follower -> leader rate (a function of the leader's grid and the follower's
offset); d, T^Lhov and eq. (7) E^pro_L of the three leader outcomes (stay, move, return); the
physical follower flight (eq. 8) per step (dx, dy). Cell keys: in swarm mode a leader's key is its
large grid ``x * G + y`` and a follower's key is ``S_L + leader * L^2 + offset`` (offset
``x * L + y``, ``S_L = G^2``); in ``flat`` (no-swarm) mode every UAV's key is its small cell.
"""

from __future__ import annotations

import itertools
import math
from types import SimpleNamespace

import numpy as np
from numpy.typing import NDArray

from rldc.model import physics
from rldc.model.scenario import Scenario

MOVES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.int64)  # +x, -x, +y, -y
STEPS = np.concatenate([MOVES, [[0, 0]]])  # MOVES, then 4 = stay (leader_stay, follower_stay)

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]


def placement_table(C: int, S: int) -> BoolArray:
    """All C(C, S) placements of S applications out of C types, as (P, C) booleans."""
    combos = np.array(list(itertools.combinations(range(C), S)), dtype=np.int64)
    table = np.zeros((len(combos), C), dtype=bool)
    table[np.arange(len(combos))[:, None], combos] = True
    return table


def cell_xy(side: int) -> IntArray:
    """(side*side, 2) coordinates (x, y) of each flat cell index x * side + y."""
    return np.stack(np.divmod(np.arange(side * side), side), axis=-1)


def neighbour_table(side: int) -> IntArray:
    """(side*side, 4) flat index of each cell's neighbour per move, or -1 off the lattice."""
    xy = cell_xy(side)
    t = xy[:, None, :] + MOVES[None]
    inside = ((t >= 0) & (t < side)).all(axis=-1)
    return np.where(inside, t[..., 0] * side + t[..., 1], -1)


def rank_bins(cdf: FloatArray) -> tuple[FloatArray, IntArray, FloatArray] | None:
    """Lookup tables for ``demand.zipf_rank``: R = 2^p equal bins of [0, 1), at most half as wide
    as the smallest step of ``cdf`` so that each holds at most one cdf value; per bin the count of
    cdf values below it and the one value inside (or inf). None when a table would need more than
    2^16 bins."""
    gap = np.diff(cdf).min(initial=1.0)
    if not gap > 2.0**-15:
        return None
    R = 2 ** (math.ceil(math.log2(1.0 / gap)) + 1)
    below = np.searchsorted(cdf, np.arange(R) / R, side="left")
    return np.array(float(R)), below, np.append(cdf, np.inf)[below]


def uav_powers(sc: Scenario) -> tuple[float, float]:
    """P(v) and P(0) of the rotary-wing model (W): flying at the scenario's speed, hovering."""
    args = (sc.P0, sc.Pi, sc.U_tip, sc.v0, sc.d0, sc.rho, sc.s, sc.A)
    return float(physics.propulsion_power(sc.v, *args)), float(physics.propulsion_power(0.0, *args))


def slot_energy_bound(sc: Scenario, p_fly: float, p_hover: float) -> float:
    """Upper bound on one leader slot (J): a full move (P(v) l / v, even when l / v > tau) or a
    whole slot of hovering (a blocked leader), whichever costs more, plus computing at full rate."""
    move = sc.q if sc.flat else sc.l
    t_fly = move / sc.v
    hover = max(p_fly * t_fly + p_hover * max(0.0, sc.tau - t_fly), p_hover * sc.tau)
    return hover + sc.xi * sc.f_L**2 * sc.f_L * sc.tau  # E^comp of f_L tau bits


def build_tables(sc: Scenario, B: int) -> SimpleNamespace:
    """Every per-cell table of the scenario (see the module docstring); raises ValueError when
    E_max cannot bring a leader home from the farthest grid."""
    M, N = sc.M, sc.N
    t = SimpleNamespace()
    t.p_fly, t.p_hover = uav_powers(sc)
    t.leader_move = sc.q if sc.flat else sc.l  # one leader move (m)
    t.ret_factor = 2.0 if sc.return_round_trip else 1.0
    t.E_slot_max = slot_energy_bound(sc, t.p_fly, t.p_hover)
    far = math.hypot(sc.W / 2.0, sc.W)
    need = t.E_slot_max + t.ret_factor * t.p_fly * (far + t.leader_move) / sc.v
    if sc.E_max <= need:
        raise ValueError(
            f"E_max={sc.E_max}: must exceed one slot plus the flight home from the farthest "
            f"grid ({need:.0f} J), or leaders would be stranded"
        )
    o, L, Gc = sc.lattice_origin, sc.l_over_q, sc.Gc
    side = Gc if sc.flat else sc.G  # leader lattice
    t.side_L = side
    S_L = side * side
    t.xy_L = cell_xy(side)
    t.lxy = o + (t.xy_L + 0.5) * (sc.q if sc.flat else sc.l)  # leader positions (m)
    d_home = np.hypot(t.lxy[:, 0] - sc.depot[0], t.lxy[:, 1] - sc.depot[1])
    t.dret = d_home  # d_ret per leader cell (m)
    # Forced return: one more slot, then home from one move farther.
    t.need = t.E_slot_max + physics.return_energy(
        d_home + t.leader_move, t.p_fly, sc.v, t.ret_factor
    )
    t.eret = physics.return_energy(d_home, t.p_fly, sc.v, t.ret_factor)  # E^ret when returning
    # Leader outcome 0 stays, 1 moves, 2 returns (eps): flight distance, hover time and eq. (7)
    # E^pro_L; a returning leader neither hovers nor pays E^pro.
    dist = np.array([0.0, t.leader_move, 0.0])
    ret = np.array([False, False, True])
    t.dist_L = dist
    t.thov_L = np.where(ret, 0.0, physics.hover_time(dist, sc.v, sc.tau))
    t.epro_L = np.where(
        ret, 0.0, physics.propulsion_energy(dist, t.thov_L, t.p_fly, t.p_hover, sc.v)
    )
    if sc.flat:
        t.nb_all = neighbour_table(side)
        t.fxy = t.lxy  # follower positions: small-cell centres
        t.cap_srv = np.concatenate([np.full(M, sc.f_L), np.full(N, sc.f_F)])
    else:
        L2 = L * L
        nb_o = np.tile(neighbour_table(L), (M, 1))
        swarm_base = S_L + np.repeat(np.arange(M) * L2, L2)[:, None]
        t.nb_all = np.concatenate(
            [neighbour_table(side), np.where(nb_o >= 0, nb_o + swarm_base, -1)]
        )
        # Follower key -> offset (x, y) and offset index (rows below S_L are leader keys).
        offset = np.concatenate([np.zeros(S_L, np.int64), np.tile(np.arange(L2), M)])
        t.okey_of_key = offset
        t.off_of_key = cell_xy(L)[offset]
        t.dc_base = S_L + np.arange(M) * L2  # key of offset 0 in each swarm
        t.dck = t.dc_base + np.arange(L2)[:, None]  # (L2, M): an offset's key in each swarm
        # Tables over gk = leader grid * L^2 + offset: follower cells and positions and the
        # eq. (2) rate to the leader (free space, noise only).
        fc = np.repeat(t.xy_L, L2, axis=0) * L + np.tile(cell_xy(L), (S_L, 1))
        t.fc = fc
        t.fflat = fc[:, 0] * Gc + fc[:, 1]
        t.fxy = o + (fc + 0.5) * sc.q
        h = t.fxy - np.repeat(t.lxy, L2, axis=0)
        pl = physics.air_to_air_path_loss_db(np.hypot(h[:, 0], h[:, 1]), sc.H_L - sc.H_F, sc.f_c)
        t.rmn = physics.shannon_rate(
            sc.B, physics.sinr(sc.p_F * physics.db_to_gain(pl), 0.0, sc.noise_w)
        )
    if sc.leader_stay or sc.follower_stay:  # move 4 = stay: no neighbour, so it never "moves"
        t.nb_all = np.concatenate([t.nb_all, np.full((len(t.nb_all), 1), -1, np.int64)], axis=1)
    # Physical follower motion (eq. 8): the flight distance, hover time and E^pro_F depend only on
    # the step (dx, dy) between the old and the new small cell. A cell's "wide" index
    # x * W2 + y, W2 = 2 Gc - 1, makes new - old + (Gc - 1)(W2 + 1) the step's table index.
    W2 = 2 * Gc - 1
    xy = t.xy_L if sc.flat else t.fc
    t.wide = xy[:, 0] * W2 + xy[:, 1]
    t.wide_off = t.wide + (Gc - 1) * (W2 + 1)
    step_xy = (cell_xy(W2) - (Gc - 1)) * sc.q
    t.fdist = np.hypot(step_xy[:, 0], step_xy[:, 1])
    t.fthov = physics.hover_time(t.fdist, sc.v, sc.tau)
    t.fepro = physics.propulsion_energy(t.fdist, t.fthov, t.p_fly, t.p_hover, sc.v)
    return t
