"""DQN from the expert's start, the ``learner=dqfd`` learner: does model-free fine-tuning add to
the planner-guided policy or erode it?

A ``learner=expert`` run (:mod:`rldc.learners.expert`) leaves its heads (``heads.pt``: per
learned decision, an MLP of the DQN features and the rule block -> the planner's gain per action
over greedy's) and the labels they were fitted on (``labels.npz``). This learner starts one
double-DQN head (:class:`rldc.learners.deep.DQNLearner`) per learned decision from that
decision's expert head (online and target networks: the same weights, so the first greedy
action is the expert's argmax) and fine-tunes it by TD on the run's own transitions, DQfD-style
(Hester et al., "Deep Q-learning from Demonstrations", AAAI 2018): every gradient step adds
``demo_weight`` x the large-margin loss ``max_a [Q(s, a) + demo_margin [a != a_E]] - Q(s, a_E)``
on a batch of the labels, a_E being the planner's choice there (its best action whose gain is
positive and over twice its standard error, else greedy's: the planner's ``improve`` rule).
What is DQfD's and left out: its n-step return and its L2 penalty (the DQN head has neither), and
its pre-training phase (the expert's fit is the pre-training).

Everything else is ``learner=dqn``'s (:class:`DQNConfig`: replay, schedule, reward scaling,
exploration); the decisions without an expert head must follow a rule (``algo=distilled``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rldc.algos.advantage import rule_block
from rldc.learners.base import SeedOf, _bad, _real
from rldc.learners.deep import DQNConfig, DQNFactory, DQNLearner

__all__ = ["DQfDConfig", "DQfDFactory", "demonstrations"]


def demonstrations(cols: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One decision's labels (columns x, r, g, s, m, a of :mod:`rldc.algos.labels`, rows x agents)
    as demonstrations: the inputs (features and rule block, float32), the planner's choice (its
    best valid action whose gain over greedy's is > 0 and > 2 SE, else greedy's action ``a``) and
    the mask, one row per agent-slot with a valid action."""
    x = np.concatenate([cols["x"], cols["r"]], axis=-1)
    n = x.shape[0] * x.shape[1]
    x, m = x.reshape(n, -1).astype(np.float32), cols["m"].reshape(n, -1).astype(bool)
    g, s = cols["g"].reshape(n, -1), cols["s"].reshape(n, -1)
    with np.errstate(invalid="ignore"):  # NaN gains (masked actions) fail both comparisons
        ok = m & (g > 0.0) & (g > 2.0 * s)
    best = np.where(ok, g, -np.inf).argmax(axis=1)
    a = np.where(ok.any(axis=1), best, cols["a"].reshape(n)).astype(np.int64)
    keep = m.any(axis=1)
    return x[keep], a[keep], m[keep]


def _start_dir(path: str) -> Path:
    return Path(path).expanduser()


@dataclass
class DQfDConfig(DQNConfig):
    """DQN heads started from a ``learner=expert`` run's and fine-tuned with its labels as
    demonstrations (module docstring). ``hidden`` must be the expert heads' widths."""

    kind: str = "dqfd"
    hidden: list[int] = field(default_factory=lambda: [128, 128])  # learner=expert's heads'
    start: str = ""  # a learner=expert run directory (its heads.pt, and labels.npz for demos)
    demo_weight: float = 1.0  # lambda of the large-margin loss (0: TD alone from the start)
    demo_margin: float = 0.8  # the margin l, in the Q-values' normalised units

    def validate(self) -> None:
        super().validate()
        from rldc.learners.expert import HEADS, LABELS

        _real("demo_weight", self.demo_weight, lambda v: v >= 0.0, ">= 0")
        _real("demo_margin", self.demo_margin, lambda v: v > 0.0, "> 0")
        if not isinstance(self.start, str) or not self.start:
            _bad("start", self.start, "the directory of a learner=expert run")
        d = _start_dir(self.start)
        if not (d / HEADS).is_file():
            _bad("start", self.start, f"a learner=expert run directory holding {HEADS}")
        if self.demo_weight > 0.0 and not (d / LABELS).is_file():
            _bad("start", self.start, f"a run directory holding {LABELS} when demo_weight > 0 "
                 "(or learner.demo_weight=0)")  # fmt: skip
        if self.dueling:
            _bad("dueling", self.dueling, "false (the expert heads are plain MLPs)")

    def heads_factory(self) -> DQfDFactory:
        return DQfDFactory(self, lambda name: 0, "cpu")  # with the labels: checked before a run

    def resolved(self) -> dict[str, Any]:
        """``start`` as an absolute path, so that a saved run reads it from anywhere."""
        return {"start": str(_start_dir(self.start).resolve())}

    def make(
        self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu"
    ) -> DQfDFactory:
        return DQfDFactory(self, seed_of, device)


