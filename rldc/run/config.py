"""Dataclass schemas of the Hydra config groups and range validation (one clear error per key).

Groups: ``env`` (a :class:`rldc.model.scenario.Scenario`), ``algo`` (which decisions are learned),
``learner`` (a kind of the registry :mod:`rldc.learners.config`: the settings dataclass in the
learner's own file), ``experiment`` (presets with their own sweeps). Hydra refuses unknown keys
and wrong types against these schemas; :func:`validate` checks value ranges, through the
dataclasses' own checks for ``env`` and ``learner``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from rldc.learners.base import LearnerConfig
from rldc.learners.config import LEARNERS, learner_config
from rldc.model.decisions import (
    DECISIONS,
    ROLLOUT_DECISIONS,
    ROLLOUT_POPULARITY,
    ROLLOUT_POSITIONS,
    check_source,
)
from rldc.model.rewards import GROUPS, check_modes
from rldc.model.scenario import Scenario


class ConfigError(ValueError):
    """A config value out of its allowed range."""


@dataclass
class PlanConfig:
    """Decision-time rollout planning over a fixed-rule policy (``algo=rollout``,
    :class:`rldc.algos.rollout.RolloutPlanner`): every slot, the one-agent changes of the rules'
    joint action in ``decisions`` are scored by ``mc`` Monte-Carlo futures of ``horizon`` slots
    on copies of the simulator, and each agent's best change whose paired gain exceeds twice its
    standard error is applied. A model-based reference, not a learner: it plans with the
    simulator. Empty ``decisions``: no planning (every other algo)."""

    decisions: list[str] = field(default_factory=list)  # among lt, dc, ft, td
    horizon: int = 8  # slots per rollout (cut at slot T)
    mc: int = 8  # futures per candidate (>= 2: a paired standard error needs two)
    popularity: str = "known"  # the futures' type ranking: known | estimated | unknown
    positions: str = "exact"  # the copies' devices: exact | cell (drawn inside their cells)
    seed: int = 7  # the futures' generator (default_rng([seed, t, j]): the same for every run)


@dataclass
class AlgoConfig:
    """Per decision: ``learn`` or a fixed rule of rldc.algos.rules; ``plan``: rollout planning
    over the rules (:class:`PlanConfig`)."""

    name: str = "rldc"
    er: str = "learn"
    ap: str = "learn"
    lt: str = "learn"
    dc: str = "learn"
    ft: str = "learn"
    td: str = "learn"
    no_swarm: bool = False  # the no-swarm baseline changes the system, not only the policy
    plan: PlanConfig = field(default_factory=PlanConfig)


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
    for kind, schema in LEARNERS.items():  # the learners' own settings dataclasses
        cs.store(group="learner", name=f"{kind}_schema", node=schema)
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
    try:
        for d in DECISIONS:
            check_source(d, al[d])
        check_modes(rw)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    try:
        lc = learner_config(lr)
    except ValueError as err:
        raise ConfigError(f"learner.{err}") from None
    check_plan(c)
    sc = scenario_from_cfg(c)
    try:
        lc.check_run(c)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if sc.K < 1:  # a Scenario may hold no devices (the simulator's edge case), a run may not
        _fail("env.K", sc.K, "an integer >= 1 in a run (without devices no task is ever served)")
    try:
        factory = lc.heads_factory()
    except ValueError as err:
        raise ConfigError(f"learner.{err}") from None
    if factory is not None:
        check_heads(lc, factory, al, sc)
    elif al.get("name") == "distilled":
        _fail("learner", lr.get("kind", "tabular"), "distilled or dqfd with algo=distilled (it "
              "starts from fitted heads: learner=distilled learner.heads=<heads.pt>)")  # fmt: skip
    c["learner"] = {**lr, **lc.resolved()}  # the run reads these files from anywhere
    return c


def check_heads(lc: LearnerConfig, factory: Any, al: dict[str, Any], sc: Scenario) -> None:
    """A learner starting from fitted heads (``learner=distilled``, ``dqfd``): every learned
    decision has a head in its file that fits this scenario (its inputs and actions)."""
    from rldc.model.decisions import decisions_of
    from rldc.sim.simulator import Simulator

    key = f"learner.{next(iter(lc.resolved()))}"
    held = sorted(factory.heads)
    learned = [d for d in DECISIONS if al[d] == "learn"]
    missing = [d for d in learned if d not in held]
    if missing:
        _fail(f"algo.{missing[0]}", "learn",
              f"a rule: {key} holds heads of {held} only")  # fmt: skip
    if not learned:
        _fail(f"algo.{held[0]}", al[held[0]], f"learn: learner={lc.kind} needs a learned "
              f"decision among the heads' {held}")  # fmt: skip
    sim, dec = Simulator(sc, batch_size=1, seed=0), decisions_of(sc)
    for d in learned:
        try:
            factory(dec[d], sim)
        except ValueError as err:
            raise ConfigError(str(err)) from None


def check_plan(c: dict[str, Any]) -> None:
    """``algo.plan``'s ranges, and what planning needs: fixed rules for every decision (the
    rollouts follow them) and one environment (``train.batch_envs=1``)."""
    pl = c["algo"].get("plan") or {}
    decisions = list(pl.get("decisions") or [])
    bad = [d for d in decisions if d not in ROLLOUT_DECISIONS]
    if bad or len(set(decisions)) != len(decisions):
        allowed = f"distinct decisions among {list(ROLLOUT_DECISIONS)}"
        _fail("algo.plan.decisions", decisions, allowed)
    for key, low in (("horizon", 1), ("mc", 2), ("seed", 0)):
        v = pl.get(key, low)
        if isinstance(v, bool) or not isinstance(v, int) or v < low:
            _fail(f"algo.plan.{key}", v, f"an integer >= {low}")
    if pl.get("popularity", "known") not in ROLLOUT_POPULARITY:
        _fail("algo.plan.popularity", pl["popularity"], f"one of {', '.join(ROLLOUT_POPULARITY)}")
    if pl.get("positions", "exact") not in ROLLOUT_POSITIONS:
        _fail("algo.plan.positions", pl["positions"], f"one of {', '.join(ROLLOUT_POSITIONS)}")
    if not decisions:
        return
    learned = [d for d in DECISIONS if c["algo"][d] == "learn"]
    if learned:
        _fail("algo.plan.decisions", decisions,
              f"empty while decisions are learned ({', '.join(learned)}): planning needs "
              "fixed rules for every decision")  # fmt: skip
    if c["train"]["batch_envs"] != 1:
        _fail("train.batch_envs", c["train"]["batch_envs"], "1 with algo.plan (one environment)")


# --------------------------------------------------------------------------------------------
# partial configs (the Python API) and unknown-key suggestions


def schema_keys(kind: str = "tabular") -> list[str]:
    """Every dotted key of the full config schema (with the ``kind`` learner)."""
    base = OmegaConf.structured(Config)
    base.learner = OmegaConf.structured(LEARNERS.get(kind, LEARNERS["tabular"]))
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

    keys = schema_keys(kind) + [k for other in LEARNERS for k in schema_keys(other)]
    keys = list(dict.fromkeys(keys))
    folded = {k.lower(): k for k in keys}
    if key.lower() in folded:
        return folded[key.lower()]
    head, _, _ = key.rpartition(".")
    same_level = [k for k in keys if k.rpartition(".")[0] == head] or keys
    match = difflib.get_close_matches(key, same_level, n=1, cutoff=0.5)
    return match[0] if match else None


#: Settings that moved into a group: the flat key -> its key now. Given as a setting the flat
#: key is refused naming the new one; a saved run that holds it is read by :func:`upgrade`.
MOVED = {
    "learner.epsilon": "learner.explore.epsilon",
    "learner.epsilon_start": "learner.explore.epsilon_start",
    "learner.epsilon_decay": "learner.explore.decay",
    "learner.guide": "learner.explore.guide",
    "learner.anchor": "learner.explore.anchor",
}


def unknown_key_message(key: str, kind: str = "tabular") -> str:
    """``unknown config key env.k (did you mean env.K?)``; a moved key: ``learner.epsilon is now
    learner.explore.epsilon``."""
    if key in MOVED:
        return f"{key} is now {MOVED[key]}"
    hint = suggest_key(key, kind)
    return f"unknown config key {key}" + (f" (did you mean {hint}?)" if hint else "")


def upgrade(c: dict[str, Any]) -> dict[str, Any]:
    """A saved run's plain config with the settings of :data:`MOVED` in their groups (a copy; a
    config without them is returned as it is)."""
    lr = c.get("learner")
    old = [k for k in MOVED if isinstance(lr, dict) and k.split(".", 1)[1] in lr]
    if not old:
        return c
    lr = dict(lr)
    for key in old:
        group, leaf = MOVED[key].split(".")[1:]
        lr[group] = {**lr.get(group, {}), leaf: lr.pop(key.split(".", 1)[1])}
    return {**c, "learner": lr}


#: Settings added to a learner kind after runs of it were saved, with the value those runs
#: behaved with: left out of fingerprints at that value, so that the saved runs still resume.
ADDED: dict[tuple[str, str], Any] = {
    ("qmix", "checkpoint_replay"): True,
    ("qmix", "order"): "simultaneous",
    ("mappo", "order"): "simultaneous",
    ("expert", "prune"): False,
    ("expert", "decision_margins"): [],
}


def flat_layout(c: dict[str, Any]) -> dict[str, Any]:
    """:func:`upgrade` undone: the settings of :data:`MOVED` under their flat keys, and those of
    :data:`ADDED` left out at their old behaviour (the layout run fingerprints are taken in, so
    that runs saved with the flat keys, or before a setting was added, still resume)."""
    lr = c.get("learner")
    if isinstance(lr, dict):
        kind = lr.get("kind")
        drop = [k for k in lr if (kind, k) in ADDED and lr[k] == ADDED[(kind, k)]]
        if drop:
            c = {**c, "learner": {k: v for k, v in lr.items() if k not in drop}}
            lr = c["learner"]
    if not isinstance(lr, dict) or not isinstance(lr.get("explore"), dict):
        return c
    lr, ex = dict(lr), dict(lr["explore"])
    for key, now in MOVED.items():
        if now.rsplit(".", 1)[1] in ex:
            lr[key.split(".", 1)[1]] = ex.pop(now.rsplit(".", 1)[1])
    if ex:  # settings of the group that never were flat stay in it
        lr["explore"] = ex
    else:
        del lr["explore"]
    return {**c, "learner": lr}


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
            f"config must be a mapping or rldc.run.config.Config, got {type(cfg).__name__}"
        )
    user = {k: v for k, v in user.items() if k != "hydra"}
    learner = user.get("learner")
    if learner is None or learner == MISSING or learner == "???":
        learner = {}
    if not isinstance(learner, dict):
        raise ConfigError(
            f"learner={learner!r}: must be a mapping with a kind ({' or '.join(LEARNERS)})"
        )
    kind = learner.get("kind", "tabular")
    if kind not in LEARNERS:
        _fail("learner.kind", kind, " or ".join(LEARNERS))
    base = OmegaConf.structured(Config)
    base.learner = OmegaConf.structured(LEARNERS[kind])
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


# Longest directory name made from overrides (chars; names are ASCII): the file system's 255
# bytes less a sweep job's "<num>_" prefix; names that fitted before are kept as they were.
NAME_MAX = 250


def safe_name(text: str) -> str:
    """A file/directory name that pastes unquoted into a shell and into a Hydra override: no
    ``=`` or ``,`` (``env.K=1000,seed=1`` -> ``env.K-1000+seed-1`` with Hydra's separators set to
    ``-`` and ``+``; ``[64,64]`` -> ``64-64``). A name over :data:`NAME_MAX` characters (a
    long path among the overrides) is cut and ends with a digest of the whole (the same overrides
    always give the same name)."""
    text = text.replace("=", "-").replace(",", "-").replace("/", "_").replace(":", "-")
    text = re.sub(r"[\[\](){}'\" ]", "", text)
    text = _UNSAFE.sub("_", text) or "default"
    if len(text) > NAME_MAX:  # a file system's name limit (255 bytes): cut, then a digest
        import hashlib

        digest = hashlib.sha1(text.encode()).hexdigest()[:12]
        text = f"{text[: NAME_MAX - 13]}-{digest}"
    return text
