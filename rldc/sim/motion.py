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
from rldc.sim.state import set_positions

if TYPE_CHECKING:
    from rldc.sim.simulator import Simulator
    from rldc.sim.state import StepState

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]
_MINUS1 = np.array(-1)


def update_masks(sim: Simulator, st: StepState) -> dict[str, BoolArray]:
    """The coming slot's published masks (``mask_<d>``) from the cached keys and ``sim``'s
    batteries and swarms; caches in ``st`` what ``resolve`` reads (conflicts are resolved
    there)."""
    B, M, N, tab = sim.B, sim.M, sim.N, sim.tab
    key = st.key
    forced = sim.energy < tab.need[key[:, :M]]  # one more slot, then home: or return now
    st.forced = forced
    free = st.free0.copy().ravel()  # flat (B, keys + 1) occupancy
    occ = key[:, M:] if st.absent_L else key  # absent leaders occupy no cell
    free[occ if B == 1 else occ + st.boff_free] = False
    st.nbr = tab.nb_all.take(key, axis=0)  # (B, A, W) neighbour keys, -1 off the lattice
    if st.absent_L:  # absent leaders are stuck: they stay, whatever LT says (D4)
        st.nbr[:, :M] = -1
    st.raw, mask = move_mask(st, free, st.nbr)  # (B, A, W)
    lt, ft = mask[:, :M], mask[:, M:]
    if st.stay:  # publish each decision's own width (4 or 5), C-contiguous
        lt = lt[..., : st.action_n["lt"]].copy()
        ft = ft[..., : st.action_n["ft"]].copy()
    elif B > 1:  # publish C-contiguous masks
        lt, ft = lt.copy(), ft.copy()
    if sim.sc.flat or st.no_dele:  # no clustering: staying is the only DC
        dc = np.zeros((B, N, M), dtype=bool)
        dc.ravel()[st.iaNM + sim.leader_of] = True
        if st.no_dele:
            st.dck = tab.dck.take(st.okey, axis=0)
    else:
        # DC: the same offset must be free in the new swarm, and constraint (10) keeps a swarm's
        # last follower.
        dck = st.dck = tab.dck.take(st.okey, axis=0)  # (B, N, M) target keys
        dc = free[dck if B == 1 else dck + st.boff_free[..., None]]
        if (st.size < 2).any():  # a follower alone in its swarm may not leave
            dc &= (st.size >= 2)[st.lo2][..., None]
        dc.ravel()[st.iaNM + sim.leader_of] = True  # staying is always allowed
    er = st.er0.copy()
    er[..., 0] = ~forced
    st.mask, st.mask_dc = mask, dc
    return {
        "mask_er": er,
        "mask_ap": st.ap0.copy(),
        "mask_lt": lt,
        "mask_dc": dc,
        "mask_ft": ft,
        "mask_td": st.td0.copy(),
    }


def move_mask(st: StepState, free: BoolArray, nb: IntArray) -> tuple[BoolArray, BoolArray]:
    """Moves onto free cells: (B, A, W) raw and published masks.

    ``free`` is the flat (B, cells + 1) occupancy whose rows end with an always-occupied sentinel
    that off-lattice neighbours (index -1 in ``nb``) hit. A stuck agent (no legal move) gets an
    all-true published mask and stays whatever it picks; its raw mask stays all false.
    """
    raw = free[nb if nb.shape[0] == 1 else nb + st.boff_free[..., None]]
    if st.stay:  # (B, A, 5): column 4 (stay) is raw-false (no move) and always published
        stuck = ~raw[..., :4].any(axis=-1, keepdims=True) & st.nostay
        # (stuck agents without stay also get column 4 internally; their decision's published
        # mask has 4 columns and the action 4 is outside its space)
        return raw, raw | stuck | st.stay_col
    stuck = raw.view(np.uint32) == st.k.u32_zero  # (B, A, 1): an agent's 4 moves as a word
    return raw, raw | stuck


