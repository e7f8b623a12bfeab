"""TorchRL's multi-agent IQL recipe on ``RLDCTorchEnv`` (an external baseline for rldc).

The recipe of TorchRL's ``examples/multiagent/iql.py``, applied per group and, with the factored
action layout, per decision: a parameter-shared ``MultiAgentMLP`` Q-network per (group, decision)
reading the group's observation, ``QValueModule`` + ``EGreedyModule`` with the decision's action
mask, one ``Collector``, one ``TensorDictReplayBuffer``, one ``DQNLoss`` per head and
``SoftUpdate``. The only env-specific line is ``loss.set_keys(...)`` per head, which any
multi-group env needs (TorchRL's own multi-agent examples have it too).

Config (Hydra-style ``key=value`` overrides, e.g. ``python examples/torchrl_iql.py
env.obs=features train.env_slots=30400 seed=1``): see ``Config`` below. ``env.*`` beyond the face
options are ``Scenario`` keys. Logs TensorBoard events and ``metrics.csv`` under ``out`` with the
project's tags (``charts/ee_episode``, ``eval/ee``, ``losses/<group>``; step = env-slots) and
writes ``summary.json`` with the final evaluation (mean E^effi per evaluation episode, bit/J, on
``rldc.run.seeds.eval_seed(i)``, the seeds ``rldc-train`` evaluates on).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule, MultiAgentMLP, QValueModule
from torchrl.objectives import DQNLoss, SoftUpdate, ValueEstimators

from rldc.envs.torchrl import DECISIONS, GROUPS, RLDCTorchEnv
from rldc.model.scenario import Scenario
from rldc.run import metrics as M
from rldc.run.seeds import eval_seed
from rldc.run.writers import RunLogger


@dataclass
class Config:
    seed: int = 0
    threads: int = 1  # torch intra-op threads
    out: str = "runs/torchrl_iql"
    tensorboard: bool = True
    # Face options (rldc.envs.modes) and Scenario keys (rldc.model.scenario), e.g. env.K=1000.
    env: dict[str, Any] = field(
        default_factory=lambda: {"obs": "features", "reward": "team", "actions": "factored"}
    )
    train: dict[str, Any] = field(
        default_factory=lambda: {
            "env_slots": 30_400,  # total env-slots (frames) collected
            "batch_envs": 4,  # B lockstepped envs; one collector batch is B x T env-slots
            "slots": 100,  # T
            "buffer_size": 100_000,
            "minibatch": 256,
            "updates_per_batch": 50,
            "lr": 5e-4,
            "gamma": 0.9,
            "tau": 0.005,
            "eps_start": 1.0,
            "eps_end": 0.05,
            "eps_fraction": 0.5,  # anneal over this fraction of the budget
            "hidden": 256,
            "depth": 2,
            "reward_scale": 0.01,  # E^effi is a few hundred bit/J
            "max_grad_norm": 10.0,
        }
    )
    eval: dict[str, Any] = field(default_factory=lambda: {"episodes": 10, "every_batches": 0})


FACE_KEYS = ("obs", "reward", "actions", "invalid", "rewards")


def make_env(c: dict[str, Any], batch: int | None, seed: int | None) -> RLDCTorchEnv:
    """The face with the config's options on its scenario (T = train.slots)."""
    params = {k: v for k, v in c["env"].items() if k not in FACE_KEYS}
    params["T"] = int(c["train"]["slots"])
    face = {k: v for k, v in c["env"].items() if k in FACE_KEYS}
    return RLDCTorchEnv(Scenario.from_dict(params), batch_size=batch, seed=seed, **face)


def heads(env: RLDCTorchEnv) -> list[tuple[str, tuple[str, ...]]]:
    """(group, key prefix) of every Q-head: one per group (flat) or per decision (factored)."""
    if env.action_layout == "flat":
        return [(g, (g,)) for g in GROUPS]
    return [(g, (g, d)) for g in GROUPS for d in DECISIONS[g]]


def build(env: RLDCTorchEnv, c: dict[str, Any]):
    """Q-networks, exploration policy, greedy policy and one DQNLoss per head."""
    tr = c["train"]
    if env.reward_mode == "decisions" and env.action_layout == "flat":
        raise ValueError("env.reward=decisions needs env.actions=factored (one reward per head)")
    nets, explore, losses = [], [], {}
    for g, p in heads(env):
        spec = env.full_action_spec_unbatched[(*p, "action")]
        mlp = MultiAgentMLP(
            n_agent_inputs=env.observation_spec[g, "observation"].shape[-1],
            n_agent_outputs=spec.space.n,
            n_agents=env.n_agents[g],
            centralized=False,
            share_params=True,
            depth=int(tr["depth"]),
            num_cells=int(tr["hidden"]),
            activation_class=nn.Tanh,
        )
        qnet = TensorDictSequential(
            TensorDictModule(mlp, in_keys=[(g, "observation")], out_keys=[(*p, "action_value")]),
            QValueModule(
                action_value_key=(*p, "action_value"),
                out_keys=[(*p, "action"), (*p, "action_value"), (*p, "chosen_action_value")],
                action_mask_key=(*p, "action_mask"),
                spec=spec[0],  # one agent's action (the agent axis is a batch axis here)
                action_space=None,
            ),
        )
        nets.append(qnet)
        explore.append(
            EGreedyModule(
                spec=spec,
                eps_init=float(tr["eps_start"]),
                eps_end=float(tr["eps_end"]),
                annealing_num_steps=max(
                    1, int(tr["eps_fraction"] * tr["env_slots"] / (env.batch_size.numel() or 1))
                ),
                action_key=(*p, "action"),
                action_mask_key=(*p, "action_mask"),
            )
        )
        loss = DQNLoss(qnet, delay_value=True, loss_function="l2", action_space=spec)
        # The one line a multi-group env needs: where this head's entries live.
        loss.set_keys(
            action_value=(*p, "action_value"),
            action=(*p, "action"),
            value=(*p, "chosen_action_value"),
            reward=(*p, "reward") if env.reward_mode == "decisions" else (g, "reward"),
            done=(g, "done"),
            terminated=(g, "terminated"),
            priority=(*p, "td_error"),
        )
        loss.make_value_estimator(ValueEstimators.TD0, gamma=float(tr["gamma"]))
        losses[p] = (g, loss, SoftUpdate(loss, tau=float(tr["tau"])))
    greedy = TensorDictSequential(*nets)
    policy = TensorDictSequential(greedy, *explore)
    return greedy, policy, explore, losses


