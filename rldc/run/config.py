"""Dataclass schemas of the Hydra config groups and range validation (one clear error per key).

Groups: ``env`` (a :class:`rldc.scenario.Scenario`), ``algo`` (which decisions are learned),
``learner`` (``tabular`` or ``dqn``), ``experiment`` (presets with their own sweeps). Hydra refuses
unknown keys and wrong types against these schemas; :func:`validate` checks value ranges.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from rldc.algos.coordinator import DECISIONS
from rldc.algos.rules import RULES
from rldc.model.rewards import GROUPS, MODES
from rldc.model.scenario import Scenario


class ConfigError(ValueError):
    """A config value out of its allowed range."""


@dataclass
class AlgoConfig:
    """Per decision: ``learn`` or a fixed rule of rldc.algos.rules."""

    name: str = "rldc"
    er: str = "learn"
    ap: str = "learn"
    lt: str = "learn"
    dc: str = "learn"
    ft: str = "learn"
    td: str = "learn"
    no_swarm: bool = False  # the no-swarm baseline changes the system, not only the policy


@dataclass
class LearnerConfig:
    """Fields shared by every learner kind."""

    kind: str = MISSING
    sigma: float = 0.9  # discount factor (eq. 23)
    epsilon: float = 0.1  # final / constant exploration rate
    epsilon_start: float = 0.1  # linear decay from epsilon_start to epsilon ...
    epsilon_decay: float = 0.0  # ... over this fraction of the training slots (0: constant)
    guide: float = 0.0  # heuristic-guided exploration: P(greedy rule's action), decaying to 0


@dataclass
class TabularConfig(LearnerConfig):
    kind: str = "tabular"
    beta: float = 0.1  # learning rate (eq. 25)
    q_over: str = "independent"  # or "joint" where the joint action space is <= 1e4
    state: str = "printed"  # the paper's states, or "local" (rldc/algos/states.py)


@dataclass
class DQNLearnerConfig(LearnerConfig):
    kind: str = "dqn"
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    lr: float = 5e-4
    batch_size: int = 256
    buffer_size: int = 100_000
    warmup: int = 1_000
    replay_ratio: float = 4.0  # gradient samples per stored transition, per head
    target_tau: float = 0.01
    target_update_every: int = 1
    grad_clip: float = 10.0
    huber_delta: float = 1.0
    double: bool = True
    dueling: bool = False  # value + advantage streams
    reward_scale: float = 1.0
    storage: str = "memory"
    view: int = 2  # egocentric map radius, in the decision's own cells (features.py)
    reward_norm: str = "rms"  # per-decision running-RMS reward scaling, or "none"
    checkpoint_replay: bool = True  # false: lean checkpoints (a resume restarts the replay empty)


@dataclass
class TrainConfig:
    episodes: int = 300
    slots: int = 100  # T, slots per episode
    batch_envs: int = 1  # B environments stepped together
    checkpoint_every: int = 50  # episodes; 0 = only at the end
    resume: str | None = None  # a run directory to continue
    overwrite: bool = False  # true: a run already in the output directory is removed first
    log_every: int = 1  # episodes between scalar logs


@dataclass
class EvalConfig:
    episodes: int = 5  # greedy episodes per evaluation
    every: int = 50  # training episodes between evaluations (and always at the end)


@dataclass
class RewardsConfig:
    """Reward mode per decision (rldc/model/rewards.py MODES); groups paper, aligned, team."""

    name: str = "paper"
    er: str = GROUPS["paper"]["er"]
    ap: str = GROUPS["paper"]["ap"]  # cumulative (as printed) or since_placement
    lt: str = GROUPS["paper"]["lt"]
    dc: str = GROUPS["paper"]["dc"]
    ft: str = GROUPS["paper"]["ft"]
    td: str = GROUPS["paper"]["td"]  # swarm: aggregated reading of eq. (22); printed


@dataclass
class Config:
    env: Scenario = field(default_factory=Scenario)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    learner: Any = MISSING
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    rewards: RewardsConfig = field(default_factory=RewardsConfig)
    seed: int = 0
    device: str = "auto"  # auto | cpu | cuda
    threads: int = 1  # torch intra-op threads
    name: str = "default"  # run name (used in output paths)
    tensorboard: bool = True
    progress: str = "auto"  # auto | on | off


def register_configs() -> None:
    """Register the schemas with Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(group="env", name="env_schema", node=Scenario)
    cs.store(group="algo", name="algo_schema", node=AlgoConfig)
    cs.store(group="learner", name="tabular_schema", node=TabularConfig)
    cs.store(group="learner", name="dqn_schema", node=DQNLearnerConfig)
    cs.store(group="rewards", name="rewards_schema", node=RewardsConfig)


