"""MAPPO / IPPO on the TorchRL face: ``rldc-train learner=mappo`` (:class:`MAPPOConfig`).

Per (group, decision) one actor, a ``MultiAgentMLP`` shared by the group's agents whose logits,
with the decision's action mask, make a ``MaskedCategorical`` (``ProbabilisticActor``); per group
one critic: ``learner.critic=centralised`` (MAPPO) reads the face's global state (every agent's
observation, :mod:`rldc.envs.torchrl`), ``decentralised`` (IPPO) the agent's own observation
(a ``MultiAgentMLP`` shared by the group's agents). The reward is the team's (the slot's E^effi,
bit/J, times ``reward_scale``).

A unit is one rollout of ``rollout_episodes`` episodes (:mod:`rldc.learners.torchrl_parts`),
then the update: each group's ``GAE`` (discount ``sigma``, ``gae_lambda``; an episode is cut at
its T-th slot and bootstrapped there, the face truncates) and ``epochs`` passes of minibatches
of ``minibatch`` env-slots (all agents of a slot in one) through one ``ClipPPOLoss`` per
(group, decision): its ratio is that decision's, its advantage the group's (the factored
policy's decisions are separate PPO actors, as the paper's learners are one per decision). The
critic's loss is counted once per group (on the group's first decision).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from rldc.learners.base import LearnerConfig, _bad, _int_at_least, _one_of, _real
from rldc.learners.torchrl_parts import (
    FaceTrainer,
    check_acting,
    check_face_run,
    check_hidden,
    check_order,
    head_mlp,
    heads,
    require_state,
    step_discount,
    total_params,
)

if TYPE_CHECKING:  # torch is imported where it is used: the registry reads the settings only
    from torch import nn

__all__ = ["CRITICS", "MAPPOConfig", "MAPPOLearner", "MAPPOTrainer", "build_mappo", "group_gae"]

CRITICS = ("centralised", "decentralised")


@dataclass
class MAPPOConfig(LearnerConfig):
    """MAPPO (``critic=centralised``) or IPPO (``decentralised``); module docstring."""

    kind: str = "mappo"
    critic: str = "centralised"  # the critic reads the global state, or each agent's observation
    rollout_episodes: int = 4  # episodes (of train.batch_envs envs) per rollout; divides episodes
    minibatch: int = 100  # env-slots per minibatch; divides a rollout's env-slots
    epochs: int = 4  # passes over a rollout
    hidden: list[int] = field(default_factory=lambda: [128, 128])  # actors' and critics' widths
    lr: float = 3e-4  # Adam learning rate (actors and critics)
    clip: float = 0.2  # PPO ratio clip
    entropy: float = 0.01  # entropy bonus coefficient
    gae_lambda: float = 0.95
    critic_coef: float = 0.5  # weight of the critic's loss
    grad_clip: float = 10.0  # max global gradient L2 norm (inf: no clipping)
    # Rewards (bit/J) are multiplied by this: greedy's ~900 bit/J give returns of ~9 at
    # sigma = 0.9, so the critics' loss does not dominate the one clip of all the gradients.
    reward_scale: float = 0.001
    # when the followers decide: with their leaders, or after them seeing their moves (two env
    # steps a slot; rldc.envs.torchrl); minibatch then counts env steps
    order: str = "simultaneous"

    def validate(self) -> None:
        super().validate()
        check_acting(self)
        _one_of("critic", self.critic, CRITICS)
        for key in ("rollout_episodes", "minibatch", "epochs"):
            _int_at_least(key, getattr(self, key), 1)
        check_hidden("hidden", self.hidden)
        _real("lr", self.lr, lambda v: v > 0, "> 0")
        _real("clip", self.clip, lambda v: 0.0 < v < 1.0, "in (0, 1)")
        _real("entropy", self.entropy, lambda v: v >= 0.0, ">= 0")
        _real("gae_lambda", self.gae_lambda, lambda v: 0.0 <= v <= 1.0, "in [0, 1]")
        _real("critic_coef", self.critic_coef, lambda v: v > 0.0, "> 0")
        _real("grad_clip", self.grad_clip, lambda v: v > 0, "> 0 (inf: no clipping)", inf=True)
        _real("reward_scale", self.reward_scale, lambda v: v > 0, "> 0")
        check_order(self.order)

    def check_run(self, c: dict[str, Any]) -> None:
        check_face_run(c, self.kind, self.rollout_episodes)
        frames = self.rollout_episodes * c["train"]["batch_envs"] * c["train"]["slots"]
        if frames % self.minibatch:
            _bad("learner.minibatch", self.minibatch,
                 f"a divisor of a rollout's {frames} env-slots (learner.rollout_episodes x "
                 "train.batch_envs x train.slots)")  # fmt: skip

    def make_trainer(
        self, c: dict[str, Any], device: str, *, scenario: Any, streams: Any
    ) -> MAPPOTrainer:
        return MAPPOTrainer(self, c, scenario, streams, device)


def _shared(net: nn.Module, n: int) -> nn.Module:
    """A centralised critic's value, the same for every agent of a group: one state -> one value
    broadcast to the group's n agents. Hand-written because TorchRL's ``MultiAgentMLP(
    centralized=True)`` centralises over one group's observations, and the face's two groups
    share one global state."""
    from torch import nn

    class Shared(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net, self.n = net, n

        def forward(self, state: Any) -> Any:
            v = self.net(state)
            return v.unsqueeze(-2).expand(*v.shape[:-1], self.n, 1)

    return Shared()


def group_gae(critic: Any, g: str, gamma: float, lmbda: float) -> Any:
    """TorchRL's ``GAE`` on group ``g``'s entries: writes ``(g, "advantage")`` and
    ``(g, "value_target")`` of a (*b, T) rollout (time last) from ``(g, "reward")``, ``(g,
    "done")`` (cuts the trace) and ``(g, "terminated")`` (no bootstrap)."""
    from torchrl.objectives.value import GAE

    est = GAE(gamma=gamma, lmbda=lmbda, value_network=critic, average_gae=False)
    est.set_keys(advantage=(g, "advantage"), value_target=(g, "value_target"),
                 value=(g, "state_value"), reward=(g, "reward"), done=(g, "done"),
                 terminated=(g, "terminated"))  # fmt: skip
    return est


def build_mappo(env: Any, cfg: MAPPOConfig) -> tuple[Any, dict, dict, dict, dict]:
    """The actors' policy (a ``TensorDictSequential`` of one ``ProbabilisticActor`` per head),
    the heads' logit nets, the groups' critics, the groups' GAE and one ``ClipPPOLoss`` per head,
    for any env with the face's key layout (``(g, d, "action")``, ``(g, d, "action_mask")``,
    ``(g, "observation")``, ``(g, "reward")``, and ``"state"`` for a centralised critic)."""
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torch import nn
    from torchrl.modules import MLP, MaskedCategorical, ProbabilisticActor
    from torchrl.objectives import ClipPPOLoss

    hs = heads(env)
    groups = list(dict.fromkeys(g for g, _ in hs))
    if cfg.critic == "centralised":
        require_state(env, "learner.critic", cfg.critic, "decentralised")
    nets, actors = {}, []
    for g, d in hs:
        n = env.full_action_spec[g, d, "action"].space.n
        nets[g, d] = head_mlp(env, g, n, cfg.hidden)
        logits = TensorDictModule(nets[g, d], in_keys=[(g, "observation")],
                                  out_keys=[(g, d, "logits")])  # fmt: skip
        actors.append(ProbabilisticActor(
            logits, in_keys={"logits": (g, d, "logits"), "mask": (g, d, "action_mask")},
            out_keys=[(g, d, "action")], distribution_class=MaskedCategorical,
            return_log_prob=True, log_prob_key=(g, d, "log_prob"),
        ))  # fmt: skip
    critics, gae = {}, {}
    for g in groups:
        if cfg.critic == "centralised":
            S = env.observation_spec["state"].shape[-1]
            mlp = MLP(in_features=S, out_features=1, num_cells=list(cfg.hidden),
                      activation_class=nn.Tanh)  # fmt: skip
            critics[g] = TensorDictModule(_shared(mlp, env.n_agents[g]), in_keys=["state"],
                                          out_keys=[(g, "state_value")])  # fmt: skip
        else:
            critics[g] = TensorDictModule(head_mlp(env, g, 1, cfg.hidden),
                                          in_keys=[(g, "observation")],
                                          out_keys=[(g, "state_value")])  # fmt: skip
        # per env step, so that a slot's discount and trace decay stay sigma and gae_lambda
        gae[g] = group_gae(critics[g], g, step_discount(cfg.sigma, env),
                           step_discount(cfg.gae_lambda, env))  # fmt: skip
    losses = {}
    first = {g: next(d for gg, d in hs if gg == g) for g in groups}
    for (g, d), actor in zip(hs, actors, strict=True):
        loss = ClipPPOLoss(
            actor_network=actor, critic_network=critics[g], clip_epsilon=cfg.clip,
            entropy_coeff=cfg.entropy, critic_coeff=cfg.critic_coef if d == first[g] else None,
            loss_critic_type="l2", normalize_advantage=True,
            normalize_advantage_exclude_dims=(-2,),  # statistics per agent index
        )  # fmt: skip
        loss.set_keys(reward=(g, "reward"), action=(g, d, "action"),
                      sample_log_prob=(g, d, "log_prob"), value=(g, "state_value"),
                      advantage=(g, "advantage"), value_target=(g, "value_target"),
                      done=(g, "done"), terminated=(g, "terminated"))  # fmt: skip
        losses[g, d] = loss
    return TensorDictSequential(*actors), nets, critics, gae, losses


class MAPPOLearner:
    """The learning part, for any env of the face's key layout (the trainer's face, or a toy
    game in the tests): ``update(batch)`` is one PPO update on a rollout (B, T)."""

    def __init__(self, env: Any, cfg: MAPPOConfig) -> None:
        import torch

        self.cfg = cfg
        self.policy, self.nets, self.critics, self.gae, self.losses = build_mappo(env, cfg)
        self.params = total_params(list(self.losses.values()))
        self.opt = torch.optim.Adam(self.params, lr=cfg.lr)
        self.per_slot = int(getattr(env, "steps_per_slot", 1))  # rows a slot (leaders_first: 2)

    def update(self, batch: Any) -> dict[str, float]:
        import torch

        cfg = self.cfg
        for key in batch["next"].keys(True, True):
            if key[-1] == "reward":
                batch["next", *key] = batch["next", *key] * cfg.reward_scale
        with torch.no_grad():
            for est in self.gae.values():
                est(batch)
        data = batch.reshape(-1)
        n = data.shape[0]
        sums: dict[str, float] = {}
        steps = 0
        for _ in range(cfg.epochs):
            perm = torch.randperm(n)
            for idx in perm.split(cfg.minibatch * self.per_slot):  # rows: env steps
                mb = data[idx]
                total = 0.0
                for (g, d), loss in self.losses.items():
                    out = loss(mb)
                    for k, tag in (("loss_objective", f"losses/objective_{d}"),
                                   ("loss_entropy", f"losses/entropy_{d}"),
                                   ("loss_critic", f"losses/critic_{g}")):  # fmt: skip
                        if k in out.keys():
                            total = total + out[k]
                            sums[tag] = sums.get(tag, 0.0) + float(out[k].detach())
                self.opt.zero_grad()
                total.backward()
                norm = torch.nn.utils.clip_grad_norm_(self.params, cfg.grad_clip)
                sums["grad_norm/mappo"] = sums.get("grad_norm/mappo", 0.0) + float(norm)
                self.opt.step()
                steps += 1
        out = {k: v / steps for k, v in sums.items()}
        for g in self.gae:
            out[f"losses/value_{g}"] = float(data[g, "state_value"].mean())
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"losses": {f"{g}/{d}": m.state_dict() for (g, d), m in self.losses.items()},
                "opt": self.opt.state_dict()}  # fmt: skip

    def load_state_dict(self, d: dict[str, Any]) -> None:
        for (g, dd), m in self.losses.items():
            m.load_state_dict(d["losses"][f"{g}/{dd}"])
        self.opt.load_state_dict(d["opt"])


class MAPPOTrainer(FaceTrainer):
    """``learner=mappo`` in the run system (:class:`rldc.learners.torchrl_parts.FaceTrainer`)."""

    def __init__(self, cfg: MAPPOConfig, c: dict[str, Any], scenario: Any, streams: Any,
                 device: str) -> None:  # fmt: skip
        super().__init__(cfg, c, scenario, streams, device, state=cfg.critic == "centralised")
        self.learner = MAPPOLearner(self.env, cfg)
        self.make_collector(self.learner.policy)

    def nets(self) -> dict[tuple[str, str], nn.Module]:
        return self.learner.nets

    def update(self, batch: Any, unit: int) -> dict[str, float]:
        return self.learner.update(batch)

    def parts_state(self) -> dict[str, Any]:
        return self.learner.state_dict()

    def load_parts(self, d: dict[str, Any]) -> None:
        self.learner.load_state_dict(d)
