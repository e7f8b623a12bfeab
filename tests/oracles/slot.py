"""Independent plain-loop oracle of one whole slot: from the state before it and the actions.

``reference.py`` checks the service part given where everybody is; this module works out where
everybody is. From the state a ``Simulator`` holds *before* a step (``SlotState.of``: positions of
leaders, followers and devices, memberships, batteries, placements, follower applications) and
the six actions of that step, ``oracle_slot`` recomputes with Python loops over UAVs and devices,
reading only the ``Scenario``'s parameters:

* the coming slot's masks (``oracle_masks``: moves onto free cells, stuck UAVs (D4) and stay
  actions (D17), DC onto the same free offset and constraint (10), TD without swarms, the
  forced-return threshold of "Leader batteries and the return slot", absent leaders (D15));
* the refusals (one per agent that made a masked choice), ER / forced returns, the leaders'
  moves and their conflicts (lowest index wins a contested free grid), DC arrivals (lowest index
  wins a contested cell), constraint (10) (the highest-index leaver of a swarm whose members all
  leave stays), FT moves (arrivals first, then lowest index), all in the order of D3; the
  no-swarm lattice (D10: leaders before followers);
* the new positions, memberships (delta), flight distances (physical / literal eq. (8), eq. (7),
  D12, d_ret), hover times, E^pro, E^ret, batteries after the slot, the placement installed on a
  return (effective from t+1), constraint (11), which choices took effect (``executed_<d>``);
* the service (who serves whom, SINR, eq. (1)-(6), E^comp, E^effi) by calling
  ``reference.reference_slot`` on the positions, distances and hover times computed here.

Nothing is read from the simulator's record or its helpers, and no numpy is used: geometry,
path losses, propulsion power and every energy are written from ``docs/model.md``'s formulas.
The placement table is rebuilt from its definition (``itertools.combinations`` order, the AP
action's documented index). Refusals are per decision: a masked decision does nothing (a masked
LT / FT: the UAV stays; a masked DC: the follower keeps its leader and, having attempted a
switch, skips FT; a masked TD = 1: no delegation), the agent's other decisions take effect, and
``refused`` counts each agent with at least one masked choice once.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

from rldc.model.scenario import Scenario
from tests.oracles.reference import reference_slot

MOVES = ((1, 0), (-1, 0), (0, 1), (0, -1))  # LT / FT 0:+x 1:-x 2:+y 3:-y; 4 = stay (D17)
STAY = 4


def power(sc: Scenario, V: float) -> float:
    """Rotary-wing propulsion power P(V) in W (Zeng, Xu, Zhang 2019; docs/model.md)."""
    blade = sc.P0 * (1.0 + 3.0 * V * V / (sc.U_tip * sc.U_tip))
    induced = sc.Pi * math.sqrt(
        math.sqrt(1.0 + V**4 / (4.0 * sc.v0**4)) - V * V / (2.0 * sc.v0 * sc.v0)
    )
    return blade + induced + 0.5 * sc.d0 * sc.rho * sc.s * sc.A * V**3


def placement_sets(C: int, S: int) -> list[tuple[int, ...]]:
    """AP index -> the S types it installs: the combinations of range(C), lexicographic order."""
    return list(itertools.combinations(range(C), S))


@dataclass
class Geometry:
    """The scenario's derived geometry, recomputed from its parameters."""

    flat: bool  # UAVs fly alone on the small-cell lattice (no_swarm, not swarm_geometry)
    absent: bool  # followers_only: leaders take no part (D15)
    serve_L: bool  # every_uav: hovering leaders serve their own small cell
    no_dele: bool  # no_swarm: nobody switches or delegates
    G: int  # large grids per side
    Gc: int  # small cells per side
    L: int  # small cells per large-grid side
    o: float  # lattice origin on both axes (D16)
    side_L: int  # leader lattice side (G, or Gc when flat)
    cell_L: float  # leader cell side (m): l, or q when flat
    move_L: float  # a leader's move (m)
    n_lt: int
    n_ft: int
    P: int

    @classmethod
    def of(cls, sc: Scenario) -> Geometry:
        flat = sc.no_swarm and sc.no_swarm_mode != "swarm_geometry"
        L = sc.l_over_q
        l = L * sc.q
        G = int(math.floor(sc.W / l + 1e-9))
        Gc = int(math.floor(sc.W / sc.q + 1e-9))
        covered = Gc * sc.q if flat else G * l
        o = 0.0 if sc.tile == "origin" else (sc.W - covered) / 2.0
        return cls(
            flat=flat,
            absent=sc.no_swarm and sc.no_swarm_mode == "followers_only",
            serve_L=sc.no_swarm and sc.no_swarm_mode == "every_uav",
            no_dele=sc.no_swarm,
            G=G,
            Gc=Gc,
            L=L,
            o=o,
            side_L=Gc if flat else G,
            cell_L=sc.q if flat else l,
            move_L=sc.q if flat else l,
            n_lt=5 if sc.leader_stay else 4,
            n_ft=5 if sc.follower_stay else 4,
            P=math.comb(sc.C, sc.S_L),
        )

    def leader_xy(self, cell: tuple[int, int]) -> tuple[float, float]:
        return (self.o + (cell[0] + 0.5) * self.cell_L, self.o + (cell[1] + 0.5) * self.cell_L)

    def follower_cell(self, lcell: tuple[int, int], off: tuple[int, int]) -> tuple[int, int]:
        """A follower's global small cell (its offset is global when flat)."""
        if self.flat:
            return off
        return (lcell[0] * self.L + off[0], lcell[1] * self.L + off[1])

    def small_xy(self, cell: tuple[int, int], q: float) -> tuple[float, float]:
        return (self.o + (cell[0] + 0.5) * q, self.o + (cell[1] + 0.5) * q)


