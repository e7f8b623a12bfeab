"""Distilled RLDC: per-decision networks of a learned advantage over the greedy heuristic.

``learner=expert`` (:mod:`rldc.learners.expert`) fits them: the rollout planner labels
every valid action of an agent with its paired gain over greedy's action (bit/J summed over the
planner's horizon), and one :class:`AdvantageHead` per decision, shared by that decision's agents,
regresses those gains on the agent's DQN features (:mod:`rldc.envs.features`) and, optionally,
the rule block (:func:`rldc.algos.advantage.rule_block`: what the gains are relative to).
Acting needs no rollouts: an agent takes its head's argmax, or with ``learner.explore.anchor``
= m > 0 keeps greedy's action unless the best action's predicted gain beats greedy's by more
than m.

``learner=distilled learner.heads=<heads.pt or an expert run>`` (:class:`DistilledFactory`) plays
such heads; the decisions without a head follow their rules (``algo=distilled``: greedy's). The
heads do not learn there (``update`` is a no-op): they were fitted by an expert run. Its
settings are :class:`DistilledConfig`.

torch is imported where it is used: the registry (:mod:`rldc.learners.config`) and
``rldc-train --help`` read the settings only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rldc.algos.advantage import rule_block
from rldc.envs.features import EncoderCache
from rldc.learners.base import LearnerConfig, SeedOf, _bad

if TYPE_CHECKING:
    import torch
    from torch import nn

__all__ = [
    "AdvantageHead", "DistilledConfig", "DistilledFactory", "heads_file", "load_heads",
    "member_seed",
]  # fmt: skip

MEMBER_STRIDE = 7919


def member_seed(seed: int, k: int) -> int:
    """The seed of member k of an ensemble seeded ``seed`` (its weights, or its shuffles):
    member 0 is the one-network head's."""
    return seed + MEMBER_STRIDE * k


