"""TorchRL plumbing shared by the loop learners on :class:`rldc.envs.torchrl.RLDCTorchEnv`
(``learner=mappo``, ``learner=qmix``): the face they train on, one parameter-shared network per
(group, decision), the policy the run system evaluates, and the Trainer skeleton (units of
rollouts, evaluation, checkpoint state, summary) that each learner fills with its update.

One unit is one rollout: ``rollout_episodes`` episodes of the run's ``train.batch_envs``
lockstepped environments, collected by a TorchRL ``Collector`` (``reset_at_each_iter``: every
rollout starts at a reset, so a rollout is whole episodes). Unit u's first episode is drawn from
``train_seed(seed, u * rollout_episodes)`` (the run's stream) and every torch draw of the unit
(the policy's samples, minibatches, replay sampling) from a generator seeded by ``(seed, u)``:
a run resumed after any unit replays exactly the run it continues.

The learned policy acts like the face's agents, each decision by its head's argmax over the
valid actions. With ``learner.order=simultaneous`` (the default) leaders and followers decide at
once from the slot's observation (a follower does not see its leader's move of the slot, unlike
the coordinator's followers); with ``leaders_first`` the face takes two steps a slot and the
followers decide after their leaders, seeing their moves (``RLDCTorchEnv(order=...)``): a unit's
rollout then has twice the env steps of its env-slots, and the learners discount per step by
``sigma ** (1 / 2)`` (a slot's discount stays ``sigma``).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from rldc.learners.base import _bad, _is_int
from rldc.model.decisions import BY_ROLE as DECISIONS
from rldc.model.decisions import ROLES as GROUPS

if TYPE_CHECKING:  # torch is imported where it is used: the registry reads the settings only
    from torch import nn

    from rldc.envs.torchrl import RLDCTorchEnv

__all__ = [
    "FaceTrainer", "HeadsPolicy", "check_face_run", "check_hidden", "check_order", "head_mlp",
    "heads", "make_collector", "make_face", "require_state", "step_discount",
]  # fmt: skip

# Tags (the project's families: charts/, losses/, eval/).
EE_EPISODE = "charts/ee_episode"  # rldc.run.metrics.EE_EPISODE: the rollout's mean E^effi
SPS = "charts/sps"  # env-slots per second of the unit's training (collection + update)
T_COLLECT = "charts/collect_s"  # wall of the unit's collection (s)
T_UPDATE = "charts/update_s"  # wall of the unit's update (s)
EVAL_EE = "eval/ee"  # rldc.run.metrics.EVAL_EE (a test holds them equal)
T_GREEDY = "eval/greedy_ee"  # greedy on the same evaluation episodes
T_RATIO = "eval/ratio_greedy"  # mean of the per-episode ratios to greedy
EVAL = "eval_"  # rldc.run.metrics.EVAL: + record/... (the evaluation's per-slot means)


def heads(env: Any) -> list[tuple[str, str]]:
    """(group, decision) of every factored action of ``env`` (its action spec's keys)."""
    keys = env.full_action_spec.keys(True, True)
    return [(k[0], k[1]) for k in keys if len(k) == 3 and k[2] == "action"]


def make_face(scenario: Any, batch_envs: int, seed: int, state: bool,
              order: str = "simultaneous") -> RLDCTorchEnv:  # fmt: skip
    """The face the learners train on: features, team reward, factored masked actions."""
    from rldc.envs.torchrl import RLDCTorchEnv

    return RLDCTorchEnv(
        scenario, batch_size=batch_envs, seed=seed, obs="features", reward="team",
        actions="factored", invalid="raise", state=state, order=order,
    )  # fmt: skip


def check_order(order: Any) -> None:
    """``learner.order``: when the followers decide (``rldc.envs.modes.ORDERS``)."""
    from rldc.envs.modes import ORDERS

    if order not in ORDERS:
        _bad("order", order, f"one of {list(ORDERS)}")


def step_discount(sigma: float, env: Any) -> float:
    """The per-step discount that keeps ``sigma`` a slot's on ``env`` (``steps_per_slot``)."""
    return float(sigma ** (1.0 / getattr(env, "steps_per_slot", 1)))


def require_state(env: Any, key: str, value: str, instead: str) -> None:
    """A centralised critic or a QMIX mixer reads the face's global ``state``: one line naming
    ``key`` and its alternative ``instead`` if the face has none."""
    if "state" not in env.observation_spec.keys():
        _bad(key, value, f"{instead} on a face without a global state (RLDCTorchEnv(state=False))")


def check_acting(cfg: Any) -> None:
    """The face learners act on their heads alone: a guide or an anchor would be ignored."""
    for key in ("guide", "anchor"):
        if getattr(cfg.explore, key) != 0:
            _bad(f"explore.{key}", getattr(cfg.explore, key),
                 f"0 with learner={cfg.kind} (it acts on its heads alone)")  # fmt: skip


def check_hidden(key: str, h: Any) -> None:
    if not isinstance(h, list) or not h or not all(_is_int(w) and w >= 1 for w in h):
        _bad(key, h, "a non-empty list of integers >= 1")


def check_face_run(c: dict[str, Any], kind: str, rollout_episodes: int) -> None:
    """What a learner on the face needs of the run: every decision learned (the face has no
    fixed rules), the swarm system, and rollouts that divide ``train.episodes``."""
    al = c["algo"]
    for d in (d for g in GROUPS for d in DECISIONS[g]):
        if al[d] != "learn":
            _bad(f"algo.{d}", al[d], f"'learn' with learner={kind} (it learns every decision)")
    if al["no_swarm"]:
        _bad("algo.no_swarm", True, f"false with learner={kind}")
    eps = c["train"]["episodes"]
    if eps % rollout_episodes:
        _bad("learner.rollout_episodes", rollout_episodes,
             f"a divisor of train.episodes={eps} (whole rollouts)")  # fmt: skip


def head_mlp(env: Any, group: str, n_out: int, hidden: list[int]) -> nn.Module:
    """One network per (group, decision), shared by the group's agents: (*b, n, F) -> (*b, n,
    n_out)."""
    from torch import nn
    from torchrl.modules import MultiAgentMLP

    return MultiAgentMLP(
        n_agent_inputs=env.observation_spec[group, "observation"].shape[-1],
        n_agent_outputs=n_out, n_agents=env.n_agents[group], centralized=False,
        share_params=True, depth=len(hidden), num_cells=list(hidden), activation_class=nn.Tanh,
    )  # fmt: skip


def make_collector(env: Any, policy: Any, frames: int) -> Any:
    """A ``Collector`` of ``frames`` env steps per ``rollout()`` (over the batch: env-slots times
    ``env.steps_per_slot``), each rollout from a reset."""
    from torchrl.collectors import Collector

    return Collector(env, policy, frames_per_batch=frames, total_frames=-1,
                     reset_at_each_iter=True, auto_register_policy_transforms=False)  # fmt: skip


def unit_seed(seed: int, unit: int) -> int:
    """Seed of every torch draw of unit ``unit`` (independent of the run's other streams)."""
    return int(np.random.SeedSequence([seed, 0x70C4, unit]).generate_state(1)[0])


# ---------------------------------------------------------------------------- the policy
class HeadsPolicy:
    """The learned policy on a simulator, in the shape evaluation plays (act / reset / on, like
    :class:`rldc.algos.coordinator.Coordinator`): per (group, decision) the masked argmax of its
    head's outputs (logits or Q-values) on the face's features of the slot's observation."""

    anchor = 0.0  # no residual acting (rldc-eval reports the margin a policy acted with)

    def __init__(self, sim: Any, nets: dict[tuple[str, str], nn.Module], device: str,
                 order: str = "simultaneous") -> None:  # fmt: skip
        from rldc.envs.modes import Features
        from rldc.model.decisions import SPECS

        self.sim, self.nets, self.device, self.order = sim, nets, device, order
        self.features = Features(sim)
        self._mask = {d: SPECS[d].mask_key for _, d in nets}
        self.learners: dict[str, Any] = {}

    def on(self, sim: Any) -> HeadsPolicy:
        return HeadsPolicy(sim, self.nets, self.device, self.order)

    def reset(self) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray], epsilon: float = 0.0, guide: float = 0.0
            ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:  # fmt: skip
        import torch

        with torch.no_grad():
            return self._act(obs), {}

    def _act(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.order == "simultaneous":
            lead, fol = self.features(obs)
            return self.adjust(obs, self._heads(obs, {"leader": lead, "follower": fol}, GROUPS),
                               GROUPS)  # fmt: skip
        from rldc.envs.torchrl import planned_observation, staged_observations

        x0 = staged_observations(self.features, obs, 0)
        out = self.adjust(obs, self._heads(obs, x0, ("leader",)), ("leader",))
        pobs = planned_observation(self.sim, obs, out["er"], out["lt"])
        x1 = staged_observations(self.features, pobs, 1, x0["lead_x"], out)
        return self.adjust(obs, {**out, **self._heads(obs, x1, ("follower",))}, ("follower",))

    def adjust(self, obs: dict[str, np.ndarray], actions: dict[str, np.ndarray],
               groups: tuple[str, ...]) -> dict[str, np.ndarray]:  # fmt: skip
        """The actions of ``groups`` once their heads have chosen (a subclass replaces some;
        with ``leaders_first`` the leaders' are final before the followers' heads read them)."""
        return actions

    def _heads(self, obs: dict[str, np.ndarray], x: dict[str, np.ndarray],
               groups: tuple[str, ...]) -> dict[str, np.ndarray]:  # fmt: skip
        """Each head of ``groups``: the masked argmax of its outputs on its group's ``x``."""
        import torch

        out = {}
        for (g, d), net in self.nets.items():
            if g not in groups:
                continue
            mask = torch.as_tensor(obs[self._mask[d]], device=self.device)
            score = net(torch.as_tensor(x[g], device=self.device)).masked_fill(~mask, -torch.inf)
            out[d] = score.argmax(-1).cpu().numpy().astype(np.int64)
        return out


def greedy_policy(sim: Any, rng: np.random.Generator) -> Any:
    """The greedy heuristic (every decision's guide rule) on ``sim``."""
    from rldc.algos.coordinator import GUIDE_RULES, Coordinator

    return Coordinator(sim, dict(GUIDE_RULES), None, rng=rng)


# ---------------------------------------------------------------------------- the trainer
class FaceTrainer:
    """The :class:`rldc.learners.base.Trainer` skeleton of a learner on the face: units of
    rollouts (module docstring), evaluation on the common episodes every ``eval.every`` episodes
    and at the end (greedy once, on the same episodes), the summary. A learner builds its nets
    and its ``Collector`` policy, and implements :meth:`update` and the state of its own parts
    (:meth:`parts_state` / :meth:`load_parts`)."""

    unit = "rollout"

    def __init__(self, cfg: Any, c: dict[str, Any], scenario: Any, streams: Any, device: str,
                 state: bool) -> None:  # fmt: skip
        import torch

        torch.set_num_threads(c["threads"])
        # The networks stay on the CPU whatever the run's device: the face's tensors are the
        # numpy simulator's, on the CPU (the heads and the evaluation policy read them there).
        self.cfg, self.c, self.streams, self.device = cfg, c, streams, "cpu"
        self.seed = int(c["seed"])
        tr = c["train"]
        self.B, self.T, self.k = int(tr["batch_envs"]), int(tr["slots"]), cfg.rollout_episodes
        self.units = int(tr["episodes"]) // self.k
        self.frames = self.k * self.B * self.T  # env-slots per rollout
        self.env = make_face(scenario, self.B, streams.train_seed(self.seed, 0), state,
                             cfg.order)  # fmt: skip
        self.steps = self.frames * self.env.steps_per_slot  # env steps (batch rows) per rollout
        torch.manual_seed(unit_seed(self.seed, 2**31 - 1))  # the networks' initialisation
        self.state: dict[str, Any] = {
            "episode": 0, "unit": 0, "env_slots": 0, "eval_history": [], "last_eval": [],
            "greedy": None, "eval_wall_s": [], "walls": {"collect": 0.0, "update": 0.0},
        }  # fmt: skip
        self.collector: Any = None

    def make_collector(self, policy: Any) -> None:
        self.collector = make_collector(self.env, policy, self.steps)

    # ------------------------------------------------------------------ to implement
    def nets(self) -> dict[tuple[str, str], nn.Module]:
        """(group, decision) -> the head whose masked argmax acts."""
        raise NotImplementedError

    def update(self, batch: Any, unit: int) -> dict[str, float]:
        """Learn from the rollout ``batch`` (B, k T); return the scalars to log."""
        raise NotImplementedError

    def parts_state(self) -> dict[str, Any]:
        raise NotImplementedError

    def load_parts(self, d: dict[str, Any]) -> None:
        raise NotImplementedError

    # ------------------------------------------------------------------ Trainer protocol
    @property
    def total(self) -> int:
        return self.units

    @property
    def done(self) -> int:
        return int(self.state["unit"])

    @property
    def global_step(self) -> int:
        return int(self.state["env_slots"])

    def state_dict(self) -> dict[str, Any]:
        return {"state": dict(self.state), "parts": self.parts_state()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.state = dict(d["state"])
        self.load_parts(d["parts"])

    def checkpoint_due(self) -> bool:
        every = self.c["train"]["checkpoint_every"]
        return bool(every) and _crossed(self.state["episode"], self.k, every)

    def policy(self, sim: Any) -> tuple[HeadsPolicy, dict[str, np.random.Generator]]:
        return HeadsPolicy(sim, self.nets(), self.device, self.cfg.order), {}

    def start(self, ctx: Any, resumed: bool) -> None:
        self.esim = ctx.eval_sim
        if self.state["greedy"] is None and self.c["eval"]["episodes"] > 0:
            rng = self.streams.rules_rng(self.seed)
            res = ctx.evaluate(greedy_policy(self.esim, rng), {"rules": rng})
            self.state["greedy"] = [r["ee_mean"] for r in res]
            self.state["greedy_record"] = _record_means(res)
            ctx.log(0, {T_GREEDY: float(np.mean(self.state["greedy"]))})
            self._evaluate(ctx)  # the untrained policy: the curve's start

    def step(self, ctx: Any) -> dict[str, float]:
        import torch

        u, st = self.done, self.state
        self.env.set_seed(self.streams.train_seed(self.seed, u * self.k))
        torch.manual_seed(unit_seed(self.seed, u))
        t0 = time.perf_counter()
        batch = self.collector.rollout().clone()
        t1 = time.perf_counter()
        scalars = self.update(batch, u)
        t2 = time.perf_counter()
        st["walls"]["collect"] += t1 - t0
        st["walls"]["update"] += t2 - t1
        st["unit"], st["episode"] = u + 1, (u + 1) * self.k
        st["env_slots"] += self.frames
        s = self.env.steps_per_slot  # the slots' E^effi: the steps that played a slot
        ee = float(batch["next", "ee"][..., s - 1 :: s, :].mean())
        scalars.update({EE_EPISODE: ee, SPS: self.frames / (t2 - t0), T_COLLECT: t1 - t0,
                        T_UPDATE: t2 - t1})  # fmt: skip
        ctx.log(self.global_step, scalars)
        shown = {"ee": ee}
        ev = self.c["eval"]
        if ev["episodes"] > 0 and (_crossed(st["episode"], self.k, ev["every"])
                                   or self.done == self.total):  # fmt: skip
            shown["eval"] = self._evaluate(ctx)
        return shown

    def _evaluate(self, ctx: Any) -> float:
        pol, rngs = self.policy(self.esim)
        res = ctx.evaluate(pol, rngs)
        values = [r["ee_mean"] for r in res]
        v, g = np.asarray(values), np.asarray(self.state["greedy"])
        mean = float(v.mean())
        record = _record_means(res)
        ctx.log(self.global_step, {EVAL_EE: mean, T_RATIO: float((v / g).mean()),
                                   **{EVAL + k: x for k, x in record.items()}})  # fmt: skip
        self.state["last_eval"] = values
        self.state["last_record"] = record
        self.state["eval_history"].append([self.state["episode"], mean, self.global_step])
        self.state["eval_wall_s"].append(ctx.wall())
        return mean

    def summary(self, ctx: Any) -> dict[str, Any]:
        st = self.state
        v, g = np.asarray(st["last_eval"]), np.asarray(st["greedy"] or [])
        out: dict[str, Any] = {
            "eval_ee": [float(x) for x in st["last_eval"]],
            "eval_history": st["eval_history"],  # [episode, eval E^effi, env-slots]
            "eval_wall_s": st["eval_wall_s"],
            "train_episodes": st["episode"],
            "train_slots": st["env_slots"],
            "rollouts": st["unit"],
            "wall_by_phase_s": st["walls"],
            # what the policies do per slot on the evaluation episodes (record/... means)
            "eval_record": st.get("last_record", {}),
            "greedy_record": st.get("greedy_record", {}),
        }
        if v.size and g.size == v.size:
            out["greedy_ee"] = [float(x) for x in g]
            out["greedy_ee_mean"] = float(g.mean())
            out["greedy_ee_ci95"] = ctx.ci95(g.tolist())
            out["ratio_greedy"] = float((v / g).mean())  # mean of per-episode ratios
            out["ratio_greedy_ci95"] = ctx.ci95((v / g).tolist())
        return out


def _record_means(results: list[dict[str, Any]]) -> dict[str, float]:
    """Means over evaluation episodes of each episode's ``record/...`` per-slot means."""
    keys = results[0]["record"] if results else {}
    return {k: float(np.mean([r["record"][k] for r in results])) for k in keys}


def _crossed(episodes: int, k: int, every: int) -> bool:
    """The last rollout (k episodes, ending at ``episodes``) crossed a multiple of ``every``."""
    return episodes // every > (episodes - k) // every


def td_state(td: Any) -> dict[str, Any]:
    """A TensorDict as plain data a checkpoint keeps: its leaves by nested key and the batch
    size of every nested TensorDict (:func:`td_from_state` rebuilds it)."""
    from tensordict import TensorDictBase

    subs = {k: list(v.batch_size) for k, v in td.items(True) if isinstance(v, TensorDictBase)}
    leaves = {k if isinstance(k, tuple) else (k,): v for k, v in td.items(True, True)}
    return {"batch": list(td.batch_size), "subs": subs, "leaves": leaves}


def td_from_state(d: dict[str, Any]) -> Any:
    from tensordict import TensorDict

    td = TensorDict({}, batch_size=d["batch"])
    for k, b in sorted(d["subs"].items(), key=lambda kv: len(kv[0]) if isinstance(kv[0], tuple)
                       else 1):  # fmt: skip
        td.set(k, TensorDict({}, batch_size=b))
    for k, v in d["leaves"].items():
        td.set(k, v)
    return td


def total_params(modules: list[nn.Module]) -> list[nn.Parameter]:
    """The distinct parameters of ``modules`` (losses share their critics and heads)."""
    seen: dict[int, nn.Parameter] = {}
    for m in modules:
        for p in m.parameters():
            seen.setdefault(id(p), p)
    return list(seen.values())
