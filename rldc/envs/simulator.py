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


def placement_table(C: int, S: int) -> BoolArray:
    """All C(C, S) placements of S applications out of C types, as (P, C) booleans."""
    combos = np.array(list(itertools.combinations(range(C), S)), dtype=np.int64)
    table = np.zeros((len(combos), C), dtype=bool)
    table[np.arange(len(combos))[:, None], combos] = True
    return table


class Simulator:
    """B independent copies of one scenario, stepped together. Reproducible from ``seed``."""

    def __init__(
        self, scenario: Scenario | None = None, batch_size: int = 1, seed: int | None = None
    ):
        self.sc = (scenario or Scenario()).validate()
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r}: must be an integer >= 1")
        self.B = batch_size
        sc = self.sc
        self.M, self.N, self.K, self.C = sc.M, sc.N, sc.K, sc.C
        self._b = np.arange(batch_size)[:, None]  # batch index for fancy indexing (B, 1)
        self._b3 = self._b[:, :, None]
        self._neighbours: dict[int, IntArray] = {}
        self._action_n = {
            "er": 2, "ap": math.comb(sc.C, sc.S_L), "lt": 4, "dc": self.M, "ft": 4, "td": 2
        }  # fmt: skip
        self._action_shapes = {k: (batch_size, getattr(self, w)) for k, w in ACTION_KEYS.items()}
        self._action_sizes = np.concatenate(
            [np.full(getattr(self, w), self._action_n[k]) for k, w in ACTION_KEYS.items()]
        )[None]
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
        self.seed(seed)
        self.reset()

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
        self._update_masks()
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
        flat = (bidx * self.Gc * self.Gc + self.device_cell)[inside]
        self.cell_devices = np.bincount(flat, minlength=B * self.Gc**2).reshape(B, -1)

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

    def _update_masks(self) -> None:
        """Masks of the coming slot from the current positions (conflicts are resolved in step)."""
        sc, B, M, N = self.sc, self.B, self.M, self.N
        forced = self._forced_return()
        er = np.ones((B, M, 2), dtype=bool)
        er[..., 0] = ~forced
        if sc.no_swarm:
            occ = self._occupancy_global()
            lt, self._stuck_lt = self._move_mask(self.leader_cell, self.Gc, occ, None)
            ft, self._stuck_ft = self._move_mask(self.follower_off, self.Gc, occ, None)
            dc = np.zeros((B, N, M), dtype=bool)
            dc[np.arange(B)[:, None], np.arange(N), self.leader_of] = True
            td = np.zeros((B, N, 2), dtype=bool)
            td[..., 0] = True
        else:
            occ_l = np.full((B, sc.G * sc.G + 1), -1, dtype=np.int64)
            occ_l[:, -1] = M  # sentinel: off the lattice
            occ_l[self._b, self.leader_cell[..., 0] * sc.G + self.leader_cell[..., 1]] = self._iM
            lt, self._stuck_lt = self._move_mask(self.leader_cell, sc.G, occ_l, None)
            occ_f = self._occupancy_swarm()
            ft, self._stuck_ft = self._move_mask(self.follower_off, self.L, occ_f, self.leader_of)
            size = self._swarm_size()
            can_leave = size[self._b, self.leader_of] >= 2
            off_idx = self.follower_off[..., 0] * self.L + self.follower_off[..., 1]
            keys = np.arange(M)[None, None, :] * self.L**2 + off_idx[..., None]
            free = occ_f[self._b[:, :, None], keys] < 0
            dc = free & can_leave[..., None]
            dc[np.arange(B)[:, None], np.arange(N), self.leader_of] = True
            td = np.ones((B, N, 2), dtype=bool)
        self._forced = forced
        self.masks = {
            "mask_er": er,
            "mask_ap": np.ones((B, M, len(self.placements)), dtype=bool),
            "mask_lt": lt,
            "mask_dc": dc,
            "mask_ft": ft,
            "mask_td": td,
        }

    def _swarm_size(self) -> IntArray:
        B, M = self.B, self.M
        flat = (np.arange(B)[:, None] * M + self.leader_of).ravel()
        return np.bincount(flat, minlength=B * M).reshape(B, M)

    def _occupancy_swarm(self) -> IntArray:
        """(B, M*L*L + 1): follower occupying each (swarm, offset) cell, or -1; sentinel last."""
        B, M, L = self.B, self.M, self.L
        occ = np.full((B, M * L * L + 1), -1, dtype=np.int64)
        occ[:, -1] = self.N  # sentinel: off the lattice
        keys = self.leader_of * L * L + self.follower_off[..., 0] * L + self.follower_off[..., 1]
        occ[self._b, keys] = self._iN
        return occ

    def _occupancy_global(self) -> IntArray:
        """(B, Gc*Gc + 1) no_swarm occupancy: UAV (leaders first) or -1; sentinel last."""
        occ = np.full((self.B, self.Gc * self.Gc + 1), -1, dtype=np.int64)
        occ[:, -1] = self.M + self.N  # sentinel: off the lattice
        cells = np.concatenate([self.leader_cell, self.follower_off], axis=1)
        occ[self._b, cells[..., 0] * self.Gc + cells[..., 1]] = np.arange(self.M + self.N)[None]
        return occ

    def _neighbour_table(self, side: int) -> IntArray:
        """(side*side, 4) flat index of each cell's neighbour per move, or -1 off the lattice."""
        nb = self._neighbours.get(side)
        if nb is None:
            xy = np.stack(np.divmod(np.arange(side * side), side), axis=-1)
            t = xy[:, None, :] + MOVES[None]
            inside = ((t >= 0) & (t < side)).all(axis=-1)
            nb = np.where(inside, t[..., 0] * side + t[..., 1], -1)
            self._neighbours[side] = nb
        return nb

    def _move_mask(
        self, cell: IntArray, side: int, occ: IntArray, group: IntArray | None
    ) -> tuple[BoolArray, BoolArray]:
        """(B, A, 4) moves that stay on a side x side lattice onto a free cell; (B, A) stuck.

        ``occ`` holds -1 for free cells plus one last always-occupied sentinel column that
        off-lattice targets (index -1) hit. ``group`` (B, A) selects a sub-lattice (a swarm).
        A stuck agent (no legal move) gets an all-true mask and stays whatever it picks.
        """
        idx = self._neighbour_table(side)[cell[..., 0] * side + cell[..., 1]]
        if group is not None:
            idx = np.where(idx >= 0, idx + group[..., None] * side * side, -1)
        mask = occ[self._b3, idx] < 0
        stuck = ~mask.any(axis=-1)
        if stuck.any():
            mask[stuck] = True
        return mask, stuck

    def _forced_return(self) -> BoolArray:
        """Leaders whose energy would not cover one more slot plus the flight home afterwards."""
        d_next = self._depot_distance() + self._leader_move
        need = self.E_slot_max + self._ret_factor * self.P_fly * d_next / self.sc.v
        return self.energy < need

    def _depot_distance(self) -> FloatArray:
        xy = self.leader_xy()
        return np.hypot(xy[..., 0] - self.sc.depot[0], xy[..., 1] - self.sc.depot[1])

    # -------------------------------------------------------------------- step
    def _check_actions(self, actions: dict[str, np.ndarray]) -> dict[str, IntArray]:
        missing = [k for k in ACTION_KEYS if k not in actions]
        if missing:
            raise ValueError(f"actions missing key(s) {missing}; need {sorted(ACTION_KEYS)}")
        out = {}
        for key in ACTION_KEYS:
            a = actions[key]
            if not isinstance(a, np.ndarray):
                a = np.asarray(a)
            if a.shape != self._action_shapes[key]:
                raise ValueError(
                    f"action '{key}' has shape {a.shape}, expected {self._action_shapes[key]}"
                )
            if a.dtype.kind not in "iu":
                raise ValueError(f"action '{key}' must hold integers, got dtype {a.dtype}")
            out[key] = a
        flat = np.concatenate([out[k].reshape(self.B, -1) for k in ACTION_KEYS], axis=1)
        if ((flat < 0) | (flat >= self._action_sizes)).any():
            for key in ACTION_KEYS:
                a, n = out[key], self._action_n[key]
                if a.min() < 0 or a.max() >= n:
                    bad = a[(a < 0) | (a >= n)].ravel()[0]
                    raise ValueError(f"action '{key}'={bad} is outside its space [0, {n - 1}]")
        return out

    def step(
        self, actions: dict[str, np.ndarray], requests: IntArray | None = None
    ) -> dict[str, np.ndarray]:
        """Execute one slot in every environment; returns (and stores) the slot record.

        ``requests`` (B,K) optionally replaces this slot's random demand: a task type per device,
        or -1 for no request (tests and reference implementations use it; the RNG still advances).
        """
        a = self._check_actions(actions)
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
        sc, B, M, N, C = self.sc, self.B, self.M, self.N, self.C
        bM = np.arange(B)[:, None]
        masks = self.masks
        refused = np.zeros(B, dtype=np.int64)

        # --- ER: return decisions (forced returns override a "stay").
        er_ok = masks["mask_er"][self._b, self._iM, a["er"]]
        refused += (~er_ok).sum(axis=1)
        forced = self._forced & (a["er"] == 0)
        eps = (a["er"] == 1) | self._forced
        d_ret = self._depot_distance()

        # --- LT: leader moves (lowest index wins a contested grid).
        old_leader_cell = self.leader_cell
        old_follower_cell = self.follower_cell()
        lt_ok = masks["mask_lt"][self._b, self._iM, a["lt"]]
        refused += (~lt_ok & ~eps).sum(axis=1)
        target = old_leader_cell + MOVES[a["lt"]]
        lattice = self.Gc if sc.no_swarm else sc.G
        inside = ((target >= 0) & (target < lattice)).all(axis=-1)
        mover = ~eps & lt_ok & inside & ~self._stuck_lt
        tkey = np.where(mover, target[..., 0] * lattice + target[..., 1], -1 - np.arange(M))
        won = _first_claims(tkey)
        conflicts = (mover & ~won).sum(axis=1)
        mover &= won
        new_leader_cell = np.where(mover[..., None], target, old_leader_cell)
        dist_L = np.where(mover, self._leader_move, 0.0)

        # --- DC and FT: follower clustering and moves.
        new_leader_of = self.leader_of
        switch = np.zeros((B, N), dtype=bool)
        ft_ok = masks["mask_ft"][self._b, self._iN, a["ft"]]
        if sc.no_swarm:
            # One refusal per follower with a masked flat action (DC switch, TD = 1, or FT).
            refused += ((a["dc"] != self.leader_of) | (a["td"] != 0) | ~ft_ok).sum(axis=1)
            target_f = self.follower_off + MOVES[a["ft"]]
            inside_f = ((target_f >= 0) & (target_f < self.Gc)).all(axis=-1)
            fmover = ft_ok & inside_f & ~self._stuck_ft
            key_f = np.where(
                fmover, target_f[..., 0] * self.Gc + target_f[..., 1], -(10**9) - np.arange(N)
            )
            # Leaders (index 0..M-1) have priority over followers for a contested cell.
            key_l = np.where(
                mover,
                new_leader_cell[..., 0] * self.Gc + new_leader_cell[..., 1],
                -1 - np.arange(M),
            )
            won_f = _first_claims(np.concatenate([key_l, key_f], axis=1))[:, M:]
            conflicts += (fmover & ~won_f).sum(axis=1)
            fmover &= won_f
            new_off = np.where(fmover[..., None], target_f, self.follower_off)
            td = np.zeros((B, N), dtype=bool)
        else:
            dc_ok = masks["mask_dc"][self._b, self._iN, a["dc"]]
            attempt = a["dc"] != self.leader_of  # a switch attempt skips FT, refused or not
            # One refusal per follower: a masked switch, or a masked FT when staying.
            refused += ((attempt & ~dc_ok) | (~attempt & ~ft_ok)).sum(axis=1)
            want = dc_ok & attempt
            L2 = self.L**2
            off_idx = self.follower_off[..., 0] * self.L + self.follower_off[..., 1]
            dkey = np.where(want, a["dc"] * L2 + off_idx, -1 - np.arange(N))
            won_d = _first_claims(dkey)
            conflicts += (want & ~won_d).sum(axis=1)
            want &= won_d
            # Constraint (10): a swarm whose members would all leave keeps its highest-index leaver.
            size = self._swarm_size()
            flat_lo = (bM * M + self.leader_of).ravel()
            leaving = np.bincount(flat_lo, weights=want.ravel(), minlength=B * M).reshape(B, M)
            emptied = (leaving >= size)[self._b, self.leader_of] & want
            if emptied.any():
                last = _last_of_group(emptied, self.leader_of, M)
                conflicts += last.sum(axis=1)
                want &= ~last
            switch = want
            new_leader_of = np.where(switch, a["dc"], self.leader_of)
            # FT for followers that stay in their swarm; arrivals claim their cells first.
            target_f = self.follower_off + MOVES[a["ft"]]
            inside_f = ((target_f >= 0) & (target_f < self.L)).all(axis=-1)
            fmover = ~attempt & ft_ok & inside_f & ~self._stuck_ft
            arrive_key = np.where(switch, new_leader_of * L2 + off_idx, -1 - np.arange(N))
            move_key = np.where(
                fmover,
                self.leader_of * L2 + target_f[..., 0] * self.L + target_f[..., 1],
                -(10**9) - np.arange(N),
            )
            won_f = _first_claims(np.concatenate([arrive_key, move_key], axis=1))[:, N:]
            conflicts += (fmover & ~won_f).sum(axis=1)
            fmover &= won_f
            new_off = np.where(fmover[..., None], target_f, self.follower_off)
            td = a["td"] == 1

        # --- commit positions; flight distances and hover times.
        self.leader_cell = new_leader_cell
        self.leader_of = new_leader_of
        self.follower_off = new_off
        new_follower_cell = self.follower_cell()
        follower_xy = (new_follower_cell + 0.5) * sc.q
        leader_xy = self.leader_xy()
        step_xy = (new_follower_cell - old_follower_cell) * sc.q
        dist_F = np.hypot(step_xy[..., 0], step_xy[..., 1])
        if sc.follower_motion == "literal":
            new_lxy = leader_xy[self._b, new_leader_of]
            old_fxy = (old_follower_cell + 0.5) * sc.q
            d_mn = np.hypot(*np.moveaxis(old_fxy - new_lxy, -1, 0))
            dist_F = sc.q + np.where(switch, d_mn, 0.0)
        t_hov_F = physics.hover_time(dist_F, sc.v, sc.tau)
        t_hov_L = np.where(eps, 0.0, physics.hover_time(dist_L, sc.v, sc.tau))

        # --- demand: requests of this slot.
        u = self.rng.random((2, B, self.K))
        requesting = u[0] < sc.p_request
        rank = np.searchsorted(self.zipf_cdf, u[1], side="right")
        rtype = self.popularity[self._b, np.minimum(rank, C - 1)]
        requests = np.where(requesting, rtype, -1)
        if requests_override is not None:
            requests = requests_override
            requesting = requests >= 0

        # --- who serves whom: the UAV whose small cell holds the device.
        n_srv = M + N if sc.no_swarm else N
        cellmap = np.full((B, self.Gc * self.Gc), -1, dtype=np.int64)
        srv_cell = new_follower_cell[..., 0] * self.Gc + new_follower_cell[..., 1]
        cellmap[self._b, srv_cell] = (M if sc.no_swarm else 0) + self._iN
        if sc.no_swarm:
            lc = new_leader_cell[..., 0] * self.Gc + new_leader_cell[..., 1]
            cellmap[self._b, lc] = np.where(eps, -1, self._iM)
        dev_cell = np.maximum(self.device_cell, 0)
        served_by = np.where(self.device_cell >= 0, cellmap[self._b, dev_cell], -1)
        active = requesting & (served_by >= 0)
        if sc.no_swarm:
            gain = np.where(served_by < M, self.gain_L, self.gain_F)
            t_hov_srv = np.concatenate([t_hov_L, t_hov_F], axis=1)
            omega_srv = np.concatenate([self.omega_L, self.omega_F], axis=1)
        else:
            gain = self.gain_F
            t_hov_srv = t_hov_F
            omega_srv = self.omega_F
        # Eq. (1): all requesting devices of G_n interfere, each with its own gain.
        flat_srv = (bM * n_srv + np.maximum(served_by, 0))[active]
        rx = sc.p_I * gain[active]
        total = np.bincount(flat_srv, weights=rx, minlength=B * n_srv)
        gamma = physics.sinr(rx, total[flat_srv] - rx, sc.noise_w)
        rate = physics.shannon_rate(sc.B, gamma)
        t_off = sc.kappa / rate  # eq. (3)
        thov_flat = t_hov_srv.ravel()[flat_srv]
        received = t_off <= thov_flat  # a request slower than the hover time is lost
        best_rate = np.zeros(B * n_srv)
        np.maximum.at(best_rate, flat_srv[received], rate[received])
        with np.errstate(divide="ignore"):
            min_t_off = np.where(best_rate > 0, sc.kappa / best_rate, 0.0).reshape(B, n_srv)
        cnt = np.bincount(
            flat_srv[received] * C + requests[active][received], minlength=B * n_srv * C
        ).reshape(B, n_srv, C)
        held = cnt * omega_srv
        local_bits = held.sum(axis=2) * sc.kappa

        # --- eq. (5)-(6): processing at followers and leaders (delegation).
        cap_srv = (
            np.concatenate([np.full(M, sc.f_L), np.full(N, sc.f_F)]) if sc.no_swarm else sc.f_F
        )
        capacity = cap_srv * np.maximum(0.0, t_hov_srv - min_t_off)
        task_srv = np.minimum(local_bits, capacity)
        cnt_F = cnt[:, M:] if sc.no_swarm else cnt
        omega_F = self.omega_F
        phi_nc = np.zeros((B, N, C), dtype=bool)
        t_dele = np.zeros((B, N, C))
        task_L = np.zeros((B, M))
        overflow_L = np.zeros((B, M))
        drop_leader_no_app = np.zeros(B, dtype=np.int64)
        if sc.no_swarm:
            task_L = np.where(eps, 0.0, task_srv[:, :M])
            overflow_L = local_bits[:, :M] - task_srv[:, :M]
            task_F = task_srv[:, M:]
            overflow_F = local_bits[:, M:] - task_F
            drop_no_app = (cnt * ~omega_srv).sum(axis=(1, 2))
        else:
            task_F = task_srv
            overflow_F = local_bits - task_F
            leader_away = eps[self._b, new_leader_of]
            phi_nc = (td & ~leader_away)[..., None] & ~omega_F & (cnt_F > 0)
            dele_bits = cnt_F * phi_nc * sc.kappa
            h = follower_xy - leader_xy[self._b, new_leader_of]
            pl = physics.air_to_air_path_loss_db(
                np.hypot(h[..., 0], h[..., 1]), sc.H_L - sc.H_F, sc.f_c
            )
            r_mn = physics.shannon_rate(
                sc.B, physics.sinr(sc.p_F * physics.db_to_gain(pl), 0.0, sc.noise_w)
            )
            t_dele = physics.transfer_time(dele_bits, r_mn[..., None])  # eq. (4)
            omega_of = self.omega_L[self._b, new_leader_of]
            leader_bits = (dele_bits * omega_of).sum(axis=2)
            drop_leader_no_app = (cnt_F * phi_nc * ~omega_of).sum(axis=(1, 2))
            drop_no_app = (cnt_F * ~omega_F * ~phi_nc).sum(axis=(1, 2))
            flat_lo = (bM * M + new_leader_of).ravel()
            vol_L = np.bincount(flat_lo, weights=leader_bits.ravel(), minlength=B * M).reshape(B, M)
            min_td_n = np.where(phi_nc, t_dele, np.inf).min(axis=2)
            of_m = new_leader_of[:, None, :] == np.arange(M)[None, :, None]  # (B, M, N)
            min_td = np.where(of_m, min_td_n[:, None, :], np.inf).min(axis=2)
            min_td = np.where(np.isfinite(min_td), min_td, 0.0)
            cap_L = sc.f_L * np.maximum(0.0, t_hov_L - min_td)
            task_L = np.where(eps, 0.0, np.minimum(vol_L, cap_L))
            overflow_L = np.where(eps, 0.0, vol_L - task_L)

        # --- energies (eq. 7-8 and the text).
        e_comp_L = np.where(eps, 0.0, physics.computing_energy(sc.xi, sc.f_L, task_L))
        e_pro_L = np.where(
            eps, 0.0, physics.propulsion_energy(dist_L, t_hov_L, self.P_fly, self.P_hover, sc.v)
        )
        e_ret_L = np.where(eps, self._ret_factor * self.P_fly * d_ret / sc.v, 0.0)
        e_comp_F = physics.computing_energy(sc.xi, sc.f_F, task_F)
        e_pro_F = physics.propulsion_energy(dist_F, t_hov_F, self.P_fly, self.P_hover, sc.v)
        e_tx_F = sc.p_F * t_dele.sum(axis=2)
        tasks = task_L.sum(axis=1) + task_F.sum(axis=1)
        energy = (e_comp_L + e_pro_L + e_ret_L).sum(axis=1) + (e_comp_F + e_pro_F).sum(axis=1)
        if sc.count_delegation_tx:
            energy = energy + e_tx_F.sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ee = np.where(energy > 0, tasks / energy, 0.0)

        # Constraint (11) read as (1 - eps): every type held by at least one hovering leader.
        qos_violated = ~((self.omega_L & ~eps[..., None]).any(axis=1).all(axis=1))

        delta = np.zeros((B, M, N), dtype=bool)
        if not sc.no_swarm:
            delta[bM, new_leader_of, np.arange(N)] = True
        n_unserved = (requesting & (served_by < 0)).sum(axis=1)
        n_lost = active.sum(axis=1) - _per_env(received, flat_srv, n_srv, B)
        record = {
            "device_pos": self.device_pos,
            "requests": requests,
            "served_by": served_by,
            "leader_pos": np.where(
                eps[..., None], (old_leader_cell + 0.5) * (sc.q if sc.no_swarm else sc.l), leader_xy
            ),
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
            "drop_unserved": n_unserved,
            "drop_lost": n_lost,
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
        self.placement_L = np.where(eps, a["ap"], self.placement_L)
        self.omega_L = self.placements[self.placement_L]
        self.cell_requests = np.bincount(
            (bM * self.Gc**2 + dev_cell)[requesting & (self.device_cell >= 0)],
            minlength=B * self.Gc**2,
        ).reshape(B, -1)
        self.t += 1
        if self.t % sc.shift_every == 0:
            self.popularity = np.argsort(self.rng.random((B, C)), axis=1)
        self._update_masks()
        self.slot_record = record
        return record

    @property
    def done(self) -> bool:
        """True once T slots of the episode have been played."""
        return self.t >= self.sc.T


_LOWER: dict[int, BoolArray] = {}


def _first_claims(keys: IntArray) -> BoolArray:
    """(B, A) True where agent a is the lowest-index agent claiming keys[b, a] in its env.

    Keys that must never conflict are given unique negative values by the caller.
    """
    B, A = keys.shape
    if A <= 64:  # pairwise is one vectorised op at small A
        lower = _LOWER.get(A)
        if lower is None:
            lower = _LOWER[A] = np.tri(A, A, -1, dtype=bool)  # lower[i, j]: j < i
        return ~((keys[:, :, None] == keys[:, None, :]) & lower).any(axis=2)
    order = np.argsort(keys, axis=1, kind="stable")  # stable: ties keep index order
    b = np.arange(B)[:, None]
    sk = keys[b, order]
    first_sorted = np.ones((B, A), dtype=bool)
    first_sorted[:, 1:] = sk[:, 1:] != sk[:, :-1]
    first = np.empty_like(first_sorted)
    first[b, order] = first_sorted
    return first


def _last_of_group(flag: BoolArray, group: IntArray, n_groups: int) -> BoolArray:
    """(B, A) True for the highest-index flagged agent of each group."""
    B, A = flag.shape
    b = np.arange(B)[:, None]
    idx = np.where(flag, np.arange(A)[None], -1)
    last = np.full((B, n_groups), -1, dtype=np.int64)
    np.maximum.at(last, (np.broadcast_to(b, (B, A)), group), idx)
    return flag & (last[b, group] == np.arange(A)[None])


def _per_env(flags: BoolArray, flat_srv: IntArray, n_srv: int, B: int) -> IntArray:
    """Count True flags per environment given each entry's flat server index."""
    return np.bincount(flat_srv[flags] // n_srv, minlength=B)