@dataclass
class SlotState:
    """One environment's state before a slot, as plain Python values."""

    leader_cell: list[tuple[int, int]]  # large grids (global small cells when flat)
    follower_off: list[tuple[int, int]]  # offsets in the leader's grid (global cells when flat)
    leader_of: list[int]
    energy: list[float]
    placement_L: list[int]
    omega_F: list[list[bool]]
    device_pos: list[tuple[float, float]]

    @classmethod
    def of(cls, sim: Any, b: int) -> SlotState:
        """Read environment ``b``'s state attributes (call before ``sim.step``)."""
        return cls(
            leader_cell=[(int(x), int(y)) for x, y in sim.leader_cell[b].tolist()],
            follower_off=[(int(x), int(y)) for x, y in sim.follower_off[b].tolist()],
            leader_of=[int(m) for m in sim.leader_of[b].tolist()],
            energy=[float(e) for e in sim.energy[b].tolist()],
            placement_L=[int(p) for p in sim.placement_L[b].tolist()],
            omega_F=[[bool(x) for x in row] for row in sim.omega_F[b].tolist()],
            device_pos=[(float(x), float(y)) for x, y in sim.device_pos[b].tolist()],
        )


def _inside(c: tuple[int, int], side: int) -> bool:
    return 0 <= c[0] < side and 0 <= c[1] < side


def _add(c: tuple[int, int], d: int) -> tuple[int, int]:
    return (c[0] + MOVES[d][0], c[1] + MOVES[d][1])


def slot_bound(sc: Scenario, g: Geometry) -> float:
    """E_slot_max: a full leader move (or a whole slot of hovering, whichever costs more) plus
    computing at full rate for the whole slot."""
    t_fly = g.move_L / sc.v
    fly = power(sc, sc.v) * t_fly + power(sc, 0.0) * max(0.0, sc.tau - t_fly)
    return max(fly, power(sc, 0.0) * sc.tau) + sc.xi * sc.f_L**2 * sc.f_L * sc.tau


