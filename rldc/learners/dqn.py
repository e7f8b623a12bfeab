"""Deep Q-learning head for one RLDC learner type (ER, AP, LT, DC, FT or TD): a part of the
``learner=dqn`` learner, whose file is :mod:`rldc.learners.deep` (its settings
:class:`rldc.learners.deep.DQNConfig` and the per-decision learner that owns a head).

The deep variant of RLDC replaces every tabular learner *type* by one neural Q-function shared by
all agents of that type, trained from one replay buffer shared by those agents. A
:class:`DQNHead` holds that Q-network, its target network, the optimiser, the replay buffer and
its own random generators; the caller feeds it batches of transitions (``n = agents x envs``
rows) and calls :meth:`DQNHead.update` once per environment step.

Design choices. Numbers: ``scripts/bench_dqn.py``, median ms per call on the shared 2-core CPU
development machine (torch 2.13, torchrl 0.14.1, obs_dim 32, 16 actions, hidden (256, 256), batch
256, 64 rows per store); quietest of three runs, ratio range over the runs in brackets:

* **Loss: hand-written masked double-DQN.** torchrl's ``DQNLoss`` can take the next-state action
  mask through ``QValueActor(action_mask_key=...)`` (see ``tests/oracles/dqn_reference.py``; a test
  checks it gives the same loss), but a full gradient step with it costs 3.89 ms against 2.18 ms
  hand-written (x1.8 [1.4-1.8]). It also offers Huber only with delta 1 (``smooth_l1``) and no
  Q statistics; a next state without any valid action has to be fed to it as terminated.
* **Target update: hand-written Polyak / hard copy** with ``torch._foreach_lerp_`` /
  ``torch._foreach_copy_``: 0.015 ms against 0.19 ms for torchrl's ``SoftUpdate`` (x13 [13-40]),
  which would also need the target parameters to live in a torchrl ``LossModule``.
* **Replay: two backends** holding the same rows in the same slots and drawing the same sample
  indices, so training is bit-identical either way (tested). ``replay="ring"`` (default) is a
  hand-written preallocated torch ring buffer: 0.029 ms per 64-row store and 0.087 ms per
  256-sample, against 0.187 ms and 0.172 ms for torchrl's ``TensorDictReplayBuffer`` over
  ``LazyTensorStorage`` (x6.5 [6-10] and x2.0 [2.0-2.7], mostly TensorDict bookkeeping); a whole
  ``store`` + ``update`` cycle at 0.25 steps per store costs 0.67 ms with the ring and 1.12 ms with
  torchrl (x1.7 [1.5-1.7]). ``replay="torchrl"`` keeps the torchrl buffer (``RandomSampler``,
  ``RoundRobinWriter``) and is the only backend offering ``storage="memmap"``
  (``LazyMemmapStorage``: host memory-mapped files, for buffers too large for RAM/GPU memory).

Reproducibility: the head never touches the global torch RNG after construction (the network is
initialised under :func:`torch.random.fork_rng` seeded with ``seed``). Exploration draws come from
a private ``torch.Generator``; replay indices come from a second private generator -- handed to
torchrl through ``TensorDictReplayBuffer(generator=...)`` (torchrl 0.14 samplers honour it; the
indices are ``torch.randint(0, len, (batch,), generator=g)``), and drawn the same way by the ring
buffer. Both generators and the replay contents are part of :meth:`DQNHead.state_dict`.

Update schedule (``replay_ratio``): once ``warmup`` transitions are stored, every stored
transition earns ``replay_ratio / batch_size`` gradient steps, i.e. each transition is sampled
``replay_ratio`` times on average (fractions accumulate exactly: after ``n`` transitions stored
since warm-up, ``floor(n * replay_ratio / batch_size)`` steps are due in total);
:meth:`DQNHead.update` runs the steps due.

Discount: each stored transition carries its own bootstrap factor ``gamma ** steps`` (a decision
whose next decision comes ``steps`` slots later, e.g. AP between two returns); 0 at a true
terminal. The episode's time limit is not a terminal (the features hold t/T).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Mapping
from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import torch
import torch.nn.functional as F
from torch import nn

if TYPE_CHECKING:  # the head reads the settings it is handed: no import of the learner's file
    from rldc.learners.deep import DQNConfig

__all__ = ["DQNHead"]

_REPLAYS = ("ring", "torchrl")
_KEYS = ("obs", "action", "reward", "next_obs", "next_mask", "discount")
_FORMAT = 2  # 2: replay rows hold a per-row discount instead of done


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class _Dueling(nn.Module):
    """Dueling Q-network: Q(s, a) = V(s) + A(s, a) - mean_a A(s, a) over a shared MLP trunk."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.trunk = nn.Sequential(*layers)
        self.value = nn.Linear(width, 1)
        self.adv = nn.Linear(width, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.trunk(x)
        a = self.adv(z)
        return self.value(z) + a - a.mean(dim=-1, keepdim=True)


def _mlp(obs_dim: int, n_actions: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = obs_dim
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, n_actions))
    return nn.Sequential(*layers)


