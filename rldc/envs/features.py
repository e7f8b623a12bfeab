"""Per-decision feature vectors for the deep learners (float32, ``(B, n_agents, F)``).

The paper's tabular states (leader positions of all leaders, delta, ...) grow with M, N and are
hopeless as network inputs at scale. :class:`FeatureEncoder` replaces them with egocentric,
normalised features whose size does not depend on K, does not depend on M or N for five of the
six decisions, and grows linearly in M for DC (whose action space is M: one block of per-leader
features, aligned with the action index). Every feature and its size is listed in docs/deep.md;
:meth:`FeatureEncoder.layout` returns the same list (block name, size) per decision.

Inputs: only the observation dict of :meth:`rldc.sim.simulator.Simulator.observe` plus the
scenario's static constants (geometry, battery, propulsion power of a move). No hidden
simulator state (popularity ranking, this slot's request types) is read.

Maps. Two lattices are used: the *leader lattice* (the G x G large grids; in ``no_swarm`` mode
leaders sit on the Gc x Gc small cells) and the *small-cell lattice* (Gc x Gc). On each, three
channels are built per environment:

* ``dev``: ``log1p(devices / expected)``, expected = K q^2 / W^2 per small cell (times
  (l/q)^2 per large grid) -- 0.69 at the mean density for any K;
* ``req``: ``log1p(last slot's requests / (expected * p_request))``;
* ``occ``: occupancy by another UAV (leaders on the leader lattice; followers, and in
  ``no_swarm`` also leaders, on the small-cell lattice).

An agent sees a *fine* (2r+1) x (2r+1) window of its lattice centred on itself (r = ``view``;
cells off the lattice read 0 and carry ``valid`` = 0) and a *coarse* 3 x 3 ring of blocks of
(2r+1) x (2r+1) leader-lattice cells (the centre block is the leader's fine window): the
normalised mean of each channel over the block's on-lattice cells plus the block's on-lattice
fraction. Block sums come from one integral image of the leader lattice (the device part is
cached per episode), so no loop over agents, cells or devices is needed. A follower's coarse
view is its leader's (in ``no_swarm`` mode, where followers roam the whole region, its own on
the small-cell lattice); no integral image of the Gc x Gc small-cell lattice is ever needed in
swarm mode, which keeps the per-slot cost low at K = 50,000.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from rldc.model.decisions import FOLLOWER_DECISIONS, LEADER_DECISIONS
from rldc.sim.plan import planned_cells
from rldc.sim.simulator import Simulator

__all__ = ["EncoderCache", "FeatureEncoder"]

F32 = np.float32
Block = tuple[str, int]


def _pack(parts: list[NDArray], lead: tuple[int, int]) -> NDArray:
    """Write (B, A, k) parts (broadcast, any dtype) side by side into one float32 array."""
    sizes = [p.shape[-1] for p in parts]
    out = np.empty((*lead, sum(sizes)), dtype=F32)
    at = 0
    for p, k in zip(parts, sizes):
        out[..., at : at + k] = p
        at += k
    return out


class FeatureEncoder:
    """Feature vectors of the six decisions for one simulator's scenario.

    ``encoder(obs)`` returns ``{decision: (B, n_agents, F_decision) float32}``; the three leader
    decisions share one array, FT and TD share another (they are never written to).
    """

    def __init__(self, sim: Simulator, view: int = 2) -> None:
        if isinstance(view, bool) or not isinstance(view, int) or view < 0:
            raise ValueError(f"view={view!r}: must be an integer >= 0")
        sc = sim.sc
        self.sc = sc
        self.M, self.N, self.C = sim.M, sim.N, sim.C
        self.r = view
        self.w = 2 * view + 1
        self.no_swarm = bool(sc.flat)
        self.Gc = sim.Gc
        self.Ls = sim.L  # small cells per large-grid side
        self.G = sc.G
        self.lead_side = self.Gc if self.no_swarm else self.G
        self.lead_m = sc.q if self.no_swarm else sc.l  # leader cell side (m)
        self.per = 1 if self.no_swarm else self.Ls  # small cells per leader cell side
        self.e_small = max(sc.K * sc.q**2 / sc.W**2, 1e-9)  # expected devices per small cell
        self.p_req = sc.p_request if sc.p_request > 0 else 1.0
        self.far = math.hypot(sc.W / 2.0, sc.W)
        self.n_levels = sc.energy_levels  # >= 1: validation keeps E_unit <= E_max
        # Per leader cell: depot distance and forced-return threshold (the simulator's tables).
        self.dret_tab, self.need_tab = sim.tab.dret, sim.tab.need
        # Followers' "own region": the swarm's L x L cells (the whole region in no_swarm mode).
        self.cells_swarm = self.Ls * self.Ls
        d = np.arange(-view, view + 1)
        self.fine = np.stack(np.meshgrid(d, d, indexing="ij"), axis=-1).reshape(-1, 2)
        c = np.arange(-1, 2)
        self.coarse = np.stack(np.meshgrid(c, c, indexing="ij"), axis=-1).reshape(-1, 2)
        self._static: tuple[object, NDArray, NDArray] | None = None  # cell_devices cache
        self._eye5 = np.eye(5)  # one-hot of the leader's planned move (4 = none)
        lay = self.layout()
        self.dims = {k: sum(n for _, n in v) for k, v in lay.items()}

    # ------------------------------------------------------------------------ layout
    def layout(self) -> dict[str, list[Block]]:
        """Per decision: the feature blocks in order, as (name, size)."""
        w2, C, M = self.w * self.w, self.C, self.M
        leader: list[Block] = [
            ("fine window: dev, req, occ, valid", 4 * w2),
            ("coarse 3x3 blocks: dev, req, occ, on-lattice fraction", 4 * 9),
            ("position x/W, y/W", 2),
            ("depot distance / far corner", 1),
            ("energy / E_max", 1),
            ("energy level / levels", 1),
            ("forced return (mask_er[0] false)", 1),
            ("energy margin / E_max", 1),
            ("omega_L own", C),
            ("other leaders holding each type / (M-1)", C),
            ("types held by no other leader / C", 1),
            ("own followers lacking each type / swarm size", C),
            ("swarm size / (l/q)^2", 1),
            ("swarm requests (log1p, normalised)", 1),
            ("delegable share of swarm requests", 1),
            ("t / T", 1),
            ("index / (M-1)", 1),
        ]
        follower: list[Block] = [
            ("fine window: dev, req, occ, own region", 4 * w2),
            ("coarse 3x3 blocks: dev, req, occ, on-lattice fraction", 4 * 9),
            ("offset in swarm / (l/q - 1)", 2),
            ("position x/W, y/W", 2),
            ("omega_F own", C),
            ("omega_L of its leader", C),
            ("delegable share (types it lacks and its leader holds) / C", 1),
            ("leader energy / E_max", 1),
            ("leader forced return", 1),
            ("leader swarm size / (l/q)^2", 1),
            ("distance to leader / l", 1),
            ("t / T", 1),
            ("index / (N-1)", 1),
            ("leader's planned move one-hot (+x, -x, +y, -y, none)", 5),
        ]
        dc = follower + [
            ("per leader: is current leader", M),
            ("per leader: distance / far corner", M),
            ("per leader: swarm size / (l/q)^2", M),
            ("per leader: its grid's dev", M),
            ("per leader: its grid's req", M),
            ("per leader: energy / E_max", M),
            ("per leader: forced return", M),
            ("per leader: delegable share / C", M),
            ("per leader: mask_dc", M),
        ]
        # The leader decisions share one vector; FT and TD another; DC adds M per-leader blocks.
        return {**dict.fromkeys(LEADER_DECISIONS, leader),
                **dict.fromkeys(FOLLOWER_DECISIONS, follower), "dc": dc}  # fmt: skip

    def slices(self, decision: str) -> dict[str, slice]:
        """Where each named block of :meth:`layout` sits in the decision's feature vector."""
        out, at = {}, 0
        for name, n in self.layout()[decision]:
            out[name] = slice(at, at + n)
            at += n
        return out

    # -------------------------------------------------------------------------- maps
    def _lead_counts(self, counts: NDArray) -> NDArray:
        """(B, Gc*Gc) small-cell counts -> (B, S*S) counts on the leader lattice."""
        if self.no_swarm:
            return counts
        B, Gc, G, L = counts.shape[0], self.Gc, self.G, self.Ls
        g = G * L
        rows = counts.reshape(B, Gc, Gc)[:, :g, :g].reshape(B, G, L, g).sum(axis=2)
        return rows.reshape(B, G, G, L).sum(axis=3).reshape(B, G * G)  # (2x faster than (2, 4))

    def _integral(self, maps: list[NDArray], side: int) -> NDArray:
        """Integral image of (B, side*side) maps -> (B*(side+1)^2, Ch) float64, rows flat."""
        B = maps[0].shape[0]
        out = np.zeros((B, side + 1, side + 1, len(maps)))
        for k, m in enumerate(maps):
            out[:, 1:, 1:, k] = m.reshape(B, side, side)
        np.cumsum(out, axis=1, out=out)
        np.cumsum(out, axis=2, out=out)
        return out.reshape(-1, len(maps))

    def _fine(
        self, maps: list[NDArray], centre: NDArray, side: int
    ) -> tuple[list[NDArray], NDArray, NDArray]:
        """Window of raw map values [(B,A,w2)], on-lattice flags (B,A,w2), cell coords."""
        B = centre.shape[0]
        xy = centre[:, :, None, :] + self.fine[None, None]  # (B, A, w2, 2)
        valid = ((xy >= 0) & (xy < side)).all(axis=-1)
        cx = np.clip(xy[..., 0], 0, side - 1)
        cy = np.clip(xy[..., 1], 0, side - 1)
        flat = (np.arange(B)[:, None, None] * side + cx) * side + cy
        vals = [np.where(valid, np.take(m, flat), 0) for m in maps]
        return vals, valid, xy

    def _coarse(self, integ: NDArray, centre: NDArray, side: int) -> tuple[NDArray, NDArray]:
        """Means of each channel over the 3x3 blocks (B,A,9,Ch) and on-lattice fraction."""
        B = centre.shape[0]
        r, w = self.r, self.w
        lo = centre[:, :, None, :] + self.coarse[None, None] * w - r  # (B, A, 9, 2)
        x0 = np.clip(lo[..., 0], 0, side)
        y0 = np.clip(lo[..., 1], 0, side)
        x1 = np.clip(lo[..., 0] + w, 0, side)
        y1 = np.clip(lo[..., 1] + w, 0, side)
        base = np.arange(B)[:, None, None] * (side + 1)
        s1 = side + 1

        def at(x: NDArray, y: NDArray) -> NDArray:
            return np.take(integ, ((base + x) * s1 + y).ravel(), axis=0)

        tot = at(x1, y1) - at(x0, y1) - at(x1, y0) + at(x0, y0)
        n = ((x1 - x0) * (y1 - y0)).astype(np.float64)
        mean = np.maximum(tot.reshape(*n.shape, -1), 0.0) / np.maximum(n, 1.0)[..., None]
        return mean, n / (w * w)

    def _dev_lead(self, cell_devices: NDArray) -> tuple[NDArray, NDArray]:
        """Devices on the leader lattice and their integral (static per episode: cached)."""
        st = self._static
        if st is not None and st[0] is cell_devices:
            return st[1], st[2]
        dev_l = self._lead_counts(cell_devices)
        integ = self._integral([dev_l], self.lead_side)
        self._static = (cell_devices, dev_l, integ)
        return dev_l, integ

    def _view(
        self, dev: NDArray, req: NDArray, occ: NDArray, centre: NDArray, side: int, per: int
    ) -> tuple[NDArray, NDArray, NDArray]:
        """Fine window (B,A,w2,3) of normalised dev, req, occ; on-lattice flags; cell coords.
        ``per``: small cells per lattice cell side (normalises the counts)."""
        (d, q, o), valid, xy = self._fine([dev, req, occ], centre, side)
        e = self.e_small * per * per
        fine = np.stack(
            [np.log1p(d / e), np.log1p(q / (e * self.p_req)), o.astype(np.float64)], axis=-1
        )
        return fine, valid, xy

    def _coarse_view(self, integ: NDArray, centre: NDArray, side: int, per: int) -> NDArray:
        """Coarse view (B, A, 9*4): log1p-normalised dev, req means, occupancy, on-lattice."""
        mean, frac = self._coarse(integ, centre, side)
        e = self.e_small * per * per
        out = np.stack(
            [
                np.log1p(mean[..., 0] / e),
                np.log1p(mean[..., 1] / (e * self.p_req)),
                mean[..., 2],
                frac,
            ],
            axis=-1,
        )
        return out.reshape(*centre.shape[:2], -1)

    # -------------------------------------------------------------------------- encode
    def __call__(self, obs: dict[str, NDArray], role: str | None = None) -> dict[str, NDArray]:
        """Features of one role's decisions ("leader", "follower") or of all six (None).

        Followers read ``obs["leader_next_cell"]`` when present (the coordinator sets it:
        leaders act first) and see the cells their swarm is heading for; without it, where
        they are, with the planned move "none"."""
        lead, foll, dc_extra = self.encode(obs, role)
        out: dict[str, NDArray] = {}
        if lead is not None:
            out.update(dict.fromkeys(LEADER_DECISIONS, lead))
        if foll is not None:
            out.update(dict.fromkeys(FOLLOWER_DECISIONS, foll))
            out["dc"] = _pack([foll, dc_extra], foll.shape[:2])
        return out

    def encode(
        self, obs: dict[str, NDArray], role: str | None = None
    ) -> tuple[NDArray | None, NDArray | None, NDArray | None]:
        """(leader features, follower features, DC's per-leader block), float32; None for the
        role not asked for."""
        # Longer than 80 lines, kept whole: the leader and follower blocks share the windows,
        # counts and plan computed once per slot here, and this is the DQN learners' per-slot hot
        # path (docs/performance.md, benchmarks/bench_revisions.py's dqn_slots_per_s).
        if role not in (None, "leader", "follower"):
            raise ValueError(f"role={role!r}: must be 'leader', 'follower' or None")
        sc, M, N, C, Gc = self.sc, self.M, self.N, self.C, self.Gc
        lo = obs["leader_of"]
        if role == "follower":
            plan, fc = planned_cells(obs, self.Ls, self.no_swarm)
            lc = obs["leader_cell"]
            if not self.no_swarm:  # the swarms' next large grids
                lc = obs.get("leader_next_cell", lc)
        else:
            plan, fc = None, obs["follower_cell"]
            lc = obs["leader_cell"]
        B = lc.shape[0]
        bM = np.arange(B)[:, None]
        omega_L = obs["omega_L"]
        omega_F = obs["omega_F"]
        t_frac = float(obs["t"][0]) / sc.T
        S = self.lead_side

        # --- raw maps: devices (static), last slot's requests, occupancy
        cell_dev, cell_req = obs["cell_devices"], obs["cell_requests"]
        occ_s = np.zeros((B, Gc * Gc), dtype=np.int8)
        occ_s[bM, fc[..., 0] * Gc + fc[..., 1]] = 1
        if self.no_swarm:  # one shared lattice: every UAV blocks every other ...
            if not sc.leaders_absent:  # ... but absent leaders (followers_only, D15)
                occ_s[bM, lc[..., 0] * Gc + lc[..., 1]] = 1
            occ_l = occ_s
        else:
            occ_l = np.zeros((B, S * S), dtype=np.int8)
            occ_l[bM, lc[..., 0] * S + lc[..., 1]] = 1
        dev_l, integ_dev = self._dev_lead(cell_dev)
        req_l = self._lead_counts(cell_req)
        integ = np.concatenate([integ_dev, self._integral([req_l, occ_l], S)], axis=1)

        # --- swarm bookkeeping (delta as one-hot, sizes, per-follower requests)
        delta = (lo[..., None] == np.arange(M)).astype(np.float64)  # (B, N, M)
        size = delta.sum(axis=1)  # (B, M)
        lack = (~omega_F).astype(np.float64)  # (B, N, C)
        deleg_nm = np.einsum("bnc,bmc->bnm", lack, omega_L.astype(np.float64)) / C
        deleg_n = np.take_along_axis(deleg_nm, lo[..., None], axis=2)[..., 0]
        req_n = cell_req[bM, fc[..., 0] * Gc + fc[..., 1]].astype(np.float64)
        swarm_req = np.einsum("bnm,bn->bm", delta, req_n)
        swarm_deleg = np.einsum("bnm,bn->bm", delta, req_n * deleg_n)
        deleg_share = swarm_deleg / np.where(swarm_req > 0, swarm_req, 1.0)
        lack_m = np.einsum("bnm,bnc->bmc", delta, lack) / np.maximum(size, 1.0)[..., None]
        size_n = size / self.cells_swarm
        if self.no_swarm:
            size_n = np.zeros_like(size_n)
            lack_m = np.zeros_like(lack_m)

        # --- leaders
        l_xy = sc.lattice_origin + (lc + 0.5) * self.lead_m
        forced_l = (~obs["mask_er"][..., 0]).astype(np.float64)
        energy = obs["energy"]
        coarse_l = self._coarse_view(integ, lc, S, self.per)
        if role == "follower":
            leader = None
        else:
            leader = self._leaders(obs, lc, dev_l, req_l, occ_l, coarse_l, l_xy, forced_l,
                                   size_n, lack_m, swarm_req, deleg_share, t_frac)  # fmt: skip
            if role == "leader":
                return leader, None, None

        # --- followers
        fine, valid, xy = self._view(cell_dev, cell_req, occ_s, fc, Gc, 1)
        if self.no_swarm:
            region = valid
            off = obs["follower_off"] / max(Gc - 1, 1)
            coarse_f = self._coarse_view(integ, fc, S, 1)  # the leader lattice is Gc x Gc
        else:
            mine = lc[bM, lo][:, :, None, :]  # leader cell of each follower (B, N, 1, 2)
            region = valid & (np.floor_divide(xy, self.Ls) == mine).all(axis=-1)
            off = obs["follower_off"] / max(self.Ls - 1, 1)
            coarse_f = coarse_l[bM, lo]  # its leader's coarse view of the large grids
        f_xy = sc.lattice_origin + (fc + 0.5) * sc.q
        my_l_xy = l_xy[bM, lo]
        d_lead = np.hypot(*np.moveaxis(f_xy - my_l_xy, -1, 0)) / self.lead_m
        if self.no_swarm:
            d_lead = np.zeros_like(d_lead)
        foll_parts = [
            np.concatenate([fine, region[..., None]], axis=-1).reshape(B, N, -1),
            coarse_f,
            off,
            f_xy / sc.W,
            omega_F.astype(np.float64),
            omega_L[bM, lo].astype(np.float64),
            deleg_n[..., None],
            (energy / sc.E_max)[bM, lo][..., None],
            forced_l[bM, lo][..., None],
            size_n[bM, lo][..., None],
            d_lead[..., None],
            np.full((1, 1, 1), t_frac),
            (np.arange(N) / max(N - 1, 1))[None, :, None],
            self._eye5[4][None, None] if plan is None else self._eye5[plan],
        ]
        follower = _pack(foll_parts, (B, N))

        # --- DC: one block of M per-leader features
        d_nm = np.hypot(*np.moveaxis(f_xy[:, :, None, :] - l_xy[:, None, :, :], -1, 0))
        e_l = self.e_small * self.per * self.per
        lflat = lc[..., 0] * S + lc[..., 1]
        grid_dev = np.log1p(np.take_along_axis(dev_l, lflat, axis=1) / e_l)  # (B, M)
        grid_req = np.log1p(np.take_along_axis(req_l, lflat, axis=1) / (e_l * self.p_req))

        def per_leader(x: NDArray) -> NDArray:
            return x[:, None, :]

        dc_parts = [
            delta,
            d_nm / self.far,
            per_leader(size_n),
            per_leader(grid_dev),
            per_leader(grid_req),
            per_leader(energy / sc.E_max),
            per_leader(forced_l),
            deleg_nm,
            obs["mask_dc"].astype(np.float64),
        ]
        dc_extra = _pack(dc_parts, (B, N))
        return leader, follower, dc_extra

    def _leaders(
        self, obs, lc, dev_l, req_l, occ_l, coarse_l, l_xy, forced_l, size_n, lack_m,
        swarm_req, deleg_share, t_frac,
    ) -> NDArray:  # fmt: skip
        """The leader decisions' feature vector (B, M, F) (layout()["er"])."""
        sc, M, C, S = self.sc, self.M, self.C, self.lead_side
        B = lc.shape[0]
        omega_L, energy = obs["omega_L"], obs["energy"]
        fine, valid, _ = self._view(dev_l, req_l, occ_l, lc, S, self.per)
        key = lc[..., 0] * S + lc[..., 1]  # the leader's cell on its lattice
        d_depot, need = self.dret_tab[key], self.need_tab[key]
        held = omega_L.astype(np.float64)
        others = held.sum(axis=1, keepdims=True) - held
        only_me = (omega_L & (others == 0)).sum(axis=2) / C
        lead_parts = [
            np.concatenate([fine, valid[..., None]], axis=-1).reshape(B, M, -1),
            coarse_l,
            l_xy / sc.W,
            (d_depot / self.far)[..., None],
            (energy / sc.E_max)[..., None],
            (obs["energy_level"] / self.n_levels)[..., None],
            forced_l[..., None],
            np.clip((energy - need) / sc.E_max, -1.0, 1.0)[..., None],
            held,
            others / max(M - 1, 1),
            only_me[..., None],
            lack_m,
            size_n[..., None],
            np.log1p(swarm_req / (self.e_small * self.p_req * self.cells_swarm))[..., None],
            deleg_share[..., None],
            np.full((1, 1, 1), t_frac),
            (np.arange(M) / max(M - 1, 1))[None, :, None],
        ]
        return _pack(lead_parts, (B, M))


class EncoderCache:
    """One :class:`FeatureEncoder` per simulator, built on first use (a run's training and
    evaluation simulators each get theirs once). ``cache(sim)`` returns ``sim``'s encoder."""

    def __init__(self, view: int = 2) -> None:
        self.view = view
        self._enc: dict[int, tuple[Simulator, FeatureEncoder]] = {}  # id -> (sim, encoder)

    def __call__(self, sim: Simulator) -> FeatureEncoder:
        hit = self._enc.get(id(sim))
        if hit is None or hit[0] is not sim:  # the sim is kept, so its id is not reused
            hit = self._enc[id(sim)] = (sim, FeatureEncoder(sim, self.view))
        return hit[1]