def depot_distance(sc: Scenario, g: Geometry, cell: tuple[int, int]) -> float:
    x, y = g.leader_xy(cell)
    return math.hypot(x - sc.W / 2.0, y - 0.0)


def forced_threshold(sc: Scenario, g: Geometry, cell: tuple[int, int]) -> float:
    """Energy a leader needs to stay out one more slot and then fly home from one grid further."""
    rf = 2.0 if sc.return_round_trip else 1.0
    d_next = depot_distance(sc, g, cell) + g.move_L
    return slot_bound(sc, g) + rf * power(sc, sc.v) * d_next / sc.v


@dataclass
class Masks:
    er: list[list[bool]]
    ap: list[list[bool]]
    lt: list[list[bool]]  # published (stuck: all true without stay, D4)
    dc: list[list[bool]]
    ft: list[list[bool]]
    td: list[list[bool]]
    raw_lt: list[list[bool]]  # the move is legal and onto a free cell (it happens unless beaten)
    raw_ft: list[list[bool]]
    forced: list[bool]


def oracle_masks(sc: Scenario, st: SlotState) -> Masks:
    """The masks of the coming slot, from the state (docs/model.md: Conflicts and refused
    actions, (10), (12)-(13), (15)-(16), D4, D10, D15, D17)."""
    g = Geometry.of(sc)
    M, N = len(st.leader_cell), len(st.follower_off)
    forced = [st.energy[m] < forced_threshold(sc, g, st.leader_cell[m]) for m in range(M)]
    if g.flat:
        occupied = set(st.follower_off)
        if not g.absent:
            occupied |= set(st.leader_cell)
        leader_occupied = occupied
    else:
        leader_occupied = set(st.leader_cell)
        occupied = {(st.leader_of[n], st.follower_off[n]) for n in range(N)}  # (swarm, offset)

    def publish(raw: list[bool], stay: bool) -> list[bool]:
        if stay:
            return raw + [True]  # stay is always valid; a boxed-in UAV may only stay
        return raw if any(raw) else [True] * 4  # D4: no legal move, the UAV stays

    raw_lt, lt = [], []
    for m in range(M):
        raw = []
        for d in range(4):
            t = _add(st.leader_cell[m], d)
            raw.append(not g.absent and _inside(t, g.side_L) and t not in leader_occupied)
        raw_lt.append(raw + ([False] if sc.leader_stay else []))
        # An absent leader (D15) stays whatever LT says: every choice is allowed.
        lt.append(
            [True] * (5 if sc.leader_stay else 4) if g.absent else publish(raw, sc.leader_stay)
        )
    raw_ft, ft = [], []
    for n in range(N):
        raw = []
        for d in range(4):
            t = _add(st.follower_off[n], d)
            if g.flat:
                raw.append(_inside(t, g.Gc) and t not in occupied)
            else:
                raw.append(_inside(t, g.L) and (st.leader_of[n], t) not in occupied)
        raw_ft.append(raw + ([False] if sc.follower_stay else []))
        ft.append(publish(raw, sc.follower_stay))
    size = [sum(1 for n in range(N) if st.leader_of[n] == m) for m in range(M)]
    dc = []
    for n in range(N):
        own, off = st.leader_of[n], st.follower_off[n]
        row = []
        for m in range(M):
            if m == own:
                row.append(True)
            elif g.flat or g.no_dele:
                row.append(False)
            else:
                row.append((m, off) not in occupied and size[own] >= 2)
        dc.append(row)
    return Masks(
        er=[[not forced[m], not g.absent] for m in range(M)],
        ap=[[True] * g.P for _ in range(M)],
        lt=lt,
        dc=dc,
        ft=ft,
        td=[[True, not g.no_dele] for _ in range(N)],
        raw_lt=raw_lt,
        raw_ft=raw_ft,
        forced=forced,
    )


