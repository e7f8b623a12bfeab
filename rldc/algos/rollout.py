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
#: Rollout batches (one per number of valid candidates) a planner keeps.
KEPT_BATCHES = 4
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


@dataclass
class Gains:
    """Every one-agent change's paired gain over the base action, per decision ``d``:
    ``mean[d]``, ``se[d]`` (n_agents, n_actions) in bit/J summed over the horizon; 0 at the
    base action, NaN at masked actions. ``base[d]`` (n_agents,) is the base action."""

    mean: dict[str, NDArray[np.float64]]
    se: dict[str, NDArray[np.float64]]
    base: dict[str, NDArray[np.int64]]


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
        # the devices whose in-cell draws _dev_pos holds (positions="cell")
        self._dev_src: NDArray | None = None
        self._dev_pos: NDArray | None = None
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
        self._batches: OrderedDict[int, list[Any]] = OrderedDict()  # n -> [sim, policy, devices]
        # the last gains' batch and the base policy bound to it (made by the first gains)
        self.batch: Simulator | None = None
        self.policy: Coordinator | None = None
        self.last_rows = 0  # rows x slots the last ``gains`` simulated (planner slots)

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

    def _batch(self, n: int) -> tuple[Simulator, Coordinator]:
        """The rollout batch of ``n`` candidates x ``mc`` futures and the base policy bound to it,
        made on first use; the last few sizes are kept (a batch holds B x K device arrays)."""
        if n in self._batches:
            self._batches.move_to_end(n)
        else:
            b = Simulator(self.sc, batch_size=n * self.mc, seed=0)
            b.draw_under_override = False  # every slot's requests are the futures'
            pol = self._base_policy.on(b)
            pol.planner = None  # the rollouts play the base policy (algo=rollout plans with it)
            self._batches[n] = [b, pol, None]
            if len(self._batches) > KEPT_BATCHES:
                self._batches.popitem(last=False)
        b, pol, _ = self._batches[n]
        return b, pol

    def _load_devices(self, sim: Simulator, n: int) -> None:
        """When the batch of ``n`` candidates does not hold ``sim``'s devices (a new episode),
        place them in every row: as they are (``positions="exact"``), or drawn per future
        inside their small cells."""
        src = sim.device_pos[0]
        entry = self._batches[n]
        if entry[2] is not None and np.array_equal(entry[2], src):
            return
        entry[2] = src.copy()
        b = entry[0]
        if self.positions == "exact":
            b.set_devices(np.repeat(sim.device_pos[:1], b.B, axis=0))
            return
        if self._dev_src is None or not np.array_equal(self._dev_src, src):
            self._dev_src, self._dev_pos = src.copy(), self._cell_positions(sim)
        b.set_devices(np.tile(self._dev_pos, (n, 1, 1)))  # row = cand * mc + j

    def _cell_positions(self, sim: Simulator) -> NDArray[np.float64]:
        """Each future's device positions (mc, K, 2): uniform inside each device's small cell
        (devices off the lattice, which no UAV serves, keep their positions)."""
        sc, src, cell = self.sc, sim.device_pos[0], sim.device_cell[0]
        inside = cell >= 0
        ij = np.stack(np.divmod(np.maximum(cell, 0), sim.Gc), axis=-1)  # (K, 2) lattice indices
        u = np.random.default_rng(self._key(sim.K, 0xCE11)).random((self.mc, sim.K, 2))
        u = np.minimum(u, 1.0 - 1e-9)  # (ij + u) q / q must floor to ij: the same cell
        drawn = sim.o + (ij[None] + u) * sc.q
        return np.where(inside[None, :, None], drawn, src[None])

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

    def gains(self, sim: Simulator, obs: dict, base: dict) -> Gains:
        """Paired gains of every one-agent change of the joint action ``base`` (B = 1 arrays)
        at ``sim``'s current slot."""
        H = min(self.horizon, self.sc.T - sim.t)
        if H < 1:
            raise ValueError("RolloutPlanner.gains: the episode is over (t = T)")
        req, pop = self._futures(sim, H)
        acts, index = self._candidates(obs, base)
        mc = self.mc
        valid = np.concatenate([[True], *(v for *_, v in index)])  # row 0: the base action
        keep = np.flatnonzero(valid) if self.compact else np.arange(self.n_cand)
        n = keep.size
        rows = {k: np.repeat(v[keep], mc, axis=0) for k, v in acts.items()}  # row = cand * mc + j
        b, policy = self.batch, self.policy = self._batch(n)
        self._load_devices(sim, n)
        load_state(b, sim, devices=False)
        policy.rng = CommonDraws(np.random.default_rng(self._key(sim.t, mc)), mc)
        value = np.zeros(b.B)
        for h in range(H):
            if h:
                rows, _ = policy.act(b.observe(), 0.0)
            value += b.step(rows, requests=np.tile(req[:, h], (n, 1)))["ee"]
            b.popularity = np.tile(pop[:, h], (n, 1))
        self.last_rows = b.B * H
        v = np.repeat(value[:mc][None], self.n_cand, axis=0)  # a masked change replays the base
        v[keep] = value.reshape(n, mc)
        self.last_values = v  # kept for diagnostics
        diff = v[1:] - v[0]  # paired over the common futures
        g_mean, g_se = diff.mean(axis=1), diff.std(axis=1, ddof=1) / np.sqrt(mc)
        out_m, out_s, out_b = {}, {}, {}
        at = 0
        for d, agent, other, valid in index:
            k, A = self.width[d]
            m = np.full((k, A), np.nan)
            s = np.full((k, A), np.nan)
            sl = slice(at, at + agent.size)
            m[agent[valid], other[valid]] = g_mean[sl][valid]
            s[agent[valid], other[valid]] = g_se[sl][valid]
            bd = base[d][0].astype(np.int64)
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
