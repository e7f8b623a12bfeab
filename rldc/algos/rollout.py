"""Monte-Carlo rollout evaluation of one-agent changes to a base policy's joint action.

At a slot, the base policy (the greedy heuristic, a :class:`Coordinator` of fixed rules) proposes
the joint action. :class:`RolloutPlanner` scores every one-agent change of it -- for each of the
decisions LT, DC, FT, TD, each agent and each other valid action -- together with the unchanged
action, on copies of the simulator: all valid candidates x ``mc`` futures are the rows of one
batched :class:`Simulator`, so one slot of every rollout is one vectorised ``step`` (a masked
change is not simulated; ``compact=False`` gives it a row that replays the base action, the
same values at a higher cost). Each copy plays the
candidate now and then the base policy for ``horizon - 1`` more slots (cut at the episode's end,
slot T); a candidate's value is the sum of the per-slot E^effi (bit/J) over those slots, the
paper's objective (P1) restricted to the horizon.

The futures are drawn by the planner, never read from the real environment: ``mc`` request
sequences (each device requests with probability p_request a Zipf-ranked type; the ranking is
re-drawn every ``shift_every`` slots, as in the simulator) from ``default_rng([seed, t, j])``.
The ranking in force now is the simulator's hidden one with ``popularity="known"`` (the
default: the planner then knows more than any policy's observation holds), the types ranked by
last slot's request counts with ``"estimated"`` (what the AP rule also reads), or a uniformly
drawn one per future with ``"unknown"``. With the last two the planner reads only what a
policy could (devices, positions, batteries, placements, last slot's requests), except that it
computes the channels from the devices' exact positions, where an observation holds counts per
cell. With ``positions="cell"`` it does not: each future's copies place every device uniformly
inside the small cell it is counted in (one draw per future, kept for the episode; devices off the
lattice, which no UAV serves, keep their positions), so the channels follow from the counts an
observation holds. The futures are shared by all candidates (common random numbers), so a
candidate's gain over the base action is paired future by future; so are the base policy's
tie-breaks in the rollouts (its uniform draws are drawn per future and repeated for every
candidate, :class:`CommonDraws`).

ER and AP are not changed: a return's cost (the swarm's lost slots, the recharge) lies beyond any
short horizon, so short rollouts would send leaders home for the cheap slot.

:meth:`RolloutPlanner.improve` is one step of policy iteration on top of the base policy: every
agent's best change whose paired gain exceeds twice its standard error (over the ``mc`` futures)
is applied. :meth:`RolloutPlanner.gains` returns every candidate's mean gain, which
``learner=expert`` regresses (approximate policy iteration with rollouts, :mod:`rldc.algos.labels`).
:meth:`RolloutPlanner.gains_many` scores several episodes at the same slot in one batch, one
block of rows per episode (its candidates x futures), each block the rows its own ``gains`` would
simulate: the same state, devices, futures and tie-breaks, so the same gains bit for bit (the
simulator's and the rules' batch operations are row-independent). A rollout step of tens of rows
costs mostly per step, not per row, so the larger batch labels more slots a second.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rldc.algos.coordinator import Coordinator
from rldc.model.decisions import ROLLOUT_DECISIONS, ROLLOUT_POPULARITY, ROLLOUT_POSITIONS
from rldc.sim import demand
from rldc.sim.simulator import Simulator

#: The decisions a rollout may change (ER and AP keep the base policy's choice).
DECIDED = ROLLOUT_DECISIONS
#: What the planner's futures take as the task-type ranking in force now (module docstring).
POPULARITY = ROLLOUT_POPULARITY
#: Where the copies put the devices (module docstring).
POSITIONS = ROLLOUT_POSITIONS
#: Rollout batches (one per number of rows) a planner keeps at least, and their rows x devices
#: (K) at most beyond that many (the batch sizes of several blocks vary call to call).
KEPT_BATCHES = 4
KEPT_ROW_DEVICES = 1 << 21
#: Episodes whose in-cell device draws a planner keeps (``positions="cell"``).
KEPT_CELLS = 256
#: A batched call's rows x devices (K) at most: blocks beyond it go to further calls (a batch
#: holds about 20 arrays of rows x K; one block alone may exceed it).
MAX_ROW_DEVICES = 1 << 18
#: The state attributes of a Simulator copied into every row of the rollout batch (the masks and
#: caches follow from them by ``refresh``; the devices are copied by ``set_devices``).
STATE = ("leader_cell", "follower_off", "leader_of", "energy", "placement_L", "omega_L",
         "omega_F", "popularity", "cell_requests")  # fmt: skip


def load_state(dst: Simulator, src: Simulator, env: int = 0, devices: bool = True) -> None:
    """Make every environment of ``dst`` a copy of environment ``env`` of ``src`` (same scenario):
    devices, positions, swarms, batteries, placements, popularity, last slot's requests, slot t.
    The next ``step`` of any row of ``dst`` then equals ``src``'s for the same actions and
    requests (tested). ``devices=False`` leaves ``dst``'s devices as they are."""
    n = dst.B
    pos = src.device_pos[env : env + 1]
    if devices and not np.array_equal(dst.device_pos[0], pos[0]):  # static within an episode
        dst.set_devices(np.repeat(pos, n, axis=0))
    for name in STATE:
        setattr(dst, name, np.repeat(getattr(src, name)[env : env + 1], n, axis=0))
    dst.t = src.t
    dst.refresh()


