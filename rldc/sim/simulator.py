"""Batched numpy core of the UAV-swarm MEC system (spec sections 1-7 and 10).

``Simulator`` steps B independent environments in one call. It knows nothing of learning: it takes
the joint decisions of one slot (ER, AP, LT for leaders; DC, FT, TD for followers) and returns the
slot record of spec section 10, with a leading batch axis. Every equation lives in
``rldc/model/physics.py``; this module does the bookkeeping (who serves whom, who moves where)
with no Python loop over devices or UAVs.

Actions (integer arrays, leading batch axis):
  ``er (B,M)``  1 = return to the depot this slot.
  ``ap (B,M)``  placement index into ``Simulator.placements`` (used only when returning).
  ``lt (B,M)``  move 0:+x 1:-x 2:+y 3:-y (ignored when returning).
  ``dc (B,N)``  leader to follow (the current one = stay).
  ``ft (B,N)``  move 0:+x 1:-x 2:+y 3:-y inside the swarm (ignored on a DC switch).
  ``td (B,N)``  1 = delegate every requested type the follower lacks to its leader.
A masked action is refused (the agent stays / keeps its leader) and counted in ``refused``.

How it is kept fast (at small B the cost is numpy's per-call overhead, so the step keeps the
number of numpy calls low; every trick below gives the same numbers as the direct formulas):
  * Positions are flat cell "keys" on one agent axis, leaders then followers (A = M + N). In swarm
    mode a leader's key is its large grid (x * G + y) and a follower's key is ``S_L + leader * L^2
    + offset`` (offset x * L + y, S_L = G^2), so one occupancy map, one neighbour table and one
    conflict resolution serve leaders and followers alike; in ``flat`` (no-swarm) mode every UAV's
    key is its small cell on the Gc x Gc lattice.
  * What depends only on a cell is tabulated per scenario in ``_build_tables`` by calling the
    physics functions once on every cell: leader positions, depot distances, the forced-return
    threshold and E^ret; follower positions and the eq. (2) follower -> leader rate (a function of
    the leader's grid and the follower's offset); E^pro_L and T^Lhov of the three leader outcomes
    (stay, move, return); the physical follower flight (eq. 8) per step (dx, dy). Per-device
    received powers are cached per episode in ``set_devices``.
  * ``refresh`` caches, with the masks, what the next ``step`` reads: every agent's four
    neighbour keys and the "raw" move mask (legal and free; the published mask differs only for
    stuck agents, which get an all-true mask and stay whatever they pick).
  * Conflicts: one scatter of the lowest claimant per cell (``_lost_claims``) for all the claims
    of a slot (leader grids, DC arrivals, FT moves); it is redone for FT only in the rare case
    where constraint (10) refuses an arrival that an FT move lost to.
  * Zipf types are drawn with a branch-free table (``_zipf_rank``) instead of a binary search.
  * Cases that are often absent from a slot get their code only when present: leader returns
    (eps), delegations, requests lost to the hover time, swarms about to be emptied.
  * numpy call costs: ``take`` for row gathers, flat indices instead of (batch, index) pairs,
    template copies instead of np.ones/np.full, 0-d array constants instead of Python scalars
    (which cost a ufunc call about as much again), ``a > b`` for ``a & ~b`` on booleans.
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
ACTION_KEYS = {"er": "M", "ap": "M", "lt": "M", "dc": "N", "ft": "N", "td": "N"}

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

_PACK = ("er", "ap", "dc", "td", "lt", "ft")  # internal action order: LT and FT side by side
_MINUS1 = np.array(-1)


def placement_table(C: int, S: int) -> BoolArray:
    """All C(C, S) placements of S applications out of C types, as (P, C) booleans."""
    combos = np.array(list(itertools.combinations(range(C), S)), dtype=np.int64)
    table = np.zeros((len(combos), C), dtype=bool)
    table[np.arange(len(combos))[:, None], combos] = True
    return table


def _cell_xy(side: int) -> IntArray:
    """(side*side, 2) coordinates (x, y) of each flat cell index x * side + y."""
    return np.stack(np.divmod(np.arange(side * side), side), axis=-1)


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
        M, N = self.M, self.N
        A = M + N
        self._b = np.arange(batch_size)[:, None]  # batch index for fancy indexing (B, 1)
        self._neighbours: dict[int, IntArray] = {}
        self._action_n = sc.action_counts  # the one place: Scenario.action_counts
        # Width of the (B, A, W) move caches: 4 moves, plus 4 = stay when either role has it (D17).
        self._W = 5 if sc.leader_stay or sc.follower_stay else 4
        self._stay = self._W == 5
        self._action_shapes = [(k, (batch_size, getattr(self, w))) for k, w in ACTION_KEYS.items()]
        self._pack_shapes = [(batch_size, getattr(self, ACTION_KEYS[k])) for k in _PACK]
        self._pack_sizes = np.concatenate(
            [np.full(getattr(self, ACTION_KEYS[k]), self._action_n[k]) for k in _PACK]
        )[None].astype(np.uint64)
        self._iM = np.arange(self.M)[None]
        self._iN = np.arange(self.N)[None]
        self.L = sc.l_over_q  # small cells per large-grid side
        self.Gc = sc.Gc  # small cells per region side
        self.o = sc.lattice_origin  # where the lattice starts on both axes (m), D16
        self._absent_L = sc.leaders_absent  # D15 followers_only: leaders take no part
        self._no_dele = sc.no_swarm and not sc.flat  # D15 swarm_geometry: DC stays, TD = 0
        self.placements = placement_table(sc.C, sc.S_L)
        self.P_fly = float(
            physics.propulsion_power(sc.v, sc.P0, sc.Pi, sc.U_tip, sc.v0, sc.d0, sc.rho, sc.s, sc.A)
        )
        self.P_hover = float(
            physics.propulsion_power(0.0, sc.P0, sc.Pi, sc.U_tip, sc.v0, sc.d0, sc.rho, sc.s, sc.A)
        )
        ranks = np.arange(1, sc.C + 1, dtype=np.float64)
        pop = ranks**-sc.zipf_s
        self.zipf_cdf = np.cumsum(pop / pop.sum())
        self.zipf_cdf[-1] = 1.0
        self._zipf_bins = _rank_bins(self.zipf_cdf)
        # One leader slot, upper bound: a full move (P(v) l / v, even when l / v > tau) or a whole
        # slot of hovering (a blocked leader), whichever costs more, plus computing at full rate.
        self._leader_move = sc.q if sc.flat else sc.l
        self._ret_factor = 2.0 if sc.return_round_trip else 1.0
        t_fly = self._leader_move / sc.v
        self.E_slot_max = (
            max(self.P_fly * t_fly + self.P_hover * max(0.0, sc.tau - t_fly), self.P_hover * sc.tau)
            + sc.xi * sc.f_L**2 * sc.f_L * sc.tau
        )
        far = math.hypot(sc.W / 2.0, sc.W)
        need = self.E_slot_max + self._ret_factor * self.P_fly * (far + self._leader_move) / sc.v
        if sc.E_max <= need:
            raise ValueError(
                f"E_max={sc.E_max}: must exceed one slot plus the flight home from the farthest "
                f"grid ({need:.0f} J), or leaders would be stranded"
            )
        self._build_tables()
        # Flat-index bases: row (b, agent) of a C-contiguous (B, X, k) array starts at
        # (b * X + agent) * k.
        self._iaA = (self._b * A + np.arange(A)[None]) * self._W  # into (B, A, W)
        self._iaNM = (self._b * N + self._iN) * M  # into (B, N, M)
        self._bM = self._b * M
        self._arM3 = np.arange(M)[None, :, None]
        self.seed(seed)
        self.reset()

    def _build_tables(self) -> None:
        """Per-scenario lookup tables over cells (see the module docstring)."""
        sc, B, M, N = self.sc, self.B, self.M, self.N
        side = self.Gc if sc.flat else sc.G  # leader lattice
        self._side_L = side
        S_L = side * side
        self._n_srv = M + N if sc.flat else N  # server rows (leaders serve only if every_uav)
        self._xy_L = _cell_xy(side)
        self._lxy_tab = self.o + (self._xy_L + 0.5) * (sc.q if sc.flat else sc.l)  # leader_xy()
        d_home = np.hypot(self._lxy_tab[:, 0] - sc.depot[0], self._lxy_tab[:, 1] - sc.depot[1])
        self._dret_tab = d_home  # _depot_distance()
        d_next = d_home + self._leader_move  # _forced_return(): one more slot, then home
        self._need_tab = self.E_slot_max + self._ret_factor * self.P_fly * d_next / sc.v
        self._eret_tab = self._ret_factor * self.P_fly * d_home / sc.v  # E^ret when returning
        # Leader outcome 0 stays, 1 moves, 2 returns (eps): flight distance, hover_time and eq. (7)
        # E^pro_L; a returning leader neither hovers nor pays E^pro.
        dist = np.array([0.0, self._leader_move, 0.0])
        ret = np.array([False, False, True])
        self._dist_L_tab = dist
        self._thov_L_tab = np.where(ret, 0.0, physics.hover_time(dist, sc.v, sc.tau))
        self._epro_L_tab = np.where(
            ret,
            0.0,
            physics.propulsion_energy(dist, self._thov_L_tab, self.P_fly, self.P_hover, sc.v),
        )
        self._cellmap0 = np.full(B * (self.Gc**2 + 1), -1, dtype=np.int64)  # server per cell
        if sc.flat:
            self._nb_all = self._neighbour_table(side)
            self._fxy_tab = self._lxy_tab  # follower_xy(): small-cell centres
            self._cap_srv = np.concatenate([np.full(M, sc.f_L), np.full(N, sc.f_F)])
        else:
            L, L2 = self.L, self.L**2
            nb_o = np.tile(self._neighbour_table(L), (M, 1))
            swarm_base = S_L + np.repeat(np.arange(M) * L2, L2)[:, None]
            self._nb_all = np.concatenate(
                [self._neighbour_table(side), np.where(nb_o >= 0, nb_o + swarm_base, -1)]
            )
            # Follower key -> offset (x, y) and offset index (rows below S_L are leader keys).
            offset = np.concatenate([np.zeros(S_L, np.int64), np.tile(np.arange(L2), M)])
            self._okey_of_key = offset
            self._off_of_key = _cell_xy(L)[offset]
            self._dc_base = S_L + np.arange(M) * L2  # key of offset 0 in each swarm
            self._dck_tab = self._dc_base + np.arange(L2)[:, None]  # (L2, M): offset in each swarm
            # Tables over gk = leader grid * L^2 + offset: follower_cell(), follower_xy() and the
            # eq. (2) rate to the leader (free space, noise only).
            fc = np.repeat(self._xy_L, L2, axis=0) * L + np.tile(_cell_xy(L), (S_L, 1))
            self._fc_tab = fc
            self._fflat_tab = fc[:, 0] * self.Gc + fc[:, 1]
            self._fxy_tab = self.o + (fc + 0.5) * sc.q
            h = self._fxy_tab - np.repeat(self._lxy_tab, L2, axis=0)
            pl = physics.air_to_air_path_loss_db(
                np.hypot(h[:, 0], h[:, 1]), sc.H_L - sc.H_F, sc.f_c
            )
            self._rmn_tab = physics.shannon_rate(
                sc.B, physics.sinr(sc.p_F * physics.db_to_gain(pl), 0.0, sc.noise_w)
            )
        # Physical follower motion (eq. 8): the flight distance, hover_time and E^pro_F depend only
        # on the step (dx, dy) between the old and the new small cell. A cell's "wide" index
        # x * W2 + y, W2 = 2 Gc - 1, makes new - old + (Gc - 1)(W2 + 1) the step's table index.
        W2 = 2 * self.Gc - 1
        xy = self._fc_tab if not sc.flat else self._xy_L
        self._wide_tab = xy[:, 0] * W2 + xy[:, 1]
        self._wide_off_tab = self._wide_tab + (self.Gc - 1) * (W2 + 1)
        step_xy = (_cell_xy(W2) - (self.Gc - 1)) * sc.q
        self._fdist_tab = np.hypot(step_xy[:, 0], step_xy[:, 1])
        self._fthov_tab = physics.hover_time(self._fdist_tab, sc.v, sc.tau)
        self._fepro_tab = physics.propulsion_energy(
            self._fdist_tab, self._fthov_tab, self.P_fly, self.P_hover, sc.v
        )
        if self._stay:  # move 4 = stay: no neighbour (the sentinel), so it never "moves"
            self._nb_all = np.concatenate(
                [self._nb_all, np.full((len(self._nb_all), 1), -1, dtype=np.int64)], axis=1
            )
            stay_rows = np.array([sc.leader_stay] * M + [sc.follower_stay] * N)
            self._stay_col = np.zeros((1, M + N, 5), dtype=bool)
            self._stay_col[0, :, 4] = stay_rows  # stay is always allowed to those who have it
            self._nostay = ~stay_rows[None, :, None]  # stuck without stay: all-true mask (D4)
        # Templates copied each slot (np.ones/np.full cost more than a copy). Rows of the flat
        # (B, X) maps are X apart; a neighbour key -1 plus a row offset lands on a sentinel.
        n_keys = len(self._nb_all)
        self._claim0 = np.full(B * (n_keys + 1), np.iinfo(np.int64).max)  # see _lost_claims
        self._claim_idx: dict[int, IntArray] = {}
        self._free0 = np.ones((B, n_keys + 1), dtype=bool)  # occupancy of every key
        self._free0[:, -1] = False  # sentinel: what the neighbour index -1 (off the lattice) hits
        self._boff_free = self._b * (n_keys + 1)
        self._boff_map = self._b * (self.Gc**2 + 1)
        self._boff_C = self._b * sc.C
        self._er0 = np.ones((B, M, 2), dtype=bool)
        if self._absent_L:  # absent leaders never return (and never run low)
            self._er0[..., 1] = False
        self._ap0 = np.ones((B, M, len(self.placements)), dtype=bool)
        self._td0 = np.ones((B, N, 2), dtype=bool)
        if sc.no_swarm:
            self._td0[..., 1] = False
        self._inf_srv = np.full(B * self._n_srv, np.inf)
        self._zeros_B = np.zeros(B, dtype=np.int64)
        # Constants of the hot path as 0-d arrays: a Python scalar operand costs a ufunc about as
        # much again (dtype resolution); the values and results are the same float64 / int64.
        self._k = SimpleNamespace(**{
            k: np.array(v) for k, v in dict(
                kappa=sc.kappa, f_F=sc.f_F, f_L=sc.f_L, p_F=sc.p_F, p_request=sc.p_request,
                noise_w=sc.noise_w, bandwidth=sc.B, zero=0.0, minus1=-1, n_keys=n_keys, C=sc.C,
                A=M + N, L2=self.L**2, u32_zero=np.uint32(0),
            ).items()
        })  # fmt: skip
        self._inf_M = np.full(B * M, np.inf)
        self._neg1_M = np.full(B * M, -1)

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
        self._rx_F = sc.p_I * self.gain_F
        self._rx_L = sc.p_I * self.gain_L
        self._dev_map = (bidx * (G2 + 1) + np.where(inside, self.device_cell, G2)).ravel()
        self._dev_inside = None if inside.all() else inside
        self._dev_req = bidx * G2 + np.maximum(self.device_cell, 0)  # for cell_requests
        self._boff_K = np.repeat(np.arange(B) * self._n_srv, self.K)  # env offset of servers

    # ----------------------------------------------------------- observations
    def follower_cell(
        self, leader_cell: IntArray | None = None, leader_of: IntArray | None = None
    ) -> IntArray:
        """Followers' global small cells (B,N,2)."""
        if self.sc.flat:
            return self.follower_off
        lc = self.leader_cell if leader_cell is None else leader_cell
        lo = self.leader_of if leader_of is None else leader_of
        return lc[self._b, lo] * self.L + self.follower_off

    def leader_xy(self) -> FloatArray:
        """Leaders' horizontal positions (B,M,2) in m."""
        side = self.sc.q if self.sc.flat else self.sc.l
        return self.o + (self.leader_cell + 0.5) * side

    def follower_xy(self) -> FloatArray:
        """Followers' horizontal positions (B,N,2) in m."""
        return self.o + (self.follower_cell() + 0.5) * self.sc.q

    def energy_level(self) -> IntArray:
        """ER state: ceil(E_remain / E_unit) per leader (B,M)."""
        return np.ceil(self.energy / self.sc.E_unit - 1e-9).astype(np.int64)

    def observe(self) -> dict[str, np.ndarray]:
        """The state s(t) every learner reads, plus the action masks of this slot (all (B, ...))."""
        return {
            "t": self._zeros_B + self.t,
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
        self._update_masks_cached()

    _update_masks = refresh  # its former name

    def _load_positions(self) -> None:
        """Agent keys from ``leader_cell``, ``follower_off`` and ``leader_of``."""
        lc, fo = self.leader_cell, self.follower_off
        lo = np.asarray(self.leader_of)
        lkey = lc[..., 0] * self._side_L + lc[..., 1]
        if self.sc.flat:
            fkey = fo[..., 0] * self.Gc + fo[..., 1]
        else:
            fkey = self._dc_base[lo] + fo[..., 0] * self.L + fo[..., 1]
        self._set_positions(np.concatenate([lkey, fkey], axis=1), lo)

    def _set_positions(self, key: IntArray, lo: IntArray) -> None:
        """Cache the agent keys (B, A) and what follows from them."""
        self._key = key
        self._lo2 = self._bM + lo  # flat (env, leader) of each follower
        if not self.sc.flat:
            M = self.M
            self._flat_lo = self._lo2.ravel()
            self._okey = self._okey_of_key[key[:, M:]]
            self._gk = (key[:, :M] * self._k.L2).ravel()[self._lo2] + self._okey  # (grid, offset)
            self._size = np.bincount(self._flat_lo, minlength=self.B * M)  # swarm sizes
        self._synced = (self.leader_cell, self.follower_off, self.leader_of)

    def _update_masks_cached(self) -> None:
        """Masks of the coming slot from the cached keys (conflicts are resolved in step)."""
        B, M, N = self.B, self.M, self.N
        key = self._key
        lkey = key[:, :M]
        forced = self.energy < self._need_tab[lkey]  # _forced_return()
        self._forced = forced
        free = self._free0.copy().ravel()  # flat (B, keys + 1) occupancy
        occ = key[:, M:] if self._absent_L else key  # absent leaders occupy no cell
        free[occ if B == 1 else occ + self._boff_free] = False
        self._nbr = self._nb_all.take(key, axis=0)  # (B, A, 4) neighbour keys, -1 off the lattice
        if self._absent_L:  # absent leaders are stuck: they stay, whatever LT says (D4)
            self._nbr[:, :M] = -1
        self._raw, mask = self._move_mask(free, self._nbr)  # (B, A, W)
        lt, ft = mask[:, :M], mask[:, M:]
        if self._stay:  # publish each decision's own width (4 or 5), C-contiguous
            lt = lt[..., : self._action_n["lt"]].copy()
            ft = ft[..., : self._action_n["ft"]].copy()
        elif B > 1:  # publish C-contiguous masks
            lt, ft = lt.copy(), ft.copy()
        if self.sc.flat or self._no_dele:  # no clustering: staying is the only DC
            dc = np.zeros((B, N, M), dtype=bool)
            dc.ravel()[self._iaNM + self.leader_of] = True
            if self._no_dele:
                self._dck = self._dck_tab.take(self._okey, axis=0)
        else:
            # DC: the same offset must be free in the new swarm, and constraint (10) keeps a
            # swarm's last follower.
            dck = self._dck = self._dck_tab.take(self._okey, axis=0)  # (B, N, M) target keys
            dc = free[dck if B == 1 else dck + self._boff_free[..., None]]
            if (self._size < 2).any():  # a follower alone in its swarm may not leave
                dc &= (self._size >= 2)[self._lo2][..., None]
            dc.ravel()[self._iaNM + self.leader_of] = True  # staying is always allowed
        er = self._er0.copy()
        er[..., 0] = ~forced
        self._mask, self._mask_dc = mask, dc
        self.masks = {
            "mask_er": er,
            "mask_ap": self._ap0.copy(),
            "mask_lt": lt,
            "mask_dc": dc,
            "mask_ft": ft,
            "mask_td": self._td0.copy(),
        }

    def _neighbour_table(self, side: int) -> IntArray:
        """(side*side, 4) flat index of each cell's neighbour per move, or -1 off the lattice
        (``_nb_all`` gets a fifth column of -1 for the stay action, D17)."""
        nb = self._neighbours.get(side)
        if nb is None:
            xy = _cell_xy(side)
            t = xy[:, None, :] + MOVES[None]
            inside = ((t >= 0) & (t < side)).all(axis=-1)
            nb = np.where(inside, t[..., 0] * side + t[..., 1], -1)
            self._neighbours[side] = nb
        return nb

    def _move_mask(self, free: BoolArray, nb: IntArray) -> tuple[BoolArray, BoolArray]:
        """Moves onto free cells: (B, A, 4) raw and published masks.

        ``free`` is the flat (B, cells + 1) occupancy whose rows end with an always-occupied
        sentinel that off-lattice neighbours (index -1 in ``nb``) hit. A stuck agent (no legal
        move) gets an all-true published mask and stays whatever it picks; its raw mask stays all
        false.
        """
        raw = free[nb if self.B == 1 else nb + self._boff_free[..., None]]
        if self._stay:  # (B, A, 5): column 4 (stay) is raw-false (no move) and always published
            stuck = ~raw[..., :4].any(axis=-1, keepdims=True) & self._nostay
            # (stuck agents without stay also get column 4 internally; their decision's published
            # mask has 4 columns and the action 4 is outside its space)
            return raw, raw | stuck | self._stay_col
        stuck = raw.view(np.uint32) == self._k.u32_zero  # (B, A, 1): an agent's 4 moves as a word
        return raw, raw | stuck

    def _lost_claims(self, claim: BoolArray, keys: IntArray) -> BoolArray:
        """(B, A) claimants of a key (cell key in [0, n_keys)) that a lower-index claimant of the
        same env also claims: contested cells go to the lowest index (Algorithm 1's order)."""
        B, A = claim.shape
        idx = self._claim_idx.get(A)
        if idx is None:
            idx = self._claim_idx[A] = np.tile(np.arange(A), B)
        kk = np.where(claim, keys, self._k.n_keys)  # non-claimants share the spare entry
        if B > 1:
            kk += self._boff_free  # rows of the flat (B, n_keys + 1) claim map
        return _lost_core(claim, kk, self._claim0.copy(), idx)

    def _forced_return(self) -> BoolArray:
        """Leaders whose energy would not cover one more slot plus the flight home afterwards."""
        return self.energy < self._need_tab[self._key[:, : self.M]]

    def _resync_positions(self) -> None:
        """Position attributes were rebound since the last refresh: new positions, old masks."""
        self._load_positions()
        self._nbr = self._nb_all[self._key]
        self._raw = self._raw & (self._nbr >= 0)  # nobody moves off the (new) lattice
        if not self.sc.flat:
            self._dck = self._dck_tab[self._okey]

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
                a, n = np.asarray(actions[key]), self._action_n[key]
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
        or -1 for no request (tests and reference implementations use it; the RNG still advances).
        """
        a_er, a_ap, a_dc, a_td, a_mv = self._check_actions(actions)
        requests_override = None
        if requests is not None:
            requests_override = np.asarray(requests)
            if requests_override.shape != (self.B, self.K) or not np.issubdtype(
                requests_override.dtype, np.integer
            ):
                raise ValueError(f"requests must be an integer array of shape {(self.B, self.K)}")
            if requests_override.size and (
                requests_override.min() < -1 or requests_override.max() >= self.C
            ):
                raise ValueError(f"requests must hold task types in [0, {self.C - 1}] or -1")
        lc0, fo0, lo0 = self._synced  # the state the caches were computed from
        if self.leader_cell is not lc0 or self.follower_off is not fo0 or self.leader_of is not lo0:
            self._resync_positions()
        sc, B, M, N, C = self.sc, self.B, self.M, self.N, self.C
        leader_of, key = self.leader_of, self._key

        # --- ER: return decisions (forced returns override a "stay").
        er = a_er.astype(bool)
        if self._absent_L:  # ER = 1 is masked (D15): refused, the absent leader stays absent
            er_refused = er.sum(axis=1)
            er = np.zeros_like(er)
        forced = self._forced > er  # forced and chose to stay: the refused ER actions
        eps = er | self._forced
        ret = bool(eps.any())  # returns are rare: without one the where(eps, ...) are skipped
        n_forced = forced.sum(axis=1) if ret else self._zeros_B.copy()  # forced implies eps

        # --- LT, FT: moves. One flat (agent, move) index reads the (B, A, W) caches.
        i = self._iaA + a_mv
        ok = self._mask.ravel()[i]  # allowed by the mask (refusals are counted from ok)
        move = self._raw.ravel()[i]  # legal, free, not stuck: it happens unless contested
        target = self._nbr.ravel()[i]
        if ret:
            np.greater(move[:, :M], eps, out=move[:, :M])  # a returning leader does not move
            ok[:, :M] |= eps  # and its LT is never refused

        # --- DC and FT: follower clustering and moves. Conflicts go to the lowest index.
        if sc.flat:
            # One refusal per follower with a masked flat action (DC switch, TD = 1, or FT).
            ok[:, M:] &= (a_dc == leader_of) & (a_td == 0)
            # Leaders (index 0..M-1) have priority over followers for a contested cell.
            lost = self._lost_claims(move, target)
            move ^= lost
            new_key = np.where(move, target, key)
            new_leader_of = leader_of
            switch = np.zeros((B, N), dtype=bool)
            td = switch
            self.follower_off = self._xy_L.take(new_key[:, M:], axis=0)
        else:
            idc = self._iaNM + a_dc
            dc_ok = self._mask_dc.ravel()[idc]
            dkey = self._dck.ravel()[idc]  # the same offset in the chosen swarm
            attempt = a_dc != leader_of  # a switch attempt skips FT, refused or not
            np.copyto(ok[:, M:], dc_ok, where=attempt)  # one refusal: masked DC, else masked FT
            want = dc_ok & attempt
            np.greater(move[:, M:], attempt, out=move[:, M:])  # FT only when staying in the swarm
            # All claims in one go: DC arrivals first (they take their cells before FT moves),
            # then the leaders' grids and the FT moves (leader and follower keys never meet).
            claim = np.concatenate([want, move], axis=1)
            lost = self._lost_claims(claim, np.concatenate([dkey, target], axis=1))
            claim ^= lost  # the winners; lost becomes the per-agent conflict flags
            want, move = claim[:, :N], claim[:, N:]
            # Constraint (10): a swarm whose members would all leave keeps its highest-index leaver.
            leaving = np.bincount(self._flat_lo, weights=want.ravel(), minlength=B * M)
            emptied = leaving >= self._size
            if emptied.any():
                last = _last_of_group(emptied[self._lo2] & want, self._lo2, self._iN, self._neg1_M)
                lost[:, :N] |= last
                want ^= last
                if lost[:, N + M :].any():
                    # A refused arrival frees its cell: FT moves claim again against the arrivals
                    # left (only a lost move can change).
                    f_move = self._raw.ravel()[i[:, M:]] > attempt
                    claim = np.concatenate([want, f_move], axis=1)
                    keys = np.concatenate([dkey, target[:, M:]], axis=1)
                    lost[:, N + M :] = self._lost_claims(claim, keys)[:, N:]
                    move[:, M:] = f_move > lost[:, N + M :]
            switch = want if B == 1 else want.copy()  # (C-contiguous for the record)
            new_leader_of = np.where(switch, a_dc, leader_of)
            new_key = np.where(move, target, key)
            np.copyto(new_key[:, M:], dkey, where=switch)
            td = a_td.astype(bool)
            if self._no_dele:  # swarm_geometry (D15): TD = 1 is masked, refused, not done
                ok[:, M:] &= ~td
                td = np.zeros_like(td)
            self.follower_off = self._off_of_key.take(new_key[:, M:], axis=0)
        mover = move[:, :M]
        # Which chosen actions took effect (the learners learn only those; docs/model.md).
        executed = {
            "executed_er": ~forced,  # a forced return overrides a "stay"
            "executed_ap": eps,  # a placement is installed only on a return
            "executed_lt": mover.copy(),  # moved as chosen (not returning, blocked or beaten)
            "executed_dc": (a_dc == leader_of) | switch,  # stayed, or switched as chosen
            "executed_ft": move[:, M:].copy(),  # moved as chosen inside the swarm
        }
        if self._stay:  # D17: a chosen "stay" is executed unless returning / switching
            stayed = a_mv == 4
            if sc.leader_stay:
                executed["executed_lt"] |= stayed[:, :M] > eps
            if sc.follower_stay:
                tried = stayed[:, M:] if sc.flat else stayed[:, M:] > attempt
                executed["executed_ft"] |= tried
        k = self._k
        refused = k.A - ok.sum(axis=1)
        if ret:
            refused += n_forced
        if self._absent_L:
            refused += er_refused
        conflicts = lost.sum(axis=1)

        # --- commit positions; flight distances and hover times.
        old_key = key
        new_lkey = new_key[:, :M]
        self.leader_cell = self._xy_L.take(new_lkey, axis=0)
        self.leader_of = new_leader_of
        if sc.flat:  # follower tables are indexed by the global cell
            old_fpos, new_fpos = old_key[:, M:], new_key[:, M:]
            self._set_positions(new_key, new_leader_of)
        else:  # by (leader grid, offset)
            old_fpos = self._gk
            self._set_positions(new_key, new_leader_of)
            new_fpos = self._gk
        leader_xy = self._lxy_tab.take(new_lkey, axis=0)  # row gathers: take beats fancy indexing
        follower_xy = self._fxy_tab.take(new_fpos, axis=0)
        if sc.follower_motion == "literal":
            new_lxy = self._lxy_tab[new_lkey.ravel()[self._lo2]]
            d_mn = np.hypot(*np.moveaxis(self._fxy_tab[old_fpos] - new_lxy, -1, 0))
            dist_F = sc.q + np.where(switch, d_mn, 0.0)
            t_hov_F = physics.hover_time(dist_F, sc.v, sc.tau)
            e_pro_F = physics.propulsion_energy(dist_F, t_hov_F, self.P_fly, self.P_hover, sc.v)
        else:  # the Euclidean step between the old and new cells: tabulated per step
            j = self._wide_off_tab[new_fpos] - self._wide_tab[old_fpos]
            dist_F, t_hov_F, e_pro_F = self._fdist_tab[j], self._fthov_tab[j], self._fepro_tab[j]
        motion = mover.view(np.int8)  # 0 stays, 1 moves, 2 returns (a returning leader never moves)
        if ret:
            motion = motion + eps.view(np.int8) * 2
        dist_L = self._dist_L_tab[motion]
        t_hov_L = self._thov_L_tab[motion]  # physics.hover_time, 0 when returning
        if self._absent_L:  # absent leaders (D15): no hovering, no flight, no energy
            t_hov_L = np.zeros((B, M))

        # --- demand: requests of this slot.
        u = self.rng.random((2, B, self.K))
        requesting = u[0] < k.p_request
        rank = _zipf_rank(self.zipf_cdf, self._zipf_bins, u[1])  # < C: u < 1 = zipf_cdf[-1]
        rtype = self.popularity.ravel()[rank if B == 1 else rank + self._boff_C]
        requests = np.where(requesting, rtype, k.minus1)
        if requests_override is not None:
            requests = requests_override
            requesting = requests >= 0

        # --- who serves whom: the UAV whose small cell holds the device.
        n_srv = self._n_srv
        cellmap = self._cellmap0.copy()  # flat (B, Gc^2 + 1), -1; last column: outside devices
        if sc.flat:
            f_cell, l_cell = new_fpos, new_lkey
            if B > 1:
                f_cell, l_cell = f_cell + self._boff_map, l_cell + self._boff_map
            cellmap[f_cell] = M + self._iN
            if not self._absent_L:  # every_uav: hovering leaders serve their cells too
                cellmap[l_cell] = np.where(eps, -1, self._iM)
        else:
            f_cell = self._fflat_tab[new_fpos]
            cellmap[f_cell if B == 1 else f_cell + self._boff_map] = self._iN
        served_by = cellmap[self._dev_map].reshape(B, self.K)
        active = requesting & (served_by >= 0)
        act = active.ravel().nonzero()[0]  # flat (env, device) indices of the served requests
        srv = served_by.ravel()[act]
        if B > 1:
            srv += self._boff_K[act]  # flat (env, server) index
        if sc.flat:
            rx = np.where(served_by < M, self._rx_L, self._rx_F).ravel()[act]
            t_hov_srv = np.concatenate([t_hov_L, t_hov_F], axis=1)
            omega_srv = np.concatenate([self.omega_L, self.omega_F], axis=1)
        else:
            rx = self._rx_F.ravel()[act]
            t_hov_srv = t_hov_F
            omega_srv = self.omega_F
        # Eq. (1): all requesting devices of G_n interfere, each with its own gain.
        total = np.bincount(srv, weights=rx, minlength=B * n_srv)
        gamma = physics.sinr(rx, total[srv] - rx, k.noise_w)
        rate = physics.shannon_rate(k.bandwidth, gamma)
        t_off = k.kappa / rate  # eq. (3)
        received = t_off <= t_hov_srv.ravel()[srv]  # a request slower than the hover time is lost
        req = requests.ravel()[act]
        all_received = bool(received.all())
        if not all_received:
            srv, t_off, req = srv[received], t_off[received], req[received]
        # min T_off over the received requests of each server. The spec's 0 for a server that
        # received nothing is left at inf: its capacity becomes 0 instead of f T_hov, and its
        # task is min(0 bits, capacity) = 0 either way.
        min_t_off = self._inf_srv.copy()
        np.minimum.at(min_t_off, srv, t_off)
        min_t_off = min_t_off.reshape(B, n_srv)
        cnt = np.bincount(srv * k.C + req, minlength=B * n_srv * C).reshape(B, n_srv, C)
        held = cnt * omega_srv
        local_bits = held.sum(axis=2) * k.kappa

        # --- eq. (5)-(6): processing at followers and leaders (delegation).
        cap_srv = self._cap_srv if sc.flat else k.f_F
        capacity = cap_srv * np.maximum(k.zero, t_hov_srv - min_t_off)
        task_srv = np.minimum(local_bits, capacity)
        executed["bits_to_L"] = np.zeros((B, N))  # replaced below when something is delegated
        if sc.flat:
            executed["executed_td"] = a_td == 0  # TD = 1 is refused without swarms
            phi_nc = np.zeros((B, N, C), dtype=bool)
            phi_any = False
            t_dele = np.zeros((B, N, C))
            drop_leader_no_app = np.zeros(B, dtype=np.int64)
            task_L = np.where(eps, 0.0, task_srv[:, :M])
            overflow_L = local_bits[:, :M] - task_srv[:, :M]
            task_F = task_srv[:, M:]
            overflow_F = local_bits[:, M:] - task_F
            drop_no_app = (cnt * ~omega_srv).sum(axis=(1, 2))
            delta = np.zeros((B, M, N), dtype=bool)
        else:
            task_F = task_srv
            overflow_F = local_bits - task_F
            n_lack = cnt - held  # requests of types the follower lacks
            hovers = ~eps.ravel()[self._lo2] if ret else np.ones((B, N), dtype=bool)
            # TD matters only while the (new) leader hovers; without delegation (D15) TD = 0.
            executed["executed_td"] = a_td == 0 if self._no_dele else hovers
            tdok = td & hovers if ret else td  # TD = 1 and the leader hovers
            phi_nc = n_lack.astype(bool) & tdok[..., None]
            delta = new_leader_of[:, None, :] == self._arM3  # (B, M, N)
            phi_any = bool(phi_nc.any())
            if phi_any:
                n_dele = n_lack * phi_nc
                dele_bits = n_dele * k.kappa
                # Eq. (4), physics.transfer_time: bits / eq. (2) rate (tabulated), 0 s if none.
                r_mn = self._rmn_tab[new_fpos][..., None]
                t_dele = np.divide(dele_bits, r_mn, out=np.zeros((B, N, C)), where=phi_nc)
                omega_of = self.omega_L.reshape(B * M, C).take(self._lo2, axis=0)
                n_to_L = n_dele * omega_of  # delegated requests the leader can compute
                leader_bits = (n_to_L * k.kappa).sum(axis=2)  # = (dele_bits * omega_of).sum(2)
                executed["bits_to_L"] = leader_bits  # delegated bits the leader can compute
                drop_leader_no_app = (n_dele - n_to_L).sum(axis=(1, 2))
                drop_no_app = (n_lack - n_dele).sum(axis=(1, 2))
                vol_L = np.bincount(
                    self._flat_lo, weights=leader_bits.ravel(), minlength=B * M
                ).reshape(B, M)
                min_td_n = t_dele.min(axis=2, where=phi_nc, initial=np.inf)
                # min T_dele per leader; inf (not the spec's 0) without delegations, as for
                # T_off: the leader's capacity is then 0, and so is its task (no volume).
                min_td = self._inf_M.copy()
                np.minimum.at(min_td, self._flat_lo, min_td_n.ravel())
                cap_L = k.f_L * np.maximum(k.zero, t_hov_L - min_td.reshape(B, M))
                task_L = np.minimum(vol_L, cap_L)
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

        # --- energies (eq. 7-8 and the text); task_L is 0 for a returning leader.
        e_comp_L = physics.computing_energy(sc.xi, sc.f_L, task_L)
        e_pro_L = self._epro_L_tab[motion]  # physics.propulsion_energy, 0 when returning
        if self._absent_L:
            e_pro_L = np.zeros((B, M))
        e_ret_L = np.where(eps, self._eret_tab[old_key[:, :M]], 0.0) if ret else np.zeros((B, M))
        e_comp_F = physics.computing_energy(sc.xi, sc.f_F, task_F)
        e_tx_F = k.p_F * t_dele.sum(axis=2) if phi_any else np.zeros((B, N))
        tasks = task_L.sum(axis=1) + task_F.sum(axis=1)
        e_L = e_comp_L + e_pro_L + e_ret_L if ret else e_comp_L + e_pro_L  # (+ 0.0 changes nothing)
        energy = e_L.sum(axis=1) + (e_comp_F + e_pro_F).sum(axis=1)
        if sc.count_delegation_tx:
            energy = energy + e_tx_F.sum(axis=1)
        if energy.all():  # energy >= 0, so > 0 everywhere
            ee = tasks / energy
        else:
            ee = np.divide(tasks, energy, out=np.zeros(B), where=energy > 0)

        # Constraint (11) read as (1 - eps): every type held by at least one hovering leader.
        hovering = (self.omega_L > eps[..., None]) if ret else self.omega_L
        qos_violated = ~hovering.any(axis=1).all(axis=1)

        phi = delta[..., None] & phi_nc[:, None] if phi_any else np.zeros((B, M, N, C), bool)
        if ret:
            dist_L = np.where(eps, self._dret_tab[old_key[:, :M]], dist_L)  # d_ret when returning
        if B == 1:  # one environment: plain counts
            n_active = np.array([act.size])
            drop_unserved = np.array([np.count_nonzero(requesting) - act.size])
        else:
            n_active = active.sum(axis=1)
            drop_unserved = requesting.sum(axis=1) - n_active
        if all_received:
            drop_lost = np.zeros(B, dtype=np.int64)
        else:
            drop_lost = n_active - cnt.reshape(B, -1).sum(axis=1)  # cnt counts the received ones
        record = {
            "device_pos": self.device_pos,
            "requests": requests,
            "served_by": served_by,
            "leader_pos": leader_xy,  # a returning leader has not moved: the grid it left from
            "follower_pos": follower_xy,
            "delta": delta,
            "eps": eps,
            "phi": phi,
            "omega_L": self.omega_L,
            "omega_F": self.omega_F,
            "dist_L": dist_L,
            "dist_F": dist_F,
            "t_hov_L": t_hov_L,
            "t_hov_F": t_hov_F,
            "task_L": task_L,
            "task_F": task_F,
            "e_comp_L": e_comp_L,
            "e_pro_L": e_pro_L,
            "e_ret_L": e_ret_L,
            "e_comp_F": e_comp_F,
            "e_pro_F": e_pro_F,
            "ee": ee,
            # counts and extras (documented in docs/model.md)
            "drop_unserved": drop_unserved,
            "drop_lost": drop_lost,
            "drop_no_app": drop_no_app,
            "drop_leader_no_app": drop_leader_no_app,
            "overflow_L": overflow_L,
            "overflow_F": overflow_F,
            "forced_return": forced,
            "n_forced_returns": n_forced,
            "refused": refused,
            "conflicts": conflicts,
            "dc_switch": switch,
            "t_dele": t_dele,
            "e_tx_F": e_tx_F,
            "qos_violated": qos_violated,
            "tasks": tasks,
            "energy": energy,
            **executed,
        }

        # --- end of slot: batteries, placements (AP effective from t+1), popularity drift.
        self.energy = self.energy - e_comp_L - e_pro_L
        if ret:
            self.energy = np.where(eps, float(sc.E_max), self.energy - e_ret_L)
            self.placement_L = np.where(eps, a_ap, self.placement_L)
        record["E_remain"] = self.energy
        self.omega_L = self.placements.take(self.placement_L, axis=0)
        counted = requesting if self._dev_inside is None else requesting & self._dev_inside
        G2 = self.Gc**2
        req_cell = self._dev_req.ravel()[counted.ravel().nonzero()[0]]  # faster than a bool mask
        self.cell_requests = np.bincount(req_cell, minlength=B * G2).reshape(B, G2)
        self.t += 1
        if self.t % sc.shift_every == 0:
            self.popularity = np.argsort(self.rng.random((B, C)), axis=1)
        self._update_masks_cached()
        self.slot_record = record
        return record

    @property
    def done(self) -> bool:
        """True once T slots of the episode have been played."""
        return self.t >= self.sc.T


def _rank_bins(cdf: FloatArray) -> tuple[FloatArray, IntArray, FloatArray] | None:
    """Lookup tables for ``_zipf_rank``: R = 2^p equal bins of [0, 1), at most half as wide as
    the smallest step of ``cdf`` so that each holds at most one cdf value; per bin the count of
    cdf values below it and the one value inside (or inf). None when a table would need more than
    2^16 bins."""
    gap = np.diff(cdf).min(initial=1.0)
    if not gap > 2.0**-15:
        return None
    R = 2 ** (math.ceil(math.log2(1.0 / gap)) + 1)
    below = np.searchsorted(cdf, np.arange(R) / R, side="left")
    return np.array(float(R)), below, np.append(cdf, np.inf)[below]


def _zipf_rank(
    cdf: FloatArray, bins: tuple[FloatArray, IntArray, FloatArray] | None, u: FloatArray
):
    """``cdf.searchsorted(u, side="right")`` (the rank drawn by inverse CDF) without branches:
    u * R is exact for R a power of two, so u's bin is exact; the rank is the count below the bin
    plus one if u reaches the bin's own value. Binary search mispredicts on random u."""
    if bins is None:
        return cdf.searchsorted(u, side="right")
    R, below, inside = bins
    j = (u * R).astype(np.intp)
    return below[j] + (u >= inside[j])


def _lost_core(claim: BoolArray, kk: IntArray, first: IntArray, idx: IntArray) -> BoolArray:
    """Claimants (``claim`` (B, A)) of a map entry ``kk`` (B, A) that a lower-index agent also
    claims. ``first`` is a fresh claim map filled with a value above every agent index; ``idx``
    is arange(A) tiled B times. One scatter of the lowest claimant per entry, linear in A."""
    np.minimum.at(first, kk.ravel(), idx)
    return (first[kk] < idx[: kk.shape[1]]) & claim


def _first_claims(keys: IntArray) -> BoolArray:
    """(B, A) True where agent a is the lowest-index agent claiming keys[b, a] in its env.

    Keys >= 0 are claims; a negative key claims nothing (and is always first). The general form
    of ``Simulator._lost_claims``.
    """
    B, A = keys.shape
    claim = keys >= 0
    n = int(keys.max(initial=-1)) + 2  # map entries per env, the last one spare
    kk = np.where(claim, keys, n - 1) + np.arange(B)[:, None] * n
    return ~_lost_core(claim, kk, np.full(B * n, A), np.tile(np.arange(A), B))


def _last_of_group(flag: BoolArray, group: IntArray, index: IntArray, init: IntArray) -> BoolArray:
    """(B, A) True for the highest-index flagged agent of each group.

    ``group`` (B, A) holds flat group ids (unique across envs), ``index`` (1, A) is arange(A) and
    ``init`` a (groups,) array of -1 (a template: it is not modified)."""
    last = init.copy()
    np.maximum.at(last, group.ravel(), np.where(flag, index, _MINUS1).ravel())
    return flag & (last[group] == index)
