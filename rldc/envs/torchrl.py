"""TorchRL face of the simulator: a native multi-agent ``EnvBase``, batched or unbatched.

``RLDCTorchEnv`` wraps one ``Simulator`` holding B environments that run in lockstep
(``batch_size=B`` gives env batch size ``(B,)``; ``batch_size=None`` gives the unbatched form,
batch size ``()``, on one environment). Agents come in two groups, ``env.group_map ==
{"leader": ["leader_0", ...], "follower": ["follower_0", ...]}`` with ``env.n_agents ==
{"leader": M, "follower": N}``. The options ``obs``, ``reward``, ``actions``, ``invalid`` and
``rewards`` are those of ``rldc.envs.modes`` (meaning and units there). Spec layout, with
``*b`` the env batch shape, g a group of n agents and d one of its decisions::

    observation  (g, "observation")          float32 (*b, n, F)   printed: the paper's states
                                                                  (Bounded); features: Unbounded
                 flat:     (g, "action_mask")      bool (*b, n, P + 4 | 8M)
                 factored: (g, d, "action_mask")   bool (*b, n, n_d)   d in er|ap|lt, dc|ft|td
                 "ee"                             float32 (*b, 1)   last E^effi (bit/J), 0 at reset
                 "state" (state=True)             float32 (*b, S)   the global state
    action       flat:     (g, "action")          int64 (*b, n)   Categorical, mask attached
                 factored: (g, d, "action")       int64 (*b, n)   Categorical(n_d), mask attached
    reward       team:      (g, "reward")         float32 (*b, n, 1)   E^effi (bit/J), shared
                 decisions: (g, d, "reward")      float32 (*b, n, 1)   r^d (units in modes.py)
    done         "done", "terminated", "truncated"             bool (*b, 1)
                 (g, "done"), (g, "terminated"), (g, "truncated")  bool (*b, n, 1)

The global state (``state=True``; what a centralised critic or a QMIX mixer reads) is the
concatenation of every agent's observation, leaders first, each agent's vector in agent order:
``S = M F_L + N F_F`` (paper scale, features: 3 x 179 + 9 x 199 = 2328). It carries nothing an
observation does not, only all of them at once; ``state=False`` (the default) leaves it out.

Defaults are what a standard multi-agent algorithm learns with: ``obs="features"``,
``actions="factored"`` (uniform exploration over a flat leader action returns to the depot
P / (P + 4) = 98% of the time), ``reward="team"``, ``invalid="raise"`` (every TorchRL sampler
reads the masks from the specs, so a masked action is a consumer bug). ``obs="printed",
actions="flat", invalid="refuse"`` is the face as it was before these options.

In ``printed`` mode ``env.leader_slices`` / ``env.follower_slices`` give each learner state's slice
of the observation vector (layout in ``rldc.envs.spaces``; integers >= 0 stored as float32, with
per-entry upper bounds in the ``Bounded`` specs); in ``features`` mode they give each feature
block's slice (``FeatureEncoder.layout``). Per-group done entries repeat the root ones for every
agent, so TorchRL's multi-agent losses find them at ``(g, "done")`` and ``(g, "terminated")``.

``order="leaders_first"`` (features, factored actions, team reward) plays Algorithm 1's order:
a slot takes two env steps. At the first the leaders act (ER, AP, LT); at the second the
followers act (DC, FT, TD) on features that see their leaders' moves of the slot (the cells the
swarms are heading for, the leader's planned move: what the coordinator's followers read), and
the simulator plays the slot. Each group's observation gains a last entry, 1 when the group acts
at this step, and the leaders' the one-hot ER, AP and LT actions they chose (zero at their own
step: the state after their step says what they did); the other group's masks allow action 0
only (its actions are ignored: a forced action carries no policy gradient) and its observation
is the slot's. The reward and ``"ee"`` are
0 after the leaders' step and the slot's after the followers' (``env.steps_per_slot`` is 2; a
learner discounting per step uses ``sigma ** (1 / steps_per_slot)`` to keep a slot's discount).
The default ``"simultaneous"`` is one step a slot: a follower decides with its leader, from the
slot's observation, its planned move "none".

There is no terminal state: an episode is truncated after its T slots (``terminated`` stays
False). The masks are also written into the action specs (``Categorical.update_mask``) after every
reset and step, so ``env.rand_step()`` and ``env.rollout()`` without a policy sample valid actions
only. A ``TransformedEnv`` keeps its own copy of the specs, so add ``ActionMask`` transforms there.
Random actions sampled from the specs use torch's global RNG; ``set_seed`` seeds the simulator only,
and ``RLDCTorchEnv(seed=s).reset()`` gives the same episode as ``env.set_seed(s); env.reset()``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from rldc.envs import modes, spaces
from rldc.model.decisions import BY_ROLE, FOLLOWER_DECISIONS, LEADER_DECISIONS, ROLES, SPECS
from rldc.model.scenario import Scenario
from rldc.sim.plan import leader_next_cell, with_plan
from rldc.sim.simulator import Simulator

#: The TorchRL groups are the decision roles; per group, its decisions in action order.
GROUPS = ROLES
DECISIONS = BY_ROLE


class RLDCTorchEnv(EnvBase):
    """B lockstepped copies of one scenario as a two-group TorchRL env (see the module docstring).

    Args:
        scenario: the scenario (default ``Scenario()``).
        batch_size: number of environments B, stepped together (env ``batch_size`` is ``(B,)``);
            ``None`` or ``()``: one environment, unbatched (env ``batch_size`` is ``()``).
        seed: seed of the simulator's generator (``None``: fresh entropy).
        device: torch device of the returned tensors (the simulator itself runs on numpy / CPU).
        obs: ``"features"`` (default) or ``"printed"``.
        reward: ``"team"`` (default) or ``"decisions"``.
        actions: ``"factored"`` (default) or ``"flat"``.
        invalid: ``"raise"`` (default) or ``"refuse"``.
        rewards: the per-decision rewards group read in ``decisions`` mode (``"paper"``).
        state: also return the root ``"state"`` entry, the global state (module docstring).
        order: ``"simultaneous"`` (default) or ``"leaders_first"`` (module docstring).
    """

    batch_locked = True

    def __init__(
        self,
        scenario: Scenario | None = None,
        batch_size: int | tuple | None = 1,
        seed: int | None = None,
        device: str | torch.device = "cpu",
        *,
        obs: str = "features",
        reward: str = "team",
        actions: str = "factored",
        invalid: str = "raise",
        rewards: str = "paper",
        state: bool = False,
        order: str = "simultaneous",
    ):
        if not isinstance(state, bool):
            raise ValueError(f"state={state!r}: must be true or false")
        self.with_state = state
        self.obs_mode, self.reward_mode, self.action_layout, self.invalid, self.rewards_group = (
            modes.check_face_options(obs, reward, actions, invalid, rewards)
        )
        self.order = modes.check_option("order", order, modes.ORDERS)
        self.staged = order == "leaders_first"
        if self.staged:
            for key, value, need in (("obs", obs, "features"), ("actions", actions, "factored"),
                                     ("reward", reward, "team")):  # fmt: skip
                if value != need:
                    raise ValueError(f"{key}={value!r}: must be {need!r} with "
                                     "order='leaders_first'")  # fmt: skip
        #: env steps a slot takes (2 with order="leaders_first": leaders, then followers)
        self.steps_per_slot = 2 if self.staged else 1
        self._stage = 0  # leaders_first: 0 = the leaders act next, 1 = the followers
        self._held: dict[str, np.ndarray] = {}  # the leaders' actions of the slot (stage 1)
        self._lead_x: np.ndarray | None = None  # the slot's leader features (stage 1 repeats)
        self.unbatched = batch_size is None or batch_size == ()
        self.sim = Simulator(scenario, batch_size=1 if self.unbatched else batch_size, seed=seed)
        if seed is not None:  # the first reset() draws the episode Simulator(seed) starts with
            self.sim.seed(seed)
        lead = () if self.unbatched else (self.sim.B,)
        self._lead = lead
        super().__init__(device=device, batch_size=torch.Size(lead))
        sc, M, N = self.sim.sc, self.sim.M, self.sim.N
        self.scenario = sc
        self.n_placements = len(self.sim.placements)
        #: decision -> number of choices (factored layout); LT / FT have 5 with a stay (D17)
        self.n_choices = dict(sc.action_counts)
        self.n_leader_actions = spaces.leader_action_count(self.n_placements, self.n_choices["lt"])
        self.n_follower_actions = spaces.follower_action_count(M, self.n_choices["ft"])
        self.group_map = {
            "leader": [f"leader_{i}" for i in range(M)],
            "follower": [f"follower_{i}" for i in range(N)],
        }
        self.n_agents = {"leader": M, "follower": N}
        self._features = modes.Features(self.sim) if obs == "features" else None
        self._decision_rewards = (
            modes.DecisionRewards(self.sim, rewards) if reward == "decisions" else None
        )
        n_g = self.n_agents

        def gshape(g: str, *tail: int) -> tuple[int, ...]:
            return (*lead, n_g[g], *tail)

        obs_spec = self._observation_spec(gshape)
        self._set_specs(obs_spec, gshape, actions, reward, state)
        self._on_cpu = self.device is None or self.device.type == "cpu"
        self._last_ee = np.zeros((1, 1), np.float32)  # "ee" of the last transition
        self._obs = self._view = self.sim.observe()  # _view: what the acting group reads
        self._output(self._obs, record=None)  # attach the first masks

    def _observation_spec(self, gshape: Callable[..., tuple[int, ...]]) -> Callable:
        """``obs_spec(group)``: the group's observation spec (printed states bounded by
        ``spaces.observation_highs``, or the unbounded feature vectors); sets the slices."""
        sc = self.scenario
        if self._features is None:
            lead_hi, fol_hi = spaces.observation_highs(sc)
            self.leader_slices = _slices({k: len(v) for k, v in lead_hi.items()})
            self.follower_slices = _slices({k: len(v) for k, v in fol_hi.items()})
            highs = {"leader": np.concatenate(list(lead_hi.values())),
                     "follower": np.concatenate(list(fol_hi.values()))}  # fmt: skip

            def obs_spec(g: str):
                shape = gshape(g, len(highs[g]))
                hi = torch.as_tensor(highs[g], dtype=torch.float32).expand(shape).clone()
                return Bounded(low=torch.zeros(shape), high=hi, shape=shape, dtype=torch.float32)
        else:
            enc = self._features.encoder
            self.leader_slices = enc.slices("er")
            self.follower_slices = enc.slices("dc")
            bit = int(self.staged)  # the "acts at this step" entry (and the held actions)
            held = held_width(sc.action_counts) if self.staged else 0
            dims = {"leader": self._features.leader_dim + held + bit,
                    "follower": self._features.follower_dim + bit}  # fmt: skip

            def obs_spec(g: str):
                return Unbounded(shape=gshape(g, dims[g]), dtype=torch.float32)

        return obs_spec

    def _set_specs(
        self, obs_spec: Callable, gshape: Callable[..., tuple[int, ...]], actions: str,
        reward: str, state: bool,
    ) -> None:  # fmt: skip
        """The observation, action, reward and done specs of both groups (and ``state``)."""
        lead, n_g = self._lead, self.n_agents
        n_flat = {"leader": self.n_leader_actions, "follower": self.n_follower_actions}
        obs_groups, act_groups, rew_groups, done_groups = {}, {}, {}, {}
        for g in GROUPS:
            o = {"observation": obs_spec(g)}
            if actions == "flat":
                n = n_flat[g]
                o["action_mask"] = Binary(n=n, shape=gshape(g, n), dtype=torch.bool)
                a = {"action": Categorical(n, shape=gshape(g))}
            else:
                a = {}
                for d in DECISIONS[g]:
                    n = self.n_choices[d]
                    o[d] = Composite(
                        action_mask=Binary(n=n, shape=gshape(g, n), dtype=torch.bool),
                        shape=gshape(g),
                    )
                    a[d] = Composite(action=Categorical(n, shape=gshape(g)), shape=gshape(g))
            rew = Unbounded(shape=gshape(g, 1), dtype=torch.float32)
            if reward == "team":
                r = {"reward": rew}
            else:
                r = {d: Composite(reward=rew.clone(), shape=gshape(g)) for d in DECISIONS[g]}
            obs_groups[g] = Composite(o, shape=gshape(g))
            act_groups[g] = Composite(a, shape=gshape(g))
            rew_groups[g] = Composite(r, shape=gshape(g))
            done_groups[g] = Composite(
                {k: Categorical(2, shape=gshape(g, 1), dtype=torch.bool) for k in _DONE},
                shape=gshape(g),
            )
        extra = {}
        if state:
            n_state = sum(n_g[g] * obs_groups[g]["observation"].shape[-1] for g in GROUPS)
            extra["state"] = Unbounded(shape=(*lead, n_state), dtype=torch.float32)
        self.observation_spec = Composite(
            **obs_groups, ee=Unbounded(shape=(*lead, 1), dtype=torch.float32), **extra,
            shape=lead,
        )  # fmt: skip
        self.action_spec = Composite(**act_groups, shape=lead)
        self.reward_spec = Composite(**rew_groups, shape=lead)
        self.done_spec = Composite(
            **{k: Categorical(2, shape=(*lead, 1), dtype=torch.bool) for k in _DONE},
            **done_groups,
            shape=lead,
        )

    # ------------------------------------------------------------------ helpers
    def _to_torch(self, x: np.ndarray) -> torch.Tensor:
        """A (1-or-B, ...) numpy array as a tensor of the env's batch shape (zero-copy on CPU
        unless the array is read-only: torch cannot share a read-only buffer, so it is copied)."""
        t = torch.from_numpy(np.require(x[0] if self.unbatched else x, requirements=["C", "W"]))
        return t if self._on_cpu else t.to(self.device)

    def _observations(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """(B, n, F) float32 observation of each group."""
        if self.staged:
            return staged_observations(self._features, obs, self._stage, self._lead_x,
                                       self._held)  # fmt: skip
        if self._features is not None:
            lead, fol = self._features(obs)
            return {"leader": lead, "follower": fol}
        lo = spaces.leader_observations(obs)
        fo = spaces.follower_observations(obs)
        f32 = np.float32
        return {
            "leader": np.concatenate([lo[k] for k in LEADER_DECISIONS], axis=-1, dtype=f32),
            "follower": np.concatenate([fo[k] for k in FOLLOWER_DECISIONS], axis=-1, dtype=f32),
        }

    def _output(self, obs: dict[str, np.ndarray], record: dict | None,
                half: bool = False) -> TensorDict:  # fmt: skip
        """Observations, masks, done flags (and rewards when ``record`` is given, 0 when
        ``half``: the leaders' step of a leaders_first slot) of one transition. Also writes the
        new masks into the action specs so that ``rand_action`` stays valid."""
        lead, n_g = self._lead, self.n_agents
        observations = self._observations(obs)
        if self.staged:
            self._lead_x = observations.pop("lead_x")
        aspec = self.input_spec["full_action_spec"]
        trunc = self._to_torch(np.full((1, 1), self.sim.done))
        if half:
            self._last_ee = np.zeros((self.sim.B, 1), np.float32)
            record = {}
        ee_np = np.zeros((1, 1), np.float32) if record is None else self._last_ee
        if not self.unbatched:
            ee_np = np.broadcast_to(ee_np, (self.sim.B, 1)) if record is None else ee_np
        idle = None if not self.staged else GROUPS[1 - self._stage]  # masks: action 0 only
        ee_t = self._to_torch(ee_np)
        if not self.unbatched:
            trunc = trunc.expand(*lead, 1).clone()
        dec_rew = None
        if record is not None and self._decision_rewards is not None:
            dec_rew = self._decision_rewards(record)
        groups = {}
        for g in GROUPS:
            gs = (*lead, n_g[g])
            out: dict[str, torch.Tensor | TensorDict] = {
                "observation": self._to_torch(observations[g])
            }
            if self.action_layout == "flat":
                fn = spaces.leader_mask if g == "leader" else spaces.follower_mask
                mask = self._to_torch(fn(obs))
                out["action_mask"] = mask
                aspec[g, "action"].update_mask(mask)
            else:
                for d in DECISIONS[g]:
                    m = obs[SPECS[d].mask_key]
                    mask = self._to_torch(m if g != idle else _only_first(m))
                    out[d] = TensorDict({"action_mask": mask}, batch_size=gs)
                    aspec[g, d, "action"].update_mask(mask)
            if record is not None:
                if dec_rew is None:
                    out["reward"] = ee_t[..., None, :].expand(*gs, 1).clone()
                else:
                    for d in DECISIONS[g]:
                        r = self._to_torch(dec_rew[d][..., None])
                        if d in out:
                            out[d].set("reward", r)
                        else:
                            out[d] = TensorDict({"reward": r}, batch_size=gs)
            g_trunc = trunc[..., None, :].expand(*gs, 1).clone()
            out["done"] = g_trunc
            out["terminated"] = torch.zeros_like(g_trunc)
            out["truncated"] = g_trunc.clone()
            groups[g] = TensorDict(out, batch_size=gs)
        if self.with_state:
            B = observations["leader"].shape[0]
            flat = [observations[g].reshape(B, -1) for g in GROUPS]
            groups["state"] = self._to_torch(np.concatenate(flat, axis=-1, dtype=np.float32))
        # No device argument: the tensors are already on self.device, and TensorDict(device=...)
        # would re-dispatch every leaf (a few times the cost of this whole conversion on B = 1).
        return TensorDict(
            {
                **groups,
                "ee": ee_t,
                "done": trunc,
                "terminated": torch.zeros_like(trunc),
                "truncated": trunc.clone(),
            },
            batch_size=lead,
        )

    def _decisions(
        self, tensordict: TensorDictBase, groups: tuple[str, ...] = GROUPS
    ) -> dict[str, np.ndarray]:
        """The six decisions (of ``groups``) as (B, M) / (B, N) int64 arrays from the action
        entries."""
        B, M, N = self.sim.B, self.sim.M, self.sim.N

        def get(key, n):
            return tensordict.get(key).reshape(B, n).cpu().numpy().astype(np.int64, copy=False)

        if self.action_layout == "flat":
            a_L, a_F = get(("leader", "action"), M), get(("follower", "action"), N)
            for g, a, n in (("leader", a_L, self.n_leader_actions),
                            ("follower", a_F, self.n_follower_actions)):  # fmt: skip
                if a.size and (a.min() < 0 or a.max() >= n):
                    raise ValueError(f"({g!r}, 'action') outside its space [0, {n - 1}]")
            return {
                **spaces.decode_leader(a_L, self.n_placements),
                **spaces.decode_follower(a_F, self.n_choices["ft"]),
            }
        out = {}
        for g in groups:
            for d in DECISIONS[g]:
                out[d] = get((g, d, "action"), self.n_agents[g])
        return out

    # -------------------------------------------------------------- EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Start a new episode in all B environments.

        The B environments run in lockstep and end together, so ``"_reset"`` entries (root or
        per group) are honoured only as a whole: all True (or absent) resets every environment,
        all False returns the current observation unchanged, and a partial mask raises
        ``ValueError``.
        """
        flags = []
        if tensordict is not None:
            for key in self.reset_keys:
                r = tensordict.get(key, None)
                if r is not None:
                    flags.append(r.reshape(-1))
        if flags:
            reset = torch.cat(flags)
            if not bool(reset.all()):
                if bool(reset.any()):
                    raise ValueError(
                        "RLDCTorchEnv runs its B environments in lockstep: '_reset' must be all "
                        "True or all False"
                    )
                return self._output(self._view, record=None).set(
                    "ee", self._to_torch(self._last_ee.copy())
                )
        self._last_ee = np.zeros((self.sim.B, 1), np.float32)
        if self._decision_rewards is not None:
            self._decision_rewards.reset()
        self._stage, self._held = 0, {}
        self._obs = self._view = self.sim.reset()
        return self._output(self._obs, record=None)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Read the actions, play one slot in every environment, return the next obs."""
        if self.sim.done:
            raise RuntimeError(
                f"the episode's T={self.sim.sc.T} slots are played: call reset() before step()"
            )
        if self.staged and self._stage == 0:  # the leaders act; the followers will see it
            self._held = self._decisions(tensordict, ("leader",))
            if self.invalid == "raise":
                modes.check_valid(self._obs, self._held, roles=("leader",))
            self._stage = 1
            self._view = planned_observation(self.sim, self._obs, self._held["er"],
                                             self._held["lt"])  # fmt: skip
            return self._output(self._view, record=None, half=True)
        if self.staged:
            actions = {**self._held, **self._decisions(tensordict, ("follower",))}
            if self.invalid == "raise":
                modes.check_valid(self._obs, actions, roles=("follower",))
            self._stage, self._held = 0, {}
        else:
            actions = self._decisions(tensordict)
            if self.invalid == "raise":
                modes.check_valid(self._obs, actions)
        record = self.sim.step(actions)
        self._last_ee = record["ee"].reshape(self.sim.B, 1).astype(np.float32)
        self._obs = self._view = self.sim.observe()
        return self._output(self._obs, record=record)

    def _set_seed(self, seed: int | None) -> None:
        """Re-seed the simulator; the next reset draws its episode from the new seed."""
        self.sim.seed(seed)

    # ----------------------------------------------------------------- extras
    @property
    def slot_record(self) -> dict[str, np.ndarray]:
        """The simulator's record of the last slot (numpy, SI units, leading batch axis B,
        B = 1 in the unbatched form)."""
        return self.sim.slot_record


_DONE = ("done", "terminated", "truncated")


def _only_first(mask: np.ndarray) -> np.ndarray:
    """A mask of the same shape allowing action 0 only (a group that does not act this step)."""
    out = np.zeros_like(mask)
    out[..., 0] = True
    return out


def planned_observation(
    sim: Simulator, obs: dict[str, np.ndarray], er: np.ndarray, lt: np.ndarray
) -> dict[str, np.ndarray]:  # fmt: skip
    """``obs`` with the leaders' moves of the slot (``leader_next_cell``) as their ER and LT
    decisions (B, M) say: what the followers read (Algorithm 1, as the coordinator does)."""
    side = sim.Gc if sim.sc.flat else sim.sc.G
    return with_plan(obs, leader_next_cell(obs, er, lt, side))


def held_width(counts: dict[str, int]) -> int:
    """Entries of the leaders' held actions in a leaders_first leader observation."""
    return sum(int(counts[d]) for d in LEADER_DECISIONS)


