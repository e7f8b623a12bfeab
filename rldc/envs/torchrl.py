"""TorchRL face of the simulator: a native batched, multi-agent ``EnvBase``.

``RLDCTorchEnv`` wraps one ``Simulator`` holding B environments that run in lockstep. Agents come
in two groups, ``"leader"`` (M agents) and ``"follower"`` (N agents), with flat actions and
per-learner observations from ``rldc.envs.spaces``. Spec layout (B = env batch size)::

    observation  ("leader", "observation")    float32 (B, M, 4M + N)          er | ap | lt
                 ("leader", "action_mask")    bool    (B, M, P + 4)
                 ("follower", "observation")  float32 (B, N, 2M + 5N + 2C)    dc | ft | td
                 ("follower", "action_mask")  bool    (B, N, 8M)
                 "ee"                         float32 (B, 1)   last E^effi (bit/J), 0 at reset
    action       ("leader", "action")         int64   (B, M)   Categorical(P + 4), mask attached
                 ("follower", "action")       int64   (B, N)   Categorical(8M), mask attached
    reward       ("leader", "reward")         float32 (B, M, 1)   E^effi (bit/J), shared
                 ("follower", "reward")       float32 (B, N, 1)   E^effi (bit/J), shared
    done         "done", "terminated", "truncated"   bool (B, 1)

P = C(C, S_L) placements. ``env.leader_slices`` / ``env.follower_slices`` give each learner
state's slice of the observation vector (layout in ``rldc.envs.spaces``); all entries are integers
>= 0 stored as float32, with per-entry upper bounds in the ``Bounded`` observation specs.

There is no terminal state: an episode is truncated after its T slots (``terminated`` stays
False). The masks are also written into the action specs (``Categorical.update_mask``) after every
reset and step, so ``env.rand_step()`` and ``env.rollout()`` without a policy sample valid actions
only. A ``TransformedEnv`` keeps its own copy of the specs, so add
``ActionMask(("leader", "action"), ("leader", "action_mask"))`` and the follower twin there.
Masked actions given by a policy are passed on; the simulator refuses them (record ``refused``).
Random actions sampled from the specs use torch's global RNG; ``set_seed`` seeds the simulator only,
and ``RLDCTorchEnv(seed=s).reset()`` gives the same episode as ``env.set_seed(s); env.reset()``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from rldc.envs import spaces
from rldc.envs.simulator import Simulator
from rldc.scenario import Scenario

LEADER_PARTS = ("er", "ap", "lt")
FOLLOWER_PARTS = ("dc", "ft", "td")


class RLDCTorchEnv(EnvBase):
    """B lockstepped copies of one scenario as a two-group TorchRL env (see the module docstring).

    Args:
        scenario: the scenario (default ``Scenario()``).
        batch_size: number of environments B, stepped together (env ``batch_size`` is ``(B,)``).
        seed: seed of the simulator's generator (``None``: fresh entropy).
        device: torch device of the returned tensors (the simulator itself runs on numpy / CPU).
    """

    batch_locked = True

    def __init__(
        self,
        scenario: Scenario | None = None,
        batch_size: int = 1,
        seed: int | None = None,
        device: str | torch.device = "cpu",
    ):
        self.sim = Simulator(scenario, batch_size=batch_size, seed=seed)
        if seed is not None:  # the first reset() draws the episode Simulator(seed) starts with
            self.sim.seed(seed)
        super().__init__(device=device, batch_size=torch.Size([self.sim.B]))
        sc, B, M, N = self.sim.sc, self.sim.B, self.sim.M, self.sim.N
        self.scenario = sc
        self.n_placements = len(self.sim.placements)
        self.n_leader_actions = spaces.leader_action_count(self.n_placements)
        self.n_follower_actions = spaces.follower_action_count(M)
        lead_hi, fol_hi = self._observation_highs()
        #: name -> slice of each per-learner state inside the group's observation vector
        self.leader_slices = _slices(lead_hi)
        self.follower_slices = _slices(fol_hi)
        lead_hi = np.concatenate(list(lead_hi.values()))
        fol_hi = np.concatenate(list(fol_hi.values()))

        def bounded(high: np.ndarray, agents: int) -> Bounded:
            shape = (B, agents, len(high))
            hi = torch.as_tensor(high, dtype=torch.float32).expand(shape).clone()
            return Bounded(low=torch.zeros(shape), high=hi, shape=shape, dtype=torch.float32)

        n_L, n_F = self.n_leader_actions, self.n_follower_actions
        self.observation_spec = Composite(
            leader=Composite(
                observation=bounded(lead_hi, M),
                action_mask=Binary(n=n_L, shape=(B, M, n_L), dtype=torch.bool),
                shape=(B, M),
            ),
            follower=Composite(
                observation=bounded(fol_hi, N),
                action_mask=Binary(n=n_F, shape=(B, N, n_F), dtype=torch.bool),
                shape=(B, N),
            ),
            ee=Unbounded(shape=(B, 1), dtype=torch.float32),
            shape=(B,),
        )
        self.action_spec = Composite(
            leader=Composite(action=Categorical(n_L, shape=(B, M)), shape=(B, M)),
            follower=Composite(action=Categorical(n_F, shape=(B, N)), shape=(B, N)),
            shape=(B,),
        )
        self.reward_spec = Composite(
            leader=Composite(reward=Unbounded(shape=(B, M, 1), dtype=torch.float32), shape=(B, M)),
            follower=Composite(
                reward=Unbounded(shape=(B, N, 1), dtype=torch.float32), shape=(B, N)
            ),
            shape=(B,),
        )
        self.done_spec = Composite(
            done=Categorical(2, shape=(B, 1), dtype=torch.bool),
            terminated=Categorical(2, shape=(B, 1), dtype=torch.bool),
            truncated=Categorical(2, shape=(B, 1), dtype=torch.bool),
            shape=(B,),
        )
        self._on_cpu = self.device is None or self.device.type == "cpu"
        self._last_ee = np.zeros((B, 1), np.float32)  # "ee" of the last transition
        self._output(self.sim.observe(), ee=None)  # attach the first masks

    # ------------------------------------------------------------------ helpers
    def _observation_highs(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Upper bounds of every observation entry (all lower bounds are 0), per learner state."""
        sc, M, N, C = self.sim.sc, self.sim.M, self.sim.N, self.sim.C
        lead_side = self.sim.Gc if sc.no_swarm else sc.G
        fol_side = self.sim.Gc if sc.no_swarm else sc.G * self.sim.L
        level = math.ceil(sc.E_max / sc.E_unit - 1e-9)
        who = np.full(N, M - 1)  # each follower's leader
        lt = np.concatenate([np.full(2 * M, lead_side - 1), who])
        lead = {
            "er": np.full(M, level),
            "ap": np.full(M, self.n_placements - 1),
            "lt": lt,
        }
        fol = {
            "dc": lt,
            "ft": np.concatenate([np.full(2 * N, fol_side - 1), who]),
            "td": np.concatenate([np.ones(2 * C), who]),
        }
        return lead, fol

    def _to_torch(self, x: np.ndarray) -> torch.Tensor:
        """Zero-copy view of a numpy array (moved only when the env's device is not the CPU)."""
        t = torch.from_numpy(x)
        return t if self._on_cpu else t.to(self.device)

    def _output(self, obs: dict[str, np.ndarray], ee: np.ndarray | None) -> TensorDict:
        """Observations, masks, done flags (and rewards when ``ee`` is given) of one transition.

        Also writes the new masks into the action specs so that ``rand_action`` stays valid.
        """
        B, M, N = self.sim.B, self.sim.M, self.sim.N
        lo = spaces.leader_observations(obs)
        fo = spaces.follower_observations(obs)
        f32 = np.float32
        leader = {
            "observation": self._to_torch(
                np.concatenate([lo[k] for k in LEADER_PARTS], axis=-1, dtype=f32)
            ),
            "action_mask": self._to_torch(spaces.leader_mask(obs)),
        }
        follower = {
            "observation": self._to_torch(
                np.concatenate([fo[k] for k in FOLLOWER_PARTS], axis=-1, dtype=f32)
            ),
            "action_mask": self._to_torch(spaces.follower_mask(obs)),
        }
        aspec = self.input_spec["full_action_spec"]
        aspec["leader", "action"].update_mask(leader["action_mask"])
        aspec["follower", "action"].update_mask(follower["action_mask"])
        ee_np = np.zeros((B, 1), f32) if ee is None else ee.reshape(B, 1).astype(f32)
        ee_t = self._to_torch(ee_np)
        if ee is not None:
            leader["reward"] = ee_t[:, None, :].expand(B, M, 1).clone()
            follower["reward"] = ee_t[:, None, :].expand(B, N, 1).clone()
        trunc = self._to_torch(np.full((B, 1), self.sim.done))
        # No device argument: the tensors are already on self.device, and TensorDict(device=...)
        # would re-dispatch every leaf (a few times the cost of this whole conversion on B = 1).
        return TensorDict(
            {
                "leader": TensorDict(leader, batch_size=(B, M)),
                "follower": TensorDict(follower, batch_size=(B, N)),
                "ee": ee_t,
                "done": trunc,
                "terminated": torch.zeros_like(trunc),
                "truncated": trunc.clone(),
            },
            batch_size=(B,),
        )

    # -------------------------------------------------------------- EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Start a new episode in all B environments.

        The B environments run in lockstep and end together, so a ``"_reset"`` entry is honoured
        only as a whole: all True (or absent) resets every environment, all False returns the
        current observation unchanged, and a partial mask raises ``ValueError``.
        """
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is not None and not bool(reset.all()):
            if bool(reset.any()):
                raise ValueError(
                    "RLDCTorchEnv runs its B environments in lockstep: '_reset' must be all True "
                    "or all False"
                )
            td = self._output(self.sim.observe(), ee=None)
            td.set("ee", self._to_torch(self._last_ee.copy()))
            return td
        self._last_ee = np.zeros((self.sim.B, 1), np.float32)
        return self._output(self.sim.reset(), ee=None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Decode the flat actions, play one slot in every environment, return the next obs."""
        if self.sim.done:
            raise RuntimeError(
                f"the episode's T={self.sim.sc.T} slots are played: call reset() before step()"
            )
        B, M, N = self.sim.B, self.sim.M, self.sim.N
        a_L = tensordict.get(("leader", "action")).reshape(B, M).cpu().numpy()
        a_F = tensordict.get(("follower", "action")).reshape(B, N).cpu().numpy()
        actions = {
            **spaces.decode_leader(a_L, self.n_placements),
            **spaces.decode_follower(a_F),
        }
        record = self.sim.step(actions)
        self._last_ee = record["ee"].reshape(B, 1).astype(np.float32)
        return self._output(self.sim.observe(), ee=record["ee"])

    def _set_seed(self, seed: int | None) -> None:
        """Re-seed the simulator; the next reset draws its episode from the new seed."""
        self.sim.seed(seed)

    # ----------------------------------------------------------------- extras
    @property
    def slot_record(self) -> dict[str, np.ndarray]:
        """The simulator's record of the last slot (numpy, SI units, leading batch axis B)."""
        return self.sim.slot_record


def _slices(parts: dict[str, np.ndarray]) -> dict[str, slice]:
    out, start = {}, 0
    for name, v in parts.items():
        out[name] = slice(start, start + len(v))
        start += len(v)
    return out