class DQfDFactory(DQNFactory):
    """The DQN learners of ``learner=dqfd``: each learned decision's head starts as the expert
    run's head of that decision, reads the features and the rule block, and (``demo_weight`` >
    0) holds the run's labels of that decision as demonstrations."""

    def __init__(
        self, cfg: DQfDConfig, seed_of: SeedOf, device: str = "cpu", demos: bool = True
    ) -> None:
        from rldc.learners.distilled import load_heads
        from rldc.learners.expert import LABELS, load_labels

        super().__init__(cfg, seed_of, device)
        start = _start_dir(cfg.start)
        try:
            self.heads = load_heads(start)
            self.demos = demos and cfg.demo_weight > 0.0  # False: a check of the heads only
            self.labels = load_labels(start / LABELS) if self.demos else {}
        except ValueError as err:
            raise ValueError(f"start={cfg.start!r}: {err}") from None

    def state_fn(
        self, obs: dict[str, np.ndarray], sim: Any, role: str | None = None
    ) -> dict[str, np.ndarray]:
        """Per-decision inputs (B, n_agents, F): the features, then the rule block for the
        decisions with an expert head (what the heads were fitted on)."""
        out = self.encoder(sim)(obs, role)
        return {d: np.concatenate([x, rule_block(sim, obs, d)], axis=-1) if d in self.heads
                else x for d, x in out.items()}  # fmt: skip

    def __call__(self, decision: Any, sim: Any) -> DQNLearner:
        import torch

        d, cfg = decision.name, self.cfg
        if d not in self.heads:
            raise ValueError(f"learner.start={cfg.start!r}: holds no head of {d!r} (it holds "
                             f"{sorted(self.heads)}); set algo.{d} to a rule")  # fmt: skip
        head = self.heads[d]
        if head.members > 1:
            raise ValueError(f"learner.start={cfg.start!r}: head {d!r} is an ensemble of "
                             f"{head.members} networks; a DQN head starts from one "
                             "(an expert run with learner.members=1)")  # fmt: skip
        n_in = self.encoder(sim).dims[d] + sim.sc.action_counts[d] + 1
        if head.n_in != n_in or head.n_actions != decision.n_actions:
            raise ValueError(f"learner.start={cfg.start!r}: head {d!r} reads {head.n_in} inputs "
                             f"for {head.n_actions} actions, this scenario's features and rule "
                             f"block {n_in} for {decision.n_actions}: fitted on another "
                             "scenario, or without the rule block")  # fmt: skip
        widths = [head.net[0].out_features, head.net[2].out_features]
        if list(cfg.hidden) != widths:
            raise ValueError(f"learner.hidden={list(cfg.hidden)!r}: must be the expert heads' "
                             f"widths {widths}")  # fmt: skip
        learner = DQNLearner(d, decision.n_agents, decision.n_actions, n_in, cfg,
                             seed=self.seed_of(d), device=self.device)  # fmt: skip
        h = learner.head
        h.net.load_state_dict(head.net.state_dict())
        h.target.load_state_dict(head.net.state_dict())
        if d in self.labels:
            x, a, m = demonstrations(self.labels[d])
            try:
                h.set_demos(torch.from_numpy(x), torch.from_numpy(a), torch.from_numpy(m),
                            cfg.demo_weight, cfg.demo_margin)  # fmt: skip
            except ValueError as err:  # labels that do not fit the head: one line, the key
                raise ValueError(f"learner.start={cfg.start!r}: {d} {err}") from None
        elif self.demos:
            raise ValueError(f"learner.start={cfg.start!r}: its labels hold no {d!r} rows "
                             "(learner.demo_weight=0 for TD alone)")  # fmt: skip
        return learner
