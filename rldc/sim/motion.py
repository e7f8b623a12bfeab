"""Motion phase: masks, claims and conflicts, ER / LT / DC / FT, constraint (10), flights.

``update_masks`` publishes the coming slot's masks (and caches what ``resolve`` reads);
``resolve`` executes one slot's return, move and clustering decisions on the cached masks and
commits the new positions; ``flights`` gives each UAV's flight distance, hover time and eq. (7) /
(8) propulsion energy from the committed move. Conflicts go to the lowest agent index (Algorithm
1's order: leaders, then followers; DC arrivals before FT moves).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from rldc.model import physics

if TYPE_CHECKING:
    from rldc.sim.simulator import Simulator

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]
_MINUS1 = np.array(-1)


def update_masks(sim: Simulator) -> None:
    """Masks of the coming slot from the cached keys (conflicts are resolved in ``resolve``)."""
    B, M, N, tab = sim.B, sim.M, sim.N, sim.tab
    key = sim._key
    forced = sim.energy < tab.need[key[:, :M]]  # one more slot, then home: or return now
    sim._forced = forced
    free = sim._free0.copy().ravel()  # flat (B, keys + 1) occupancy
    occ = key[:, M:] if sim._absent_L else key  # absent leaders occupy no cell
    free[occ if B == 1 else occ + sim._boff_free] = False
    sim._nbr = tab.nb_all.take(key, axis=0)  # (B, A, W) neighbour keys, -1 off the lattice
    if sim._absent_L:  # absent leaders are stuck: they stay, whatever LT says (D4)
        sim._nbr[:, :M] = -1
    sim._raw, mask = move_mask(sim, free, sim._nbr)  # (B, A, W)
    lt, ft = mask[:, :M], mask[:, M:]
    if sim._stay:  # publish each decision's own width (4 or 5), C-contiguous
        lt = lt[..., : sim._action_n["lt"]].copy()
        ft = ft[..., : sim._action_n["ft"]].copy()
    elif B > 1:  # publish C-contiguous masks
        lt, ft = lt.copy(), ft.copy()
    if sim.sc.flat or sim._no_dele:  # no clustering: staying is the only DC
        dc = np.zeros((B, N, M), dtype=bool)
        dc.ravel()[sim._iaNM + sim.leader_of] = True
        if sim._no_dele:
            sim._dck = tab.dck.take(sim._okey, axis=0)
    else:
        # DC: the same offset must be free in the new swarm, and constraint (10) keeps a swarm's
        # last follower.
        dck = sim._dck = tab.dck.take(sim._okey, axis=0)  # (B, N, M) target keys
        dc = free[dck if B == 1 else dck + sim._boff_free[..., None]]
        if (sim._size < 2).any():  # a follower alone in its swarm may not leave
            dc &= (sim._size >= 2)[sim._lo2][..., None]
        dc.ravel()[sim._iaNM + sim.leader_of] = True  # staying is always allowed
    er = sim._er0.copy()
    er[..., 0] = ~forced
    sim._mask, sim._mask_dc = mask, dc
    sim.masks = {
        "mask_er": er,
        "mask_ap": sim._ap0.copy(),
        "mask_lt": lt,
        "mask_dc": dc,
        "mask_ft": ft,
        "mask_td": sim._td0.copy(),
    }


def move_mask(sim: Simulator, free: BoolArray, nb: IntArray) -> tuple[BoolArray, BoolArray]:
    """Moves onto free cells: (B, A, W) raw and published masks.

    ``free`` is the flat (B, cells + 1) occupancy whose rows end with an always-occupied sentinel
    that off-lattice neighbours (index -1 in ``nb``) hit. A stuck agent (no legal move) gets an
    all-true published mask and stays whatever it picks; its raw mask stays all false.
    """
    raw = free[nb if sim.B == 1 else nb + sim._boff_free[..., None]]
    if sim._stay:  # (B, A, 5): column 4 (stay) is raw-false (no move) and always published
        stuck = ~raw[..., :4].any(axis=-1, keepdims=True) & sim._nostay
        # (stuck agents without stay also get column 4 internally; their decision's published
        # mask has 4 columns and the action 4 is outside its space)
        return raw, raw | stuck | sim._stay_col
    stuck = raw.view(np.uint32) == sim._k.u32_zero  # (B, A, 1): an agent's 4 moves as a word
    return raw, raw | stuck


def lost_claims(sim: Simulator, claim: BoolArray, keys: IntArray) -> BoolArray:
    """(B, A) claimants of a key (cell key in [0, n_keys)) that a lower-index claimant of the same
    env also claims: contested cells go to the lowest index (Algorithm 1's order)."""
    B, A = claim.shape
    idx = sim._claim_idx.get(A)
    if idx is None:
        idx = sim._claim_idx[A] = np.tile(np.arange(A), B)
    kk = np.where(claim, keys, sim._k.n_keys)  # non-claimants share the spare entry
    if B > 1:
        kk += sim._boff_free  # rows of the flat (B, n_keys + 1) claim map
    first = sim._claim0.copy()  # above every agent index
    np.minimum.at(first, kk.ravel(), idx)  # one scatter of the lowest claimant per entry
    return (first[kk] < idx[:A]) & claim


def last_of_group(flag: BoolArray, group: IntArray, index: IntArray, init: IntArray) -> BoolArray:
    """(B, A) True for the highest-index flagged agent of each group.

    ``group`` (B, A) holds flat group ids (unique across envs), ``index`` (1, A) is arange(A) and
    ``init`` a (groups,) array of -1 (a template: it is not modified)."""
    last = init.copy()
    np.maximum.at(last, group.ravel(), np.where(flag, index, _MINUS1).ravel())
    return flag & (last[group] == index)


@dataclass(slots=True)
class Moves:
    """What the motion decisions did in one slot (leading batch axis)."""

    eps: BoolArray  # (B, M) returning leaders (chosen or forced)
    ret: bool  # any return in the batch (returns are rare: without one, eps-terms are skipped)
    forced: BoolArray  # (B, M) forced returns that overrode a "stay"
    n_forced: IntArray  # (B,)
    switch: BoolArray  # (B, N) executed DC switches
    td: BoolArray  # (B, N) TD = 1 as it takes effect (0 where refused)
    a_td: IntArray  # (B, N) chosen TD
    attempt: BoolArray  # (B, N) DC switch attempts (refused or not)
    old_key: IntArray  # (B, A) agent keys before the slot
    new_key: IntArray  # (B, A) after
    old_fpos: IntArray  # (B, N) follower table index before (gk or global cell)
    new_fpos: IntArray  # (B, N) after
    mover: BoolArray  # (B, M) leaders that moved
    executed: dict[str, BoolArray]
    refused: IntArray  # (B,)
    conflicts: IntArray  # (B,)


def resolve(
    sim: Simulator, a_er: IntArray, a_ap: IntArray, a_dc: IntArray, a_td: IntArray, a_mv: IntArray
) -> Moves:
    """Execute ER, LT, DC and FT on this slot's masks and commit the new positions to ``sim``.

    Masked actions are refused (the agent stays / keeps its leader) and counted; forced returns
    override a "stay"; contested cells go to the lowest index; constraint (10) keeps each swarm's
    highest-index leaver when all its members would leave. ``a_mv`` is LT then FT, (B, M + N).
    """
    sc, B, M, N, tab = sim.sc, sim.B, sim.M, sim.N, sim.tab
    leader_of, key = sim.leader_of, sim._key

    # ER: return decisions (forced returns override a "stay").
    er = a_er.astype(bool)
    if sim._absent_L:  # ER = 1 is masked (D15): refused, the absent leader stays absent
        er_chosen = er
        er_refused = er.sum(axis=1)
        er = np.zeros_like(er)
    forced = sim._forced > er  # forced and chose to stay: the refused ER actions
    eps = er | sim._forced
    ret = bool(eps.any())
    n_forced = forced.sum(axis=1) if ret else sim._zeros_B.copy()  # forced implies eps

    # LT, FT: moves. One flat (agent, move) index reads the (B, A, W) caches.
    i = sim._iaA + a_mv
    ok = sim._mask.ravel()[i]  # allowed by the mask (refusals are counted from ok)
    move = sim._raw.ravel()[i]  # legal, free, not stuck: it happens unless contested
    target = sim._nbr.ravel()[i]
    if ret:
        np.greater(move[:, :M], eps, out=move[:, :M])  # a returning leader does not move
        ok[:, :M] |= eps  # and its LT is never refused

    # DC and FT: follower clustering and moves.
    if sc.flat:
        # One refusal per follower with a masked flat action (DC switch, TD = 1, or FT).
        ok[:, M:] &= (a_dc == leader_of) & (a_td == 0)
        # Leaders (index 0..M-1) have priority over followers for a contested cell.
        lost = lost_claims(sim, move, target)
        move ^= lost
        new_key = np.where(move, target, key)
        new_leader_of = leader_of
        switch = np.zeros((B, N), dtype=bool)
        td = switch
        attempt = switch
        sim.follower_off = tab.xy_L.take(new_key[:, M:], axis=0)
    else:
        idc = sim._iaNM + a_dc
        dc_ok = sim._mask_dc.ravel()[idc]
        dkey = sim._dck.ravel()[idc]  # the same offset in the chosen swarm
        attempt = a_dc != leader_of  # a switch attempt skips FT, refused or not
        np.copyto(ok[:, M:], dc_ok, where=attempt)  # one refusal: masked DC, else masked FT
        want = dc_ok & attempt
        np.greater(move[:, M:], attempt, out=move[:, M:])  # FT only when staying in the swarm
        # All claims in one go: DC arrivals first (they take their cells before FT moves), then
        # the leaders' grids and the FT moves (leader and follower keys never meet).
        claim = np.concatenate([want, move], axis=1)
        lost = lost_claims(sim, claim, np.concatenate([dkey, target], axis=1))
        claim ^= lost  # the winners; lost becomes the per-agent conflict flags
        want, move = claim[:, :N], claim[:, N:]
        # Constraint (10): a swarm whose members would all leave keeps its highest-index leaver.
        leaving = np.bincount(sim._flat_lo, weights=want.ravel(), minlength=B * M)
        emptied = leaving >= sim._size
        if emptied.any():
            last = last_of_group(emptied[sim._lo2] & want, sim._lo2, sim._iN, sim._neg1_M)
            lost[:, :N] |= last
            want ^= last
            if lost[:, N + M :].any():
                # A refused arrival frees its cell: FT moves claim again against the arrivals
                # left (only a lost move can change).
                f_move = sim._raw.ravel()[i[:, M:]] > attempt
                claim = np.concatenate([want, f_move], axis=1)
                keys = np.concatenate([dkey, target[:, M:]], axis=1)
                lost[:, N + M :] = lost_claims(sim, claim, keys)[:, N:]
                move[:, M:] = f_move > lost[:, N + M :]
        switch = want if B == 1 else want.copy()  # (C-contiguous for the record)
        new_leader_of = np.where(switch, a_dc, leader_of)
        new_key = np.where(move, target, key)
        np.copyto(new_key[:, M:], dkey, where=switch)
        td = a_td.astype(bool)
        if sim._no_dele:  # swarm_geometry (D15): TD = 1 is masked, refused, not done
            ok[:, M:] &= ~td
            td = np.zeros_like(td)
        sim.follower_off = tab.off_of_key.take(new_key[:, M:], axis=0)
    mover = move[:, :M]
    # Which chosen actions took effect (the learners learn only those; docs/model.md).
    executed = {
        "executed_er": ~forced,  # a forced return overrides a "stay"
        "executed_ap": eps,  # a placement is installed only on a return
        "executed_lt": mover.copy(),  # moved as chosen (not returning, blocked or beaten)
        "executed_dc": (a_dc == leader_of) | switch,  # stayed, or switched as chosen
        "executed_ft": move[:, M:].copy(),  # moved as chosen inside the swarm
    }
    if sim._absent_L:  # a refused return took no effect either
        executed["executed_er"] = ~er_chosen
    if sim._stay:  # D17: a chosen "stay" is executed unless returning / switching
        stayed = a_mv == 4
        if sc.leader_stay:
            executed["executed_lt"] |= stayed[:, :M] > eps
        if sc.follower_stay:
            tried = stayed[:, M:] if sc.flat else stayed[:, M:] > attempt
            executed["executed_ft"] |= tried
    refused = sim._k.A - ok.sum(axis=1)
    if ret:
        refused += n_forced
    if sim._absent_L:
        refused += er_refused
    conflicts = lost.sum(axis=1)

    # Commit positions.
    sim.leader_cell = tab.xy_L.take(new_key[:, :M], axis=0)
    sim.leader_of = new_leader_of
    if sc.flat:  # follower tables are indexed by the global cell
        old_fpos, new_fpos = key[:, M:], new_key[:, M:]
        sim._set_positions(new_key, new_leader_of)
    else:  # by (leader grid, offset)
        old_fpos = sim._gk
        sim._set_positions(new_key, new_leader_of)
        new_fpos = sim._gk
    return Moves(eps, ret, forced, n_forced, switch, td, a_td, attempt, key, new_key, old_fpos,
                 new_fpos, mover, executed, refused, conflicts)  # fmt: skip


@dataclass(slots=True)
class Flights:
    """Positions after the moves, flight distances (m), hover times (s) and propulsion (J)."""

    leader_xy: FloatArray  # (B, M, 2); a returning leader: the grid it left from
    follower_xy: FloatArray  # (B, N, 2)
    outcome: NDArray[np.int8]  # (B, M) 0 stayed, 1 moved, 2 returned
    dist_L: FloatArray  # (B, M) flown this slot (the move; not yet d_ret for a return)
    t_hov_L: FloatArray  # (B, M)
    e_pro_L: FloatArray  # (B, M) eq. (7), 0 when returning
    dist_F: FloatArray  # (B, N)
    t_hov_F: FloatArray  # (B, N)
    e_pro_F: FloatArray  # (B, N) eq. (8)


def flights(sim: Simulator, mv: Moves) -> Flights:
    """Eqs. (7)/(8): distances, hover times (``physics.hover_time``) and propulsion energies
    (``physics.propulsion_energy``) of the slot's moves, read from the per-scenario tables (the
    literal follower reading computes the switching distance d_mn here)."""
    sc, B, M, tab = sim.sc, sim.B, sim.M, sim.tab
    new_lkey = mv.new_key[:, :M]
    leader_xy = tab.lxy.take(new_lkey, axis=0)  # row gathers: take beats fancy indexing
    follower_xy = tab.fxy.take(mv.new_fpos, axis=0)
    if sc.follower_motion == "literal":  # q plus the switching distance d_mn, as printed
        new_lxy = tab.lxy[new_lkey.ravel()[sim._lo2]]
        d_mn = np.hypot(*np.moveaxis(tab.fxy[mv.old_fpos] - new_lxy, -1, 0))
        dist_F = sc.q + np.where(mv.switch, d_mn, 0.0)
        t_hov_F = physics.hover_time(dist_F, sc.v, sc.tau)
        e_pro_F = physics.propulsion_energy(dist_F, t_hov_F, tab.p_fly, tab.p_hover, sc.v)
    else:  # the Euclidean step between the old and new cells: tabulated per step
        j = tab.wide_off[mv.new_fpos] - tab.wide[mv.old_fpos]
        dist_F, t_hov_F, e_pro_F = tab.fdist[j], tab.fthov[j], tab.fepro[j]
    outcome = mv.mover.view(np.int8)  # 0 stays, 1 moves, 2 returns (a returning leader never moves)
    if mv.ret:
        outcome = outcome + mv.eps.view(np.int8) * 2
    dist_L = tab.dist_L[outcome]
    t_hov_L = tab.thov_L[outcome]
    e_pro_L = tab.epro_L[outcome]
    if sim._absent_L:  # absent leaders (D15): no hovering, no flight, no energy
        t_hov_L = np.zeros((B, M))
        e_pro_L = np.zeros((B, M))
    return Flights(leader_xy, follower_xy, outcome, dist_L, t_hov_L, e_pro_L, dist_F, t_hov_F,
                   e_pro_F)  # fmt: skip