class AdvantageHead:
    """A decision's learned advantage over the heuristic: an MLP features -> gain per action
    (bit/J over the planner's horizon), with the learner interface of the coordinator
    (``q_values``, ``act``; ``update`` learns nothing)."""

    learns = False  # fitted offline: acting never changes it (a rollout base policy may hold it)

    def __init__(
        self, n_in: int, n_actions: int, hidden: int = 128, seed: int = 0,
        rule: bool | None = None, members: int = 1,
    ) -> None:  # fmt: skip
        if members < 1:
            raise ValueError(f"members={members!r}: must be >= 1")
        self.nets = [self._mlp(n_in, n_actions, hidden, member_seed(seed, k))
                     for k in range(members)]  # fmt: skip
        self.scale = 1.0  # targets are divided by it while fitting
        self.rule = rule  # whether the inputs end with the rule block (None: not recorded)
        self.pessimism = 0.0  # acting: q_values reads mean - pessimism * sd (not saved: not fitted)

    @staticmethod
    def _mlp(n_in: int, n_actions: int, hidden: int, seed: int) -> nn.Sequential:
        import torch
        from torch import nn

        with torch.random.fork_rng(devices=[]):  # seeded weights; torch's global stream kept
            torch.manual_seed(seed)
            return nn.Sequential(
                nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                nn.Linear(hidden, n_actions),
            )  # fmt: skip

    @property
    def net(self) -> nn.Sequential:
        """The first member (the whole head when ``members`` = 1)."""
        return self.nets[0]

    @property
    def members(self) -> int:
        return len(self.nets)

    def _predict(self, x: torch.Tensor) -> torch.Tensor:
        """The members' mean prediction (targets / scale)."""
        if len(self.nets) == 1:
            return self.nets[0](x)
        import torch

        return torch.stack([net(x) for net in self.nets]).mean(0)

    @property
    def n_in(self) -> int:
        return int(self.net[0].in_features)

    @property
    def n_actions(self) -> int:
        return int(self.net[-1].out_features)

    def fit(
        self, x: np.ndarray, g: np.ndarray, m: np.ndarray, epochs: int, seed: int,
        floor: float | None = None, held_out: float = 0.1, weight: np.ndarray | None = None,
    ) -> tuple[float, float]:  # fmt: skip
        """Masked MSE regression of the gains ``g`` (rows, A) on ``x`` (rows, F); the last 10%
        of the rows (the last episodes; ``held_out``) are held out. ``floor``: gains below it are
        raised to it first (acting only asks which action beats greedy's; how much worse a bad
        action is does not matter, and it dominates the squared error). ``weight`` (rows, A),
        >= 0: each target's weight in the training loss (say the inverse of its label noise);
        the MSEs returned are unweighted. With ``members`` > 1 every member is fitted in turn
        (its own weights and shuffles) and the MSEs are of their mean. Returns (train,
        held-out) MSE in (bit/J)^2 of the targets fitted."""
        import torch

        if floor is not None:
            g = np.maximum(g, floor)
        valid = m.astype(np.float32)
        self.scale = float(np.sqrt((g**2 * valid).sum() / max(valid.sum(), 1.0))) or 1.0
        if weight is not None and (weight.shape != g.shape or not (weight >= 0).all()):
            raise ValueError(f"weight: must be >= 0 of shape {g.shape} (got {weight.shape})")
        if weight is not None:
            valid = valid * weight.astype(np.float32)
        X, Y, W = (torch.as_tensor(a) for a in (x, g / self.scale, valid))
        cut = len(X) - int(held_out * len(X))

        def loss(i: torch.Tensor, net: nn.Module) -> torch.Tensor:
            err = (net(X[i]) - Y[i]) ** 2 * W[i]
            return err.sum() / W[i].sum().clamp(min=1.0)

        for k, net in enumerate(self.nets):  # each member: its own weights and shuffles
            gen = torch.Generator().manual_seed(member_seed(seed, k))
            opt = torch.optim.Adam(net.parameters(), lr=1e-3)
            for _ in range(epochs):
                for i in torch.randperm(cut, generator=gen).split(256):
                    opt.zero_grad()
                    loss(i, net).backward()
                    opt.step()
        return self.mse(x, g, m, held_out=held_out)

    def mse(
        self, x: np.ndarray, g: np.ndarray, m: np.ndarray, floor: float | None = None,
        held_out: float = 0.1,
    ) -> tuple[float, float]:  # fmt: skip
        """(train, held-out) masked MSE in (bit/J)^2 of the members' mean prediction (what
        acting reads) against ``g`` (raised to ``floor``), the rows split as :meth:`fit` does."""
        import torch

        if floor is not None:
            g = np.maximum(g, floor)
        cut = len(x) - int(held_out * len(x))
        with torch.no_grad():
            err = (self._predict(torch.as_tensor(x)).numpy() * self.scale - g) ** 2 * m

        def part(rows: slice) -> float:
            return float(err[rows].sum() / max(m[rows].sum(), 1.0))

        return part(slice(0, cut)), part(slice(cut, None)) if cut < len(x) else np.nan

    def q_values(self, state: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Predicted gains over greedy (bit/J over the horizon); -inf where ``mask`` is False.
        With ``pessimism`` = kappa != 0 (and several members): the members' mean minus kappa
        times their standard deviation; kappa > 0 a lower confidence bound (an action the members
        disagree on must promise more), kappa < 0 an upper one."""
        import torch

        with torch.no_grad():
            x = torch.from_numpy(np.array(state, dtype=np.float32))
            if self.pessimism != 0.0 and len(self.nets) > 1:
                out = torch.stack([net(x) for net in self.nets])
                q = (out.mean(0) - self.pessimism * out.std(0, correction=0)).numpy()
            else:
                q = self._predict(x).numpy()
        return np.where(mask, q * self.scale, -np.inf)

    def act(self, state: np.ndarray, mask: np.ndarray, epsilon: float = 0.0) -> np.ndarray:
        """The argmax of the valid predicted gains (no exploration: the heads are fitted)."""
        return self.q_values(state, mask).argmax(axis=-1)

    def update(self, *args: Any, **kwargs: Any) -> dict[str, float]:
        return {}

    def size(self) -> int:
        return sum(p.numel() for net in self.nets for p in net.parameters())

    def state_dict(self) -> dict:
        out = {"net": self.net.state_dict(), "scale": self.scale}
        if len(self.nets) > 1:  # the other members (a one-member file is as before)
            out["members"] = [net.state_dict() for net in self.nets[1:]]
        return out if self.rule is None else {**out, "rule": self.rule}

    def load_state_dict(self, d: dict) -> None:
        more = d.get("members", [])
        if len(more) != len(self.nets) - 1:
            raise ValueError(f"state of {len(more) + 1} members, this head has {len(self.nets)}")
        for net, sd in zip(self.nets, [d["net"], *more]):
            net.load_state_dict(sd)
        self.scale = float(d["scale"])
        if "rule" in d:  # files saved before the rule flag was recorded lack it
            self.rule = bool(d["rule"])


def load_heads(path: str | Path) -> dict[str, AdvantageHead]:
    """The heads of a ``heads.pt`` (decision -> state_dict, as ``learner=expert`` writes them),
    their widths read from the weights. ValueError when the file is missing or not such a file."""
    import torch

    p = heads_file(path)
    if not p.is_file():
        raise ValueError(f"heads={str(path)!r}: must be a heads.pt (or the "
                         "run directory of a learner=expert run); no such file")  # fmt: skip
    try:
        state = torch.load(p, weights_only=True)
        heads = {}
        for d, sd in state.items():  # nn.Sequential keys: 0 (in -> hidden), 2, 4 (hidden -> A)
            (hidden, n_in), n_out = sd["net"]["0.weight"].shape, sd["net"]["4.weight"].shape[0]
            heads[d] = AdvantageHead(n_in, n_out, hidden, members=1 + len(sd.get("members", [])))
            heads[d].load_state_dict(sd)  # with its recorded rule flag, where there is one
    except Exception as err:  # noqa: BLE001 - pickle, key and shape errors alike: one line
        raise ValueError(f"heads={str(path)!r}: not a heads.pt of fitted heads "
                         f"({type(err).__name__})") from None  # fmt: skip
    return heads


def heads_file(path: str | Path) -> Path:
    """The heads.pt that ``learner.heads`` names: the path itself, or a run directory's heads.pt."""
    p = Path(path).expanduser()
    return p / "heads.pt" if p.is_dir() else p


@dataclass
class DistilledConfig(LearnerConfig):
    """Distilled RLDC (docs/expert.md): heads of a learned advantage over greedy, fitted by a
    ``learner=expert`` run and played here (:class:`DistilledFactory`).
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

    def resolved(self) -> dict[str, Any]:
        """``heads`` as the absolute path of the file (a run directory: its heads.pt), so a
        saved run reads the same file from any working directory."""
        return {"heads": str(heads_file(self.heads).resolve())}

    def heads_factory(self) -> DistilledFactory:
        return DistilledFactory(self)

    def make(
        self, *, rng: np.random.Generator, seed_of: SeedOf, device: str = "cpu"
    ) -> DistilledFactory:
        return DistilledFactory(self)


class DistilledFactory:
    """The learners of ``learner=distilled``: the heads of ``cfg.heads``, one per learned
    decision. A head reads the DQN features of its decision, followed by the rule block where
    its input width says so (an expert run's heads always do)."""

    def __init__(self, cfg: DistilledConfig) -> None:
        self.cfg = cfg
        self.heads = load_heads(cfg.heads)
        self.reads_rule: dict[str, bool] = {}  # per learned decision (built), from its width
        self.encoder = EncoderCache()  # encoder(sim): sim's feature encoder

    def _reads_rule(self, d: str, sim: Any) -> bool:
        """Whether head ``d`` reads the rule block: as recorded in the file, else from its width
        (features, or features + A + 1); either way the width must be this scenario's."""
        f, a = self.encoder(sim).dims[d], sim.sc.action_counts[d]
        head = self.heads[d]
        n = head.n_in
        allowed = (f,) if head.rule is False else (f + a + 1,) if head.rule else (f, f + a + 1)
        if n not in allowed:
            raise ValueError(f"learner.heads={self.cfg.heads!r}: head {d!r} reads {n} inputs; "
                             f"this scenario's {d} features are {f} (+{a + 1} with the rule "
                             "block): fitted on another scenario")  # fmt: skip
        return n != f

    def state_fn(self, obs: dict, sim: Any, role: str | None = None) -> dict[str, np.ndarray]:
        """Per-decision inputs (B, n_agents, F): the features, then the rule block for the
        learned decisions whose head reads it (heads of decisions on rules are not used)."""
        out = self.encoder(sim)(obs, role)
        return {d: np.concatenate([x, rule_block(sim, obs, d)], axis=-1)
                if self.reads_rule.get(d) else x for d, x in out.items()}  # fmt: skip

    def __call__(self, decision: Any, sim: Any) -> AdvantageHead:
        d = decision.name
        if d not in self.heads:
            raise ValueError(f"learner.heads={self.cfg.heads!r}: holds no head of {d!r} (it "
                             f"holds {sorted(self.heads)}); set algo.{d} to a rule")  # fmt: skip
        head = self.heads[d]
        if head.n_actions != decision.n_actions:
            raise ValueError(
                f"learner.heads={self.cfg.heads!r}: head {d!r} has {head.n_actions} actions, "
                f"this scenario {decision.n_actions}"
            )
        self.reads_rule[d] = self._reads_rule(d, sim)
        return head
