"""Batched numpy core of the UAV-swarm MEC system (spec sections 1-7 and 10).

``Simulator`` steps B independent environments in one call. It knows nothing of learning: it takes
the joint decisions of one slot (ER, AP, LT for leaders; DC, FT, TD for followers) and returns the
slot record (``rldc.model.record.FIELDS``), with a leading batch axis. A slot is four phases:

    motion    ``motion.resolve`` (ER, LT, DC, FT, conflicts, constraint (10)) and
              ``motion.flights`` (distances, hover times, eqs. (7)/(8))
    demand    ``demand.draw`` (this slot's requests)
    service   ``service.serve`` (association, eqs. (1), (3), (5)), ``service.delegate`` (TD,
              eqs. (2), (4), (6)), ``service.energies`` (E^comp, E^ret, E^effi)
    record    ``Simulator._record``, then ``_end_slot`` (batteries, placements, popularity, the
              next slot's masks by ``motion.update_masks``)

Every equation is a function of ``rldc/model/physics.py``; the phases do the bookkeeping (who
serves whom, who moves where) with no Python loop over devices or UAVs. What depends only on a
cell is tabulated per scenario in ``rldc/sim/tables.py``.

Actions (integer arrays, leading batch axis):
  ``er (B,M)``  1 = return to the depot this slot.
  ``ap (B,M)``  placement index into ``Simulator.placements`` (used only when returning).
  ``lt (B,M)``  move 0:+x 1:-x 2:+y 3:-y (ignored when returning).
  ``dc (B,N)``  leader to follow (the current one = stay).
  ``ft (B,N)``  move 0:+x 1:-x 2:+y 3:-y inside the swarm (ignored on a DC switch).
  ``td (B,N)``  1 = delegate every requested type the follower lacks to its leader.
A masked action is refused (the agent stays / keeps its leader) and counted in ``refused``.

How it is kept fast (at small B the cost is numpy's per-call overhead, so a slot keeps the number
of numpy calls low; every trick below gives the same numbers as the direct formulas):
  * Positions are flat cell "keys" on one agent axis, leaders then followers (A = M + N), so one
    occupancy map, one neighbour table and one conflict resolution serve leaders and followers
    alike (``tables``).
  * ``refresh`` caches, with the masks, what the next ``step`` reads: every agent's neighbour
    keys and the "raw" move mask (legal and free; the published mask differs only for stuck
    agents, which get an all-true mask and stay whatever they pick).
  * Conflicts: one scatter of the lowest claimant per cell (``motion.lost_claims``) for all the
    claims of a slot (leader grids, DC arrivals, FT moves); it is redone for FT only in the rare
    case where constraint (10) refuses an arrival that an FT move lost to.
  * Zipf types are drawn with a branch-free table (``demand.zipf_rank``), not a binary search.
  * Cases that are often absent from a slot get their code only when present: leader returns
    (eps), delegations, requests lost to the hover time, swarms about to be emptied.
  * numpy call costs: ``take`` for row gathers, flat indices instead of (batch, index) pairs,
    template copies instead of np.ones/np.full, 0-d array constants instead of Python scalars
    (which cost a ufunc call about as much again), ``a > b`` for ``a & ~b`` on booleans.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from numpy.typing import NDArray

from rldc.model import physics
from rldc.model.decisions import TABLE
from rldc.model.scenario import Scenario
from rldc.sim import demand, motion, service
from rldc.sim.motion import Flights, Moves
from rldc.sim.service import Delegation, Energies, Service
from rldc.sim.state import StepState, set_positions
from rldc.sim.tables import MOVES, STEPS, build_tables, placement_table, rank_bins

__all__ = ["ACTION_KEYS", "MOVES", "STEPS", "Simulator", "placement_table"]

# decision -> the size attribute of its agent axis (leaders M, followers N)
ACTION_KEYS = {s.name: "M" if s.role == "leader" else "N" for s in TABLE}

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

_PACK = ("er", "ap", "dc", "td", "lt", "ft")  # internal action order: LT and FT side by side


class Simulator:
    """B independent copies of one scenario, stepped together. Reproducible from ``seed``.

    State attributes (leading batch axis): ``leader_cell (B,M,2)``, ``follower_off (B,N,2)``
    (global small cells in ``flat`` (no-swarm) mode), ``leader_of (B,N)``, ``energy (B,M)``,
    ``placement_L``/``omega_L``, ``omega_F``, ``popularity``. ``step`` replaces them with new arrays
    and never writes into an array it has handed out.

    ``refresh()`` recomputes the masks of the coming slot, and the caches ``step`` reads, from the
    current state attributes; ``reset`` and ``step`` call it. After setting state attributes
    directly (tests do), call ``refresh()``. (``step`` notices a position attribute rebound without
    a refresh and then uses the new positions with the old masks, as the masks are documented to
    be computed at the end of the previous slot; a position array edited in place is not noticed.)
    """

    def __init__(
        self, scenario: Scenario | None = None, batch_size: int = 1, seed: int | None = None
    ):
        self.sc = (scenario or Scenario()).validate()
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r}: must be an integer >= 1")
        self.B = batch_size
        sc = self.sc
        self.M, self.N, self.K, self.C = sc.M, sc.N, sc.K, sc.C
        self.L = sc.l_over_q  # small cells per large-grid side
        self.Gc = sc.Gc  # small cells per region side
        self.o = sc.lattice_origin  # where the lattice starts on both axes (m), D16
        self.tab = build_tables(sc, batch_size)  # raises when E_max cannot bring leaders home
        self.st = StepState()  # the phases' shared caches (rldc.sim.state)
        self.placements = placement_table(sc.C, sc.S_L)
        ranks = np.arange(1, sc.C + 1, dtype=np.float64)
        pop = ranks**-sc.zipf_s
        self.zipf_cdf = np.cumsum(pop / pop.sum())
        self.zipf_cdf[-1] = 1.0
        self.st.zipf_bins = rank_bins(self.zipf_cdf)
        self.st.action_n = sc.action_counts  # the one place: Scenario.action_counts
        self.st.absent_L = sc.leaders_absent  # D15 followers_only: leaders take no part
        self.st.no_dele = sc.no_swarm and not sc.flat  # D15 swarm_geometry: DC stays, TD = 0
        self._init_caches()
        #: False: a ``requests`` override skips the demand draw instead of advancing the
        #: generator past it (``demand.draw``); for batches whose every slot's requests are given.
        self.draw_under_override = True
        self.seed(seed)
        self.reset()

    def _init_caches(self) -> None:
        """Index bases and templates of the hot path (copied each slot: np.ones/np.full cost more
        than a copy). Rows of the flat (B, X) maps are X apart; a neighbour key -1 plus a row
        offset lands on a sentinel."""
        sc, B, M, N, tab = self.sc, self.B, self.M, self.N, self.tab
        A = M + N
        self.st.b = np.arange(B)[:, None]  # batch index for fancy indexing (B, 1)
        # Width of the (B, A, W) move caches: 4 moves, plus 4 = stay when either role has it (D17).
        self.st.W = 5 if sc.leader_stay or sc.follower_stay else 4
        self.st.stay = self.st.W == 5
        self._action_shapes = [(k, (B, getattr(self, w))) for k, w in ACTION_KEYS.items()]
        self._pack_shapes = [(B, getattr(self, ACTION_KEYS[k])) for k in _PACK]
        self._pack_sizes = np.concatenate(
            [np.full(getattr(self, ACTION_KEYS[k]), self.st.action_n[k]) for k in _PACK]
        )[None].astype(np.uint64)
        self.st.iM = np.arange(M)[None]
        self.st.iN = np.arange(N)[None]
        self.st.n_srv = M + N if sc.flat else N  # server rows (leaders serve only if every_uav)
        self.st.cellmap0 = np.full(B * (self.Gc**2 + 1), -1, dtype=np.int64)  # server per cell
        if self.st.stay:  # move 4 = stay (its neighbour column in tab.nb_all is the sentinel)
            # Absent leaders (D15) are stuck with no stay of their own: every LT is allowed and
            # none moves, so none is refused.
            leader_stays = sc.leader_stay and not self.st.absent_L
            stay_rows = np.array([leader_stays] * M + [sc.follower_stay] * N)
            self.st.stay_col = np.zeros((1, M + N, 5), dtype=bool)
            self.st.stay_col[0, :, 4] = stay_rows  # stay is always allowed to those who have it
            self.st.nostay = ~stay_rows[None, :, None]  # stuck without stay: all-true mask (D4)
        n_keys = len(tab.nb_all)
        self.st.claim0 = np.full(B * (n_keys + 1), np.iinfo(np.int64).max)  # motion.lost_claims
        self.st.claim_idx: dict[int, IntArray] = {}
        self.st.free0 = np.ones((B, n_keys + 1), dtype=bool)  # occupancy of every key
        self.st.free0[:, -1] = False  # sentinel: what the neighbour index -1 (off the lattice) hits
        self.st.boff_free = self.st.b * (n_keys + 1)
        self.st.boff_map = self.st.b * (self.Gc**2 + 1)
        self.st.boff_C = self.st.b * sc.C
        self.st.er0 = np.ones((B, M, 2), dtype=bool)
        if self.st.absent_L:  # absent leaders never return (and never run low)
            self.st.er0[..., 1] = False
        self.st.ap0 = np.ones((B, M, len(self.placements)), dtype=bool)
        self.st.td0 = np.ones((B, N, 2), dtype=bool)
        if sc.no_swarm:
            self.st.td0[..., 1] = False
        self.st.inf_srv = np.full(B * self.st.n_srv, np.inf)
        self.st.zeros_B = np.zeros(B, dtype=np.int64)
        # Constants of the hot path as 0-d arrays: a Python scalar operand costs a ufunc about as
        # much again (dtype resolution); the values and results are the same float64 / int64.
        self.st.k = SimpleNamespace(**{
            k: np.array(v) for k, v in dict(
                kappa=sc.kappa, f_F=sc.f_F, f_L=sc.f_L, p_F=sc.p_F, p_request=sc.p_request,
                noise_w=sc.noise_w, bandwidth=sc.B, zero=0.0, minus1=-1, n_keys=n_keys, C=sc.C,
                A=M + N, L2=self.L**2, u32_zero=np.uint32(0),
            ).items()
        })  # fmt: skip
        self.st.inf_M = np.full(B * M, np.inf)
        self.st.neg1_M = np.full(B * M, -1)
        # Flat-index bases: row (b, agent) of a C-contiguous (B, X, k) array starts at
        # (b * X + agent) * k.
        self.st.iaA = (self.st.b * A + np.arange(A)[None]) * self.st.W  # into (B, A, W)
        self.st.iaNM = (self.st.b * N + self.st.iN) * M  # into (B, N, M)
        self.st.bM = self.st.b * M
        self.st.arM3 = np.arange(M)[None, :, None]

    # ------------------------------------------------------------------ set-up
    def seed(self, seed: int | None) -> None:
        """Re-seed the generator (the next ``reset`` draws a new episode from it)."""
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> dict[str, np.ndarray]:
        """Start a new episode in every environment and return the observation."""
        if seed is not None:
            self.seed(seed)
        sc, B, M, N, K, C, rng = self.sc, self.B, self.M, self.N, self.K, self.C, self.rng
        self.t = 0
        bidx = np.arange(B)[:, None]
        # Devices, static within an episode.
        if sc.layout == "uniform":
            pos = rng.random((B, K, 2)) * sc.W
        else:
            centres = rng.random((B, sc.n_hotspots, 2)) * sc.W
            which = rng.integers(0, sc.n_hotspots, size=(B, K))
            pos = centres[bidx, which] + rng.normal(0.0, sc.hotspot_sigma, size=(B, K, 2))
            pos = np.clip(pos, 0.0, np.nextafter(sc.W, 0.0))
        self.set_devices(pos)
        # UAVs.
        if sc.flat:
            cells = np.argsort(rng.random((B, self.Gc * self.Gc)), axis=1)[:, : M + N]
            xy = np.stack([cells // self.Gc, cells % self.Gc], axis=-1)
            self.leader_cell = xy[:, :M].copy()
            self.follower_off = xy[:, M:].copy()  # global small cells in no_swarm mode
        else:
            grids = np.argsort(rng.random((B, sc.G * sc.G)), axis=1)[:, :M]
            self.leader_cell = np.stack([grids // sc.G, grids % sc.G], axis=-1)
            perm = np.argsort(rng.random((B, M, self.L * self.L)), axis=2)
            n = np.arange(N)
            off = perm[:, n % M, n // M]
            self.follower_off = np.stack([off // self.L, off % self.L], axis=-1)
        self.leader_of = np.broadcast_to(np.arange(N) % M, (B, N)).copy()
        self.energy = np.full((B, M), float(sc.E_max))
        self.placement_L = rng.integers(0, len(self.placements), size=(B, M))
        self.omega_L = self.placements[self.placement_L]
        top = np.argsort(rng.random((B, N, C)), axis=2)[..., : sc.S_F]
        self.omega_F = np.zeros((B, N, C), dtype=bool)
        np.put_along_axis(self.omega_F, top, True, axis=2)
        self.popularity = np.argsort(rng.random((B, C)), axis=1)  # rank -> type
        self.cell_requests = np.zeros((B, self.Gc * self.Gc), dtype=np.int64)
        self.slot_record: dict[str, np.ndarray] = {}
        self.refresh()
        return self.observe()

    def set_devices(self, pos: FloatArray) -> None:
        """Place the K IoT devices at ``pos`` (B,K,2), horizontal m; static within an episode."""
        sc, B = self.sc, self.B
        pos = np.asarray(pos, dtype=np.float64)
        if pos.shape != (B, self.K, 2):
            raise ValueError(f"device positions have shape {pos.shape}, expected {(B, self.K, 2)}")
        if not np.isfinite(pos).all() or pos.min(initial=0.0) < 0 or pos.max(initial=0.0) >= sc.W:
            raise ValueError(f"device positions must lie in [0, W={sc.W}) m")
        self.device_pos = pos
        cell = np.floor((pos - self.o) / sc.q).astype(np.int64)  # on the UAVs' lattice (D16)
        inside = ((cell >= 0) & (cell < self.Gc)).all(axis=-1)
        self.device_cell = np.where(inside, cell[..., 0] * self.Gc + cell[..., 1], -1)
        centre_h = np.hypot(*np.moveaxis(pos - (self.o + (cell + 0.5) * sc.q), -1, 0))
        pl = dict(
            f_c=sc.f_c, a=sc.los_a, b=sc.los_b, eta_los_db=sc.eta_los_db, eta_nlos_db=sc.eta_nlos_db
        )
        self.gain_F = physics.db_to_gain(physics.air_to_ground_path_loss_db(centre_h, sc.H_F, **pl))
        self.gain_L = physics.db_to_gain(physics.air_to_ground_path_loss_db(centre_h, sc.H_L, **pl))
        bidx = np.arange(B)[:, None]
        G2 = self.Gc**2
        flat = (bidx * G2 + self.device_cell)[inside]
        self.cell_devices = np.bincount(flat, minlength=B * G2).reshape(B, -1)
        # Step caches: eq. (1) received power p_I 10^(-lambda/10) at each device's server; the
        # device's entry in the flat (B, Gc^2 + 1) cell map (outside devices: the -1 column).
        self.st.rx_F = sc.p_I * self.gain_F
        self.st.rx_L = sc.p_I * self.gain_L
        self.st.dev_map = (bidx * (G2 + 1) + np.where(inside, self.device_cell, G2)).ravel()
        self._dev_inside = None if inside.all() else inside
        self._dev_req = bidx * G2 + np.maximum(self.device_cell, 0)  # for cell_requests
        self.st.boff_K = np.repeat(np.arange(B) * self.st.n_srv, self.K)  # env offset of servers

    # ----------------------------------------------------------- observations
    def follower_cell(
        self, leader_cell: IntArray | None = None, leader_of: IntArray | None = None
    ) -> IntArray:
        """Followers' global small cells (B,N,2)."""
        if self.sc.flat:
            return self.follower_off
        lc = self.leader_cell if leader_cell is None else leader_cell
        lo = self.leader_of if leader_of is None else leader_of
        return lc[self.st.b, lo] * self.L + self.follower_off

    def leader_xy(self) -> FloatArray:
        """Leaders' horizontal positions (B,M,2) in m."""
        side = self.sc.q if self.sc.flat else self.sc.l
        return self.o + (self.leader_cell + 0.5) * side

    def follower_xy(self) -> FloatArray:
        """Followers' horizontal positions (B,N,2) in m."""
        return self.o + (self.follower_cell() + 0.5) * self.sc.q

    def energy_level(self) -> IntArray:
        """ER state: ceil(E_remain / E_unit) per leader (B,M)."""
        return self.sc.energy_level(self.energy)

    def observe(self) -> dict[str, np.ndarray]:
        """The state s(t) every learner reads, plus the action masks of this slot (all (B, ...))."""
        return {
            "t": self.st.zeros_B + self.t,
            "energy_level": self.energy_level(),
            "energy": self.energy,
            "leader_cell": self.leader_cell,
            "follower_cell": self.follower_cell(),
            "follower_off": self.follower_off,
            "leader_of": self.leader_of,
            "placement_L": self.placement_L,
            "omega_L": self.omega_L,
            "omega_F": self.omega_F,
            "cell_devices": self.cell_devices,
            "cell_requests": self.cell_requests,
            **self.masks,
        }

    # ------------------------------------------------------- masks and caches
    def refresh(self) -> None:
        """Recompute the coming slot's masks and the step caches from the state attributes.

        ``reset`` and ``step`` call it; call it after setting ``leader_cell``, ``follower_off``,
        ``leader_of``, ``energy`` or another state attribute directly.
        """
        self._load_positions()
        self.masks = motion.update_masks(self, self.st)

    def _load_positions(self) -> None:
        """Agent keys from ``leader_cell``, ``follower_off`` and ``leader_of``."""
        lc, fo = self.leader_cell, self.follower_off
        lo = np.asarray(self.leader_of)
        lkey = lc[..., 0] * self.tab.side_L + lc[..., 1]
        if self.sc.flat:
            fkey = fo[..., 0] * self.Gc + fo[..., 1]
        else:
            fkey = self.tab.dc_base[lo] + fo[..., 0] * self.L + fo[..., 1]
        self._set_positions(np.concatenate([lkey, fkey], axis=1), lo)

    def _set_positions(self, key: IntArray, lo: IntArray) -> None:
        """Cache the agent keys (B, A) and what follows from them (``StepState``)."""
        set_positions(self.st, self.tab, self.sc.flat, key, lo)
        self._synced = (self.leader_cell, self.follower_off, self.leader_of)

    def _resync_positions(self) -> None:
        """Position attributes were rebound since the last refresh: new positions, old masks."""
        self._load_positions()
        self.st.nbr = self.tab.nb_all[self.st.key]
        self.st.raw = self.st.raw & (self.st.nbr >= 0)  # nobody moves off the (new) lattice
        if not self.sc.flat:
            self.st.dck = self.tab.dck[self.st.okey]

    # -------------------------------------------------------------------- step
    def _convert_actions(self, actions: dict[str, np.ndarray]) -> list[np.ndarray]:
        """The actions as arrays in ``_PACK`` order; raises naming the first bad one."""
        arrays = {}
        for key, shape in self._action_shapes:
            a = actions[key]
            if not isinstance(a, np.ndarray):
                a = np.asarray(a)
            if a.shape != shape:
                raise ValueError(f"action '{key}' has shape {a.shape}, expected {shape}")
            if a.dtype.kind not in "iu":
                raise ValueError(f"action '{key}' must hold integers, got dtype {a.dtype}")
            arrays[key] = a
        return [arrays[k] for k in _PACK]

    def _check_actions(self, actions: dict[str, np.ndarray]) -> list[IntArray]:
        """Validate the actions; returns int64 (B, .) views: er, ap, dc, td and lt|ft (B, A)."""
        try:
            packed = [actions[k] for k in _PACK]
        except KeyError:
            missing = [k for k in ACTION_KEYS if k not in actions]
            raise ValueError(
                f"actions missing key(s) {missing}; need {sorted(ACTION_KEYS)}"
            ) from None
        for a, shape in zip(packed, self._pack_shapes):
            if type(a) is not np.ndarray or a.shape != shape or a.dtype.kind not in "iu":
                packed = self._convert_actions(actions)  # or raise naming the first bad one
                break
        flat = np.concatenate(packed, axis=1, dtype=np.int64, casting="unsafe")
        if (flat.view(np.uint64) >= self._pack_sizes).any():  # negatives wrap to huge values
            for key in ACTION_KEYS:
                a, n = np.asarray(actions[key]), self.st.action_n[key]
                if a.min() < 0 or a.max() >= n:
                    bad = a[(a < 0) | (a >= n)].ravel()[0]
                    raise ValueError(f"action '{key}'={bad} is outside its space [0, {n - 1}]")
        M, N = self.M, self.N
        return [flat[:, :M], flat[:, M : 2 * M], flat[:, 2 * M : 2 * M + N],
                flat[:, 2 * M + N : 2 * M + 2 * N], flat[:, 2 * M + 2 * N :]]  # fmt: skip

    def step(
        self, actions: dict[str, np.ndarray], requests: IntArray | None = None
    ) -> dict[str, np.ndarray]:
        """Execute one slot in every environment; returns (and stores) the slot record.

        ``requests`` (B,K) optionally replaces this slot's random demand: a task type per device,
        or -1 for no request (tests and reference implementations use it; the RNG still advances
        unless ``draw_under_override`` is False, see ``demand.draw``).
        """
        a_er, a_ap, a_dc, a_td, a_mv = self._check_actions(actions)
        override = None if requests is None else self._check_requests(requests)
        lc0, fo0, lo0 = self._synced  # the state the caches were computed from
        if self.leader_cell is not lc0 or self.follower_off is not fo0 or self.leader_of is not lo0:
            self._resync_positions()
        st = self.st
        mv = motion.resolve(self, st, a_er, a_ap, a_dc, a_td, a_mv)
        self.leader_cell, self.follower_off, self.leader_of = (
            mv.leader_cell, mv.follower_off, mv.leader_of)  # fmt: skip
        self._synced = (self.leader_cell, self.follower_off, self.leader_of)
        fl = motion.flights(self, st, mv)
        req, requesting = demand.draw(self, st, override)
        sv = service.serve(self, st, mv, fl, req, requesting)
        dl = service.delegate(self, st, mv, fl, sv)
        en = service.energies(self, st, mv, fl, dl)
        record = self._record(mv, fl, req, requesting, sv, dl, en)
        self._end_slot(mv, a_ap, en, requesting, record)
        return record

    def _check_requests(self, requests: IntArray) -> IntArray:
        """A requests override as an integer (B, K) array of types or -1; ValueError otherwise."""
        r = np.asarray(requests)
        if r.shape != (self.B, self.K) or not np.issubdtype(r.dtype, np.integer):
            raise ValueError(f"requests must be an integer array of shape {(self.B, self.K)}")
        if r.size and (r.min() < -1 or r.max() >= self.C):
            raise ValueError(f"requests must hold task types in [0, {self.C - 1}] or -1")
        return r

    def _record(
        self, mv: Moves, fl: Flights, requests: IntArray, requesting: BoolArray, sv: Service,
        dl: Delegation, en: Energies,
    ) -> dict[str, np.ndarray]:  # fmt: skip
        """The slot record (``rldc.model.record.FIELDS``) of the phases' results."""
        B, M, N, C = self.B, self.M, self.N, self.C
        eps, ret = mv.eps, mv.ret
        # Constraint (11) read as (1 - eps): every type held by at least one hovering leader.
        hovering = (self.omega_L > eps[..., None]) if ret else self.omega_L
        qos_violated = ~hovering.any(axis=1).all(axis=1)
        phi = (
            dl.delta[..., None] & dl.phi_nc[:, None] if dl.phi_any else np.zeros((B, M, N, C), bool)
        )
        dist_L = np.where(eps, self.tab.dret[mv.old_key[:, :M]], fl.dist_L) if ret else fl.dist_L
        if B == 1:
            drop_unserved = np.array([np.count_nonzero(requesting) - sv.n_active[0]])
        else:
            drop_unserved = requesting.sum(axis=1) - sv.n_active
        if sv.all_received:
            drop_lost = np.zeros(B, dtype=np.int64)
        else:  # cnt counts the received ones
            drop_lost = sv.n_active - sv.cnt.reshape(B, -1).sum(axis=1)
        return {
            "device_pos": self.device_pos,
            "requests": requests,
            "served_by": sv.served_by,
            "leader_pos": fl.leader_xy,  # a returning leader has not moved: the grid it left from
            "follower_pos": fl.follower_xy,
            "delta": dl.delta,
            "eps": eps,
            "phi": phi,
            "omega_L": self.omega_L,
            "omega_F": self.omega_F,
            "dist_L": dist_L,  # d_ret when returning
            "dist_F": fl.dist_F,
            "t_hov_L": fl.t_hov_L,
            "t_hov_F": fl.t_hov_F,
            "task_L": dl.task_L,
            "task_F": dl.task_F,
            "e_comp_L": en.e_comp_L,
            "e_pro_L": fl.e_pro_L,
            "e_ret_L": en.e_ret_L,
            "e_comp_F": en.e_comp_F,
            "e_pro_F": fl.e_pro_F,
            "ee": en.ee,
            # counts and extras (documented in docs/model.md)
            "drop_unserved": drop_unserved,
            "drop_lost": drop_lost,
            "drop_no_app": dl.drop_no_app,
            "drop_leader_no_app": dl.drop_leader_no_app,
            "overflow_L": dl.overflow_L,
            "overflow_F": dl.overflow_F,
            "forced_return": mv.forced,
            "n_forced_returns": mv.n_forced,
            "refused": mv.refused,
            "conflicts": mv.conflicts,
            "dc_switch": mv.switch,
            "t_dele": dl.t_dele,
            "e_tx_F": en.e_tx_F,
            "qos_violated": qos_violated,
            "tasks": en.tasks,
            "energy": en.energy,
            **mv.executed,
            "bits_to_L": dl.bits_to_L,
            "executed_td": dl.executed_td,
        }

    def _end_slot(
        self, mv: Moves, a_ap: IntArray, en: Energies, requesting: BoolArray,
        record: dict[str, np.ndarray],
    ) -> None:  # fmt: skip
        """Batteries, placements (AP effective from t+1), cell requests, popularity drift, and
        the next slot's masks."""
        sc, B, eps = self.sc, self.B, mv.eps
        self.energy = self.energy - en.e_comp_L - record["e_pro_L"]
        if mv.ret:
            self.energy = np.where(eps, float(sc.E_max), self.energy - en.e_ret_L)
            self.placement_L = np.where(eps, a_ap, self.placement_L)
        record["E_remain"] = self.energy
        self.omega_L = self.placements.take(self.placement_L, axis=0)
        counted = requesting if self._dev_inside is None else requesting & self._dev_inside
        G2 = self.Gc**2
        req_cell = self._dev_req.ravel()[counted.ravel().nonzero()[0]]  # faster than a bool mask
        self.cell_requests = np.bincount(req_cell, minlength=B * G2).reshape(B, G2)
        self.t += 1
        if self.t % sc.shift_every == 0:
            self.popularity = np.argsort(self.rng.random((B, self.C)), axis=1)
        self.masks = motion.update_masks(self, self.st)
        self.slot_record = record

    @property
    def done(self) -> bool:
        """True once T slots of the episode have been played."""
        return self.t >= self.sc.T
