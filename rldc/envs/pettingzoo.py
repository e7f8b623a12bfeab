"""PettingZoo ``ParallelEnv`` face of the simulator: one environment, one agent per UAV.

Agents: ``leader_0..leader_{M-1}`` and ``follower_0..follower_{N-1}``. The options ``obs``,
``reward``, ``actions``, ``invalid`` and ``rewards`` are those of ``rldc.envs.modes`` (meaning and
units there); the defaults are the face as it always was (``printed``, ``team``, ``flat``,
``refuse``: PettingZoo's own API tests and most PettingZoo tools sample ``action_space`` without
the mask, which ``raise`` would turn into errors).

Spaces per agent:
  actions  ``flat``: ``Discrete(P + 4)`` (leader), ``Discrete(8 M)`` (follower), the encodings of
           ``rldc/envs/spaces.py``; ``factored``: ``MultiDiscrete([2, P, 4])`` (ER, AP, LT) and
           ``MultiDiscrete([M, 4, 2])`` (DC, FT, TD). With ``leader_stay`` / ``follower_stay``
           (D17) LT / FT have 5 choices: ``P + 5``, ``10 M``, ``[2, P, 5]``, ``[M, 5, 2]``.
  obs      a ``Dict``: ``printed``: the per-learner states as int64 boxes (below); ``features``:
           ``observation``, an unbounded float32 box (F_L or F_F entries, modes.py). Beside them
           ``action_mask``: ``flat``: the flat 0/1 mask (int8); ``factored``: a ``Tuple`` of one
           int8 mask per decision, in action order (what ``MultiDiscrete.sample(mask=)`` takes).
  reward   the slot's E^effi (bit/J) for every agent (PettingZoo rewards are scalars); with
           ``reward="decisions"`` ``infos[agent]["rewards"]`` holds the agent's three per-decision
           rewards (units in modes.py; zeros at reset).
The episode is truncated for all agents after ``T`` slots.

Observation bounds (``printed``, inclusive), with G large grids per axis, L = l/q, Gc small cells
per axis:
  leader   ``er``  (M,)       energy levels in [0, ceil(E_max / E_unit)];
           ``ap``  (M,)       placement indices in [0, P - 1];
           ``lt``  (2M + N,)  leader cells in [0, G - 1] ([0, Gc - 1] with ``no_swarm``), then each
                              follower's leader in [0, M - 1].
  follower ``dc``  (2M + N,)  as ``lt``;
           ``ft``  (3N,)      follower small cells in [0, G L - 1] ([0, Gc - 1] with
                              ``no_swarm``), then each follower's leader in [0, M - 1];
           ``td``  (2C + N,)  its leader's and its own applications in {0, 1}, then each
                              follower's leader in [0, M - 1].
"""

from __future__ import annotations

import operator
from typing import Any

import gymnasium
import numpy as np
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from rldc.envs import modes, spaces
from rldc.model.decisions import FOLLOWER_DECISIONS, LEADER_DECISIONS, ROLES, SPECS
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator

# Global state of ``RLDCParallelEnv.state()``, in this order, each flattened.
STATE_KEYS = (
    "t",
    "energy",
    "energy_level",
    "leader_cell",
    "follower_cell",
    "leader_of",
    "placement_L",
    "omega_L",
    "omega_F",
    "cell_devices",
    "cell_requests",
)
RENDER_MODES = ("rgb_array",)


FACE_OPTIONS = ("obs", "reward", "actions", "invalid", "rewards")


def parallel_env(
    render_mode: str | None = None, seed: int | None = None, **params: Any
) -> RLDCParallelEnv:
    """Build the env. ``obs``, ``reward``, ``actions``, ``invalid`` and ``rewards`` are face
    options (``rldc.envs.modes``); every other keyword is a ``Scenario`` parameter (unknown ones
    are refused)."""
    face = {k: params.pop(k) for k in FACE_OPTIONS if k in params}
    return RLDCParallelEnv(Scenario.from_dict(params), render_mode=render_mode, seed=seed, **face)