def staged_observations(
    features: modes.Features, obs: dict[str, np.ndarray], stage: int,
    lead_x: np.ndarray | None = None, held: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:  # fmt: skip
    """The leaders_first observations of each group at ``stage``, the last entry 1 for the
    group that acts. Stage 0 (the leaders act): the slot's features, the leaders' held-action
    block zero. Stage 1 (the followers act): the followers' features of ``obs`` with its
    ``leader_next_cell``; the leaders' ``lead_x`` (their stage-0 features) followed by the
    one-hot ER, AP and LT actions ``held`` (B, M) they chose, so that the state after the
    leaders' step says what they did (ER = return and LT = stay plan the same cell, and AP no
    cell). Leaders (B, M, F_L + sum of the ER, AP, LT counts + 1), followers (B, N, F_F + 1);
    also returns ``"lead_x"``."""
    counts = features.encoder.sc.action_counts
    if stage == 0:
        lead, fol = features(obs)
    else:
        lead, fol = lead_x, features.encoder(obs, role="follower")["dc"]
    B, M, N = lead.shape[0], lead.shape[1], fol.shape[1]
    f32 = np.float32
    block = np.zeros((B, M, held_width(counts)), f32)
    if stage == 1:
        start = 0
        for d in LEADER_DECISIONS:
            np.put_along_axis(block, start + held[d][..., None], 1.0, axis=-1)
            start += int(counts[d])
    return {
        "leader": np.concatenate(
            [lead, block, np.full((B, M, 1), 1 - stage, f32)], -1, dtype=f32
        ),  # fmt: skip
        "follower": np.concatenate([fol, np.full((B, N, 1), stage, f32)], -1, dtype=f32),
        "lead_x": lead,
    }


def _slices(sizes: dict[str, int]) -> dict[str, slice]:
    out, start = {}, 0
    for name, n in sizes.items():
        out[name] = slice(start, start + n)
        start += n
    return out