def _fail(key: str, value: Any, allowed: str) -> None:
    raise ConfigError(f"{key}={value!r}: must be {allowed}")


def scenario_from_cfg(cfg: DictConfig | dict) -> Scenario:
    """The Scenario of a run: env group with T = train.slots and the algorithm's system switch."""
    c = cfg if isinstance(cfg, dict) else OmegaConf.to_container(cfg, resolve=True)
    env = dict(c["env"])
    if env.get("T", c["train"]["slots"]) != c["train"]["slots"]:
        _fail("env.T", env["T"], f"left to train.slots={c['train']['slots']} (set train.slots)")
    if bool(env.get("no_swarm", False)) != bool(c["algo"]["no_swarm"]):
        _fail("env.no_swarm", env["no_swarm"], "left to algo.no_swarm (choose algo=no_swarm)")
    env["T"] = c["train"]["slots"]
    env["no_swarm"] = bool(c["algo"]["no_swarm"])
    try:
        return Scenario.from_dict(env)
    except ValueError as err:
        raise ConfigError(f"env.{err}") from None


def validate(cfg: DictConfig | dict) -> dict[str, Any]:
    """Check every range; return the resolved plain config. Raises ConfigError (one line)."""
    c = cfg if isinstance(cfg, dict) else OmegaConf.to_container(cfg, resolve=True)
    tr, ev, lr, al, rw = c["train"], c["eval"], c["learner"], c["algo"], c["rewards"]
    for key in ("episodes", "slots", "batch_envs", "log_every"):
        if not isinstance(tr[key], int) or tr[key] < 1:
            _fail(f"train.{key}", tr[key], "an integer >= 1")
    if not isinstance(tr["checkpoint_every"], int) or tr["checkpoint_every"] < 0:
        _fail("train.checkpoint_every", tr["checkpoint_every"], "an integer >= 0")
    if not isinstance(ev["episodes"], int) or ev["episodes"] < 0:
        _fail("eval.episodes", ev["episodes"], "an integer >= 0")
    if not isinstance(ev["every"], int) or ev["every"] < 1:
        _fail("eval.every", ev["every"], "an integer >= 1")
    if not isinstance(c["seed"], int) or c["seed"] < 0:
        _fail("seed", c["seed"], "an integer >= 0")
    if not isinstance(c["threads"], int) or c["threads"] < 1:
        _fail("threads", c["threads"], "an integer >= 1")
    if not isinstance(tr.get("overwrite", False), bool):
        _fail("train.overwrite", tr["overwrite"], "true or false")
    if c["device"] not in ("auto", "cpu", "cuda"):
        _fail("device", c["device"], "one of auto, cpu, cuda")
    if c["progress"] not in ("auto", "on", "off"):
        _fail("progress", c["progress"], "one of auto, on, off")
    for d in DECISIONS:
        if al[d] != "learn" and al[d] not in RULES[d]:
            _fail(f"algo.{d}", al[d], f"'learn' or one of {sorted(RULES[d])}")
    for d, allowed in MODES.items():
        if rw[d] not in allowed:
            _fail(f"rewards.{d}", rw[d], f"one of {list(allowed)}")
    kind = lr.get("kind")
    if kind not in ("tabular", "dqn"):
        _fail("learner.kind", kind, "tabular or dqn")
    if not 0.0 <= lr["sigma"] <= 1.0:
        _fail("learner.sigma", lr["sigma"], "in [0, 1]")
    for key in ("epsilon", "epsilon_start"):
        if not 0.0 <= lr[key] <= 1.0:
            _fail(f"learner.{key}", lr[key], "in [0, 1]")
    if not 0.0 <= lr["guide"] <= 1.0:
        _fail("learner.guide", lr["guide"], "a probability in [0, 1]")
    if not 0.0 <= lr["epsilon_decay"] <= 1.0:
        _fail("learner.epsilon_decay", lr["epsilon_decay"], "a fraction of the budget in [0, 1]")
    if kind == "tabular":
        if not 0.0 < lr["beta"] <= 1.0:
            _fail("learner.beta", lr["beta"], "in (0, 1]")
        if lr["q_over"] not in ("independent", "joint"):
            _fail("learner.q_over", lr["q_over"], "independent or joint")
        if lr["state"] not in ("printed", "local"):
            _fail("learner.state", lr["state"], "printed or local")
    else:
        if not lr["hidden"] or any(int(h) < 1 for h in lr["hidden"]):
            _fail("learner.hidden", lr["hidden"], "a non-empty list of integers >= 1")
        if not (lr["lr"] > 0 and math.isfinite(lr["lr"])):
            _fail("learner.lr", lr["lr"], "> 0")
        for key in ("batch_size", "buffer_size", "target_update_every", "view"):
            if lr[key] < 1:
                _fail(f"learner.{key}", lr[key], "an integer >= 1")
        if lr["buffer_size"] < lr["batch_size"]:
            _fail(
                "learner.buffer_size",
                lr["buffer_size"],
                f">= learner.batch_size={lr['batch_size']}",
            )
        if not 0 <= lr["warmup"] <= lr["buffer_size"]:
            _fail(
                "learner.warmup", lr["warmup"], f"in [0, learner.buffer_size={lr['buffer_size']}]"
            )
        if lr["reward_norm"] not in ("rms", "none"):
            _fail("learner.reward_norm", lr["reward_norm"], "rms or none")
        if not (lr["replay_ratio"] > 0 and math.isfinite(lr["replay_ratio"])):
            _fail(
                "learner.replay_ratio",
                lr["replay_ratio"],
                "> 0 (gradient samples per stored transition)",
            )
        if not 0.0 < lr["target_tau"] <= 1.0:
            _fail("learner.target_tau", lr["target_tau"], "in (0, 1]")
        if not lr["grad_clip"] > 0:
            _fail("learner.grad_clip", lr["grad_clip"], "> 0")
        if lr["storage"] not in ("memory", "memmap"):
            _fail("learner.storage", lr["storage"], "memory or memmap")
    scenario_from_cfg(c)
    return c


