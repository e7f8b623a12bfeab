"""Batched numpy core of the UAV-swarm MEC system (spec sections 1-7 and 10).

``Simulator`` steps B independent environments in one call. It knows nothing of learning: it takes
the joint decisions of one slot (ER, AP, LT for leaders; DC, FT, TD for followers) and returns the
slot record of spec section 10, with a leading batch axis. Every equation lives in
``rldc/physics.py``; this module does the bookkeeping (who serves whom, who moves where) with no
Python loop over devices or UAVs.

Actions (integer arrays, leading batch axis):
  ``er (B,M)``  1 = return to the depot this slot.
  ``ap (B,M)``  placement index into ``Simulator.placements`` (used only when returning).
  ``lt (B,M)``  move 0:+x 1:-x 2:+y 3:-y (ignored when returning).
  ``dc (B,N)``  leader to follow (the current one = stay).
  ``ft (B,N)``  move 0:+x 1:-x 2:+y 3:-y inside the swarm (ignored on a DC switch).
  ``td (B,N)``  1 = delegate every requested type the follower lacks to its leader.
A masked action is refused (the agent stays / keeps its leader) and counted in ``refused``.

Speed (the B = 1 cost is numpy's per-call overhead, so the step keeps the call count low):
  * Cells are handled as flat indices. Everything that depends only on a cell is tabulated once per
    scenario in ``__init__`` by calling the physics functions on every cell (leader positions,
    depot distances and the forced-return threshold; follower positions and the follower -> leader
    rate of eq. (2), which depends only on the follower's leader cell and offset). The step looks
    those up with one fancy index instead of re-evaluating the equations.
  * Per-device quantities (serving cell, received power) are cached per episode in ``set_devices``.
  * ``refresh`` caches, besides the masks, what the next ``step`` needs: the flat positions, each
    agent's four neighbour cells, and the "raw" move masks (legal and free; the published masks
    differ only for stuck agents, which get an all-true mask and stay whatever they pick).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numpy.typing import NDArray

from rldc import physics
from rldc.scenario import Scenario

MOVES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.int64)  # +x, -x, +y, -y
ACTION_KEYS = {"er": "M", "ap": "M", "lt": "M", "dc": "N", "ft": "N", "td": "N"}

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

# mask_er rows indexed by "forced": a forced leader may not stay (action 0).
_ER_ROWS = np.array([[True, True], [False, True]])


def placement_table(C: int, S: int) -> BoolArray:
    """All C(C, S) placements of S applications out of C types, as (P, C) booleans."""
    combos = np.array(list(itertools.combinations(range(C), S)), dtype=np.int64)
    table = np.zeros((len(combos), C), dtype=bool)
    table[np.arange(len(combos))[:, None], combos] = True
    return table


def _cell_xy(side: int) -> IntArray:
    """(side*side, 2) cell coordinates (x, y) of each flat cell index x * side + y."""
    return np.stack(np.divmod(np.arange(side * side), side), axis=-1)


class Simulator:
    """B independent copies of one scenario, stepped together. Reproducible from ``seed``.

    State attributes (all with a leading batch axis): ``leader_cell (B,M,2)``, ``follower_off
    (B,N,2)`` (global small cells in ``no_swarm`` mode), ``leader_of (B,N)``, ``energy (B,M)``,
    ``placement_L``/``omega_L``, ``omega_F``, ``popularity``. ``step`` replaces them with new
    arrays (it never writes into arrays it has handed out).

    ``refresh()`` recomputes the masks of the coming slot, and the caches ``step`` reads, from the
    current state attributes; ``reset`` and ``step`` call it. After editing state attributes
    directly (tests do), call ``refresh()`` before ``observe``/``step``. (Rebinding a position
    attribute without a refresh is still noticed by ``step``, which then uses the new positions
    with the old masks, as before; editing a position array in place without a refresh is not.)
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
        B, M, N = self.B, self.M, self.N
        self._b = np.arange(batch_size)[:, None]  # batch index for fancy indexing (B, 1)
        self._b3 = self._b[:, :, None]
        self._neighbours: dict[int, IntArray] = {}
        self._action_n = {
            "er": 2, "ap": math.comb(sc.C, sc.S_L), "lt": 4, "dc": self.M, "ft": 4, "td": 2
        }  # fmt: skip
        self._action_shapes = {k: (batch_size, getattr(self, w)) for k, w in ACTION_KEYS.items()}
        self._action_sizes = np.concatenate(
            [np.full(getattr(self, w), self._action_n[k]) for k, w in ACTION_KEYS.items()]
        )[None].astype(np.uint64)
        # Column ranges of each action in the concatenated (B, 3M + 3N) action array.
        ends = np.cumsum([getattr(self, w) for w in ACTION_KEYS.values()])
        self._action_cols = [slice(e - getattr(self, w), e) for e, w in zip(ends, ACTION_KEYS.values())]
        self._iM = np.arange(self.M)[None]
        self._iN = np.arange(self.N)[None]
        self.L = sc.l_over_q  # small cells per large-grid side
        self.Gc = int(math.floor(sc.W / sc.q + 1e-9))  # small cells per region side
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
        # One leader slot, upper bound: fly one move, hover the rest, compute at full rate.
        self._leader_move = sc.q if sc.no_swarm else sc.l
        self._ret_factor = 2.0 if sc.return_round_trip else 1.0
        t_fly = min(self._leader_move / sc.v, sc.tau)
        self.E_slot_max = (
            self.P_fly * t_fly
            + self.P_hover * (sc.tau - t_fly)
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
        # Flat-index bases: row (b, agent) of a (B, A, k) array starts at (b * A + agent) * k.
        self._iaM = (self._b * M + self._iM) * 4  # into (B, M, 4)
        self._iaN = (self._b * N + self._iN) * 4  # into (B, N, 4)
        self._iaNM = (self._b * N + self._iN) * M  # into (B, N, M)
        self._bM = self._b * M
        self._neg_M = -1 - np.arange(M)  # unique keys that never conflict
        self._neg_N = -1 - np.arange(N)
        self._neg_big_N = -(10**9) - np.arange(N)
        self._arM3 = np.arange(M)[None, :, None]
        self.seed(seed)
        self.reset()

    def _build_tables(self) -> None:
        """Per-scenario lookup tables over cells (see the module docstring)."""
        sc, M, N = self.sc, self.M, self.N
        side = self.Gc if sc.no_swarm else sc.G  # leader lattice
        self._side_L = side
        self._n_srv = M + N if sc.no_swarm else N
        self._xy_L = _cell_xy(side)
        self._nb_L = self._neighbour_table(side)
        self._lxy_tab = (self._xy_L + 0.5) * (sc.q if sc.no_swarm else sc.l)  # leader_xy()
        d_home = np.hypot(self._lxy_tab[:, 0] - sc.depot[0], self._lxy_tab[:, 1] - sc.depot[1])
        self._dret_tab = d_home  # _depot_distance()
        # _forced_return(): one more slot plus the flight home afterwards.
        d_next = d_home + self._leader_move
        self._need_tab = self.E_slot_max + self._ret_factor * self.P_fly * d_next / sc.v
        self._eret_tab = self._ret_factor * self.P_fly * d_home / sc.v  # E^ret on return
        # Leader motion has three outcomes: 0 stays, 1 moves, 2 returns (eps). Eq. (7) and
        # hover_time per outcome; a returning leader has no E^pro and no hover time.
        dist = np.array([0.0, self._leader_move, 0.0])
        ret = np.array([False, False, True])
        self._dist_L_tab = dist
        self._thov_L_tab = np.where(ret, 0.0, physics.hover_time(dist, sc.v, sc.tau))
        self._epro_L_tab = np.where(
            ret,
            0.0,
            physics.propulsion_energy(dist, self._thov_L_tab, self.P_fly, self.P_hover, sc.v),
        )
        if sc.no_swarm:
            self._fxy_tab = (self._xy_L + 0.5) * sc.q  # follower_xy() on the global lattice
            self._cap_srv = np.concatenate([np.full(M, sc.f_L), np.full(N, sc.f_F)])
            return
        L, L2 = self.L, self.L**2
        # Follower swarm keys: leader * L^2 + offset index (offset x * L + y).
        nb_o = self._neighbour_table(L)
        grp = np.repeat(np.arange(M) * L2, L2)[:, None]
        self._nb_F = np.where(np.tile(nb_o, (M, 1)) >= 0, np.tile(nb_o, (M, 1)) + grp, -1)
        self._off_of_fkey = np.tile(_cell_xy(L), (M, 1))
        self._mL2 = np.arange(M) * L2  # swarm key of offset 0 per leader
        # Global follower tables over gk = leader cell * L^2 + offset index.
        lc = np.repeat(self._xy_L, L2, axis=0)
        fc = lc * L + np.tile(_cell_xy(L), (side * side, 1))  # follower_cell()
        self._fc_tab = fc
        self._fflat_tab = fc[:, 0] * self.Gc + fc[:, 1]
        self._fxy_tab = (fc + 0.5) * sc.q  # follower_xy()
        # Eq. (2): follower -> leader rate at every (leader cell, offset), noise only.
        h = self._fxy_tab - np.repeat(self._lxy_tab, L2, axis=0)
        pl = physics.air_to_air_path_loss_db(np.hypot(h[:, 0], h[:, 1]), sc.H_L - sc.H_F, sc.f_c)
        self._rmn_tab = physics.shannon_rate(
            sc.B, physics.sinr(sc.p_F * physics.db_to_gain(pl), 0.0, sc.noise_w)
        )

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
        if sc.no_swarm:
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
        cell = np.floor(pos / sc.q).astype(np.int64)
        inside = (cell < self.Gc).all(axis=-1)
        self.device_cell = np.where(inside, cell[..., 0] * self.Gc + cell[..., 1], -1)
        centre_h = np.hypot(*np.moveaxis(pos - (cell + 0.5) * sc.q, -1, 0))
        pl = dict(
            f_c=sc.f_c, a=sc.los_a, b=sc.los_b, eta_los_db=sc.eta_los_db, eta_nlos_db=sc.eta_nlos_db
        )
        self.gain_F = physics.db_to_gain(physics.air_to_ground_path_loss_db(centre_h, sc.H_F, **pl))
        self.gain_L = physics.db_to_gain(physics.air_to_ground_path_loss_db(centre_h, sc.H_L, **pl))
        bidx = np.arange(B)[:, None]
        G2 = self.Gc**2
        flat = (bidx * G2 + self.device_cell)[inside]
        self.cell_devices = np.bincount(flat, minlength=B * G2).reshape(B, -1)
        # Step caches. Eq. (1) received power p_I 10^(-lambda/10) of each device at its server.
        self._rx_F = (sc.p_I * self.gain_F).ravel()
        self._rx_L = sc.p_I * self.gain_L
        # Index of each device's cell in a flat (B, Gc^2 + 1) cell map; outside -> sentinel column.
        self._dev_map = (bidx * (G2 + 1) + np.where(inside, self.device_cell, G2)).ravel()
        self._dev_all_inside = bool(inside.all())
        self._dev_inside = inside
        self._dev_req = bidx * G2 + np.maximum(self.device_cell, 0)  # for cell_requests
        self._boff_K = np.repeat(np.arange(B) * self._n_srv, self.K)  # env offset of server ids

    # ----------------------------------------------------------- observations
    def follower_cell(
        self, leader_cell: IntArray | None = None, leader_of: IntArray | None = None
    ) -> IntArray:
        """Followers' global small cells (B,N,2)."""
        if self.sc.no_swarm:
            return self.follower_off
        lc = self.leader_cell if leader_cell is None else leader_cell
        lo = self.leader_of if leader_of is None else leader_of
        return lc[self._b, lo] * self.L + self.follower_off

    def leader_xy(self) -> FloatArray:
        """Leaders' horizontal positions (B,M,2) in m."""
        side = self.sc.q if self.sc.no_swarm else self.sc.l
        return (self.leader_cell + 0.5) * side

    def follower_xy(self) -> FloatArray:
        """Followers' horizontal positions (B,N,2) in m."""
        return (self.follower_cell() + 0.5) * self.sc.q

    def energy_level(self) -> IntArray:
        """ER state: ceil(E_remain / E_unit) per leader (B,M)."""
        return np.ceil(self.energy / self.sc.E_unit - 1e-9).astype(np.int64)

    def observe(self) -> dict[str, np.ndarray]:
        """The state s(t) every learner reads, plus the action masks of this slot (all (B, ...))."""
        return {
            "t": np.full(self.B, self.t, dtype=np.int64),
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
        """Recompute the masks of the coming slot and the step caches from the state attributes.

        ``reset`` and ``step`` call it; call it after editing ``leader_cell``, ``follower_off``,
        ``leader_of``, ``energy`` (or any other state attribute) directly.
        """
        self._load_positions()
        self._update_masks_cached()

    _update_masks = refresh  # the former name of refresh

    def _load_positions(self) -> None:
        """Flat-index position caches from ``leader_cell``, ``follower_off``, ``leader_of``."""
        lc, fo, lo = self.leader_cell, self.follower_off, self.leader_of
        lflat = lc[..., 0] * self._side_L + lc[..., 1]
        if self.sc.no_swarm:
            fflat = fo[..., 0] * self.Gc + fo[..., 1]
            self._set_positions(lflat, fflat, None)
        else:
            okey = fo[..., 0] * self.L + fo[..., 1]
            self._set_positions(lflat, okey, np.asarray(lo))

    def _set_positions(self, lflat: IntArray, fpos: IntArray, lo: IntArray | None) -> None:
        """Store flat positions: leader cells; follower global cells (no_swarm) or offsets."""
        self._lflat = lflat
        if self.sc.no_swarm:
            self._fflat = fpos
        else:
            L2 = self.L**2
            self._okey = fpos
            self._fkey = lo * L2 + fpos  # swarm key
            self._gk = lflat[self._b, lo] * L2 + fpos  # (leader cell, offset) key
            self._flat_lo = (self._bM + lo).ravel()
            self._size = np.bincount(self._flat_lo, minlength=self.B * self.M).reshape(self.B, -1)
        self._synced = (self.leader_cell, self.follower_off, self.leader_of)

    def _update_masks_cached(self) -> None:
        """Masks of the coming slot from the cached positions (conflicts are resolved in step)."""
        sc, B, M, N, b = self.sc, self.B, self.M, self.N, self._b
        lflat = self._lflat
        forced = self.energy < self._need_tab[lflat]  # _forced_return()
        self._forced = forced
        self._d_ret = self._dret_tab[lflat]
        if sc.no_swarm:
            free = np.ones((B, self.Gc**2 + 1), dtype=bool)  # last column: off-lattice sentinel
            free[:, -1] = False
            free[b, lflat] = False
            free[b, self._fflat] = False
            self._nb_lt = self._nb_L[lflat]
            self._raw_lt, lt, self._stuck_lt = self._move_mask(free, self._nb_lt)
            self._nb_ft = self._nb_L[self._fflat]
            self._raw_ft, ft, self._stuck_ft = self._move_mask(free, self._nb_ft)
            dc = np.zeros((B, N, M), dtype=bool)
            dc.ravel()[self._iaNM + self.leader_of] = True
            td = np.zeros((B, N, 2), dtype=bool)
            td[..., 0] = True
        else:
            free_l = np.ones((B, sc.G * sc.G + 1), dtype=bool)  # last column: off the lattice
            free_l[:, -1] = False
            free_l[b, lflat] = False
            self._nb_lt = self._nb_L[lflat]
            self._raw_lt, lt, self._stuck_lt = self._move_mask(free_l, self._nb_lt)
            free_f = np.ones((B, M * self.L**2 + 1), dtype=bool)  # (swarm, offset) cells
            free_f[:, -1] = False
            free_f[b, self._fkey] = False
            self._nb_ft = self._nb_F[self._fkey]
            self._raw_ft, ft, self._stuck_ft = self._move_mask(free_f, self._nb_ft)
            # DC: the same offset must be free in the new swarm; constraint (10) keeps the last.
            can_leave = (self._size >= 2).ravel()[self._flat_lo].reshape(B, N)
            dc = free_f[self._b3, self._mL2 + self._okey[..., None]] & can_leave[..., None]
            dc.ravel()[self._iaNM + self.leader_of] = True
            td = np.ones((B, N, 2), dtype=bool)
        self.masks = {
            "mask_er": _ER_ROWS[forced.view(np.int8)],
            "mask_ap": np.ones((B, M, len(self.placements)), dtype=bool),
            "mask_lt": lt,
            "mask_dc": dc,
            "mask_ft": ft,
            "mask_td": td,
        }

    def _neighbour_table(self, side: int) -> IntArray:
        """(side*side, 4) flat index of each cell's neighbour per move, or -1 off the lattice."""
        nb = self._neighbours.get(side)
        if nb is None:
            xy = _cell_xy(side)
            t = xy[:, None, :] + MOVES[None]
            inside = ((t >= 0) & (t < side)).all(axis=-1)
            nb = np.where(inside, t[..., 0] * side + t[..., 1], -1)
            self._neighbours[side] = nb
        return nb

    def _move_mask(self, free: BoolArray, nb: IntArray) -> tuple[BoolArray, BoolArray, BoolArray]:
        """Moves onto free cells: (B, A, 4) raw and published masks, (B, A) stuck.

        ``free`` (B, cells + 1) ends with an always-occupied sentinel column that off-lattice
        neighbours (index -1 in ``nb (B, A, 4)``) hit. A stuck agent (no legal move) gets an
        all-true published mask and stays whatever it picks; its raw mask is all false.
        """
        raw = free[self._b3, nb]
        stuck = ~raw.any(axis=-1)
        return raw, raw | stuck[..., None], stuck

    def _forced_return(self) -> BoolArray:
        """Leaders whose energy would not cover one more slot plus the flight home afterwards."""
        d_next = self._depot_distance() + self._leader_move
        need = self.E_slot_max + self._ret_factor * self.P_fly * d_next / self.sc.v
        return self.energy < need

    def _depot_distance(self) -> FloatArray:
        xy = self.leader_xy()
        return np.hypot(xy[..., 0] - self.sc.depot[0], xy[..., 1] - self.sc.depot[1])

    def _resync_positions(self) -> None:
        """Position attributes were rebound since the last refresh: new positions, old masks."""
        self._load_positions()
        # A move off the (new) lattice never happens, whatever the stale mask said.
        self._nb_lt = self._nb_L[self._lflat]
        self._raw_lt = self._raw_lt & (self._nb_lt >= 0)
        if self.sc.no_swarm:
            self._nb_ft = self._nb_L[self._fflat]
        else:
            self._nb_ft = self._nb_F[self._fkey]
        self._raw_ft = self._raw_ft & (self._nb_ft >= 0)
        self._d_ret = self._dret_tab[self._lflat]

    # -------------------------------------------------------------------- step
    def _check_actions(self, actions: dict[str, np.ndarray]) -> list[IntArray]:
        """Validate the actions; returns them as int64 (B, A) arrays in ``ACTION_KEYS`` order."""
        try:
            arrays = [actions[k] for k in ACTION_KEYS]
        except KeyError:
            missing = [k for k in ACTION_KEYS if k not in actions]
            raise ValueError(
                f"actions missing key(s) {missing}; need {sorted(ACTION_KEYS)}"
            ) from None
        for i, key in enumerate(ACTION_KEYS):
            a = arrays[i]
            if not isinstance(a, np.ndarray):
                a = arrays[i] = np.asarray(a)
            if a.shape != self._action_shapes[key]:
                raise ValueError(
                    f"action '{key}' has shape {a.shape}, expected {self._action_shapes[key]}"
                )
            if a.dtype.kind not in "iu":
                raise ValueError(f"action '{key}' must hold integers, got dtype {a.dtype}")
        # One range check: negative values wrap to huge unsigned ones.
        flat = np.concatenate(arrays, axis=1, dtype=np.int64, casting="unsafe")
        if (flat.view(np.uint64) >= self._action_sizes).any():
            for key, a in zip(ACTION_KEYS, arrays):
                n = self._action_n[key]
                if a.min() < 0 or a.max() >= n:
                    bad = a[(a < 0) | (a >= n)].ravel()[0]
                    raise ValueError(f"action '{key}'={bad} is outside its space [0, {n - 1}]")
        return [flat[:, cols] for cols in self._action_cols]

    def step(
        self, actions: dict[str, np.ndarray], requests: IntArray | None = None
    ) -> dict[str, np.ndarray]:
        """Execute one slot in every environment; returns (and stores) the slot record.

        ``requests`` (B,K) optionally replaces this slot's random demand: a task type per device,
        or -1 for no request (tests and reference implementations use it; the RNG still advances).
        """
        a_er, a_ap, a_lt, a_dc, a_ft, a_td = self._check_actions(actions)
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
        lc0, fo0, lo0 = self._synced
        if self.leader_cell is not lc0 or self.follower_off is not fo0 or self.leader_of is not lo0:
            self._resync_positions()
        sc, B, M, N, C = self.sc, self.B, self.M, self.N, self.C
        b, masks = self._b, self.masks
        leader_of = self.leader_of

        # --- ER: return decisions (forced returns override a "stay").
        forced = self._forced & (a_er == 0)  # also the refused ER actions (mask_er)
        eps = (a_er == 1) | self._forced
        d_ret = self._d_ret

        # --- LT: leader moves (lowest index wins a contested grid).
        old_lflat = self._lflat
        ia = self._iaM + a_lt  # flat (leader, move) index into the (B, M, 4) caches
        lt_ok = masks["mask_lt"].ravel()[ia]
        refused = (forced | ~(lt_ok | eps)).sum(axis=1)
        mover = self._raw_lt.ravel()[ia] & ~eps  # legal, free and not stuck
        target = self._nb_lt.ravel()[ia]
        lost = _claimed_before(np.where(mover, target, self._neg_M)) & mover
        conflicts = lost.sum(axis=1)
        mover ^= lost
        new_lflat = np.where(mover, target, old_lflat)
        # 0 stays, 1 moves, 2 returns: dist_L, t_hov_L and E^pro_L (eq. 7) from __init__ tables.
        motion = np.where(eps, 2, mover.view(np.int8))

        # --- DC and FT: follower clustering and moves.
        ib = self._iaN + a_ft  # flat (follower, move) index into the (B, N, 4) caches
        ft_ok = masks["mask_ft"].ravel()[ib]
        fmover = self._raw_ft.ravel()[ib]  # legal, free and not stuck
        ftarget = self._nb_ft.ravel()[ib]
        if sc.no_swarm:
            # One refusal per follower with a masked flat action (DC switch, TD = 1, or FT).
            refused += ((a_dc != leader_of) | (a_td != 0) | ~ft_ok).sum(axis=1)
            # Leaders (index 0..M-1) have priority over followers for a contested cell.
            key_l = np.where(mover, new_lflat, self._neg_M)
            key_f = np.where(fmover, ftarget, self._neg_big_N)
            lost = _claimed_before(np.concatenate([key_l, key_f], axis=1))[:, M:] & fmover
            conflicts += lost.sum(axis=1)
            fmover ^= lost
            new_fflat = np.where(fmover, ftarget, self._fflat)
            new_off = self._xy_L[new_fflat]
            new_leader_of = leader_of
            switch = np.zeros((B, N), dtype=bool)
            td = np.zeros((B, N), dtype=bool)
        else:
            L2 = self.L**2
            dc_ok = masks["mask_dc"].ravel()[self._iaNM + a_dc]
            attempt = a_dc != leader_of  # a switch attempt skips FT, refused or not
            # One refusal per follower: a masked switch, or a masked FT when staying.
            refused += N - np.where(attempt, dc_ok, ft_ok).sum(axis=1)
            want = dc_ok & attempt
            dkey = np.where(want, a_dc * L2 + self._okey, self._neg_N)
            lost = _claimed_before(dkey) & want
            conflicts += lost.sum(axis=1)
            want ^= lost
            # Constraint (10): a swarm whose members would all leave keeps its highest-index leaver.
            leaving = np.bincount(
                self._flat_lo, weights=want.ravel(), minlength=B * M
            ).reshape(B, M)
            emptied = (leaving >= self._size).ravel()[self._flat_lo].reshape(B, N) & want
            if emptied.any():
                last = _last_of_group(emptied, leader_of, M)
                conflicts += last.sum(axis=1)
                want &= ~last
            switch = want
            new_leader_of = np.where(switch, a_dc, leader_of)
            # FT for followers that stay in their swarm; arrivals claim their cells first.
            fmover &= ~attempt
            arrive_key = np.where(switch, dkey, self._neg_N)
            move_key = np.where(fmover, ftarget, self._neg_big_N)
            lost = _claimed_before(np.concatenate([arrive_key, move_key], axis=1))[:, N:] & fmover
            conflicts += lost.sum(axis=1)
            fmover ^= lost
            new_fkey = np.where(switch, dkey, np.where(fmover, ftarget, self._fkey))
            new_off = self._off_of_fkey[new_fkey]
            new_okey = new_fkey - new_leader_of * L2
            td = a_td == 1

        # --- commit positions; flight distances and hover times.
        self.leader_cell = self._xy_L[new_lflat]
        self.leader_of = new_leader_of
        self.follower_off = new_off
        if sc.no_swarm:
            old_fpos = self._fflat
            self._set_positions(new_lflat, new_fflat, None)
            new_fpos = new_fflat
        else:
            old_fpos = self._gk
            self._set_positions(new_lflat, new_okey, new_leader_of)
            new_fpos = self._gk
        leader_xy = self._lxy_tab[new_lflat]
        follower_xy = self._fxy_tab[new_fpos]
        new_follower_cell = self._fc_tab[new_fpos] if not sc.no_swarm else new_off
        old_follower_cell = self._fc_tab[old_fpos] if not sc.no_swarm else fo0
        step_xy = (new_follower_cell - old_follower_cell) * sc.q
        dist_F = np.hypot(step_xy[..., 0], step_xy[..., 1])
        if sc.follower_motion == "literal":
            new_lxy = leader_xy[b, new_leader_of]
            old_fxy = self._fxy_tab[old_fpos]
            d_mn = np.hypot(*np.moveaxis(old_fxy - new_lxy, -1, 0))
            dist_F = sc.q + np.where(switch, d_mn, 0.0)
        t_hov_F = physics.hover_time(dist_F, sc.v, sc.tau)
        dist_L = self._dist_L_tab[motion]
        t_hov_L = self._thov_L_tab[motion]  # physics.hover_time; 0 when returning

        # --- demand: requests of this slot.
        u = self.rng.random((2, B, self.K))
        requesting = u[0] < sc.p_request
        rank = self.zipf_cdf.searchsorted(u[1], side="right")
        rtype = self.popularity[b, np.minimum(rank, C - 1)]
        requests = np.where(requesting, rtype, -1)
        if requests_override is not None:
            requests = requests_override
            requesting = requests >= 0

        # --- who serves whom: the UAV whose small cell holds the device.
        n_srv = self._n_srv
        G2 = self.Gc**2
        cellmap = np.full((B, G2 + 1), -1, dtype=np.int64)  # last column: devices outside
        if sc.no_swarm:
            cellmap[b, new_fflat] = M + self._iN
            cellmap[b, new_lflat] = np.where(eps, -1, self._iM)
        else:
            cellmap[b, self._fflat_tab[new_fpos]] = self._iN
        served_by = cellmap.ravel()[self._dev_map].reshape(B, self.K)
        active = requesting & (served_by >= 0)
        act = np.flatnonzero(active)  # flat (env, device) indices of served requests
        flat_srv = served_by.ravel()[act]
        if B > 1:
            flat_srv += self._boff_K[act]
        if sc.no_swarm:
            rx = np.where(served_by < M, self._rx_L, self.gain_F * sc.p_I).ravel()[act]
            t_hov_srv = np.concatenate([t_hov_L, t_hov_F], axis=1)
            omega_srv = np.concatenate([self.omega_L, self.omega_F], axis=1)
        else:
            rx = self._rx_F[act]
            t_hov_srv = t_hov_F
            omega_srv = self.omega_F
        # Eq. (1): all requesting devices of G_n interfere, each with its own gain.
        total = np.bincount(flat_srv, weights=rx, minlength=B * n_srv)
        gamma = physics.sinr(rx, total[flat_srv] - rx, sc.noise_w)
        rate = physics.shannon_rate(sc.B, gamma)
        t_off = sc.kappa / rate  # eq. (3)
        received = t_off <= t_hov_srv.ravel()[flat_srv]  # a request slower than hover is lost
        srv_rec = flat_srv[received]
        best_rate = np.zeros(B * n_srv)
        np.maximum.at(best_rate, srv_rec, rate[received])
        # min T_off over received requests = kappa / best rate (0 when none was received).
        min_t_off = np.divide(
            sc.kappa, best_rate, out=np.zeros(B * n_srv), where=best_rate > 0
        ).reshape(B, n_srv)
        cnt = np.bincount(
            srv_rec * C + requests.ravel()[act][received], minlength=B * n_srv * C
        ).reshape(B, n_srv, C)
        held = cnt * omega_srv
        local_bits = held.sum(axis=2) * sc.kappa

        # --- eq. (5)-(6): processing at followers and leaders (delegation).
        cap_srv = self._cap_srv if sc.no_swarm else sc.f_F
        capacity = cap_srv * np.maximum(0.0, t_hov_srv - min_t_off)
        task_srv = np.minimum(local_bits, capacity)
        omega_F = self.omega_F
        if sc.no_swarm:
            phi_nc = np.zeros((B, N, C), dtype=bool)
            t_dele = np.zeros((B, N, C))
            drop_leader_no_app = np.zeros(B, dtype=np.int64)
            task_L = np.where(eps, 0.0, task_srv[:, :M])
            overflow_L = local_bits[:, :M] - task_srv[:, :M]
            task_F = task_srv[:, M:]
            overflow_F = local_bits[:, M:] - task_F
            drop_no_app = (cnt * ~omega_srv).sum(axis=(1, 2))
        else:
            task_F = task_srv
            overflow_F = local_bits - task_F
            not_held = ~omega_F
            leader_away = eps[b, new_leader_of]
            phi_nc = (td & ~leader_away)[..., None] & not_held & (cnt > 0)
            n_dele = cnt * phi_nc
            dele_bits = n_dele * sc.kappa
            r_mn = self._rmn_tab[new_fpos]  # eq. (2) rate to the leader, tabulated per cell
            # Eq. (4), physics.transfer_time: delegated bits / rate, 0 s when nothing is sent.
            t_dele = np.divide(dele_bits, r_mn[..., None], out=np.zeros((B, N, C)), where=phi_nc)
            omega_of = self.omega_L[b, new_leader_of]
            leader_bits = (dele_bits * omega_of).sum(axis=2)
            drop_leader_no_app = (n_dele * ~omega_of).sum(axis=(1, 2))
            drop_no_app = (cnt * not_held - n_dele).sum(axis=(1, 2))  # phi_nc only where not held
            vol_L = np.bincount(
                self._flat_lo, weights=leader_bits.ravel(), minlength=B * M
            ).reshape(B, M)
            min_td_n = np.where(phi_nc, t_dele, np.inf).min(axis=2)
            of_m = new_leader_of[:, None, :] == self._arM3  # (B, M, N): delta
            min_td = np.where(of_m, min_td_n[:, None, :], np.inf).min(axis=2)
            min_td = np.where(min_td < np.inf, min_td, 0.0)
            cap_L = sc.f_L * np.maximum(0.0, t_hov_L - min_td)
            task_L = np.where(eps, 0.0, np.minimum(vol_L, cap_L))
            overflow_L = np.where(eps, 0.0, vol_L - task_L)

        # --- energies (eq. 7-8 and the text). task_L is 0 for returning leaders.
        e_comp_L = physics.computing_energy(sc.xi, sc.f_L, task_L)
        e_pro_L = self._epro_L_tab[motion]  # physics.propulsion_energy, 0 when returning
        e_ret_L = np.where(eps, self._eret_tab[old_lflat], 0.0)
        e_comp_F = physics.computing_energy(sc.xi, sc.f_F, task_F)
        e_pro_F = physics.propulsion_energy(dist_F, t_hov_F, self.P_fly, self.P_hover, sc.v)
        e_tx_F = sc.p_F * t_dele.sum(axis=2)
        tasks = task_L.sum(axis=1) + task_F.sum(axis=1)
        energy = (e_comp_L + e_pro_L + e_ret_L).sum(axis=1) + (e_comp_F + e_pro_F).sum(axis=1)
        if sc.count_delegation_tx:
            energy = energy + e_tx_F.sum(axis=1)
        ee = np.divide(tasks, energy, out=np.zeros(B), where=energy > 0)

        # Constraint (11) read as (1 - eps): every type held by at least one hovering leader.
        qos_violated = ~((self.omega_L & ~eps[..., None]).any(axis=1).all(axis=1))

        delta = np.zeros((B, M, N), dtype=bool) if sc.no_swarm else of_m
        n_req = requesting.sum(axis=1)
        n_active = act.size if B == 1 else active.sum(axis=1)
        record = {
            "device_pos": self.device_pos,
            "requests": requests,
            "served_by": served_by,
            # a returning leader never moves, so this is also the grid centre it left from
            "leader_pos": leader_xy,
            "follower_pos": follower_xy,
            "delta": delta,
            "eps": eps,
            "phi": delta[..., None] & phi_nc[:, None],
            "omega_L": self.omega_L,
            "omega_F": self.omega_F,
            "dist_L": np.where(eps, d_ret, dist_L),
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
            "drop_unserved": n_req - n_active,
            "drop_lost": n_active - cnt.reshape(B, -1).sum(axis=1),  # cnt counts received ones
            "drop_no_app": drop_no_app,
            "drop_leader_no_app": drop_leader_no_app,
            "overflow_L": overflow_L,
            "overflow_F": overflow_F,
            "forced_return": forced,
            "n_forced_returns": forced.sum(axis=1),
            "refused": refused,
            "conflicts": conflicts,
            "dc_switch": switch,
            "t_dele": t_dele,
            "e_tx_F": e_tx_F,
            "qos_violated": qos_violated,
            "tasks": tasks,
            "energy": energy,
        }

        # --- end of slot: batteries, placements (AP effective from t+1), popularity drift.
        self.energy = np.where(eps, float(sc.E_max), self.energy - e_comp_L - e_pro_L - e_ret_L)
        record["E_remain"] = self.energy
        self.placement_L = np.where(eps, a_ap, self.placement_L)
        self.omega_L = self.placements[self.placement_L]
        req_cell = self._dev_req[requesting if self._dev_all_inside else requesting & self._dev_inside]
        self.cell_requests = np.bincount(req_cell, minlength=B * G2).reshape(B, -1)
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


_LOWER: dict[int, BoolArray] = {}


def _claimed_before(keys: IntArray) -> BoolArray:
    """(B, A) True where a lower-index agent claims the same keys[b, a] in its env.

    Keys that must never conflict are given unique negative values by the caller.
    """
    B, A = keys.shape
    if A <= 64:  # pairwise is one vectorised op at small A
        lower = _LOWER.get(A)
        if lower is None:
            lower = _LOWER[A] = np.tri(A, A, -1, dtype=bool)  # lower[i, j]: j < i
        return ((keys[:, :, None] == keys[:, None, :]) & lower).any(axis=2)
    order = np.argsort(keys, axis=1, kind="stable")  # stable: ties keep index order
    b = np.arange(B)[:, None]
    sk = keys[b, order]
    later_sorted = np.zeros((B, A), dtype=bool)
    later_sorted[:, 1:] = sk[:, 1:] == sk[:, :-1]
    later = np.empty_like(later_sorted)
    later[b, order] = later_sorted
    return later


def _first_claims(keys: IntArray) -> BoolArray:
    """(B, A) True where agent a is the lowest-index agent claiming keys[b, a] in its env."""
    return ~_claimed_before(keys)


def _last_of_group(flag: BoolArray, group: IntArray, n_groups: int) -> BoolArray:
    """(B, A) True for the highest-index flagged agent of each group."""
    B, A = flag.shape
    b = np.arange(B)[:, None]
    idx = np.where(flag, np.arange(A)[None], -1)
    last = np.full((B, n_groups), -1, dtype=np.int64)
    np.maximum.at(last, (np.broadcast_to(b, (B, A)), group), idx)
    return flag & (last[b, group] == np.arange(A)[None])
