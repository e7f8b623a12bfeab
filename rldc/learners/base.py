"""The learner protocols: what the run system (:mod:`rldc.run`) drives and what it evaluates.

Two kinds of learner plug into ``rldc-train``:

- a **slot learner** (tabular, dqn, distilled) is a per-decision object of the
  :class:`rldc.algos.coordinator.Learner` protocol, built by its settings' ``make()`` factory; the
  run system's episode loop (:class:`rldc.run.loop.EpisodeTrainer`) plays Algorithm 1 with it and
  hands it every executed transition (a per-slot TD update);
- a **loop learner** (expert iteration's rounds, an on-policy learner's rollouts, a mixer's
  replay) owns its training: its settings' :meth:`LearnerConfig.make_trainer` returns a
  :class:`Trainer`, and the run system calls :meth:`Trainer.step` unit by unit, checkpointing
  between units and stopping on a signal. Everything a trainer needs from the run system (the
  logger, the common evaluation episodes, the progress bar, the stop flag) arrives as a
  :class:`RunContext`, so a learner never imports :mod:`rldc.run`.

Both kinds are evaluated the same way: their :class:`Policy` (a Coordinator, or any object with
``act``/``reset``/``on``) plays the common evaluation episodes (B = 1, the evaluation seeds, every
generator re-seeded per episode).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Policy", "RunContext", "Trainer"]


class Policy(Protocol):
    """What evaluation plays: :class:`rldc.algos.coordinator.Coordinator` is one."""

    def act(
        self, obs: dict[str, NDArray], epsilon: float, guide: float = 0.0
    ) -> tuple[dict[str, NDArray[np.int64]], dict[str, NDArray]]: ...

    def reset(self) -> None: ...

    def on(self, sim: Any) -> Policy: ...


class RunContext(Protocol):
    """What the run system lends a :class:`Trainer` during :meth:`Trainer.step`."""

    config: dict[str, Any]  # the run's validated plain config
    out: Path  # the run directory (a trainer may keep extra files there, named in RUN_FILES)
    device: str

    @property
    def stop_requested(self) -> bool:
        """A SIGINT/SIGTERM arrived: finish the unit soon (the run checkpoints after it)."""
        ...

    def log(self, step: int, scalars: Mapping[str, float]) -> None:
        """TensorBoard + metrics.csv at ``step`` (env-slots so far)."""
        ...

    def evaluate(
        self, policy: Policy, rngs: Mapping[str, np.random.Generator], episodes: int | None = None,
        first: int = 0,
    ) -> list[dict[str, Any]]:  # fmt: skip
        """``policy`` on evaluation episodes first..first+episodes-1 (default ``eval.episodes``):
        each episode's result (``ee_mean`` bit/J, ``record`` means), generators restored."""
        ...

    def wall(self) -> float:
        """Training wall seconds so far, over every session of the run."""
        ...


@runtime_checkable
class Trainer(Protocol):
    """A learner that owns its training loop, driven unit by unit by :func:`rldc.run.train`.

    ``total`` and ``done`` count units (an episode, a collection shard, a fit, ...; ``unit`` names
    them for the progress bar and the stop message). ``global_step`` is the real env-slots played
    so far (the x axis of every curve). After any unit the run may checkpoint
    (:meth:`state_dict`) and a resumed run continues from there with identical results.
    """

    unit: str

    @property
    def total(self) -> int: ...

    @property
    def done(self) -> int: ...

    @property
    def global_step(self) -> int: ...

    def start(self, ctx: RunContext, resumed: bool) -> None:
        """Once before the first unit of this process (a fresh run logs its start here)."""
        ...

    def step(self, ctx: RunContext) -> dict[str, float]:
        """Do the next unit; return what the progress bar shows (e.g. ``{"ee": ...}``)."""
        ...

    def checkpoint_due(self) -> bool:
        """Whether to checkpoint after the unit just done (the last unit always is)."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, d: dict[str, Any]) -> None: ...

    def policy(self, sim: Any) -> tuple[Policy, dict[str, np.random.Generator]]:
        """The current policy acting on ``sim`` (B = 1) and the generators evaluation re-seeds."""
        ...

    def summary(self, ctx: RunContext) -> dict[str, Any]:
        """summary.json's keys: at least ``eval_ee`` (the last evaluation's per-episode values),
        ``eval_history``, ``train_slots``; anything the learner adds (its budgets)."""
        ...