def _clone_tree(obj: Any) -> Any:
    """Deep copy of a nested dict/list/tuple of tensors and plain values (tensors cloned)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().clone()
    if isinstance(obj, Mapping):
        return type(obj)((k, _clone_tree(v)) for k, v in obj.items())
    if isinstance(obj, (list, tuple)):
        return type(obj)(_clone_tree(v) for v in obj)
    return copy.deepcopy(obj)


# ---------------------------------------------------------------------------------------- replay


def _gen_kind(gen: torch.Generator) -> str:
    return gen.device.type


def _warn_gen(what: str, saved: str, gen: torch.Generator) -> None:
    # CPU (Mersenne Twister) and CUDA (Philox) generator states are not interchangeable.
    warnings.warn(
        f"checkpoint {what} generator is a {saved!r} one and cannot be restored on "
        f"{_gen_kind(gen)!r}; that random stream continues from this head's seed",
        stacklevel=3,
    )


def _check_capacity(mine: int, theirs: int) -> None:
    # The write cursor and slot order are only meaningful for the same capacity.
    if mine != theirs:
        raise ValueError(
            f"checkpoint replay buffer_size={theirs!r} does not match this head's {mine!r} "
            "(save with include_replay=False to carry the networks only)"
        )


class _RingReplay:
    """Hand-written ring buffer: one preallocated tensor per key (allocated on first store)."""

    def __init__(self, capacity: int, device: torch.device, gen: torch.Generator) -> None:
        self.capacity = capacity
        self.device = device
        self.gen = gen
        self._bufs: dict[str, torch.Tensor] | None = None
        self._pos = 0
        self._len = 0

    def __len__(self) -> int:
        return self._len

    def add(self, batch: dict[str, torch.Tensor]) -> None:
        n = batch["obs"].shape[0]
        if self._bufs is None:
            self._bufs = {
                k: torch.empty((self.capacity, *v.shape[1:]), dtype=v.dtype, device=self.device)
                for k, v in batch.items()
            }
        idx = torch.arange(self._pos, self._pos + n, device=self.device) % self.capacity
        for k, v in batch.items():
            self._bufs[k][idx] = v
        self._pos = (self._pos + n) % self.capacity
        self._len = min(self._len + n, self.capacity)

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        assert self._bufs is not None
        i = torch.randint(0, self._len, (batch_size,), generator=self.gen, device=self.device)
        return {k: b[i] for k, b in self._bufs.items()}

    def contents(self) -> dict[str, torch.Tensor]:
        """Stored transitions in storage order (slot 0 first), views."""
        return {} if self._bufs is None else {k: b[: self._len] for k, b in self._bufs.items()}

    def state_dict(self, include_data: bool) -> dict[str, Any]:
        d: dict[str, Any] = {"backend": "ring", "rng": self.gen.get_state().clone()}
        d["rng_device"] = _gen_kind(self.gen)
        if include_data:
            data = {k: v.clone() for k, v in self.contents().items()}
            d["data"] = {"capacity": self.capacity, "pos": self._pos, "len": self._len}
            d["data"]["tensors"] = data
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.gen.set_state(d["rng"])
        if "data" not in d:
            return
        data = d["data"]
        _check_capacity(self.capacity, data["capacity"])
        self._bufs, self._pos, self._len = None, 0, 0
        if data["len"] > 0:
            self.add({k: v.to(self.device) for k, v in data["tensors"].items()})
        self._pos = data["pos"] % self.capacity


class _TorchRLReplay:
    """torchrl ``TensorDictReplayBuffer`` over ``LazyTensorStorage`` or ``LazyMemmapStorage``."""

    def __init__(
        self, capacity: int, device: torch.device, gen: torch.Generator, storage: str
    ) -> None:
        from torchrl.data import (
            LazyMemmapStorage,
            LazyTensorStorage,
            RandomSampler,
            TensorDictReplayBuffer,
        )

        self.capacity = capacity
        self.device = torch.device("cpu") if storage == "memmap" else device
        self._target_device = device
        self.gen = gen
        stor_cls = LazyMemmapStorage if storage == "memmap" else LazyTensorStorage
        self._make = lambda: TensorDictReplayBuffer(
            storage=stor_cls(capacity, device=self.device),
            sampler=RandomSampler(),
            generator=gen,
        )
        self.rb = self._make()

    def __len__(self) -> int:
        return len(self.rb)

    def add(self, batch: dict[str, torch.Tensor]) -> None:
        from tensordict import TensorDict

        n = batch["obs"].shape[0]
        td = TensorDict({k: v.to(self.device) for k, v in batch.items()}, batch_size=[n])
        self.rb.extend(td)

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        td = self.rb.sample(batch_size)
        return {k: td.get(k).to(self._target_device) for k in _KEYS}

    def contents(self) -> dict[str, torch.Tensor]:
        """Stored transitions in storage order (slot 0 first)."""
        n = len(self.rb)
        if n == 0:
            return {}
        td = self.rb.storage.get(torch.arange(n))
        return {k: td.get(k) for k in _KEYS}

    def state_dict(self, include_data: bool) -> dict[str, Any]:
        d: dict[str, Any] = {"backend": "torchrl", "rng": self.gen.get_state().clone()}
        d["rng_device"] = _gen_kind(self.gen)
        if include_data:
            # Rows in storage order plus the writer state. (torchrl's own rb.load_state_dict into
            # a fresh, uninitialised storage loses the batch dimension in torchrl 0.14.1.)
            data = {k: v.clone() for k, v in self.contents().items()}
            d["data"] = {
                "capacity": self.capacity,
                "len": len(self.rb),
                "writer": self.rb._writer.state_dict(),
                "tensors": data,
            }
        return d

    def load_state_dict(self, d: dict[str, Any]) -> None:
        if "data" in d:
            data = d["data"]
            _check_capacity(self.capacity, data["capacity"])
            self.rb = self._make()
            if data["len"] > 0:
                self.add(data["tensors"])  # fills slots 0 .. len-1 in order
            self.rb._writer.load_state_dict(dict(data["writer"]))
        self.gen.set_state(d["rng"])
        self.rb.set_rng(self.gen)


# ------------------------------------------------------------------------------------------ head


class DQNHead:
    """One Q-network shared by all agents of one learner type, with target network and replay.

    Args:
        obs_dim: length of one agent's observation vector.
        n_actions: size of the (per-agent) discrete action space.
        cfg: hyper-parameters (:class:`rldc.learners.deep.DQNConfig`, validated when built;
            ``sigma`` is the discount; the exploration settings are the caller's).
        device: where the networks (and, unless ``storage="memmap"``, the replay) live.
        seed: seeds the network initialisation, exploration and replay sampling.
        replay: the replay backend, ``"ring"`` or ``"torchrl"`` (bit-identical; default: ring,
            or torchrl with ``storage="memmap"``, the only backend offering it).
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        cfg: DQNConfig,
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
        replay: str | None = None,
    ) -> None:
        if not _is_int(obs_dim) or obs_dim < 1:
            raise ValueError(f"obs_dim={obs_dim!r} is invalid: allowed an int >= 1")
        if not _is_int(n_actions) or n_actions < 1:
            raise ValueError(f"n_actions={n_actions!r} is invalid: allowed an int >= 1")
        if not _is_int(seed) or seed < 0:
            raise ValueError(f"seed={seed!r} is invalid: allowed an int >= 0")
        if replay is None:
            replay = "torchrl" if cfg.storage == "memmap" else "ring"
        if replay not in _REPLAYS:
            raise ValueError(f"replay={replay!r}: must be one of {list(_REPLAYS)}")
        if cfg.storage == "memmap" and replay != "torchrl":
            raise ValueError(f"replay={replay!r}: storage='memmap' needs replay='torchrl'")
        self.cfg = copy.deepcopy(cfg)
        self.replay = replay
        self.hidden = tuple(cfg.hidden)
        #: factor applied to rewards in the TD target (DQNLearner sets it from the reward RMS)
        self.reward_scale = float(cfg.reward_scale)
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.device = torch.device(device)
        self.seed = seed
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            if self.cfg.dueling:
                net = _Dueling(obs_dim, n_actions, self.hidden)
            else:
                net = _mlp(obs_dim, n_actions, self.hidden)
        self.net = net.to(self.device)
        self.target = copy.deepcopy(self.net).requires_grad_(False)
        self.optim = torch.optim.Adam(self.net.parameters(), lr=self.cfg.lr)
        self._online_params = list(self.net.parameters())
        self._target_params = list(self.target.parameters())
        self._act_gen = torch.Generator(device=self.device).manual_seed(seed)
        replay_dev = torch.device("cpu") if self.cfg.storage == "memmap" else self.device
        replay_gen = torch.Generator(device=replay_dev).manual_seed(seed + 0x9E3779B9)
        if self.replay == "ring":
            self._replay: _RingReplay | _TorchRLReplay = _RingReplay(
                self.cfg.buffer_size, self.device, replay_gen
            )
        else:
            self._replay = _TorchRLReplay(
                self.cfg.buffer_size, self.device, replay_gen, self.cfg.storage
            )
        self.n_stored = 0  # transitions ever stored
        self.n_updates = 0  # gradient steps ever taken
        self._warm_rows = 0  # transitions stored once replay_size >= warmup
        self._scheduled_done = 0  # scheduled gradient steps already run
        self._demo: dict[str, torch.Tensor] | None = None  # set_demos: DQfD's demonstrations
        self.demo_weight = 0.0
        self.demo_margin = 0.0
        self._demo_gen = torch.Generator(device=self.device).manual_seed(seed + 0x5DEECE66D)

    # ----------------------------------------------------------------------------- acting

    def _check_obs_mask(self, obs: torch.Tensor, mask: torch.Tensor) -> None:
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"obs must have shape (n, {self.obs_dim}), got {tuple(obs.shape)}")
        if mask.shape != (obs.shape[0], self.n_actions):
            raise ValueError(
                f"mask must have shape ({obs.shape[0]}, {self.n_actions}), got {tuple(mask.shape)}"
            )
        if mask.dtype != torch.bool:
            raise ValueError(f"mask must be a bool tensor, got {mask.dtype}")

    @torch.no_grad()
    def q_values(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """Online Q values (n, A), float32, ``-inf`` at masked actions, on ``obs.device``."""
        self._check_obs_mask(obs, mask)
        q = self.net(obs.to(self.device, torch.float32))
        q = q.masked_fill(~mask.to(self.device), float("-inf"))
        return q.to(obs.device)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, mask: torch.Tensor, epsilon: float) -> torch.Tensor:
        """Epsilon-greedy actions (n,) int64 on ``obs.device``; masked actions are never chosen.

        With probability ``epsilon`` (independently per row) the action is uniform over the row's
        valid actions, otherwise the valid action of highest Q. Every row needs a valid action.
        """
        self._check_obs_mask(obs, mask)
        if not 0.0 <= epsilon <= 1.0:
            raise ValueError(f"epsilon={epsilon!r} is invalid: allowed [0, 1]")
        m = mask.to(self.device)
        if not bool(m.any(1).all()):
            raise ValueError("every row of mask needs at least one valid action")
        n = obs.shape[0]
        g = self._act_gen
        if epsilon == 0.0:  # greedy (evaluation): no draw, so the stream is left untouched
            q = self.net(obs.to(self.device, torch.float32)).masked_fill(~m, float("-inf"))
            return q.argmax(1).to(obs.device)
        # Draw both random tensors so the stream does not depend on epsilon's value.
        explore = torch.rand(n, generator=g, device=self.device) < epsilon
        noise = torch.rand(n, self.n_actions, generator=g, device=self.device)
        random_a = noise.masked_fill(~m, -1.0).argmax(1)
        if epsilon >= 1.0:
            a = random_a
        else:
            q = self.net(obs.to(self.device, torch.float32)).masked_fill(~m, float("-inf"))
            a = torch.where(explore, random_a, q.argmax(1))
        return a.to(obs.device)

    # ----------------------------------------------------------------------------- replay

    def replay_size(self) -> int:
        """Number of transitions currently held (at most ``buffer_size``)."""
        return len(self._replay)

    def store(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        reward: torch.Tensor,
        next_obs: torch.Tensor,
        next_mask: torch.Tensor,
        done: torch.Tensor,
        steps: torch.Tensor | None = None,
    ) -> None:
        """Add ``n`` transitions: obs/next_obs (n, obs_dim), action (n,) int, reward (n,),
        next_mask (n, A) bool (valid actions in the next state), done (n,) bool (terminal),
        steps (n,) int >= 1 (slots to the next decision; 1 if None): the bootstrap factor stored
        is ``gamma ** steps``, 0 where done."""
        n = obs.shape[0]
        if n == 0:
            return
        self._check_obs_mask(obs, next_mask)
        if next_obs.shape != obs.shape:
            raise ValueError(f"next_obs must have shape {tuple(obs.shape)}, got {next_obs.shape}")
        for name, t in (("action", action), ("reward", reward), ("done", done)):
            if t.shape != (n,):
                raise ValueError(f"{name} must have shape ({n},), got {tuple(t.shape)}")
        if steps is None:
            discount = torch.full((n,), self.cfg.sigma, dtype=torch.float32)
        else:
            if steps.shape != (n,) or steps.dtype.is_floating_point or bool((steps < 1).any()):
                raise ValueError(f"steps must be an integer tensor of shape ({n},), >= 1")
            discount = torch.pow(torch.tensor(self.cfg.sigma, dtype=torch.float64), steps)
            discount = discount.float()
        discount = torch.where(done.cpu().bool(), torch.zeros_like(discount), discount.cpu())
        if action.dtype.is_floating_point or action.dtype == torch.bool:
            raise ValueError(f"action must be an integer tensor, got {action.dtype}")
        lo, hi = torch.stack([action.min(), action.max()]).tolist()  # one device sync
        if lo < 0 or hi >= self.n_actions:
            raise ValueError(f"actions must lie in [0, {self.n_actions})")
        dev = self.device
        batch = {
            "obs": obs.to(dev, torch.float32),
            "action": action.to(dev, torch.int64),
            "reward": reward.to(dev, torch.float32),
            "next_obs": next_obs.to(dev, torch.float32),
            "next_mask": next_mask.to(dev),
            "discount": discount.to(dev, torch.float32),
        }
        if n > self.cfg.buffer_size:  # only the newest buffer_size rows would survive anyway
            batch = {k: v[n - self.cfg.buffer_size :] for k, v in batch.items()}
        self._replay.add(batch)
        self.n_stored += n
        if len(self._replay) >= self.cfg.warmup:
            self._warm_rows += n

    def steps_due(self) -> int:
        """Scheduled gradient steps not yet run
        (``floor(warm rows * replay_ratio / batch_size) - done``)."""
        total = math.floor(self.cfg.replay_ratio * self._warm_rows / self.cfg.batch_size + 1e-9)
        return max(total - self._scheduled_done, 0)

    # ----------------------------------------------------------------------------- demos

    def set_demos(
        self, obs: torch.Tensor, action: torch.Tensor, mask: torch.Tensor, weight: float,
        margin: float,
    ) -> None:  # fmt: skip
        """Demonstrations for DQfD's large-margin loss (Hester et al., 2018): every gradient
        step adds ``weight`` x the mean over ``batch_size`` demonstrated rows (drawn uniformly,
        with replacement, from a private generator) of ``max_a [Q(s, a) + margin [a != a_E]] -
        Q(s, a_E)``, the max over the row's valid actions (``mask``; a_E must be valid there).
        ``margin`` is in the Q-values' (normalised) units."""
        self._check_obs_mask(obs, mask)
        n = obs.shape[0]
        if n == 0 or action.shape != (n,) or action.dtype.is_floating_point:
            raise ValueError(f"demos: action must be an integer tensor of shape ({n},), n >= 1")
        if not bool(mask.gather(1, action.long().unsqueeze(1)).all()):
            raise ValueError("demos: a demonstrated action is masked in its own row")
        if not (math.isfinite(weight) and weight >= 0.0 and math.isfinite(margin)
                and margin > 0.0):  # fmt: skip
            raise ValueError(f"demos: weight={weight!r} must be >= 0, margin={margin!r} > 0")
        dev = self.device
        self._demo = {"obs": obs.to(dev, torch.float32), "action": action.to(dev, torch.int64),
                      "mask": mask.to(dev)}  # fmt: skip
        self.demo_weight, self.demo_margin = float(weight), float(margin)

    def demo_loss(self, idx: torch.Tensor | None = None) -> torch.Tensor:
        """The large-margin loss of :meth:`set_demos` on the demonstrated rows ``idx`` (default:
        a batch drawn from the demonstrations' generator), with its gradient."""
        d = self._demo
        if d is None:
            raise ValueError("demo_loss: no demonstrations (set_demos first)")
        if idx is None:
            n = d["obs"].shape[0]
            idx = torch.randint(0, n, (self.cfg.batch_size,), generator=self._demo_gen,
                                device=self.device)  # fmt: skip
        q, a, m = self.net(d["obs"][idx]), d["action"][idx].unsqueeze(1), d["mask"][idx]
        bonus = torch.full_like(q, self.demo_margin).scatter(1, a, 0.0)
        best = (q + bonus).masked_fill(~m, float("-inf")).max(1).values
        return (best - q.gather(1, a).squeeze(1)).mean()

    # ----------------------------------------------------------------------------- learning

    @torch.no_grad()
    def td_target(
        self,
        reward: torch.Tensor,
        next_obs: torch.Tensor,
        next_mask: torch.Tensor,
        discount: torch.Tensor,
    ) -> torch.Tensor:
        """Masked (double-)DQN target ``r * reward_scale + discount * Q_t(s', a*)``.

        ``discount`` is the stored ``gamma ** steps`` (0 at a terminal); ``a*`` is the valid next
        action of highest online Q (double) or target Q (otherwise); the bootstrap is 0 when the
        next state has no valid action.
        """
        q_t = self.target(next_obs)
        sel = self.net(next_obs) if self.cfg.double else q_t
        a_star = sel.masked_fill(~next_mask, float("-inf")).argmax(1, keepdim=True)
        boot = q_t.gather(1, a_star).squeeze(1)
        boot = torch.where(next_mask.any(1), boot, torch.zeros_like(boot))
        return reward * self.reward_scale + discount * boot

    def _grad_step(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        y = self.td_target(b["reward"], b["next_obs"], b["next_mask"], b["discount"])
        q = self.net(b["obs"])
        q_sa = q.gather(1, b["action"].unsqueeze(1)).squeeze(1)
        loss = F.huber_loss(q_sa, y, delta=self.cfg.huber_delta)
        demo = self.demo_loss() if self._demo is not None else loss.new_zeros(())
        self.optim.zero_grad(set_to_none=True)
        (loss + self.demo_weight * demo).backward()
        gnorm = torch.nn.utils.clip_grad_norm_(self._online_params, self.cfg.grad_clip)
        self.optim.step()
        self.n_updates += 1
        if self.n_updates % self.cfg.target_update_every == 0:
            with torch.no_grad():
                if self.cfg.target_tau >= 1.0:
                    torch._foreach_copy_(self._target_params, self._online_params)
                else:
                    torch._foreach_lerp_(
                        self._target_params, self._online_params, self.cfg.target_tau
                    )
        return loss.detach(), q_sa.detach().mean(), gnorm.detach(), demo.detach()

    def update(self, steps: int | None = None) -> dict[str, float] | None:
        """Run the scheduled gradient steps (or exactly ``steps`` if given, which leaves the
        schedule untouched).

        Returns ``{"loss", "q_mean", "grad_norm", "steps"}`` (means over the steps run; q_mean is
        the mean Q(s, a) of the sampled batches, grad_norm the pre-clipping norm; ``demo_loss``
        too with demonstrations, the TD loss being ``loss``), or ``None``
        when no step ran: fewer than ``warmup`` transitions stored, or none due.
        """
        if len(self._replay) < max(self.cfg.warmup, 1):
            return None
        if steps is None:
            k = self.steps_due()
            self._scheduled_done += k
        else:
            if not _is_int(steps) or steps < 0:
                raise ValueError(f"steps={steps!r} is invalid: allowed an int >= 0")
            k = steps
        if k == 0:
            return None
        stats = [self._grad_step(self._replay.sample(self.cfg.batch_size)) for _ in range(k)]
        mean = torch.stack([torch.stack(s) for s in stats]).float().mean(0).tolist()
        out = {"loss": mean[0], "q_mean": mean[1], "grad_norm": mean[2], "steps": float(k)}
        return out if self._demo is None else {**out, "demo_loss": mean[3]}

    # ----------------------------------------------------------------------------- checkpoint

    def state_dict(self, include_replay: bool = True) -> dict[str, Any]:
        """Everything needed to continue identically (tensors are copies, not live views).

        Holds the networks, optimiser, counters, both generator states and, unless
        ``include_replay=False``, the replay contents. Safe for ``torch.load(weights_only=True)``.
        """
        return {
            "format": _FORMAT,
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "hidden": self.hidden,
            "config": asdict(self.cfg),
            "net": _clone_tree(self.net.state_dict()),
            "target": _clone_tree(self.target.state_dict()),
            "optim": _clone_tree(self.optim.state_dict()),
            "counters": {
                "n_stored": self.n_stored,
                "n_updates": self.n_updates,
                "warm_rows": self._warm_rows,
                "scheduled_done": self._scheduled_done,
            },
            "act_rng": self._act_gen.get_state().clone(),
            "act_rng_device": _gen_kind(self._act_gen),
            "replay": self._replay.state_dict(include_replay),
            "demo_rng": self._demo_gen.get_state().clone(),  # the demonstrations are the caller's
            "demo_rng_device": _gen_kind(self._demo_gen),
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output. This head's config (lr, gamma, ...) stays in force.

        Raises ``ValueError`` naming the field if obs_dim, n_actions, hidden or the replay backend
        differ. Without replay contents in ``d`` the current replay contents are kept.
        """
        for name, mine in (
            ("obs_dim", self.obs_dim),
            ("n_actions", self.n_actions),
            ("hidden", self.hidden),
        ):
            theirs = tuple(d[name]) if name == "hidden" else d[name]
            if theirs != mine:
                raise ValueError(
                    f"checkpoint {name}={theirs!r} does not match this head's {mine!r}"
                )
        if d["replay"]["backend"] != self.replay:
            raise ValueError(
                f"checkpoint replay={d['replay']['backend']!r} does not match this head's "
                f"{self.replay!r}"
            )
        if "data" in d["replay"]:
            _check_capacity(self.cfg.buffer_size, d["replay"]["data"]["capacity"])
        self.net.load_state_dict(d["net"])
        self.target.load_state_dict(d["target"])
        self.optim.load_state_dict(_clone_tree(d["optim"]))
        for group in self.optim.param_groups:
            group["lr"] = self.cfg.lr
        c = d["counters"]
        self.n_stored = int(c["n_stored"])
        self.n_updates = int(c["n_updates"])
        self._warm_rows = int(c["warm_rows"])
        self._scheduled_done = int(c["scheduled_done"])
        if _gen_kind(self._act_gen) == d["act_rng_device"]:
            self._act_gen.set_state(d["act_rng"])
        else:
            _warn_gen("exploration", d["act_rng_device"], self._act_gen)
        if "demo_rng" in d:  # heads saved before demonstrations existed have none
            kind = d.get("demo_rng_device", d["act_rng_device"])  # one device for both
            if _gen_kind(self._demo_gen) == kind:
                self._demo_gen.set_state(d["demo_rng"])
            else:
                _warn_gen("demonstration sampling", kind, self._demo_gen)
        rep = dict(d["replay"])
        if _gen_kind(self._replay.gen) != rep["rng_device"]:
            _warn_gen("replay sampling", rep["rng_device"], self._replay.gen)
            rep["rng"] = self._replay.gen.get_state()
        self._replay.load_state_dict(rep)