class RLDCParallelEnv(ParallelEnv):
    """The UAV-swarm MEC system as a PettingZoo parallel environment (a ``Simulator`` with B=1)."""

    metadata = {"name": "rldc_v0", "render_modes": list(RENDER_MODES), "is_parallelizable": True}

    def __init__(
        self,
        scenario: Scenario | None = None,
        render_mode: str | None = None,
        seed: int | None = None,
        *,
        obs: str = "printed",
        reward: str = "team",
        actions: str = "flat",
        invalid: str = "refuse",
        rewards: str = "paper",
    ):
        self.obs_mode, self.reward_mode, self.action_layout, self.invalid, self.rewards_group = (
            modes.check_face_options(obs, reward, actions, invalid, rewards)
        )
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={render_mode!r}: must be None or one of {RENDER_MODES}")
        self.render_mode = render_mode
        self.sim = Simulator(scenario or Scenario(), batch_size=1, seed=seed)
        sc = self.sim.sc
        self.n_placements = len(self.sim.placements)
        self._features = modes.Features(self.sim) if obs == "features" else None
        self._decision_rewards = (
            modes.DecisionRewards(self.sim, rewards) if reward == "decisions" else None
        )
        self.leaders = [f"leader_{i}" for i in range(sc.M)]
        self.followers = [f"follower_{i}" for i in range(sc.N)]
        self.possible_agents = self.leaders + self.followers
        self._index = {a: i for i, a in enumerate(self.leaders)}
        self._index.update({a: i for i, a in enumerate(self.followers)})
        self.agents: list[str] = []
        self._act_spaces = {a: self._action_space(a) for a in self.possible_agents}
        self._highs = dict(zip(ROLES, spaces.observation_highs(sc)))
        self._obs_spaces = {a: self._observation_space(a) for a in self.possible_agents}
        self._obs = self.sim.observe()
        self.state_space = self._state_space()

    # ------------------------------------------------------------------ spaces
    @property
    def scenario(self) -> Scenario:
        """The scenario the simulator runs."""
        return self.sim.sc

    def _check_agent(self, agent: str) -> None:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        """Per-learner state boxes (int64, bounds in the module docstring) plus ``action_mask``.

        The same object at every call (built once per agent).
        """
        self._check_agent(agent)
        return self._obs_spaces[agent]

    def action_space(
        self, agent: str
    ) -> gymnasium.spaces.Discrete | gymnasium.spaces.MultiDiscrete:
        """``flat``: ``Discrete(P + 4)`` for a leader, ``Discrete(8 M)`` for a follower
        (spaces.py); ``factored``: ``MultiDiscrete([2, P, 4])`` / ``MultiDiscrete([M, 4, 2])``."""
        self._check_agent(agent)
        return self._act_spaces[agent]

    def _decision_sizes(self, agent: str) -> dict[str, int]:
        n = self.sim.sc.action_counts  # LT / FT: 4 moves, or 5 with a stay action (D17)
        keys = LEADER_DECISIONS if agent in self.leaders else FOLLOWER_DECISIONS
        return {d: n[d] for d in keys}

    def _action_space(self, agent: str) -> gymnasium.spaces.Space:
        if self.action_layout == "factored":
            sizes = list(self._decision_sizes(agent).values())
            return gymnasium.spaces.MultiDiscrete(np.array(sizes, dtype=np.int64))
        n = self.sim.sc.action_counts
        if agent in self.leaders:
            return gymnasium.spaces.Discrete(spaces.leader_action_count(self.n_placements, n["lt"]))
        return gymnasium.spaces.Discrete(spaces.follower_action_count(self.sim.M, n["ft"]))

    def _observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        role = "leader" if agent in self.leaders else "follower"
        if self._features is not None:
            dim = self._features.leader_dim if role == "leader" else self._features.follower_dim
            highs = {}
        else:
            highs = self._highs[role]
        out: dict[str, gymnasium.spaces.Space] = {key: _int_box(hi) for key, hi in highs.items()}
        if self._features is not None:
            out["observation"] = gymnasium.spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32)
        if self.action_layout == "factored":
            out["action_mask"] = gymnasium.spaces.Tuple(
                [
                    gymnasium.spaces.Box(0, 1, (n,), dtype=np.int8)
                    for n in self._decision_sizes(agent).values()
                ]
            )
        else:
            n_act = self._act_spaces[agent].n
            out["action_mask"] = gymnasium.spaces.Box(0, 1, (n_act,), dtype=np.int8)
        return gymnasium.spaces.Dict(out)

    def _state_space(self) -> gymnasium.spaces.Box:
        sc, sim = self.sim.sc, self.sim
        cell_L = (sim.Gc if sc.flat else sc.G) - 1
        highs = {
            "t": [sc.T],
            "energy": [sc.E_max] * sim.M,
            "energy_level": [sc.energy_levels] * sim.M,
            "leader_cell": [cell_L] * (2 * sim.M),
            "follower_cell": [sim.Gc - 1] * (2 * sim.N),
            "leader_of": [sim.M - 1] * sim.N,
            "placement_L": [self.n_placements - 1] * sim.M,
            "omega_L": [1] * (sim.M * sim.C),
            "omega_F": [1] * (sim.N * sim.C),
            "cell_devices": [sim.K] * sim.Gc**2,
            "cell_requests": [sim.K] * sim.Gc**2,
        }
        high = np.concatenate([np.asarray(highs[k], dtype=np.float64) for k in STATE_KEYS])
        return gymnasium.spaces.Box(np.zeros_like(high), high, dtype=np.float64)

    # ------------------------------------------------------------ observations
    def _observations(self) -> dict[str, dict[str, NDArray]]:
        obs = self._obs
        if self._features is not None:
            lf, ff = self._features(obs)
            lo, fo = {"observation": lf}, {"observation": ff}
            lkeys = fkeys = ("observation",)
        else:
            lo, fo = spaces.leader_observations(obs), spaces.follower_observations(obs)
            lkeys, fkeys = LEADER_DECISIONS, FOLLOWER_DECISIONS
        if self.action_layout == "factored":
            lm = [obs[SPECS[d].mask_key][0].astype(np.int8) for d in LEADER_DECISIONS]
            fm = [obs[SPECS[d].mask_key][0].astype(np.int8) for d in FOLLOWER_DECISIONS]
        else:
            lm = spaces.leader_mask(obs)[0].astype(np.int8)
            fm = spaces.follower_mask(obs)[0].astype(np.int8)

        def mask_of(m: Any, i: int) -> Any:
            return tuple(v[i].copy() for v in m) if isinstance(m, list) else m[i].copy()

        out: dict[str, dict[str, NDArray]] = {}
        for agents, o, keys, m in ((self.leaders, lo, lkeys, lm), (self.followers, fo, fkeys, fm)):
            for i, agent in enumerate(agents):
                d = {k: np.array(o[k][0, i]) for k in keys}
                d["action_mask"] = mask_of(m, i)
                out[agent] = d
        return out

    def _infos(self, record: dict[str, NDArray] | None) -> dict[str, dict[str, Any]]:
        """Per-agent infos: ``ee`` (the slot's E^effi, bit/J; 0 at reset) and ``t`` (slots played).

        The keys are the same at reset and at every step.
        """
        ee = 0.0 if record is None else float(record["ee"][0])
        info = {"ee": ee, "t": int(self.sim.t)}
        out = {agent: dict(info) for agent in self.agents}
        if self._decision_rewards is not None:
            dr = self._decision_rewards(record) if record is not None else None
            for agents, keys in ((self.leaders, LEADER_DECISIONS),
                                 (self.followers, FOLLOWER_DECISIONS)):  # fmt: skip
                for i, agent in enumerate(agents):
                    if agent in out:
                        out[agent]["rewards"] = {
                            k: 0.0 if dr is None else float(dr[k][0, i]) for k in keys
                        }
        return out

    def state(self) -> NDArray[np.float64]:
        """Flat float64 global state: ``STATE_KEYS`` of the simulator's observation, flattened."""
        obs = self._obs
        return np.concatenate([np.asarray(obs[k][0], dtype=np.float64).ravel() for k in STATE_KEYS])

    @property
    def slot_record(self) -> dict[str, NDArray]:
        """The last slot's record for this single environment (batch axis dropped; {} at reset)."""
        return {k: np.array(v[0]) for k, v in self.sim.slot_record.items()}

    # -------------------------------------------------------------- episodes
    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, dict[str, NDArray]], dict[str, dict[str, Any]]]:
        """Start an episode (re-seeded when ``seed`` is given); returns (observations, infos)."""
        self._obs = self.sim.reset(seed=seed)
        if self._decision_rewards is not None:
            self._decision_rewards.reset()
        if seed is not None:
            for i, agent in enumerate(self.possible_agents):
                self.action_space(agent).seed(seed + i)
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos(None)

    def _action(self, agent: str, value: Any) -> int | list[int]:
        arr = np.asarray(value)
        if self.action_layout == "factored":
            sizes = self._decision_sizes(agent)
            ok = arr.shape == (3,) and np.issubdtype(arr.dtype, np.integer)
            if not ok or arr.dtype == np.bool_:
                raise ValueError(
                    f"action of {agent!r} must be 3 integers ({', '.join(sizes)}), got {value!r}"
                )
            for (d, n), a in zip(sizes.items(), arr.tolist()):
                if not 0 <= a < n:
                    raise ValueError(f"action of {agent!r}: {d}={a} is outside [0, {n - 1}]")
            return arr.tolist()
        if arr.size != 1 or not (np.issubdtype(arr.dtype, np.integer) and arr.dtype != np.bool_):
            raise ValueError(f"action of {agent!r} must be one integer, got {value!r}")
        a = operator.index(arr.reshape(()).item())
        n = self.action_space(agent).n
        if not 0 <= a < n:
            raise ValueError(f"action of {agent!r}={a} is outside its space [0, {n - 1}]")
        return a

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Play one slot with every live agent's flat action; returns the PettingZoo 5-tuple."""
        if not self.agents:
            raise ValueError("the episode is over (or not started): call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions missing for agent(s) {missing}")
        unknown = sorted(set(actions) - set(self.agents))
        if unknown:
            raise ValueError(f"actions given for unknown agent(s) {unknown}")
        a_L = np.array([[self._action(a, actions[a]) for a in self.leaders]], dtype=np.int64)
        a_F = np.array([[self._action(a, actions[a]) for a in self.followers]], dtype=np.int64)
        if self.action_layout == "factored":  # (1, M, 3) and (1, N, 3)
            sim_actions = {d: a_L[..., j] for j, d in enumerate(LEADER_DECISIONS)}
            sim_actions.update({d: a_F[..., j] for j, d in enumerate(FOLLOWER_DECISIONS)})
        else:
            sim_actions = {
                **spaces.decode_leader(a_L, self.n_placements),
                **spaces.decode_follower(a_F, self.sim.sc.action_counts["ft"]),
            }
        if self.invalid == "raise":
            modes.check_valid(self._obs, sim_actions, self.leaders, self.followers)
        record = self.sim.step(sim_actions)
        self._obs = self.sim.observe()
        agents = self.agents
        obs = self._observations()
        ee = float(record["ee"][0])
        rewards = dict.fromkeys(agents, ee)
        infos = self._infos(record)
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, bool(self.sim.done))
        if self.sim.done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    # ------------------------------------------------------------- rendering
    def render(self) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 picture of the current slot (render_mode "rgb_array")."""
        if self.render_mode != "rgb_array":
            raise ValueError(
                f"render() needs render_mode='rgb_array' (this env has {self.render_mode!r})"
            )
        from rldc.envs.render import render_frame

        return render_frame(self.sim, b=0)

    def close(self) -> None:
        """Nothing to release (figures are closed after each frame)."""
        self.agents = []


def random_actions(
    env: RLDCParallelEnv, observations: dict[str, dict[str, NDArray]], rng: np.random.Generator
) -> dict[str, Any]:
    """Random valid action per live agent, from each observation's ``action_mask``.

    ``factored``: each decision uniform among its allowed values (an (3,) int64 array).

    A leader first picks "return" or "stay" with equal chance (where both are allowed), then a
    uniform placement or move; a follower picks uniformly among its valid flat actions (the
    ``random`` baseline's reading of Algorithm 1's decision order).
    """
    out = {}
    for agent in env.agents:
        if env.action_layout == "factored":
            masks = observations[agent]["action_mask"]
            pick = []
            for d, m in zip(env._decision_sizes(agent), masks):
                valid = np.flatnonzero(np.asarray(m))
                if len(valid) == 0:
                    raise ValueError(f"agent {agent!r} has no valid {d} action")
                pick.append(int(rng.choice(valid)))
            out[agent] = np.array(pick, dtype=np.int64)
            continue
        mask = np.asarray(observations[agent]["action_mask"]).astype(bool)
        if agent in env.leaders:
            P = env.n_placements
            parts = [p for p in (np.flatnonzero(mask[:P]), P + np.flatnonzero(mask[P:])) if p.size]
            valid = parts[int(rng.integers(len(parts)))] if parts else parts
        else:
            valid = np.flatnonzero(mask)
        if len(valid) == 0:
            raise ValueError(f"agent {agent!r} has no valid action")
        out[agent] = int(rng.choice(valid))
    return out


def _int_box(high: NDArray[np.int64]) -> gymnasium.spaces.Box:
    return gymnasium.spaces.Box(np.zeros_like(high), high, shape=high.shape, dtype=np.int64)