def evaluate(
    c: dict[str, Any], greedy: TensorDictSequential | None, episodes: int, **face: str
) -> list[float]:
    """Greedy episodes on rldc's evaluation seeds; time-averaged E^effi of each (bit/J).

    ``greedy=None``: uniform random valid actions of the face (``face`` overrides its options).
    """
    env = make_env({**c, "env": {**c["env"], **face}}, batch=None, seed=None)
    out = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for i in range(episodes):
            env.set_seed(eval_seed(i))
            torch.manual_seed(eval_seed(i))  # the random policy's draws, reproducible
            r = env.rollout(env.scenario.T, greedy, break_when_any_done=False)
            out.append(float(r["next", "ee"].mean()))
    return out


def train(c: dict[str, Any]) -> dict[str, Any]:
    """Train IQL for ``train.env_slots`` env-slots, evaluate, write ``summary.json``."""
    tr = c["train"]
    torch.manual_seed(int(c["seed"]))
    torch.set_num_threads(int(c["threads"]))
    env = make_env(c, batch=int(tr["batch_envs"]), seed=int(c["seed"]))
    greedy, policy, explore, losses = build(env, c)
    params = [
        q for _, loss, _ in losses.values() for q in loss.value_network_params.values(True, True)
    ]
    opt = torch.optim.Adam(params, lr=float(tr["lr"]))
    per_batch = env.batch_size.numel() * env.scenario.T
    n_batches = max(1, int(tr["env_slots"]) // per_batch)
    collector = Collector(
        env,
        policy,
        frames_per_batch=per_batch,
        total_frames=n_batches * per_batch,
        auto_register_policy_transforms=False,
    )
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(int(tr["buffer_size"])),
        sampler=RandomSampler(),
        batch_size=int(tr["minibatch"]),
    )
    out = Path(c["out"])
    logger = RunLogger(out, tensorboard=bool(c["tensorboard"]))
    scale = float(tr["reward_scale"])
    step, t0 = 0, time.time()
    for i, batch in enumerate(collector):
        step += batch.numel()
        flat = batch.reshape(-1)
        for key in flat["next"].keys(True, True):
            if key[-1] == "reward":
                flat["next", *key] = flat["next", *key] * scale
        rb.extend(flat)
        sums = {g: 0.0 for g in GROUPS}
        for _ in range(int(tr["updates_per_batch"])):
            sample = rb.sample()
            total = 0.0
            for _p, (g, loss, _) in losses.items():
                v = loss(sample)["loss"]
                sums[g] += float(v.detach()) / int(tr["updates_per_batch"])
                total = total + v
            opt.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, float(tr["max_grad_norm"]))
            opt.step()
            for _, _, upd in losses.values():
                upd.step()
        for e in explore:
            e.step(batch.numel() // (env.batch_size.numel() or 1))
        collector.update_policy_weights_()
        scalars = {M.EE_EPISODE: float(batch["next", "ee"].mean())}
        scalars.update({M.decision_tag("loss", g): v for g, v in sums.items()})  # g: a group
        every = int(c["eval"]["every_batches"])
        if every and (i + 1) % every == 0:
            scalars[M.EVAL_EE] = float(np.mean(evaluate(c, greedy, int(c["eval"]["episodes"]))))
        logger.scalars(step, scalars)
    collector.shutdown()
    values = evaluate(c, greedy, int(c["eval"]["episodes"]))
    logger.scalars(step, {M.EVAL_EE: float(np.mean(values))})
    logger.close()
    summary = {
        "eval_ee": values,
        "eval_ee_mean": float(np.mean(values)),
        "env_slots": step,
        "wall_s": time.time() - t0,
        "config": c,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def config(overrides: list[str] | None = None) -> dict[str, Any]:
    """Defaults merged with ``key=value`` overrides (``None``: the command line)."""
    base = OmegaConf.create(asdict(Config()))
    extra = OmegaConf.from_cli() if overrides is None else OmegaConf.from_dotlist(overrides)
    unknown = [k for k in extra if k not in base]
    if unknown:
        raise ValueError(f"unknown config key(s) {unknown}; keys are {list(base)}")
    for group in ("train", "eval"):
        bad = [k for k in extra.get(group, {}) if k not in base[group]]
        if bad:
            raise ValueError(f"unknown {group} key(s) {bad}; keys are {list(base[group])}")
    return OmegaConf.to_container(OmegaConf.merge(base, extra), resolve=True)


if __name__ == "__main__":
    res = train(config())
    print(f"eval E^effi {res['eval_ee_mean']:.1f} bit/J over {len(res['eval_ee'])} episodes, "
          f"{res['env_slots']} env-slots, {res['wall_s']:.0f} s")  # fmt: skip