def load_states(dst: Simulator, srcs: list[Simulator], reps: list[int]) -> None:
    """Make the rows of ``dst`` blocks of copies: ``reps[i]`` rows of environment 0 of
    ``srcs[i]``, in order (``sum(reps) == dst.B``; all at the same slot t), as :func:`load_state`
    does for one source; the devices are left as they are."""
    if sum(reps) != dst.B:
        raise ValueError(f"load_states: {sum(reps)} rows for a batch of {dst.B}")
    if any(s.t != srcs[0].t for s in srcs):
        raise ValueError("load_states: the sources are not at the same slot")
    for name in STATE:
        parts = np.concatenate([getattr(s, name)[:1] for s in srcs])
        setattr(dst, name, np.repeat(parts, reps, axis=0))
    dst.t = srcs[0].t
    dst.refresh()


class CommonDraws:
    """The ``random`` method of a generator for a batch whose rows are (candidate, future)
    pairs, row = candidate * n_futures + future: each future's uniforms are drawn once and
    repeated for every candidate (common random numbers for the rules' tie-breaks; the rules
    draw only ``rng.random(shape)`` with the batch axis first)."""

    def __init__(self, rng: np.random.Generator, n_futures: int) -> None:
        self.rng, self.n = rng, n_futures

    def random(self, shape: tuple[int, ...]) -> NDArray[np.float64]:
        reps, rest = divmod(shape[0], self.n)
        if rest:
            raise ValueError(f"CommonDraws: batch {shape[0]} is not a multiple of {self.n}")
        u = self.rng.random((self.n, *shape[1:]))
        return np.tile(u, (reps,) + (1,) * (len(shape) - 1))


class BlockDraws:
    """The ``random`` method of a generator for a batch of blocks: block i's ``rows[i]`` rows
    get its own :class:`CommonDraws` ``draws[i]`` (the draws its one-block batch would get), the
    ``pad`` rows after them zeros."""

    def __init__(self, draws: list[CommonDraws], rows: list[int], pad: int = 0) -> None:
        self.draws, self.rows, self.pad = draws, rows, pad

    def random(self, shape: tuple[int, ...]) -> NDArray[np.float64]:
        if shape[0] != sum(self.rows) + self.pad:
            raise ValueError(f"BlockDraws: batch {shape[0]}, blocks of {self.rows} + {self.pad}")
        rest = tuple(shape[1:])
        parts = [d.random((r, *rest)) for d, r in zip(self.draws, self.rows, strict=True)]
        if self.pad:
            parts.append(np.zeros((self.pad, *rest)))
        return parts[0] if len(parts) == 1 else np.concatenate(parts)