def masked_choices(
    sc: Scenario, mk: Masks, st: SlotState, act: dict[str, list[int]]
) -> tuple[list[bool], list[bool]]:
    """(leaders, followers): which agents made at least one masked choice with ``act``.

    A leader's LT counts only when it stays in service (ER = 0 allowed and chosen), its AP only
    when it returns; a follower's FT only when it keeps its leader (FT is ignored on a switch
    attempt, refused or not)."""
    M, N = len(st.leader_cell), len(st.follower_off)
    lead = []
    for m in range(M):
        er = act["er"][m]
        bad = not mk.er[m][er]
        if er == 1 and not bad:
            bad = not mk.ap[m][act["ap"][m]]
        elif er == 0 and not bad:
            bad = not mk.lt[m][act["lt"][m]]
        lead.append(bad)
    fol = []
    for n in range(N):
        dc = act["dc"][n]
        bad = not mk.dc[n][dc] or not mk.td[n][act["td"][n]]
        if dc == st.leader_of[n]:
            bad = bad or not mk.ft[n][act["ft"][n]]
        fol.append(bad)
    return lead, fol


def _move_leaders(st: SlotState, act: dict, mk: Masks, eps: list[bool], taken: set,
                  new_L: list, moved_L: list[bool]) -> int:  # fmt: skip
    """Leaders in index order move onto the cell they chose unless returning, staying, masked or
    the cell is already in ``taken`` (updated; conflicts returned)."""
    conflicts = 0
    for m in range(len(st.leader_cell)):
        d = act["lt"][m]
        if eps[m] or d == STAY or not mk.raw_lt[m][d]:
            continue
        t = _add(st.leader_cell[m], d)
        if t in taken:
            conflicts += 1
        else:
            taken.add(t)
            new_L[m], moved_L[m] = t, True
    return conflicts


