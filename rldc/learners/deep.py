"""Deep RLDC, the ``learner=dqn`` learner: the ``Learner`` protocol of rldc.algos.coordinator
over one DQN head per decision.

This file is the learner: its settings (:class:`DQNConfig`), the per-decision learner
(:class:`DQNLearner`) and its factory. :mod:`rldc.learners.dqn` is a part of it, the head one
decision's learner owns (networks, loss, replay, schedule); the head reads the settings it is
handed and imports nothing of this file.

``DQNConfig.make(...)`` returns a :class:`DQNFactory`: calling it
with ``(decision, sim)`` builds a :class:`DQNLearner` for that decision, and its
:meth:`DQNFactory.state_fn` turns an observation into the per-decision feature arrays of
:mod:`rldc.envs.features` (the trainer hands it to the Coordinator in place of the paper's
integer states).

A :class:`DQNLearner` owns one :class:`rldc.learners.dqn.DQNHead` shared by all agents of its
decision: ``act`` flattens the ``(B, n_agents)`` rows into one batch (masks respected), ``update``
stores the active rows and runs the head's scheduled gradient steps (``replay_ratio`` gradient
samples per stored transition, after ``warmup`` stored transitions).

Reward normalisation (docs/deep.md): the replay holds raw rewards; the TD target uses
``reward * reward_scale / rms`` where ``rms`` is the running root mean square of every active
reward this learner has seen (exact running moments, part of the state dict), so r^ER in
{-10, 0, 1}, bit/J rewards up to ~1e4 and cumulative task counts all train at unit scale with
the same lr and Huber threshold. Changing ``rms`` rescales all stored rewards consistently, since
the scale is applied when a batch is sampled. ``reward_norm: none`` disables it.

torch (and with it the head) is imported where it is used: the registry
(:mod:`rldc.learners.config`) and ``rldc-train --help`` read the settings only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from rldc.envs.features import EncoderCache
from rldc.learners.base import (
    LearnerConfig,
    SeedOf,
    _bad,
    _bool,
    _int_at_least,
    _is_int,
    _one_of,
    _real,
)

if TYPE_CHECKING:
    import torch

__all__ = ["DQNConfig", "DQNFactory", "DQNLearner"]

STORAGES = ("memory", "memmap")
REWARD_NORMS = ("rms", "none")
_FORMAT = 1
Sim = Any  # the simulator the features are read from (rldc.envs faces hold one as ``sim``)


@dataclass
class DQNConfig(LearnerConfig):
    """Deep RLDC: one double-DQN head per decision, shared by its agents (docs/deep.md)."""

    kind: str = "dqn"
    hidden: list[int] = field(default_factory=lambda: [256, 256])  # [] gives a linear Q-function
    lr: float = 5e-4  # Adam learning rate
    batch_size: int = 256  # transitions per gradient step (uniform, with replacement)
    buffer_size: int = 100_000  # replay capacity per decision; the oldest are overwritten
    warmup: int = 1_000  # transitions stored before the first gradient step
    replay_ratio: float = 4.0  # gradient samples per stored transition, per head
    target_tau: float = 0.01  # Polyak factor (1.0: hard copies)
    target_update_every: int = 1  # gradient steps between target updates
    grad_clip: float = 10.0  # max global gradient L2 norm (inf: no clipping)
    huber_delta: float = 1.0  # Huber loss threshold
    double: bool = True  # double DQN: next action from the online net, value from the target
    dueling: bool = False  # value + advantage streams
    reward_scale: float = 1.0  # rewards are multiplied by this (and 1/RMS) in the TD target
    storage: str = "memory"  # replay on the head's device, or "memmap" (host files, torchrl)
    view: int = 2  # egocentric map radius, in the decision's own cells (features.py)
    reward_norm: str = "rms"  # per-decision running-RMS reward scaling, or "none"
    checkpoint_replay: bool = True  # false: lean checkpoints (a resume restarts the replay empty)

    def validate(self) -> None:
        super().validate()
        h = self.hidden
        if not isinstance(h, list) or not all(_is_int(w) and w >= 1 for w in h):
            _bad("hidden", h, "a list of integers >= 1")
        _real("lr", self.lr, lambda v: v > 0, "> 0")
        for key in ("batch_size", "buffer_size", "target_update_every", "view"):
            _int_at_least(key, getattr(self, key), 1)
        if self.buffer_size < self.batch_size:
            _bad("buffer_size", self.buffer_size, f">= batch_size={self.batch_size}")
        if not _is_int(self.warmup) or not 0 <= self.warmup <= self.buffer_size:
            _bad("warmup", self.warmup, f"in [0, buffer_size={self.buffer_size}]")
        _real("replay_ratio", self.replay_ratio, lambda v: v > 0,
              "> 0 (gradient samples per stored transition)")  # fmt: skip
        _real("target_tau", self.target_tau, lambda v: 0.0 < v <= 1.0, "in (0, 1]")
        _real("grad_clip", self.grad_clip, lambda v: v > 0, "> 0 (inf: no clipping)", inf=True)
        _real("huber_delta", self.huber_delta, lambda v: v > 0, "> 0")
        _real("reward_scale", self.reward_scale, lambda v: True, "a finite number")
        for key in ("double", "dueling", "checkpoint_replay"):
            _bool(key, getattr(self, key))
        _one_of("storage", self.storage, STORAGES)
        _one_of("reward_norm", self.reward_norm, REWARD_NORMS)

    def make(self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu") -> DQNFactory:
        return DQNFactory(self, seed_of, device)


def _dqn_config(cfg: DQNConfig | Mapping[str, Any]) -> DQNConfig:
    """A DQNConfig, or one from a mapping of its settings (missing keys take the defaults)."""
    if isinstance(cfg, DQNConfig):
        return cfg
    return DQNConfig.from_settings({"kind": "dqn", **dict(cfg)})


class DQNLearner:
    """One decision's learner: a DQN head shared by its ``n_agents`` agents (Learner protocol)."""

    def __init__(
        self,
        name: str,
        n_agents: int,
        n_actions: int,
        obs_dim: int,
        cfg: DQNConfig | Mapping[str, Any],
        *,
        seed: int = 0,
        device: str | torch.device = "cpu",
    ) -> None:
        from rldc.learners.dqn import DQNHead

        self.name = name
        self.n_agents = int(n_agents)
        self.n_actions = int(n_actions)
        self.obs_dim = int(obs_dim)
        hcfg = _dqn_config(cfg)
        self.head = DQNHead(self.obs_dim, self.n_actions, hcfg, device=device, seed=int(seed))
        self.base_scale = float(hcfg.reward_scale)
        self.reward_norm = hcfg.reward_norm
        self.checkpoint_replay = hcfg.checkpoint_replay  # False: checkpoints omit the replay
        self._sum_sq = 0.0  # running second moment of the active rewards seen
        self._count = 0

    # ------------------------------------------------------------------ normalisation
    def reward_rms(self) -> float:
        """Running RMS of the rewards seen (1.0 before any, or when all were 0)."""
        if self._count == 0 or self._sum_sq <= 0.0:
            return 1.0
        return math.sqrt(self._sum_sq / self._count)

    def reward_scale(self) -> float:
        """Factor applied to raw rewards in the TD target."""
        if self.reward_norm == "none":
            return self.base_scale
        return self.base_scale / self.reward_rms()

    # ------------------------------------------------------------------------ checks
    def _rows(self, state: NDArray, what: str) -> NDArray:
        s = np.asarray(state)
        if s.ndim != 3 or s.shape[1:] != (self.n_agents, self.obs_dim):
            raise ValueError(
                f"{self.name}: {what} must have shape (B, {self.n_agents}, {self.obs_dim}), "
                f"got {s.shape}"
            )
        return s.reshape(-1, self.obs_dim)

    def _mask_rows(self, mask: NDArray, B: int) -> NDArray:
        m = np.asarray(mask)
        if m.shape != (B, self.n_agents, self.n_actions) or m.dtype != np.bool_:
            raise ValueError(
                f"{self.name}: mask must be bool of shape {(B, self.n_agents, self.n_actions)}, "
                f"got {m.dtype} {m.shape}"
            )
        return m.reshape(-1, self.n_actions)

    # --------------------------------------------------------------------------- act
    def act(self, state: NDArray, mask: NDArray[np.bool_], epsilon: float) -> NDArray[np.int64]:
        """Epsilon-greedy valid actions (B, n_agents) int64 from the shared Q-network."""
        import torch

        rows = self._rows(state, "state")
        B = rows.shape[0] // self.n_agents
        m = self._mask_rows(mask, B)
        obs = torch.from_numpy(np.array(rows, dtype=np.float32))  # copy: states are read-only
        a = self.head.act(obs, torch.from_numpy(np.ascontiguousarray(m)), float(epsilon))
        return a.cpu().numpy().astype(np.int64).reshape(B, self.n_agents)

    def q_values(self, state: NDArray, mask: NDArray[np.bool_]) -> NDArray[np.float32]:
        """Online Q values (B, n_agents, n_actions), -inf at masked actions (normalised units)."""
        import torch

        rows = self._rows(state, "state")
        B = rows.shape[0] // self.n_agents
        m = torch.from_numpy(np.ascontiguousarray(self._mask_rows(mask, B)))
        obs = torch.from_numpy(np.array(rows, dtype=np.float32))
        with torch.no_grad():
            q = self.head.q_values(obs, m)
        return q.cpu().numpy().reshape(B, self.n_agents, self.n_actions)

    # ------------------------------------------------------------------------ update
    def update(
        self,
        state: NDArray,
        action: NDArray[np.int64],
        reward: NDArray[np.float64],
        next_state: NDArray,
        next_mask: NDArray[np.bool_],
        active: NDArray[np.bool_],
        done: bool,
        steps: NDArray[np.int64] | None = None,
    ) -> dict[str, float]:
        """Store the active (env, agent) transitions, run the scheduled gradient steps.
        ``steps`` (B, n_agents): slots each transition spans (bootstrap gamma ** steps).

        Returns ``replay`` (the buffer's size) always and ``grad_steps``, ``loss``, ``q`` (mean
        Q(s,a) of the sampled batches, normalised units), ``grad_norm`` (pre-clipping) when a step
        ran (the coordinator keys them by decision; tags: :mod:`rldc.run.metrics`).
        """
        import torch

        rows = self._rows(state, "state")
        B = rows.shape[0] // self.n_agents
        nxt = self._rows(next_state, "next_state")
        nmask = self._mask_rows(next_mask, B)
        act = np.asarray(active, dtype=bool).reshape(-1)
        if act.shape[0] != B * self.n_agents:
            raise ValueError(f"{self.name}: active must have shape {(B, self.n_agents)}")
        idx = np.flatnonzero(act)
        d = self.name
        if idx.size:
            r = np.asarray(reward, dtype=np.float64).reshape(-1)[idx]
            if not np.isfinite(r).all():
                raise ValueError(f"{d}: non-finite reward")
            self._sum_sq += float(np.dot(r, r))
            self._count += int(r.size)
            self.head.reward_scale = self.reward_scale()
            a = np.asarray(action).reshape(-1)[idx]
            self.head.store(
                torch.from_numpy(np.ascontiguousarray(rows[idx], dtype=np.float32)),
                torch.from_numpy(a.astype(np.int64)),
                torch.from_numpy(r.astype(np.float32)),
                torch.from_numpy(np.ascontiguousarray(nxt[idx], dtype=np.float32)),
                torch.from_numpy(np.ascontiguousarray(nmask[idx])),
                torch.full((idx.size,), bool(done), dtype=torch.bool),
                None
                if steps is None
                else torch.from_numpy(np.asarray(steps, dtype=np.int64).reshape(-1)[idx]),
            )
        out = self.head.update()
        metrics = {"replay": float(self.head.replay_size())}
        if out is not None:
            metrics["grad_steps"] = out["steps"]
            metrics["loss"] = out["loss"]
            metrics["q"] = out["q_mean"]
            metrics["grad_norm"] = out["grad_norm"]
            if "demo_loss" in out:
                metrics["demo"] = out["demo_loss"]
        return metrics

    # ------------------------------------------------------------------- persistence
    def size(self) -> int:
        """Transitions held in the replay buffer."""
        return self.head.replay_size()

    def replay_bytes(self) -> int:
        """Bytes held by the replay buffer's storage (preallocated at first store)."""
        rep = self.head._replay
        bufs = getattr(rep, "_bufs", None)
        if bufs is not None:
            return int(sum(b.numel() * b.element_size() for b in bufs.values()))
        contents = rep.contents()
        if not contents:
            return 0
        per_row = sum(v[0].numel() * v.element_size() for v in contents.values())
        return int(per_row * self.head.cfg.buffer_size)

    def state_dict(self) -> dict[str, Any]:
        """Head (networks, optimiser, counters, generators, replay) plus the reward statistics."""
        return {
            "format": _FORMAT,
            "decision": self.name,
            "n_agents": self.n_agents,
            "head": self.head.state_dict(include_replay=self.checkpoint_replay),
            "reward_norm": {"mode": self.reward_norm, "sum_sq": self._sum_sq, "count": self._count},
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if d.get("format") != _FORMAT:
            raise ValueError(
                f"{self.name}: unknown DQN learner checkpoint format {d.get('format')}"
            )
        if d["decision"] != self.name:
            raise ValueError(f"checkpoint is for decision {d['decision']!r}, not {self.name!r}")
        self.head.load_state_dict(d["head"])
        rn = d["reward_norm"]
        self._sum_sq = float(rn["sum_sq"])
        self._count = int(rn["count"])
        self.head.reward_scale = self.reward_scale()


class DQNFactory:
    """Builds one :class:`DQNLearner` per learned decision; ``state_fn`` gives their features.
    Built by :meth:`DQNConfig.make`; ``seed_of(name)`` seeds a decision's
    head."""

    def __init__(self, cfg: DQNConfig, seed_of: SeedOf, device: str = "cpu") -> None:
        self.cfg = cfg
        self.seed_of = seed_of
        self.device = device
        self.encoder = EncoderCache(cfg.view)  # encoder(sim): sim's feature encoder

    def state_fn(
        self, obs: dict[str, np.ndarray], sim: Sim, role: str | None = None
    ) -> dict[str, np.ndarray]:
        """Per-decision features (B, n_agents, F) of an observation (one role's, or all)."""
        return self.encoder(sim)(obs, role)

    def __call__(self, decision: Any, sim: Sim) -> DQNLearner:
        enc = self.encoder(sim)
        return DQNLearner(
            decision.name,
            decision.n_agents,
            decision.n_actions,
            enc.dims[decision.name],
            self.cfg,
            seed=self.seed_of(decision.name),
            device=self.device,
        )