@dataclass
class Gains:
    """Every one-agent change's paired gain over the base action, per decision ``d``:
    ``mean[d]``, ``se[d]`` (n_agents, n_actions) in bit/J summed over the horizon; 0 at the
    base action, NaN at masked actions. ``base[d]`` (n_agents,) is the base action."""

    mean: dict[str, NDArray[np.float64]]
    se: dict[str, NDArray[np.float64]]
    base: dict[str, NDArray[np.int64]]


class PerBlock:
    """A learned decision's learner acting on a batch of blocks block by block: block i's
    ``rows[i]`` rows get what its one-block batch would get. A CPU matrix product's last bits
    depend on where a row sits among the rows around it (torch's sgemm: a head's Q of one row
    differs by an ulp between batches of 6 and 14 rows), so a head's input is the block's
    own rows, as in its one-block call; the rules and the simulator are row-independent."""

    def __init__(self, inner: Any, rows: list[int]) -> None:
        self.inner, self.rows = inner, rows

    def _split(self, fn: Any, state: NDArray, mask: NDArray, *args: Any) -> NDArray:
        out, at = [], 0
        for r in self.rows:
            out.append(fn(state[at : at + r], mask[at : at + r], *args))
            at += r
        return np.concatenate(out)

    def q_values(self, state: NDArray, mask: NDArray) -> NDArray:
        return self._split(self.inner.q_values, state, mask)

    def act(self, state: NDArray, mask: NDArray, epsilon: float = 0.0) -> NDArray:
        return self._split(self.inner.act, state, mask, epsilon)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def bucket(rows: int) -> int:
    """The batch size a call of ``rows`` rows of several blocks is padded up to: the next
    m x 2^e with m in 4..7 (at most a quarter more rows, few distinct sizes to keep)."""
    if rows <= 8:
        return rows
    e = rows.bit_length() - 3
    return -(-rows >> e) << e


@dataclass
class _Block:
    """One episode's part of a batched call (:meth:`RolloutPlanner.gains_many`)."""

    sim: Simulator
    episode: int | None  # the key of its streams
    base: dict[str, NDArray]
    req: NDArray[np.int64]  # (mc, H, K) the futures' requests
    pop: NDArray[np.int64]  # (mc, H, C) their ranking after each slot
    rows: dict[str, NDArray[np.int64]]  # the valid candidates' actions, row = cand * mc + j
    index: list  # (decision, agent, action, valid) of the candidates (_candidates)
    keep: NDArray[np.int64]  # the candidates simulated
    n: int  # keep.size
    draws: CommonDraws  # its tie-breaks
    cells: NDArray | None  # (mc, K, 2) its devices per future (positions="cell")