# --------------------------------------------------------------------------------------------
# partial configs (the Python API) and unknown-key suggestions

LEARNER_SCHEMAS = {"tabular": TabularConfig, "dqn": DQNLearnerConfig}


def schema_keys(kind: str = "tabular") -> list[str]:
    """Every dotted key of the full config schema (with the ``kind`` learner)."""
    base = OmegaConf.structured(Config)
    base.learner = OmegaConf.structured(LEARNER_SCHEMAS.get(kind, TabularConfig))
    out: list[str] = []

    def walk(node: Any, prefix: str) -> None:
        for k in node:
            key = f"{prefix}{k}"
            child = node._get_node(k)
            if isinstance(child, DictConfig):
                out.append(key)
                walk(child, key + ".")
            else:
                out.append(key)

    walk(base, "")
    return out


def suggest_key(key: str, kind: str = "tabular") -> str | None:
    """The valid dotted key closest to ``key`` (``env.k`` -> ``env.K``), or None."""
    import difflib

    keys = schema_keys(kind) + [k for other in LEARNER_SCHEMAS for k in schema_keys(other)]
    keys = list(dict.fromkeys(keys))
    folded = {k.lower(): k for k in keys}
    if key.lower() in folded:
        return folded[key.lower()]
    head, _, _ = key.rpartition(".")
    same_level = [k for k in keys if k.rpartition(".")[0] == head] or keys
    match = difflib.get_close_matches(key, same_level, n=1, cutoff=0.5)
    return match[0] if match else None