def oracle_slot(
    sc: Scenario, st: SlotState, act: dict[str, list[int]], requests: list[int]
) -> dict[str, Any]:
    """One slot of one environment: the slot record's fields and the state after it.

    ``act`` holds the six decisions of this environment as lists (``er, ap, lt`` per leader,
    ``dc, ft, td`` per follower); ``requests`` the slot's task type per device (-1: none).
    The returned dict has the record's field names, plus ``state`` (the ``SlotState`` after the
    slot, ``device_pos`` unchanged), ``masks`` (this slot's ``Masks``) and ``n_constraint_10``
    (arrivals refused by constraint (10), for coverage).
    """
    g = Geometry.of(sc)
    M, N, C = len(st.leader_cell), len(st.follower_off), sc.C
    mk = oracle_masks(sc, st)
    bad_L, bad_F = masked_choices(sc, mk, st, act)
    table = placement_sets(C, sc.S_L)
    omega_L = [[c in table[st.placement_L[m]] for c in range(C)] for m in range(M)]
    lo0 = st.leader_of

    # --- ER: a leader returns if it chooses to (and may) or is forced; absent leaders never do.
    eps, forced_stay = [], []
    for m in range(M):
        chose = act["er"][m] == 1 and not g.absent
        eps.append(chose or mk.forced[m])
        forced_stay.append(mk.forced[m] and act["er"][m] == 0)

    conflicts = 0
    new_L = list(st.leader_cell)
    new_off = list(st.follower_off)
    new_lo = list(lo0)
    moved_L = [False] * M
    moved_F = [False] * N
    switch = [False] * N
    attempt = [act["dc"][n] != lo0[n] for n in range(N)]
    n_c10 = 0
    if g.flat:
        # D10: every UAV moves one small cell; contested cells go to the lowest index
        # (leaders 0..M-1 first). A follower's masked DC / TD does not stop its FT move.
        taken: set[tuple[int, int]] = set()
        conflicts += _move_leaders(st, act, mk, eps, taken, new_L, moved_L)
        for n in range(N):
            d = act["ft"][n]
            if d == STAY or not mk.raw_ft[n][d]:
                continue
            t = _add(st.follower_off[n], d)
            if t in taken:
                conflicts += 1
            else:
                taken.add(t)
                new_off[n], moved_F[n] = t, True
    else:
        # D3 phase 1: leader moves (masks admit only grids free at the start of the slot).
        conflicts += _move_leaders(st, act, mk, eps, set(), new_L, moved_L)
        # Phase 2: DC arrivals keep their offset; lowest index wins a contested cell.
        arrivals: dict[tuple[int, tuple[int, int]], int] = {}
        for n in range(N):
            m = act["dc"][n]
            if not attempt[n] or not mk.dc[n][m]:
                continue
            cell = (m, st.follower_off[n])
            if cell in arrivals:
                conflicts += 1
            else:
                arrivals[cell] = n
        # Constraint (10): a swarm all of whose members leave keeps its highest-index leaver.
        for m in range(M):
            members = [n for n in range(N) if lo0[n] == m]
            leavers = [n for n in arrivals.values() if lo0[n] == m]
            if members and len(leavers) >= len(members):
                keep = max(leavers)
                arrivals = {c: n for c, n in arrivals.items() if n != keep}
                conflicts += 1
                n_c10 += 1
        for (m, _off), n in arrivals.items():
            switch[n] = True
            new_lo[n] = m
        # Phase 3: FT moves inside the own swarm; arrivals first, then the lowest index.
        taken_F = set(arrivals)
        for n in range(N):
            d = act["ft"][n]
            if attempt[n] or d == STAY or not mk.raw_ft[n][d]:
                continue
            cell = (lo0[n], _add(st.follower_off[n], d))
            if cell in taken_F:
                conflicts += 1
            else:
                taken_F.add(cell)
                new_off[n], moved_F[n] = cell[1], True

    # --- distances, hover times (eq. 7-8, D12, physical / literal motion).
    dist_L, t_hov_L, d_ret = [0.0] * M, [0.0] * M, [0.0] * M
    for m in range(M):
        if g.absent:
            continue  # D15: no flight, no hover, no energy
        if eps[m]:
            d_ret[m] = depot_distance(sc, g, st.leader_cell[m])
            continue  # the return slot: no hover, no E^pro (spec 6)
        dist_L[m] = g.move_L if moved_L[m] else 0.0
        t_hov_L[m] = max(0.0, sc.tau - dist_L[m] / sc.v)
    old_fxy = [
        g.small_xy(g.follower_cell(st.leader_cell[lo0[n]], st.follower_off[n]), sc.q)
        for n in range(N)
    ]
    new_fxy = [g.small_xy(g.follower_cell(new_L[new_lo[n]], new_off[n]), sc.q) for n in range(N)]
    new_lxy = [g.leader_xy(c) for c in new_L]
    dist_F, t_hov_F = [0.0] * N, [0.0] * N
    for n in range(N):
        if sc.follower_motion == "physical":
            dist_F[n] = math.dist(old_fxy[n], new_fxy[n])
        else:  # eq. (8) as printed: q, plus d_mn on a switch
            d_mn = math.dist(old_fxy[n], new_lxy[new_lo[n]]) if switch[n] else 0.0
            dist_F[n] = sc.q + d_mn
        t_hov_F[n] = max(0.0, sc.tau - dist_F[n] / sc.v)

    # --- service (eq. 1-6, E^comp, E^pro, E^ret, E^effi): the loop reference on these inputs.
    td = [bool(x) for x in act["td"]]
    svc = reference_slot(
        sc,
        device_pos=st.device_pos,
        requests=requests,
        leader_pos=new_lxy,
        follower_pos=new_fxy,
        leader_of=new_lo,
        eps=eps,
        td=td,
        omega_L=omega_L,
        omega_F=st.omega_F,
        dist_L=dist_L,
        dist_F=dist_F,
        t_hov_L=t_hov_L,
        t_hov_F=t_hov_F,
        d_ret=d_ret,
    )

    # --- per-follower delegated bits of types the leader holds; delta, phi.
    first = M if g.flat else 0
    count = [[0] * C for _ in range(N)]
    for k, j in enumerate(svc["served_by"]):
        if j >= first and requests[k] >= 0 and svc["received"][k]:
            count[j - first][requests[k]] += 1
    bits_to_L = [0.0] * N
    for n in range(N):
        for c in range(C):
            if svc["phi"][n][c] and omega_L[new_lo[n]][c]:
                bits_to_L[n] += count[n][c] * sc.kappa
    delta = [[not g.flat and new_lo[n] == m for n in range(N)] for m in range(M)]
    phi = [
        [[delta[m][n] and svc["phi"][n][c] for c in range(C)] for n in range(N)] for m in range(M)
    ]
    qos_violated = not all(any(omega_L[m][c] and not eps[m] for m in range(M)) for c in range(C))

    # --- which chosen actions took effect (docs/model.md, the slot record).
    executed = {
        # false for a forced return over "stay", and for an absent leader's refused return
        "executed_er": [
            not f and not (g.absent and act["er"][m] == 1) for m, f in enumerate(forced_stay)
        ],  # fmt: skip
        "executed_ap": list(eps),
        "executed_lt": [
            moved_L[m] or (sc.leader_stay and act["lt"][m] == STAY and not eps[m]) for m in range(M)
        ],
        "executed_dc": [not attempt[n] or switch[n] for n in range(N)],
        "executed_ft": [
            moved_F[n] or (sc.follower_stay and act["ft"][n] == STAY and (g.flat or not attempt[n]))
            for n in range(N)
        ],
        "executed_td": [act["td"][n] == 0 if g.no_dele else not eps[new_lo[n]] for n in range(N)],
    }

    # --- end of slot: batteries, placements (AP from t+1).
    energy, placement = [], []
    for m in range(M):
        if eps[m]:
            energy.append(float(sc.E_max))
            placement.append(act["ap"][m])
        else:
            energy.append(st.energy[m] - svc["e_comp_L"][m] - svc["e_pro_L"][m])
            placement.append(st.placement_L[m])
    after = SlotState(
        leader_cell=new_L,
        follower_off=new_off,
        leader_of=new_lo,
        energy=energy,
        placement_L=placement,
        omega_F=st.omega_F,
        device_pos=st.device_pos,
    )
    return {
        **{
            k: svc[k]
            for k in (
                "served_by",
                "task_L",
                "task_F",
                "overflow_L",
                "overflow_F",
                "e_comp_L",
                "e_pro_L",
                "e_ret_L",
                "e_comp_F",
                "e_pro_F",
                "e_tx_F",
                "t_dele",
                "tasks",
                "energy",
                "ee",
                "drop_unserved",
                "drop_lost",
                "drop_no_app",
                "drop_leader_no_app",
            )
        },  # fmt: skip
        "device_pos": st.device_pos,
        "requests": requests,
        "leader_pos": new_lxy,
        "follower_pos": new_fxy,
        "delta": delta,
        "eps": eps,
        "phi": phi,
        "omega_L": omega_L,
        "omega_F": st.omega_F,
        "dist_L": [d_ret[m] if eps[m] else dist_L[m] for m in range(M)],
        "dist_F": dist_F,
        "t_hov_L": t_hov_L,
        "t_hov_F": t_hov_F,
        "forced_return": forced_stay,
        "n_forced_returns": sum(forced_stay),
        "refused": sum(bad_L) + sum(bad_F),
        "conflicts": conflicts,
        "dc_switch": switch,
        "qos_violated": qos_violated,
        "bits_to_L": bits_to_L,
        "E_remain": energy,
        **executed,
        "state": after,
        "masks": mk,
        "n_constraint_10": n_c10,
    }


RECORD_ONLY = ("state", "masks", "n_constraint_10")
