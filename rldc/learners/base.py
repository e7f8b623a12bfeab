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

Every learner kind has a settings dataclass derived from :class:`LearnerConfig` (at once its
Hydra schema under ``learner``, the settings it reads, and its builder); every setting is
range-checked once, when the dataclass is built: a bad value raises one ``ValueError``
``<key>=<value>: must be <allowed>`` (the run config prefixes ``learner.``).

Both kinds are evaluated the same way: their :class:`Policy` (a Coordinator, or any object with
``act``/``reset``/``on``) plays the common evaluation episodes (B = 1, the evaluation seeds, every
generator re-seeded per episode).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "ExploreConfig", "LearnerConfig", "Policy", "RunContext", "SeedOf", "Trainer", "TrainerError",
]  # fmt: skip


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
    eval_sim: Any  # a B = 1 simulator of the run's scenario, for policies to evaluate on

    def ci95(self, values: list[float]) -> float:
        """Half-width of the Student-t 95% interval of the mean of ``values`` (0 for n < 2)."""
        ...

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
        """Training wall seconds so far, summed over the run's start and every resume."""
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


# ----------------------------------------------------------------------------- settings
SeedOf = Callable[[str], int]  # decision name -> seed of its learner


class TrainerError(RuntimeError):
    """A trainer cannot go on (a lost worker process, ...): one line saying what failed and how
    to continue; the run's last checkpoint is kept."""


def _bad(key: str, value: Any, allowed: str) -> None:
    raise ValueError(f"{key}={value!r}: must be {allowed}")


def _is_int(v: Any) -> bool:
    return isinstance(v, int | np.integer) and not isinstance(v, bool)


def _is_real(v: Any) -> bool:
    return isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)


def _int_at_least(key: str, v: Any, lo: int) -> None:
    if not _is_int(v) or v < lo:
        _bad(key, v, f"an integer >= {lo}")


def _real(key: str, v: Any, ok: Callable[[float], bool], allowed: str, inf: bool = False) -> None:
    if not _is_real(v) or math.isnan(v) or (math.isinf(v) and not inf) or not ok(v):
        _bad(key, v, allowed)


def _one_of(key: str, v: Any, allowed: tuple[str, ...]) -> None:
    if v not in allowed:
        _bad(key, v, " or ".join(allowed))


def _bool(key: str, v: Any) -> None:
    if not isinstance(v, bool):
        _bad(key, v, "true or false")


