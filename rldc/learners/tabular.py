"""Sparse tabular Q-learning for one decision type of the RLDC algorithm (paper eq. 23-25).

One :class:`TabularQ` holds the Q tables of all agents taking the same kind of decision (e.g.
every leader's LT learner). Each agent owns a separate table mapping a state key (``bytes``) to a
row of Q values; rows are created only when an agent is updated in that state.

``learner=tabular`` (:class:`TabularConfig`, the paper's learners) builds a
:class:`TabularFactory`: one :class:`TabularLearner` per learned decision.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from rldc.learners.base import LearnerConfig, SeedOf, _one_of, _real

Q_OVER = ("independent", "joint")
TABULAR_STATES = ("printed", "local")  # rldc.algos.states.STATE_FNS (which imports the simulator)

JOINT_LIMIT = 10_000
"""Largest joint action space (``n_actions ** n_agents``) accepted with ``q_over="joint"``."""


class TabularQ:
    """Sparse Q tables (dict: state key -> np.ndarray of Q values), one per agent, zero-initialised.

    ``q_over="independent"``: agent i keeps Q_i(s, a_i) over its own action.
    ``q_over="joint"``: agent i keeps Q_i(s, a) over the joint action ``a`` (flat index
    ``np.ravel_multi_index(a, (n_actions,) * n_agents)``, agent 0 most significant) and plays its
    own component of the joint action that maximises Q_i, as in the paper.

    Update (eq. 25): Q(s,a) <- Q(s,a) + beta * (r + sigma * max_{a' valid in s'} Q(s',a') - Q(s,a)),
    with ``beta`` the learning rate and ``sigma`` the discount factor.
    """

    def __init__(
        self,
        n_agents: int,
        n_actions: int,
        *,
        beta: float,
        sigma: float,
        q_over: str = "independent",
        rng: np.random.Generator,
    ) -> None:
        _check_int("n_agents", n_agents)
        _check_int("n_actions", n_actions)
        TabularConfig(beta=beta, sigma=sigma, q_over=q_over)  # the settings' one range check
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        joint_size = int(n_actions) ** int(n_agents)
        if q_over == "joint" and joint_size > JOINT_LIMIT:
            raise ValueError(
                f"q_over='joint' needs n_actions ** n_agents = {n_actions} ** {n_agents} = "
                f"{joint_size} joint actions, above the limit of {JOINT_LIMIT}; "
                "use q_over='independent'"
            )
        self.n_agents = int(n_agents)
        self.n_actions = int(n_actions)
        self.beta = float(beta)
        self.sigma = float(sigma)
        self.q_over = q_over
        self._joint = q_over == "joint"
        self._row_len = joint_size if self._joint else self.n_actions
        self._rng = rng
        self._tables: list[dict[bytes, np.ndarray]] = [{} for _ in range(self.n_agents)]
        self._zero = np.zeros(self._row_len)
        self._zero.flags.writeable = False  # shared default for absent keys; must never change
        # Place value of each agent's component in the flat joint index (agent 0 most significant).
        self._strides = self.n_actions ** np.arange(self.n_agents - 1, -1, -1, dtype=np.int64)

    # ------------------------------------------------------------------ reading

    def _gather(self, keys: Sequence[bytes]) -> np.ndarray:
        """Rows of every agent's table for its key, (n_agents, row_len); absent keys read as 0."""
        zero = self._zero
        return np.array([t.get(k, zero) for t, k in zip(self._tables, keys)])

    def q_values(self, keys: Sequence[bytes]) -> np.ndarray:
        """Q of each agent's own action in its state, shape (n_agents, n_actions).

        In joint mode: for each own action, the best joint value over the other agents' components
        (no mask applied).
        """
        self._check_keys("keys", keys)
        q = self._gather(keys)
        if not self._joint:
            return q
        shape = (self.n_agents,) + (self.n_actions,) * self.n_agents
        q = q.reshape(shape)
        out = np.empty((self.n_agents, self.n_actions))
        for i in range(self.n_agents):
            others = tuple(j for j in range(self.n_agents) if j != i)
            out[i] = q[i].max(axis=others) if others else q[i]
        return out

    def table_size(self) -> int:
        """Total number of stored (visited and updated) states over all agents."""
        return sum(len(t) for t in self._tables)

    # ------------------------------------------------------------------ acting

    def act(self, keys: Sequence[bytes], mask: np.ndarray, epsilon: float) -> np.ndarray:
        """Epsilon-greedy actions over valid actions, int64 (n_agents,).

        With probability ``epsilon`` (per agent) a uniformly random valid action, otherwise the
        greedy one with ties broken uniformly at random. ``mask[i, a]`` True means valid.
        """
        self._check_keys("keys", keys)
        # Rows without a valid action are detected below (independent) or here (joint).
        mask = self._check_mask("mask", mask, require_valid=self._joint)
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon={epsilon!r} must lie in [0, 1]")
        q = self._gather(keys)
        # Column 0 decides exploration, the rest are tie-breaking / exploration noise.
        u = self._rng.random((self.n_agents, self.n_actions + 1))
        explore = u[:, :1] < epsilon
        noise = u[:, 1:]
        if self._joint:
            own = np.where(mask, noise, -1.0).argmax(axis=1)
            greedy = self._joint_greedy(q, mask)
            return np.where(explore[:, 0], own, greedy).astype(np.int64, copy=False)
        qm = np.where(mask, q, -np.inf)
        best = qm.max(axis=1, keepdims=True)
        if best.min() == -np.inf:
            self._check_mask("mask", mask)
        ties = qm == best
        # Argmax of iid uniforms over a candidate set is a uniform pick from it: the valid actions
        # when exploring, the tied greedy actions otherwise.
        candidates = np.where(explore, mask, ties)
        return np.where(candidates, noise, -1.0).argmax(axis=1).astype(np.int64, copy=False)

    def _joint_greedy(self, q: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Own component of each agent's best valid joint action, ties broken at random."""
        qm = q if mask.all() else np.where(_joint_mask(mask), q, -np.inf)
        ties = qm == qm.max(axis=1, keepdims=True)
        best = qm.argmax(axis=1)
        tied = np.flatnonzero(ties.sum(axis=1) > 1)
        if tied.size:  # noise only for rows that need it: joint rows can be long
            noise = self._rng.random((tied.size, self._row_len))
            best[tied] = np.where(ties[tied], noise, -1.0).argmax(axis=1)
        return (best // self._strides) % self.n_actions

    # ------------------------------------------------------------------ learning

    def update(
        self,
        keys: Sequence[bytes],
        actions: np.ndarray,
        rewards: np.ndarray,
        next_keys: Sequence[bytes],
        next_mask: np.ndarray,
        active: np.ndarray | None = None,
        done: bool = False,
        steps: np.ndarray | None = None,
    ) -> np.ndarray:
        """One eq. (25) step for every active agent; returns TD errors (n_agents,), 0 if inactive.

        ``steps`` (n_agents,) int >= 1: slots the transition spans; the bootstrap is discounted by
        ``sigma ** steps`` (1 slot if None).

        ``actions`` are the agents' own actions (in joint mode, together the joint action taken).
        ``done=True`` drops the bootstrap term. Inactive agents are left untouched and their state
        key is not inserted.
        """
        # Longer than 80 lines, kept whole: checks, TD target and the per-agent writes run once
        # per decision per slot, the tabular learner's hot path (docs/performance.md); the
        # checks convert the arguments the target then reads.
        n = self.n_agents
        self._check_keys("keys", keys)
        self._check_keys("next_keys", next_keys)
        actions = np.asarray(actions)
        if actions.shape != (n,) or actions.dtype.kind not in "iu":
            raise ValueError(
                f"actions must be an integer array of shape ({n},), "
                f"got {actions.dtype} {actions.shape}"
            )
        acts = actions.tolist()
        if min(acts) < 0 or max(acts) >= self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions}), got {acts}")
        rewards = np.asarray(rewards, dtype=np.float64)
        if rewards.shape != (n,):
            raise ValueError(f"rewards must have shape ({n},), got {rewards.shape}")
        next_mask = self._check_mask("next_mask", next_mask, require_valid=False)
        if active is None:
            agents = range(n)
        else:
            active = np.asarray(active)
            if active.shape != (n,) or active.dtype != np.bool_:
                raise ValueError(
                    f"active must be a bool array of shape ({n},), "
                    f"got {active.dtype} {active.shape}"
                )
            agents = np.flatnonzero(active).tolist()
            if not agents:
                return np.zeros(n)

        tables = self._tables
        if done:
            target = rewards
        else:
            q_next = self._gather(next_keys)
            if not next_mask.all():
                valid = _joint_mask(next_mask) if self._joint else next_mask
                q_next = np.where(valid, q_next, -np.inf)
            if steps is None:
                disc = self.sigma
            else:
                steps = np.asarray(steps)
                if steps.shape != (n,) or steps.dtype.kind not in "iu" or (steps < 1).any():
                    raise ValueError(f"steps must be an integer array of shape ({n},), >= 1")
                disc = self.sigma ** steps.astype(np.float64)
            target = rewards + disc * q_next.max(axis=1)
        targets = target.tolist()
        # One finiteness check covers NaN/inf rewards and active agents without a valid next
        # action (their max is -inf); diagnose only on failure.
        if not math.isfinite(sum(targets[i] for i in agents)):
            self._diagnose(rewards, next_mask, agents)

        if self._joint:
            joint = 0
            for a in acts:
                joint = joint * self.n_actions + a
            acts = [joint] * n
        beta = self.beta
        row_len = self._row_len
        td = [0.0] * n
        for i in agents:
            table = tables[i]
            row = table.get(keys[i])
            if row is None:
                row = table[keys[i]] = np.zeros(row_len)
            a = acts[i]
            delta = targets[i] - float(row[a])
            row[a] += beta * delta
            td[i] = delta
        return np.array(td)

    def _diagnose(self, rewards: np.ndarray, next_mask: np.ndarray, agents: Sequence[int]) -> None:
        """Raise the ValueError explaining a non-finite TD target."""
        if not np.all(np.isfinite(rewards[agents])):
            raise ValueError(f"rewards must be finite, got {rewards.tolist()}")
        if self._joint:
            raise ValueError("next_mask: every agent needs a valid next action in joint mode")
        bad = [i for i in agents if not next_mask[i].any()]
        raise ValueError(f"next_mask: active agents {bad} have no valid next action")

    # ------------------------------------------------------------------ persistence

    def state_dict(self) -> dict:
        """Plain, picklable copy of the tables and settings (the rng is not included)."""
        return {
            "n_agents": self.n_agents,
            "n_actions": self.n_actions,
            "q_over": self.q_over,
            "beta": self.beta,
            "sigma": self.sigma,
            "tables": [{k: v.copy() for k, v in t.items()} for t in self._tables],
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore tables, ``beta`` and ``sigma``; a mismatched layout raises ValueError."""
        for field in ("n_agents", "n_actions", "q_over"):
            if field not in d:
                raise ValueError(f"state dict lacks field {field!r}")
            if d[field] != getattr(self, field):
                raise ValueError(
                    f"state dict {field}={d[field]!r} does not match this learner's "
                    f"{field}={getattr(self, field)!r}"
                )
        tables = d.get("tables")
        if not isinstance(tables, list) or len(tables) != self.n_agents:
            raise ValueError(f"state dict field 'tables' must be a list of {self.n_agents} dicts")
        new_tables: list[dict[bytes, np.ndarray]] = []
        for i, t in enumerate(tables):
            new: dict[bytes, np.ndarray] = {}
            for k, v in t.items():
                row = np.array(v, dtype=np.float64)
                if not isinstance(k, bytes) or row.shape != (self._row_len,):
                    raise ValueError(
                        f"state dict field 'tables'[{i}] needs bytes keys and rows of shape "
                        f"({self._row_len},), got {type(k).__name__} key, row {row.shape}"
                    )
                new[k] = row
            new_tables.append(new)
        beta, sigma = float(d.get("beta", self.beta)), float(d.get("sigma", self.sigma))
        try:
            TabularConfig(beta=beta, sigma=sigma, q_over=self.q_over)
        except ValueError as err:
            raise ValueError(f"state dict {err}") from None
        self._tables = new_tables
        self.beta, self.sigma = beta, sigma

    # ------------------------------------------------------------------ validation

    def _check_keys(self, name: str, keys: Sequence[bytes]) -> None:
        if len(keys) != self.n_agents:
            raise ValueError(f"{name} must hold {self.n_agents} state keys, got {len(keys)}")

    def _check_mask(self, name: str, mask: np.ndarray, require_valid: bool = True) -> np.ndarray:
        mask = np.asarray(mask)
        if mask.shape != (self.n_agents, self.n_actions) or mask.dtype != np.bool_:
            raise ValueError(
                f"{name} must be a bool array of shape ({self.n_agents}, {self.n_actions}), "
                f"got {mask.dtype} {mask.shape}"
            )
        if require_valid and not mask.any(axis=1).all():
            bad = np.flatnonzero(~mask.any(axis=1)).tolist()
            raise ValueError(f"{name}: agents {bad} have no valid action")
        return mask


def _check_int(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name}={value!r} must be an integer >= 1")


def _joint_mask(mask: np.ndarray) -> np.ndarray:
    """Flat validity of every joint action, (n_actions ** n_agents,): outer product of rows."""
    out = mask[0]
    for row in mask[1:]:
        out = np.logical_and.outer(out, row).ravel()
    return out


class TabularLearner:
    """A decision's learner for B environments: one :class:`TabularQ` shared by the batch.

    States arrive as integer arrays (B, n_agents, d) (the paper's per-learner states); the table
    key of a state is its int16 bytes, an exact encoding of the state as printed.
    """

    def __init__(
        self,
        n_agents: int,
        n_actions: int,
        *,
        beta: float,
        sigma: float,
        q_over: str,
        rng: np.random.Generator,
    ) -> None:
        self.q = TabularQ(n_agents, n_actions, beta=beta, sigma=sigma, q_over=q_over, rng=rng)
        self._key_cache: list[tuple[np.ndarray, list[list[bytes]]]] = []
        self._decided = 0  # decisions taken since the last stats() call ...
        self._unseen = 0  # ... in a state absent from the agent's table (all-zero Q: a tie-break)

    @staticmethod
    def keys(state: np.ndarray) -> list[list[bytes]]:
        """Per environment, per agent state keys."""
        s = np.ascontiguousarray(state, dtype=np.int16)
        return [[row.tobytes() for row in env] for env in s]

    def _keys(self, state: np.ndarray) -> list[list[bytes]]:
        """``keys`` of a state array, remembered for the last two read-only arrays seen: a slot's
        states are used by act and update, and its next states by update and the next slot's act.
        Writable arrays could change between calls and are never cached."""
        if state.flags.writeable:
            return self.keys(state)
        cache = self._key_cache
        for obj, keys in cache:
            if obj is state:
                return keys
        keys = self.keys(state)
        cache.append((state, keys))
        if len(cache) > 2:
            cache.pop(0)
        return keys

    def q_values(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Q (B, n_agents, n_actions) of every agent's table in its state (unseen states read
        as 0), ``-inf`` at masked actions; reads nothing into the decided/unseen counts."""
        q = np.stack([self.q.q_values(k) for k in self._keys(state)]).astype(float)
        return np.where(mask, q, -np.inf)

    def act(self, state: np.ndarray, mask: np.ndarray, epsilon: float) -> np.ndarray:
        keys = self._keys(state)
        tables = self.q._tables
        self._decided += len(keys) * len(tables)
        self._unseen += sum(k not in t for env in keys for t, k in zip(tables, env))
        if len(keys) == 1:
            return self.q.act(keys[0], mask[0], epsilon)[None]
        return np.stack([self.q.act(k, m, epsilon) for k, m in zip(keys, mask)])

    def update(
        self,
        state: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_state: np.ndarray,
        next_mask: np.ndarray,
        active: np.ndarray,
        done: bool,
        steps: np.ndarray | None = None,
    ) -> dict[str, float]:
        keys, next_keys = self._keys(state), self._keys(next_state)
        rows = steps if steps is not None else [None] * len(keys)
        for k, a, r, nk, nm, act, st in zip(
            keys, action, reward, next_keys, next_mask, active, rows
        ):
            if act.any():
                self.q.update(k, a, r, nk, nm, act, done, st)
        return {}

    def size(self) -> int:
        return self.q.table_size()

    def stats(self) -> dict[str, float]:
        """Share of decisions taken in unseen states since the last call (then reset)."""
        share = self._unseen / self._decided if self._decided else 0.0
        self._decided = self._unseen = 0
        return {"unseen": share}

    def state_dict(self) -> dict:
        """The tables packed per agent as (keys (n, key bytes) uint8, Q (n, A) float64) arrays:
        exact, and far smaller to pickle than a dict of many small arrays."""
        d = self.q.state_dict()
        d["tables"] = [_pack(t) for t in d["tables"]]
        return d

    def load_state_dict(self, d: dict) -> None:
        d = dict(d)
        d["tables"] = [_unpack(t) for t in d["tables"]]
        self.q.load_state_dict(d)


@dataclass
class TabularConfig(LearnerConfig):
    """The paper's learners: sparse Q tables, eq. (25)."""

    kind: str = "tabular"
    beta: float = 0.1  # learning rate (eq. 25)
    q_over: str = "independent"  # or "joint" where the joint action space is <= 1e4
    state: str = "printed"  # the paper's states, or "local" (rldc/algos/states.py)

    def validate(self) -> None:
        super().validate()
        _real("beta", self.beta, lambda v: 0.0 < v <= 1.0, "in (0, 1]")
        _one_of("q_over", self.q_over, Q_OVER)
        _one_of("state", self.state, TABULAR_STATES)

    def make(
        self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu"
    ) -> TabularFactory:
        from rldc.algos.states import STATE_FNS

        return TabularFactory(self, rng, STATE_FNS[self.state])


class TabularFactory:
    """Builds one :class:`TabularLearner` per learned decision (all sharing the learners'
    generator ``rng``); ``state_fn`` gives their integer states (``learner.state``). Built by
    :meth:`TabularConfig.make`."""

    def __init__(
        self, cfg: TabularConfig, rng: np.random.Generator, state_fn: Callable[..., Any]
    ) -> None:
        self.cfg, self.rng, self.state_fn = cfg, rng, state_fn

    def __call__(self, decision: Any, sim: Any) -> TabularLearner:
        c = self.cfg
        return TabularLearner(
            decision.n_agents, decision.n_actions, beta=c.beta, sigma=c.sigma, q_over=c.q_over,
            rng=self.rng,
        )  # fmt: skip


def _pack(table: dict[bytes, np.ndarray]) -> dict[str, np.ndarray]:
    if not table:
        return {"keys": np.zeros((0, 0), np.uint8), "q": np.zeros((0, 0))}
    keys = list(table)
    width = len(keys[0])
    return {
        "keys": np.frombuffer(b"".join(keys), dtype=np.uint8).reshape(len(keys), width),
        "q": np.stack([table[k] for k in keys]),
    }


def _unpack(packed: dict[str, np.ndarray]) -> dict[bytes, np.ndarray]:
    return {k.tobytes(): q.copy() for k, q in zip(packed["keys"], packed["q"])}
