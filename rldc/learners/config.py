"""The learner registry (:data:`LEARNERS`: learner.kind -> its settings dataclass) and the
settings of the slot learners (tabular, dqn, distilled).

A settings dataclass (:class:`rldc.learners.base.LearnerConfig`) is at once the Hydra schema of
the ``learner`` config group (``rldc/run/config.py`` registers these very classes), the settings
the learner reads, and the builder of its learner (:meth:`LearnerConfig.make` for a slot learner,
:meth:`LearnerConfig.make_trainer` for a loop learner). A loop learner keeps its settings in its
own file and is named in :data:`OWN_FILE`. This module imports neither torch nor the simulator;
``make`` imports its learner lazily.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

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

__all__ = [
    "DQNConfig", "DistilledConfig", "LEARNERS", "LearnerConfig", "TabularConfig", "learner_config",
]  # fmt: skip

Q_OVER = ("independent", "joint")
TABULAR_STATES = ("printed", "local")  # rldc.algos.states.STATE_FNS
STORAGES = ("memory", "memmap")
REWARD_NORMS = ("rms", "none")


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

    def make(self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu") -> Any:
        from rldc.algos.states import STATE_FNS
        from rldc.learners.tabular import TabularFactory

        return TabularFactory(self, rng, STATE_FNS[self.state])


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

    def make(self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu") -> Any:
        from rldc.learners.deep import DQNFactory

        return DQNFactory(self, seed_of, device)


def heads_file(path: str | Path) -> Path:
    """The heads.pt that ``learner.heads`` names: the path itself, or a run directory's heads.pt."""
    p = Path(path).expanduser()
    return p / "heads.pt" if p.is_dir() else p


@dataclass
class DistilledConfig(LearnerConfig):
    """Distilled RLDC (docs/expert.md): heads of a learned advantage over greedy, fitted by a
    ``learner=expert`` run and played here (:mod:`rldc.learners.distilled`).
    ``explore.anchor`` is the acting margin (bit/J over the planner's horizon; 0: the heads'
    argmax)."""

    kind: str = "distilled"
    heads: str = ""  # a heads.pt, or the run directory of a learner=expert run

    def validate(self) -> None:
        super().validate()
        if not isinstance(self.heads, str) or not self.heads:
            _bad("heads", self.heads, "the path of a heads.pt (or a learner=expert run directory)")
        if not heads_file(self.heads).is_file():
            _bad("heads", self.heads, "an existing heads.pt (or a run directory holding one)")

    def resolved(self) -> str:
        """``heads`` as the absolute path of the file (a run directory: its heads.pt), so a
        saved run reads the same file from any working directory."""
        return str(heads_file(self.heads).resolve())

    def make(self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu") -> Any:
        from rldc.learners.distilled import DistilledFactory

        return DistilledFactory(self)


#: Learner kinds whose settings live in their learner's own file (``module:Class``), imported on
#: first use of :data:`LEARNERS`, so that importing this module stays free of torch.
OWN_FILE: dict[str, str] = {
    "expert": "rldc.learners.expert:ExpertConfig",
    "mappo": "rldc.learners.mappo:MAPPOConfig",
    "qmix": "rldc.learners.qmix:QMIXConfig",
}


class _Registry(Mapping):
    """learner.kind -> its settings dataclass (and Hydra schema): the three slot learners here,
    the kinds of :data:`OWN_FILE` imported when first asked for."""

    def __init__(self, here: dict[str, type[LearnerConfig]]) -> None:
        self._kinds, self._loaded = dict(here), False

    def _load(self) -> dict[str, type[LearnerConfig]]:
        if not self._loaded:
            import importlib

            for kind, where in OWN_FILE.items():
                module, name = where.split(":")
                self._kinds[kind] = getattr(importlib.import_module(module), name)
            self._loaded = True
        return self._kinds

    def __getitem__(self, kind: str) -> type[LearnerConfig]:
        return self._load()[kind]

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(self._load())

    def __len__(self) -> int:
        return len(self._load())


#: learner.kind -> its settings (and Hydra schema).
LEARNERS: Mapping[str, type[LearnerConfig]] = _Registry(
    {"tabular": TabularConfig, "dqn": DQNConfig, "distilled": DistilledConfig}
)


def learner_config(settings: Mapping[str, Any] | LearnerConfig) -> LearnerConfig:
    """The settings dataclass of a ``learner`` mapping (its ``kind`` picks the class, default
    tabular; missing keys take the defaults). Raises ValueError on an unknown kind or key, or a
    value out of range."""
    if isinstance(settings, LearnerConfig):
        return settings
    d = dict(settings)
    kind = d.get("kind", "tabular")
    if kind not in LEARNERS:
        _bad("kind", kind, " or ".join(LEARNERS))
    cls = LEARNERS[kind]
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"{unknown[0]}: not a setting of the {kind} learner ({sorted(known)})")
    return cls(**d)