@dataclass
class ExploreConfig:
    """How a learner explores while it trains and how it acts (``learner.explore``).

    Epsilon-greedy exploration falls linearly from ``epsilon_start`` to ``epsilon`` over the
    first ``decay`` fraction of the training budget; heuristic-guided exploration takes the
    greedy rule's action with probability ``guide``, decaying linearly to 0 over the same span;
    anchored acting keeps the rule's action unless a learned Q beats it by more than ``anchor``
    (training and evaluation alike). The slot learners read all of it (:meth:`epsilon_at`,
    :meth:`guide_at` per slot), qmix the epsilon schedule over its rollouts; the other loop
    learners need the guide and the anchor at 0."""

    epsilon: float = 0.1  # final / constant exploration rate
    epsilon_start: float = 0.1  # linear decay from epsilon_start to epsilon ...
    decay: float = 0.0  # ... over this fraction of the training budget (0: constant)
    guide: float = 0.0  # P(greedy rule's action) while training, decaying to 0 over ``decay``
    anchor: float = 0.0  # residual acting: keep the rule's action unless a Q beats it by > this

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting, its value and the allowed range."""
        for key in ("epsilon", "epsilon_start"):
            _real(key, getattr(self, key), lambda v: 0.0 <= v <= 1.0, "in [0, 1]")
        _real("guide", self.guide, lambda v: 0.0 <= v <= 1.0, "a probability in [0, 1]")
        _real("anchor", self.anchor, lambda v: v >= 0.0,
              ">= 0 (a margin in the learner's Q units; 0: off)")  # fmt: skip
        _real("decay", self.decay, lambda v: 0.0 <= v <= 1.0,
              "a fraction of the budget in [0, 1]")  # fmt: skip

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ExploreConfig:
        """The settings of a ``learner.explore`` mapping (missing keys take the defaults);
        ValueError on an unknown key or a value out of range."""
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise ValueError(f"{unknown[0]}: not a setting of learner.explore ({known})")
        return cls(**d)

    def epsilon_at(self, slot: int, total_slots: int) -> float:
        """The exploration rate at ``slot`` of ``total_slots`` (counted per environment)."""
        span = self.decay * total_slots
        if span <= 0:
            return float(self.epsilon)
        frac = min(1.0, slot / span)
        return float(self.epsilon_start + frac * (self.epsilon - self.epsilon_start))

    def guide_at(self, slot: int, total_slots: int) -> float:
        """The guide probability at ``slot`` of ``total_slots`` (0 when there is no decay)."""
        g = float(self.guide)
        span = self.decay * total_slots
        if g <= 0.0 or span <= 0:
            return 0.0
        return g * max(0.0, 1.0 - slot / span)


@dataclass
class LearnerConfig:
    """Settings shared by every learner kind: the discount and the exploration group."""

    kind: str = ""
    sigma: float = 0.9  # discount factor (eq. 23)
    explore: ExploreConfig = field(default_factory=ExploreConfig)  # learner.explore

    def __post_init__(self) -> None:
        for f in fields(self):  # list settings given as tuples ((256, 256)) read as lists
            if isinstance(getattr(self, f.name), tuple):
                setattr(self, f.name, list(getattr(self, f.name)))
        if isinstance(self.explore, Mapping):  # a run config's plain mapping
            try:
                self.explore = ExploreConfig.from_dict(self.explore)
            except ValueError as err:
                raise ValueError(f"explore.{err}") from None
        self.validate()

    @classmethod
    def from_settings(cls, settings: Mapping[str, Any]) -> Self:
        """These settings from a mapping of them (a run config's ``learner``; missing keys take
        the defaults). Raises ValueError on a key that is not a setting, or a value out of
        range."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(settings) - known)
        if unknown:
            kind = next(f.default for f in fields(cls) if f.name == "kind")
            raise ValueError(f"{unknown[0]}: not a setting of the {kind} learner ({sorted(known)})")
        return cls(**settings)

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting, its value and the allowed range."""
        own = next(f.default for f in fields(self) if f.name == "kind")
        if own and self.kind != own:
            _bad("kind", self.kind, f"{own!r} for {type(self).__name__}")
        _real("sigma", self.sigma, lambda v: 0.0 <= v <= 1.0, "in [0, 1]")
        if not isinstance(self.explore, ExploreConfig):
            _bad("explore", self.explore, "a mapping of the exploration settings")
        try:
            self.explore.validate()
        except ValueError as err:
            raise ValueError(f"explore.{err}") from None

    def check_run(self, c: dict[str, Any]) -> None:
        """Checks of these settings against the rest of the run config ``c`` (validated but for
        the learner): e.g. an on-policy rollout that must divide ``train.episodes``. Raises one
        ``ValueError`` ``<dotted key>=<value>: must be <allowed>`` (the full key, ``learner.``
        included). Default: nothing to check."""

    def resolved(self) -> dict[str, Any]:
        """The settings naming files, as absolute paths (the saved config holds these, so a
        saved run reads the same files from any working directory). Default: none."""
        return {}

    def heads_factory(self) -> Any | None:
        """A learner starting from fitted heads: a factory holding them (``heads``: decision ->
        head; ``factory(decision, sim)`` checks a head against the scenario), which the run
        system builds on every learned decision before anything is written. Default: None."""
        return None

    def make(self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu") -> Any:
        """The learner factory: ``factory(decision, sim)`` builds one decision's learner and
        ``factory.state_fn(obs, sim, role)`` gives the states it reads. ``rng`` is the learners'
        shared generator (tabular tie-breaking); ``seed_of(name)`` seeds one decision's learner
        (DQN heads); ``device`` is where networks live."""
        raise NotImplementedError(f"{type(self).__name__} builds no learner")

    def make_trainer(
        self, c: dict[str, Any], device: str, *, scenario: Any, streams: Any
    ) -> Trainer | None:
        """A loop learner's :class:`Trainer` for the validated run config ``c`` on ``scenario``
        (a :class:`rldc.model.scenario.Scenario`); ``streams`` is the run's random streams
        (:mod:`rldc.run.seeds`, handed down so that a learner derives its generators from them
        without importing the run system). None (the default): a slot learner, trained by the
        run system's episode loop."""
        return None