def unknown_key_message(key: str, kind: str = "tabular") -> str:
    """``unknown config key env.k (did you mean env.K?)``."""
    hint = suggest_key(key, kind)
    return f"unknown config key {key}" + (f" (did you mean {hint}?)" if hint else "")


def complete(cfg: Any) -> dict[str, Any]:
    """A full plain config from a partial mapping, an OmegaConf config or a :class:`Config`.

    Missing keys take the schema defaults (the paper scenario, tabular RLDC, the default budget);
    ``env.T`` follows ``train.slots`` and ``env.no_swarm`` follows ``algo.no_swarm`` unless given.
    Unknown keys raise ConfigError naming the closest valid key.
    """
    if isinstance(cfg, Config):
        user = OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True)
    elif isinstance(cfg, DictConfig):
        user = OmegaConf.to_container(cfg, resolve=True)
    elif isinstance(cfg, dict) or hasattr(cfg, "items"):
        user = OmegaConf.to_container(OmegaConf.create(dict(cfg)), resolve=True)
    else:
        raise ConfigError(
            f"config must be a mapping or rldc.config.Config, got {type(cfg).__name__}"
        )
    user = {k: v for k, v in user.items() if k != "hydra"}
    learner = user.get("learner")
    if learner is None or learner == MISSING or learner == "???":
        learner = {}
    if not isinstance(learner, dict):
        raise ConfigError(f"learner={learner!r}: must be a mapping with a kind (tabular or dqn)")
    kind = learner.get("kind", "tabular")
    if kind not in LEARNER_SCHEMAS:
        _fail("learner.kind", kind, "tabular or dqn")
    base = OmegaConf.structured(Config)
    base.learner = OmegaConf.structured(LEARNER_SCHEMAS[kind])
    env = dict(user.get("env") or {})
    explicit_T, explicit_ns = "T" in env, "no_swarm" in env
    try:
        merged = OmegaConf.merge(base, {**user, "learner": learner})
    except Exception as err:  # noqa: BLE001 - OmegaConf raises several kinds; one line for each
        key = getattr(err, "full_key", None)
        msg = str(err).splitlines()[0]
        if key and type(err).__name__ in ("ConfigKeyError", "ConfigAttributeError"):
            raise ConfigError(unknown_key_message(str(key), kind)) from None
        raise ConfigError(f"{key}: {msg}" if key else msg) from None
    c = OmegaConf.to_container(merged, resolve=True)
    if not explicit_T:
        c["env"]["T"] = c["train"]["slots"]
    if not explicit_ns:
        c["env"]["no_swarm"] = c["algo"]["no_swarm"]
    return c


_UNSAFE = re.compile(r"[^A-Za-z0-9._+@-]")


def safe_name(text: str) -> str:
    """A file/directory name that pastes unquoted into a shell and into a Hydra override: no
    ``=`` or ``,`` (``env.K=1000,seed=1`` -> ``env.K-1000+seed-1`` with Hydra's separators set to
    ``-`` and ``+``; ``[64,64]`` -> ``64-64``)."""
    text = text.replace("=", "-").replace(",", "-").replace("/", "_").replace(":", "-")
    text = re.sub(r"[\[\](){}'\" ]", "", text)
    return _UNSAFE.sub("_", text) or "default"
