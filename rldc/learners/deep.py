"""Deep RLDC: the ``Learner`` protocol of rldc.algos.coordinator over one DQN head per decision.

``DQNConfig.make(...)`` (:mod:`rldc.learners.config`) returns a :class:`DQNFactory`: calling it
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
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from rldc.envs.features import EncoderCache
from rldc.learners.config import DQNConfig, SeedOf, learner_config
from rldc.learners.dqn import DQNHead

__all__ = ["DQNFactory", "DQNLearner"]

_FORMAT = 1
Sim = Any  # the simulator the features are read from (rldc.envs faces hold one as ``sim``)


def _dqn_config(cfg: DQNConfig | Mapping[str, Any]) -> DQNConfig:
    """A DQNConfig, or one from a mapping of its settings (missing keys take the defaults)."""
    if isinstance(cfg, DQNConfig):
        return cfg
    out = learner_config({"kind": "dqn", **dict(cfg)})
    assert isinstance(out, DQNConfig)
    return out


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
        rows = self._rows(state, "state")
        B = rows.shape[0] // self.n_agents
        m = self._mask_rows(mask, B)
        obs = torch.from_numpy(np.array(rows, dtype=np.float32))  # copy: states are read-only
        a = self.head.act(obs, torch.from_numpy(np.ascontiguousarray(m)), float(epsilon))
        return a.cpu().numpy().astype(np.int64).reshape(B, self.n_agents)

    @torch.no_grad()
    def q_values(self, state: NDArray, mask: NDArray[np.bool_]) -> NDArray[np.float32]:
        """Online Q values (B, n_agents, n_actions), -inf at masked actions (normalised units)."""
        rows = self._rows(state, "state")
        B = rows.shape[0] // self.n_agents
        m = torch.from_numpy(np.ascontiguousarray(self._mask_rows(mask, B)))
        obs = torch.from_numpy(np.array(rows, dtype=np.float32))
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
    Built by :meth:`rldc.learners.config.DQNConfig.make`; ``seed_of(name)`` seeds a decision's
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
