"""QMIX / VDN on the TorchRL face: ``rldc-train learner=qmix`` (:class:`QMIXConfig`).

Per (group, decision) one Q-network, a ``MultiAgentMLP`` shared by the group's agents, acting by
its masked argmax (``QValueModule``) with epsilon-greedy exploration over the valid actions
(``EGreedyModule``; ``explore.epsilon_start`` -> ``explore.epsilon`` over the first
``explore.decay`` of the rollouts). Every agent's decision is one "agent" of the mixer:
A = 3 M + 3 N local values, mixed into the team's Q by ``learner.mixer=qmix`` (``QMixer``:
monotonic, its weights made by hypernetworks of the face's global state) or ``vdn``
(``VDNMixer``: their sum). ``QMixerLoss``
(TD(0) on the team reward, E^effi times ``reward_scale``, discount ``sigma``; the next slot's
local values are the targets' masked maxima) and ``SoftUpdate`` (``target_tau``) train both.

A unit is one rollout of ``rollout_episodes`` episodes (:mod:`rldc.learners.torchrl_parts`) into
a replay buffer (``TensorDictReplayBuffer``, ``buffer_size`` env-slots), then
``replay_ratio`` x (the rollout's env-slots) / ``batch_size`` gradient steps once the buffer holds
``warmup`` env-slots. The buffer is checkpointed with the nets: a resumed run is exact
(``checkpoint_replay=false``: lean checkpoints without it; a resume then refills the replay).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from rldc.learners.base import (
    LearnerConfig,
    _bad,
    _bool,
    _int_at_least,
    _is_int,
    _one_of,
    _real,
)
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
    td_from_state,
    td_state,
    total_params,
)

if TYPE_CHECKING:  # torch is imported where it is used: the registry reads the settings only
    from torch import nn

__all__ = ["MIXERS", "QMIXConfig", "QMIXLearner", "QMIXTrainer", "build_qmix"]

MIXERS = ("qmix", "vdn")
AGENTS = "agents"  # the mixer's group: every agent's every decision


@dataclass
class QMIXConfig(LearnerConfig):
    """QMIX (``mixer=qmix``) or VDN (``mixer=vdn``); module docstring."""

    kind: str = "qmix"
    mixer: str = "qmix"
    rollout_episodes: int = 1  # episodes (of train.batch_envs envs) per rollout; divides episodes
    hidden: list[int] = field(default_factory=lambda: [128, 128])  # Q-networks' widths
    mixing_embed: int = 32  # QMIX mixing layer width
    lr: float = 5e-4
    batch_size: int = 128  # env-slots per gradient step
    buffer_size: int = 20_000  # replay capacity (env-slots, each with all its agents)
    warmup: int = 1_000  # env-slots stored before the first gradient step
    replay_ratio: float = 1.0  # gradient samples per stored env-slot
    target_tau: float = 0.01  # Polyak factor of the target nets (1.0: hard copies)
    grad_clip: float = 10.0  # max global gradient L2 norm (inf: no clipping)
    reward_scale: float = 0.01  # rewards (bit/J) are multiplied by this
    # false: lean checkpoints (the nets and optimiser only: a resume restarts the replay empty,
    # so it is not the uninterrupted run); the default 20,000-slot replay is ~840 MB at Table I
    checkpoint_replay: bool = True
    # when the followers decide: with their leaders, or after them seeing their moves (two env
    # steps a slot, each a replay row; rldc.envs.torchrl)
    order: str = "simultaneous"

    def validate(self) -> None:
        super().validate()
        check_acting(self)
        _one_of("mixer", self.mixer, MIXERS)
        for key in ("rollout_episodes", "mixing_embed", "batch_size", "buffer_size"):
            _int_at_least(key, getattr(self, key), 1)
        check_hidden("hidden", self.hidden)
        if self.buffer_size < self.batch_size:
            _bad("buffer_size", self.buffer_size, f">= batch_size={self.batch_size}")
        if not _is_int(self.warmup) or not 0 <= self.warmup <= self.buffer_size:
            _bad("warmup", self.warmup, f"in [0, buffer_size={self.buffer_size}]")
        _real("lr", self.lr, lambda v: v > 0, "> 0")
        _real("replay_ratio", self.replay_ratio, lambda v: v > 0,
              "> 0 (gradient samples per stored env-slot)")  # fmt: skip
        _real("target_tau", self.target_tau, lambda v: 0.0 < v <= 1.0, "in (0, 1]")
        _real("grad_clip", self.grad_clip, lambda v: v > 0, "> 0 (inf: no clipping)", inf=True)
        _real("reward_scale", self.reward_scale, lambda v: v > 0, "> 0")
        _bool("checkpoint_replay", self.checkpoint_replay)
        check_order(self.order)

    def check_run(self, c: dict[str, Any]) -> None:
        check_face_run(c, self.kind, self.rollout_episodes)

    def make_trainer(
        self, c: dict[str, Any], device: str, *, scenario: Any, streams: Any
    ) -> QMIXTrainer:
        return QMIXTrainer(self, c, scenario, streams, device)


def _per_slot(env: Any) -> int:
    """Env steps (replay rows) a slot takes on ``env`` (2 with ``order=leaders_first``)."""
    return int(getattr(env, "steps_per_slot", 1))


def _pack(widths: list[int]) -> nn.Module:
    """Every head's action values and masks as one (*b, A, n_max) group ("agents"), padded with
    masked entries. Hand-written because ``QMixerLoss`` reads one action-value tensor of one
    group, and the face's factored decisions have different widths in two groups."""
    import torch
    from torch import nn

    class Pack(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.widths, self.n = widths, max(widths)

        def forward(self, *xs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            k, n = len(self.widths), self.n
            pad = [nn.functional.pad(v, (0, n - v.shape[-1])) for v in xs[:k]]
            masks = [nn.functional.pad(m, (0, n - m.shape[-1]), value=False) for m in xs[k:]]
            return torch.cat(pad, dim=-2), torch.cat(masks, dim=-2)

    return Pack()


def pack_actions(td: Any, hs: list[tuple[str, str]]) -> None:
    """The heads' actions as the mixer group's (*b, A) ``("agents", "action")`` (heads' order)."""
    import torch

    td.set((AGENTS, "action"), torch.cat([td[g, d, "action"] for g, d in hs], dim=-1))


def build_qmix(env: Any, cfg: QMIXConfig) -> tuple[Any, list, dict, Any, Any, Any]:
    """The exploring policy, its epsilon-greedy modules, the heads' Q-nets, the local network
    (every head's masked max as the "agents" group), the mixer and the ``QMixerLoss``, for any
    env with the face's key layout (``"state"`` for ``mixer=qmix``)."""
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.modules import EGreedyModule, QMixer, QValueModule, VDNMixer
    from torchrl.objectives import QMixerLoss, ValueEstimators

    hs = heads(env)
    nets, acting, explore, widths = {}, [], [], []
    for g, d in hs:
        spec = env.full_action_spec_unbatched[g, d, "action"]
        widths.append(spec.space.n)
        nets[g, d] = head_mlp(env, g, spec.space.n, cfg.hidden)
        acting += [
            TensorDictModule(nets[g, d], in_keys=[(g, "observation")],
                             out_keys=[(g, d, "action_value")]),
            QValueModule(action_value_key=(g, d, "action_value"),
                         action_mask_key=(g, d, "action_mask"), action_space="categorical",
                         out_keys=[(g, d, "action"), (g, d, "action_value"),
                                   (g, d, "chosen_action_value")]),
        ]  # fmt: skip
        explore.append(EGreedyModule(spec, eps_init=cfg.explore.epsilon_start,
                                     eps_end=cfg.explore.epsilon,
                                     action_key=(g, d, "action"),
                                     action_mask_key=(g, d, "action_mask")))  # fmt: skip
    policy = TensorDictSequential(*acting, *explore)
    A = sum(env.n_agents[g] for g, _ in hs)
    local = TensorDictSequential(
        *[TensorDictModule(nets[g, d], in_keys=[(g, "observation")],
                           out_keys=[(g, d, "action_value")]) for g, d in hs],
        TensorDictModule(_pack(widths),
                         in_keys=[(g, d, "action_value") for g, d in hs]
                         + [(g, d, "action_mask") for g, d in hs],
                         out_keys=[(AGENTS, "action_value"), (AGENTS, "action_mask")]),
        QValueModule(action_value_key=(AGENTS, "action_value"),
                     action_mask_key=(AGENTS, "action_mask"), action_space="categorical",
                     out_keys=[(AGENTS, "greedy_action"), (AGENTS, "action_value"),
                               (AGENTS, "chosen_action_value")]),
    )  # fmt: skip
    if cfg.mixer == "qmix":
        require_state(env, "learner.mixer", cfg.mixer, "vdn")
        S = env.observation_spec["state"].shape[-1]
        mixer = TensorDictModule(QMixer(state_shape=(S,), mixing_embed_dim=cfg.mixing_embed,
                                        n_agents=A, device="cpu"),
                                 in_keys=[(AGENTS, "chosen_action_value"), "state"],
                                 out_keys=["chosen_action_value"])  # fmt: skip
    else:
        mixer = TensorDictModule(VDNMixer(n_agents=A, device="cpu"),
                                 in_keys=[(AGENTS, "chosen_action_value")],
                                 out_keys=["chosen_action_value"])  # fmt: skip
    loss = QMixerLoss(local, mixer, delay_value=True, loss_function="l2",
                      action_space="categorical")  # fmt: skip
    loss.set_keys(action_value=(AGENTS, "action_value"),
                  local_value=(AGENTS, "chosen_action_value"),
                  global_value="chosen_action_value", action=(AGENTS, "action"))  # fmt: skip
    loss.make_value_estimator(ValueEstimators.TD0, gamma=step_discount(cfg.sigma, env))
    return policy, explore, nets, local, mixer, loss


class QMIXLearner:
    """The learning part, for any env of the face's key layout: ``add(batch)`` stores a rollout,
    ``learn(n)`` takes n gradient steps on replayed minibatches."""

    def __init__(self, env: Any, cfg: QMIXConfig) -> None:
        import torch
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.data.replay_buffers.samplers import RandomSampler
        from torchrl.objectives import SoftUpdate

        self.cfg, self.hs = cfg, heads(env)
        self.policy, self.explore, self.nets, _, _, self.loss = build_qmix(env, cfg)
        self.target = SoftUpdate(self.loss, tau=cfg.target_tau)
        self.params = total_params([self.loss])
        self.opt = torch.optim.Adam(self.params, lr=cfg.lr)
        self.rb = TensorDictReplayBuffer(
            # rows are env steps: with leaders_first two a slot, so the settings' env-slots
            # are twice the rows (a replay of the same slots, batches of the same slots)
            storage=LazyTensorStorage(cfg.buffer_size * _per_slot(env)), sampler=RandomSampler(),
            batch_size=cfg.batch_size * _per_slot(env),
        )  # fmt: skip

    def set_epsilon(self, eps: float) -> None:
        for m in self.explore:
            m.eps.fill_(eps)

    def add(self, batch: Any) -> None:
        pack_actions(batch, self.hs)
        g0 = self.hs[0][0]
        batch["next", "reward"] = batch["next", g0, "reward"][..., 0, :] * self.cfg.reward_scale
        keep = [k for k in batch.keys(True, True)
                if k[-1] not in ("action_value", "chosen_action_value", "reward")
                or k == ("next", "reward")]  # fmt: skip
        self.rb.extend(batch.select(*keep).reshape(-1))

    def learn(self, steps: int) -> dict[str, float]:
        import torch

        sums = {"losses/td": 0.0, "grad_norm/qmix": 0.0}
        for _ in range(steps):
            out = self.loss(self.rb.sample())
            self.opt.zero_grad()
            out["loss"].backward()
            norm = torch.nn.utils.clip_grad_norm_(self.params, self.cfg.grad_clip)
            self.opt.step()
            self.target.step()
            sums["losses/td"] += float(out["loss"].detach())
            sums["grad_norm/qmix"] += float(norm)
        return {k: v / steps for k, v in sums.items()} if steps else {}

    def state_dict(self) -> dict[str, Any]:
        import torch

        n = len(self.rb) if self.cfg.checkpoint_replay else 0
        rows = td_state(self.rb.storage.get(torch.arange(n))) if n else None
        return {"loss": self.loss.state_dict(), "opt": self.opt.state_dict(), "rows": rows,
                "cursor": self.rb.writer._cursor}  # fmt: skip

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.loss.load_state_dict(d["loss"])
        self.opt.load_state_dict(d["opt"])
        if d["rows"] is not None:
            # The stored rows in storage order, written back from slot 0, then the writer's
            # position: the buffer as it was (wrapped or not). Hand-written because the
            # storage's own state dict, once through the run's checkpoint, loses the nested
            # groups' batch sizes.
            self.rb.extend(td_from_state(d["rows"]))
            self.rb.writer._cursor = d["cursor"]


class QMIXTrainer(FaceTrainer):
    """``learner=qmix`` in the run system (:class:`rldc.learners.torchrl_parts.FaceTrainer`)."""

    def __init__(self, cfg: QMIXConfig, c: dict[str, Any], scenario: Any, streams: Any,
                 device: str) -> None:  # fmt: skip
        super().__init__(cfg, c, scenario, streams, device, state=cfg.mixer == "qmix")
        self.learner = QMIXLearner(self.env, cfg)
        self.make_collector(self.learner.policy)

    def epsilon(self, unit: int) -> float:
        """Linear from explore.epsilon_start to explore.epsilon over the first explore.decay of
        the rollouts."""
        ex = self.cfg.explore
        span = ex.decay * self.units
        frac = 1.0 if span <= 0 else min(1.0, unit / span)
        return float(ex.epsilon_start + frac * (ex.epsilon - ex.epsilon_start))

    def step(self, ctx: Any) -> dict[str, float]:
        self.learner.set_epsilon(self.epsilon(self.done))
        return super().step(ctx)

    def nets(self) -> dict[tuple[str, str], nn.Module]:
        return self.learner.nets

    def update(self, batch: Any, unit: int) -> dict[str, float]:
        lr = self.learner
        lr.add(batch)
        steps = 0
        if len(lr.rb) >= self.cfg.warmup * _per_slot(self.env):
            steps = max(1, round(self.cfg.replay_ratio * self.frames / self.cfg.batch_size))
        out = lr.learn(steps)
        out["charts/epsilon"] = self.epsilon(unit)
        out["replay/qmix"] = float(len(lr.rb))
        out["charts/grad_steps_qmix"] = float(steps)
        return out

    def parts_state(self) -> dict[str, Any]:
        return self.learner.state_dict()

    def load_parts(self, d: dict[str, Any]) -> None:
        self.learner.load_state_dict(d)