def lost_claims(st: StepState, claim: BoolArray, keys: IntArray) -> BoolArray:
    """(B, A) claimants of a key (cell key in [0, n_keys)) that a lower-index claimant of the same
    env also claims: contested cells go to the lowest index (Algorithm 1's order)."""
    B, A = claim.shape
    idx = st.claim_idx.get(A)
    if idx is None:
        idx = st.claim_idx[A] = np.tile(np.arange(A), B)
    kk = np.where(claim, keys, st.k.n_keys)  # non-claimants share the spare entry
    if B > 1:
        kk += st.boff_free  # rows of the flat (B, n_keys + 1) claim map
    first = st.claim0.copy()  # above every agent index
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
    leader_cell: IntArray  # (B, M, 2) after the slot (the simulator commits these three)
    follower_off: IntArray  # (B, N, 2)
    leader_of: IntArray  # (B, N)


def resolve(
    sim: Simulator, st: StepState, a_er: IntArray, a_ap: IntArray, a_dc: IntArray,
    a_td: IntArray, a_mv: IntArray,
) -> Moves:  # fmt: skip
    """Execute ER, LT, DC and FT on this slot's masks; the new positions are the returned
    ``Moves``' (the simulator commits them) and ``st``'s keys.

    Masked actions are refused (the agent stays / keeps its leader) and counted; forced returns
    override a "stay"; contested cells go to the lowest index; constraint (10) keeps each swarm's
    highest-index leaver when all its members would leave. ``a_mv`` is LT then FT, (B, M + N).
    """
    # Longer than 80 lines, kept whole: ER, LT, DC, FT and constraint (10) read and rewrite
    # the same (B, A) arrays in place (ok, move, target, claim, lost) in Algorithm 1's order,
    # and at B = 1 a step costs its numpy calls and Python overhead (docs/performance.md).
    sc, B, M, N, tab = sim.sc, sim.B, sim.M, sim.N, sim.tab
    leader_of, key = sim.leader_of, st.key

    # ER: return decisions (forced returns override a "stay").
    er = a_er.astype(bool)
    if st.absent_L:  # ER = 1 is masked (D15): refused, the absent leader stays absent
        er_chosen = er
        er_refused = er.sum(axis=1)
        er = np.zeros_like(er)
    forced = st.forced > er  # forced and chose to stay: the refused ER actions
    eps = er | st.forced
    ret = bool(eps.any())
    n_forced = forced.sum(axis=1) if ret else st.zeros_B.copy()  # forced implies eps

    # LT, FT: moves. One flat (agent, move) index reads the (B, A, W) caches.
    i = st.iaA + a_mv
    ok = st.mask.ravel()[i]  # allowed by the mask (refusals are counted from ok)
    move = st.raw.ravel()[i]  # legal, free, not stuck: it happens unless contested
    target = st.nbr.ravel()[i]
    if ret:
        np.greater(move[:, :M], eps, out=move[:, :M])  # a returning leader does not move
        ok[:, :M] |= eps  # and its LT is never refused

    # DC and FT: follower clustering and moves.
    if sc.flat:
        # One refusal per follower with a masked flat action (DC switch, TD = 1, or FT).
        ok[:, M:] &= (a_dc == leader_of) & (a_td == 0)
        # Leaders (index 0..M-1) have priority over followers for a contested cell.
        lost = lost_claims(st, move, target)
        move ^= lost
        new_key = np.where(move, target, key)
        new_leader_of = leader_of
        switch = np.zeros((B, N), dtype=bool)
        td = switch
        attempt = switch
        follower_off = tab.xy_L.take(new_key[:, M:], axis=0)
    else:
        idc = st.iaNM + a_dc
        dc_ok = st.mask_dc.ravel()[idc]
        dkey = st.dck.ravel()[idc]  # the same offset in the chosen swarm
        attempt = a_dc != leader_of  # a switch attempt skips FT, refused or not
        np.copyto(ok[:, M:], dc_ok, where=attempt)  # one refusal: masked DC, else masked FT
        want = dc_ok & attempt
        np.greater(move[:, M:], attempt, out=move[:, M:])  # FT only when staying in the swarm
        # All claims in one go: DC arrivals first (they take their cells before FT moves), then
        # the leaders' grids and the FT moves (leader and follower keys never meet).
        claim = np.concatenate([want, move], axis=1)
        lost = lost_claims(st, claim, np.concatenate([dkey, target], axis=1))
        claim ^= lost  # the winners; lost becomes the per-agent conflict flags
        want, move = claim[:, :N], claim[:, N:]
        # Constraint (10): a swarm whose members would all leave keeps its highest-index leaver.
        leaving = np.bincount(st.flat_lo, weights=want.ravel(), minlength=B * M)
        emptied = leaving >= st.size
        if emptied.any():
            last = last_of_group(emptied[st.lo2] & want, st.lo2, st.iN, st.neg1_M)
            lost[:, :N] |= last
            want ^= last
            if lost[:, N + M :].any():
                # A refused arrival frees its cell: FT moves claim again against the arrivals
                # left (only a lost move can change).
                f_move = st.raw.ravel()[i[:, M:]] > attempt
                claim = np.concatenate([want, f_move], axis=1)
                keys = np.concatenate([dkey, target[:, M:]], axis=1)
                lost[:, N + M :] = lost_claims(st, claim, keys)[:, N:]
                move[:, M:] = f_move > lost[:, N + M :]
        switch = want if B == 1 else want.copy()  # (C-contiguous for the record)
        new_leader_of = np.where(switch, a_dc, leader_of)
        new_key = np.where(move, target, key)
        np.copyto(new_key[:, M:], dkey, where=switch)
        td = a_td.astype(bool)
        if st.no_dele:  # swarm_geometry (D15): TD = 1 is masked, refused, not done
            ok[:, M:] &= ~td
            td = np.zeros_like(td)
        follower_off = tab.off_of_key.take(new_key[:, M:], axis=0)
    mover = move[:, :M]
    # Which chosen actions took effect (the learners learn only those; docs/model.md).
    executed = {
        "executed_er": ~forced,  # a forced return overrides a "stay"
        "executed_ap": eps,  # a placement is installed only on a return
        "executed_lt": mover.copy(),  # moved as chosen (not returning, blocked or beaten)
        "executed_dc": (a_dc == leader_of) | switch,  # stayed, or switched as chosen
        "executed_ft": move[:, M:].copy(),  # moved as chosen inside the swarm
    }
    if st.absent_L:  # a refused return took no effect either
        executed["executed_er"] = ~er_chosen
    if st.stay:  # D17: a chosen "stay" is executed unless returning / switching
        stayed = a_mv == 4
        if sc.leader_stay:
            executed["executed_lt"] |= stayed[:, :M] > eps
        if sc.follower_stay:
            tried = stayed[:, M:] if sc.flat else stayed[:, M:] > attempt
            executed["executed_ft"] |= tried
    refused = st.k.A - ok.sum(axis=1)
    if ret:
        refused += n_forced
    if st.absent_L:
        refused += er_refused
    conflicts = lost.sum(axis=1)

    # The new positions.
    leader_cell = tab.xy_L.take(new_key[:, :M], axis=0)
    if sc.flat:  # follower tables are indexed by the global cell
        old_fpos, new_fpos = key[:, M:], new_key[:, M:]
        set_positions(st, tab, True, new_key, new_leader_of)
    else:  # by (leader grid, offset)
        old_fpos = st.gk
        set_positions(st, tab, False, new_key, new_leader_of)
        new_fpos = st.gk
    return Moves(eps, ret, forced, n_forced, switch, td, a_td, attempt, key, new_key, old_fpos,
                 new_fpos, mover, executed, refused, conflicts, leader_cell, follower_off,
                 new_leader_of)  # fmt: skip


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


def flights(sim: Simulator, st: StepState, mv: Moves) -> Flights:
    """Eqs. (7)/(8): distances, hover times (``physics.hover_time``) and propulsion energies
    (``physics.propulsion_energy``) of the slot's moves, read from the per-scenario tables (the
    literal follower reading computes the switching distance d_mn here)."""
    sc, B, M, tab = sim.sc, sim.B, sim.M, sim.tab
    new_lkey = mv.new_key[:, :M]
    leader_xy = tab.lxy.take(new_lkey, axis=0)  # row gathers: take beats fancy indexing
    follower_xy = tab.fxy.take(mv.new_fpos, axis=0)
    if sc.follower_motion == "literal":  # q plus the switching distance d_mn, as printed
        new_lxy = tab.lxy[new_lkey.ravel()[st.lo2]]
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
    if st.absent_L:  # absent leaders (D15): no hovering, no flight, no energy
        t_hov_L = np.zeros((B, M))
        e_pro_L = np.zeros((B, M))
    return Flights(leader_xy, follower_xy, outcome, dist_L, t_hov_L, e_pro_L, dist_F, t_hov_F,
                   e_pro_F)  # fmt: skip