class RolloutPlanner:
    """Scores one-agent changes of ``base_policy``'s actions on a batch-1 simulator of the
    scenario ``sim.sc`` by Monte-Carlo rollouts (module docstring). ``base_policy`` must be a
    coordinator of fixed rules; it is re-bound to the rollout batch, with its own generator."""

    def __init__(
        self, sim: Simulator, base_policy: Coordinator, horizon: int = 8, mc: int = 4,
        seed: int = 7, decisions: tuple[str, ...] = DECIDED, popularity: str = "known",
        positions: str = "exact", compact: bool = True,
    ) -> None:  # fmt: skip
        if sim.B != 1:
            raise ValueError(f"RolloutPlanner plans for one environment, got batch_size={sim.B}")
        if any(callable(getattr(x, "update", None)) and getattr(x, "learns", True)
               for x in base_policy.learners.values()):  # fmt: skip
            raise ValueError(
                "RolloutPlanner: the base policy must act without learning (fixed rules or "
                "fitted heads whose learns is False)"
            )
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon={horizon!r}: must be an integer >= 1")
        if not isinstance(mc, int) or mc < 2:
            raise ValueError(f"mc={mc!r}: must be an integer >= 2 (a paired SE needs two)")
        if popularity not in POPULARITY:
            raise ValueError(f"popularity={popularity!r}: must be one of {list(POPULARITY)}")
        if positions not in POSITIONS:
            raise ValueError(f"positions={positions!r}: must be one of {list(POSITIONS)}")
        self.popularity, self.positions = popularity, positions
        # episode -> (its devices, their in-cell draws) (positions="cell")
        self._cells: dict[Any, tuple[NDArray, NDArray]] = {}
        # episode -> (its devices, the copies' positions, gain_F, gain_L) (gains_many)
        self._gains: dict[Any, tuple[NDArray, ...]] = {}
        # The episode the futures belong to: None keys them by (seed, slot, future) only, as
        # algo=rollout does; an int (a collection episode's seed) draws them per episode, so
        # the label noise of two episodes is independent.
        self.episode: int | None = None
        bad = sorted(set(decisions) - set(DECIDED))
        if bad:
            raise ValueError(f"decisions {bad}: a rollout may change only {list(DECIDED)}")
        self.sc, self.horizon, self.mc, self.seed = sim.sc, horizon, mc, seed
        self.decisions = tuple(decisions)
        n = sim.sc.action_counts
        self.width = {d: (getattr(sim, "M" if d == "lt" else "N"), n[d]) for d in self.decisions}
        self.n_cand = 1 + sum(k * (a - 1) for k, a in self.width.values())
        # compact: only the valid candidates are rows (a masked change would replay the base
        # row); the rows' values are the same either way (tested), the cost is not.
        self.compact = bool(compact)
        self._base_policy = base_policy
        # rows -> [sim, policy, the (candidates, devices) of its blocks]
        self._batches: OrderedDict[int, list[Any]] = OrderedDict()
        # the last gains' batch and the base policy bound to it (made by the first gains)
        self.batch: Simulator | None = None
        self.policy: Coordinator | None = None
        self.last_rows = 0  # rows x slots the last ``gains`` simulated (planner slots)
        self.block_values: list[NDArray] = []  # the last call's values per block

    # -------------------------------------------------------------- futures
    def _futures(self, sim: Simulator, H: int) -> tuple[NDArray, NDArray]:
        """``mc`` exogenous futures of H slots: requests (mc, H, K) and the popularity ranking
        in force after each slot (mc, H, C)."""
        sc, K, C, t = self.sc, sim.K, sim.C, sim.t
        req = np.empty((self.mc, H, K), dtype=np.int64)
        pop = np.empty((self.mc, H, C), dtype=np.int64)
        for j in range(self.mc):  # mc is small; each future is vectorised over devices
            rng = np.random.default_rng(self._key(t, j))
            u = rng.random((H, 2, K))
            rank = self._ranking(sim, rng)
            for h in range(H):
                typ = rank[demand.zipf_rank(sim.zipf_cdf, sim.st.zipf_bins, u[h, 1])]
                req[j, h] = np.where(u[h, 0] < sc.p_request, typ, -1)
                if (t + h + 1) % sc.shift_every == 0:
                    rank = np.argsort(rng.random(C))
                pop[j, h] = rank
        return req, pop

    def _key(self, *parts: int) -> list[int]:
        """The seed of one of the planner's streams: (seed, [episode,] parts...)."""
        head = [self.seed] if self.episode is None else [self.seed, 0x5EED, self.episode]
        return [*head, *parts]

    def _ranking(self, sim: Simulator, rng: np.random.Generator) -> NDArray[np.int64]:
        """The ranking (rank -> type) a future starts from (``popularity``)."""
        C = sim.C
        if self.popularity == "known":
            return sim.popularity[0]
        req = sim.slot_record.get("requests") if sim.slot_record else None
        if self.popularity == "unknown" or req is None:
            return np.argsort(rng.random(C))
        counts = np.bincount(req[0][req[0] >= 0], minlength=C)
        return np.lexsort((rng.random(C), -counts))  # most requested first, ties at random

    def _batch(self, rows: int) -> tuple[Simulator, Coordinator]:
        """The rollout batch of ``rows`` rows and the base policy bound to it, made on first use;
        the last few sizes are kept (a batch holds B x K device arrays)."""
        if rows in self._batches:
            self._batches.move_to_end(rows)
        else:
            b = Simulator(self.sc, batch_size=rows, seed=0)
            b.draw_under_override = False  # every slot's requests are the futures'
            pol = self._base_policy.on(b)
            pol.planner = None  # the rollouts play the base policy (algo=rollout plans with it)
            self._batches[rows] = [b, pol, None]
            while len(self._batches) > KEPT_BATCHES and (
                sum(self._batches) * self.sc.K > KEPT_ROW_DEVICES
            ):  # fmt: skip
                self._batches.popitem(last=False)
        b, pol, _ = self._batches[rows]
        return b, pol

    def _load_devices(self, blocks: list[_Block], rows: int) -> None:
        """Place each block's devices in its rows of the batch of ``rows`` rows (the padding
        rows: the last block's last row's), unless the batch holds them already (the same
        episodes' devices in the same rows): as they are (``positions="exact"``), or drawn per
        future inside their small cells (row = candidate * mc + future)."""
        entry = self._batches[rows]
        held = [(blk.n, blk.episode, blk.sim.device_pos[0]) for blk in blocks]
        old = entry[2]
        if old is not None and len(old) == len(held) and all(
            (n, e) == (m, f) and np.array_equal(p, q)
            for (n, e, p), (m, f, q) in zip(held, old, strict=True)
        ):  # fmt: skip
            return
        entry[2] = [(n, e, p.copy()) for n, e, p in held]
        if len(blocks) == 1:  # as it was placed before gains_many (the gains computed here)
            blk = blocks[0]
            pos = (np.repeat(blk.sim.device_pos[:1], blk.n * self.mc, axis=0)
                   if self.positions == "exact" else np.tile(blk.cells, (blk.n, 1, 1)))  # fmt: skip
            entry[0].set_devices(pos)
            return
        pad = rows - sum(blk.n for blk in blocks) * self.mc
        parts: list[list[NDArray]] = [[], [], []]  # positions, gain_F, gain_L
        for blk in blocks:
            for part, x in zip(parts, self._devices(blk), strict=True):
                part.append(np.tile(x, (blk.n, 1, 1)[: x.ndim]))
        if pad:
            for part in parts:
                part.append(np.repeat(part[-1][-1:], pad, axis=0))
        pos, g_f, g_l = (np.concatenate(p) for p in parts)
        entry[0].set_devices(pos, (g_f, g_l))

    def _devices(self, blk: _Block) -> tuple[NDArray, NDArray, NDArray]:
        """A block's device positions and channel gains per future (mc, K, ...), kept per
        episode: a block's rows tile them (row = candidate * mc + future)."""
        src = blk.sim.device_pos[0]
        hit = self._gains.get(blk.episode)
        if hit is None or not np.array_equal(hit[0], src):
            exact = self.positions == "exact"
            pos = np.repeat(blk.sim.device_pos[:1], self.mc, axis=0) if exact else blk.cells
            hit = (src.copy(), pos, *blk.sim.device_gains(pos))
            self._gains.pop(blk.episode, None)
            self._gains[blk.episode] = hit
            if len(self._gains) > KEPT_CELLS:
                self._gains.pop(next(iter(self._gains)))
        return hit[1], hit[2], hit[3]

    def _cell_positions(self, sim: Simulator) -> NDArray[np.float64]:
        """Each future's device positions (mc, K, 2): uniform inside each device's small cell
        (devices off the lattice, which no UAV serves, keep their positions); kept per episode
        while its devices are the same."""
        src = sim.device_pos[0]
        hit = self._cells.get(self.episode)
        if hit is not None and np.array_equal(hit[0], src):
            return hit[1]
        sc, cell = self.sc, sim.device_cell[0]
        inside = cell >= 0
        ij = np.stack(np.divmod(np.maximum(cell, 0), sim.Gc), axis=-1)  # (K, 2) lattice indices
        u = np.random.default_rng(self._key(sim.K, 0xCE11)).random((self.mc, sim.K, 2))
        u = np.minimum(u, 1.0 - 1e-9)  # (ij + u) q / q must floor to ij: the same cell
        drawn = sim.o + (ij[None] + u) * sc.q
        pos = np.where(inside[None, :, None], drawn, src[None])
        self._cells.pop(self.episode, None)
        self._cells[self.episode] = (src.copy(), pos)
        if len(self._cells) > KEPT_CELLS:
            self._cells.pop(next(iter(self._cells)))
        return pos

    # ----------------------------------------------------------- candidates
    def _candidates(self, obs: dict, base: dict) -> tuple[dict, list]:
        """Joint actions of every candidate (n_cand, ...) -- row 0 the base, then each
        (decision, agent, other action) in order, the base action where it is masked -- and
        the (decision, agent index, action index, valid) arrays of rows 1..n_cand-1."""
        acts = {k: np.repeat(v, self.n_cand, axis=0) for k, v in base.items()}
        index = []
        row = 1
        for d in self.decisions:
            k, A = self.width[d]
            b = base[d][0]
            agent = np.repeat(np.arange(k), A - 1)
            j = np.arange(A - 1)[None]
            other = (j + (j >= b[:, None])).ravel()  # each agent's actions but its base one
            valid = obs[f"mask_{d}"][0][agent, other]
            rows = np.arange(row, row + k * (A - 1))
            acts[d][rows, agent] = np.where(valid, other, b[agent])
            index.append((d, agent, other, valid))
            row += k * (A - 1)
        return acts, index

    def _block(self, sim: Simulator, obs: dict, base: dict, episode: int | None, H: int) -> _Block:
        """One episode's block: its futures, candidates, valid rows, tie-break draws and (with
        ``positions="cell"``) devices, every stream keyed by ``episode``."""
        own = self.episode
        self.episode = episode
        try:
            req, pop = self._futures(sim, H)
            acts, index = self._candidates(obs, base)
            valid = np.concatenate([[True], *(v for *_, v in index)])  # row 0: the base action
            keep = np.flatnonzero(valid) if self.compact else np.arange(self.n_cand)
            draws = CommonDraws(np.random.default_rng(self._key(sim.t, self.mc)), self.mc)
            cells = self._cell_positions(sim) if self.positions == "cell" else None
        finally:
            self.episode = own
        rows = {k: np.repeat(v[keep], self.mc, axis=0) for k, v in acts.items()}
        return _Block(sim, episode, base, req, pop, rows, index, keep, keep.size, draws, cells)

    def gains(self, sim: Simulator, obs: dict, base: dict) -> Gains:
        """Paired gains of every one-agent change of the joint action ``base`` (B = 1 arrays)
        at ``sim``'s current slot, the futures keyed by ``self.episode``."""
        return self.gains_many([sim], [obs], [base], [self.episode])[0]

    def gains_many(
        self, sims: list[Simulator], obss: list[dict], bases: list[dict],
        episodes: list[int | None],
    ) -> list[Gains]:  # fmt: skip
        """:meth:`gains` of several episodes at the same slot, each episode's futures keyed by
        its ``episodes`` entry: one batch whose rows are blocks, one block (valid candidates x
        mc futures) per episode, split into several batches where the rows x devices would
        exceed :data:`MAX_ROW_DEVICES`. Each block's gains are bit for bit its own ``gains``'
        (tested). ``last_rows`` is then the rows x slots of all blocks (padding left out)."""
        if not sims or not len(sims) == len(obss) == len(bases) == len(episodes):
            raise ValueError("RolloutPlanner.gains_many: one obs, base and episode per sim")
        t = sims[0].t
        if any(s.t != t for s in sims):
            raise ValueError("RolloutPlanner.gains_many: the episodes are not at the same slot")
        H = min(self.horizon, self.sc.T - t)
        if H < 1:
            raise ValueError("RolloutPlanner.gains: the episode is over (t = T)")
        blocks = [self._block(*a, H) for a in zip(sims, obss, bases, episodes, strict=True)]
        cap = max(1, MAX_ROW_DEVICES // max(1, self.sc.K))
        out: list[Gains] = []
        self.last_rows, self.block_values = 0, []
        chunk: list[_Block] = []
        for blk in blocks:
            if chunk and (sum(c.n for c in chunk) + blk.n) * self.mc > cap:
                out += self._roll(chunk, H)
                chunk = []
            chunk.append(blk)
        out += self._roll(chunk, H)
        self.last_values = self.block_values[-1]  # kept for diagnostics
        return out

    def _roll(self, blocks: list[_Block], H: int) -> list[Gains]:
        """Simulate the blocks in one batch (padded up to :func:`bucket` rows when several) and
        read each block's gains."""
        mc = self.mc
        real = [blk.n * mc for blk in blocks]
        rows = real[0] if len(blocks) == 1 else bucket(sum(real))
        pad = rows - sum(real)
        b, policy = self.batch, self.policy = self._batch(rows)
        self._load_devices(blocks, rows)
        reps = [*real[:-1], real[-1] + pad]  # the padding rows copy the last block
        load_states(b, [blk.sim for blk in blocks], reps)
        learners = self._base_policy.learners
        if len(blocks) == 1:
            policy.rng, policy.learners, b.row_blocks = blocks[0].draws, learners, None
        else:
            policy.rng = BlockDraws([blk.draws for blk in blocks], real, pad)
            b.row_blocks = [*real, pad] if pad else real
            policy.learners = {d: PerBlock(x, b.row_blocks) for d, x in learners.items()}

        def cat(parts: list[NDArray]) -> NDArray:
            if pad:
                parts = [*parts, np.repeat(parts[-1][-1:], pad, axis=0)]
            return parts[0] if len(parts) == 1 else np.concatenate(parts)

        acts = {k: cat([blk.rows[k] for blk in blocks]) for k in blocks[0].rows}
        value = np.zeros(b.B)
        for h in range(H):
            if h:
                acts, _ = policy.act(b.observe(), 0.0)
            req = cat([np.tile(blk.req[:, h], (blk.n, 1)) for blk in blocks])
            value += b.step(acts, requests=req)["ee"]
            b.popularity = cat([np.tile(blk.pop[:, h], (blk.n, 1)) for blk in blocks])
        self.last_rows += sum(real) * H
        out, at = [], 0
        for blk, r in zip(blocks, real, strict=True):
            out.append(self._read(blk, value[at : at + r]))
            at += r
        return out

    def _read(self, blk: _Block, value: NDArray[np.float64]) -> Gains:
        """A block's gains from its rows' values (row = valid candidate * mc + future)."""
        mc = self.mc
        v = np.repeat(value[:mc][None], self.n_cand, axis=0)  # a masked change replays the base
        v[blk.keep] = value.reshape(blk.n, mc)
        self.block_values.append(v)
        diff = v[1:] - v[0]  # paired over the common futures
        g_mean, g_se = diff.mean(axis=1), diff.std(axis=1, ddof=1) / np.sqrt(mc)
        out_m, out_s, out_b = {}, {}, {}
        at = 0
        for d, agent, other, valid in blk.index:
            k, A = self.width[d]
            m = np.full((k, A), np.nan)
            s = np.full((k, A), np.nan)
            sl = slice(at, at + agent.size)
            m[agent[valid], other[valid]] = g_mean[sl][valid]
            s[agent[valid], other[valid]] = g_se[sl][valid]
            bd = blk.base[d][0].astype(np.int64)
            m[np.arange(k), bd] = 0.0
            s[np.arange(k), bd] = 0.0
            out_m[d], out_s[d], out_b[d] = m, s, bd
            at += agent.size
        return Gains(out_m, out_s, out_b)

    def improve(
        self, sim: Simulator, obs: dict, base: dict
    ) -> tuple[dict[str, NDArray[np.int64]], dict[str, int], Gains]:
        """``base`` with every agent's best change whose paired gain is positive and more than
        twice its SE; also the number of changes per decision and the gains."""
        g = self.gains(sim, obs, base)
        out = {k: v.copy() for k, v in base.items()}
        changed = {}
        for d in self.decisions:
            m = g.mean[d]  # NaN (masked) fails both comparisons
            ok = np.where((m > 0.0) & (m > 2.0 * g.se[d]), m, -np.inf)
            best = ok.argmax(axis=1)
            take = np.isfinite(ok.max(axis=1))
            out[d][0] = np.where(take, best, base[d][0])
            changed[d] = int(take.sum())
        return out, changed, g
