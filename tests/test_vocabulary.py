"""One decision vocabulary (rldc.model.decisions), one config path (rldc.learners.config), the
seed streams (rldc.run.seeds), the arrows between the layers they sit in and no import circle."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rldc.envs import spaces
from rldc.learners.config import LEARNERS, OWN_FILE, learner_config
from rldc.learners.deep import DQNConfig
from rldc.learners.tabular import TabularConfig
from rldc.model import decisions as D
from rldc.model import rewards as R
from rldc.model.scenario import Scenario
from rldc.run import seeds
from rldc.run.config import AlgoConfig, ConfigError, RewardsConfig, validate
from rldc.sim.simulator import Simulator

ROOT = Path(__file__).resolve().parent.parent

SCENARIOS = {
    "paper": {},
    "small": dict(M=2, N=4, K=60, W=900.0, C=5, S_L=2, S_F=1),
    "stay": dict(M=2, N=5, K=40, W=900.0, leader_stay=True, follower_stay=True),
    "flat": dict(M=2, N=6, K=40, W=900.0, no_swarm=True, no_swarm_mode="every_uav"),
    "C8": dict(M=4, N=8, K=100, C=8, S_L=3, S_F=2),
}


# ------------------------------------------------------------------------------ decisions
@pytest.mark.parametrize("name", SCENARIOS)
def test_decision_counts_are_the_simulators_mask_widths(name: str) -> None:
    sc = Scenario(**SCENARIOS[name])
    obs = Simulator(sc, batch_size=2, seed=0).reset(seed=1)
    decs = D.decisions_of(sc)
    assert tuple(decs) == D.DECISIONS == ("er", "ap", "lt", "dc", "ft", "td")
    for d, dec in decs.items():
        spec = D.SPECS[d]
        assert obs[spec.mask_key].shape == (2, dec.n_agents, dec.n_actions), d
        assert dec.role == spec.role and dec.n_actions == sc.action_counts[d]
    assert decs["ap"].n_actions == sc.n_placements and decs["dc"].n_actions == sc.M


def test_roles_partition_the_decisions_in_order() -> None:
    assert D.LEADER_DECISIONS + D.FOLLOWER_DECISIONS == D.DECISIONS
    assert D.BY_ROLE == {"leader": D.LEADER_DECISIONS, "follower": D.FOLLOWER_DECISIONS}
    assert all(D.SPECS[d].role == r for r in D.ROLES for d in D.BY_ROLE[r])


def test_table_agrees_with_rules_rewards_and_config_schemas() -> None:
    from rldc.algos.rules import RULES

    assert {d: sorted(RULES[d]) for d in D.DECISIONS} == {
        d: sorted(D.SPECS[d].rules) for d in D.DECISIONS
    }
    from rldc.algos import rules

    defined = {n for n in vars(rules) if n.split("_")[0] in D.DECISIONS and n.count("_") == 1}
    assert defined == {f"{d}_{r}" for d in D.DECISIONS for r in D.SPECS[d].rules}  # no orphans
    assert all(hasattr(R, D.SPECS[d].reward) for d in D.DECISIONS)
    assert tuple(R.MODES) == D.DECISIONS
    for schema in (AlgoConfig, RewardsConfig):
        names = [f.name for f in dataclasses.fields(schema) if f.name in D.SPECS]
        assert tuple(names) == D.DECISIONS, schema.__name__


def test_check_source_names_the_key_and_the_rules() -> None:
    assert D.check_source("dc", "stay") == "stay" and D.check_source("er", "learn") == "learn"
    with pytest.raises(ValueError, match=r"^algo\.dc='teleport': must be 'learn' or one of "):
        D.check_source("dc", "teleport")


# ------------------------------------------------------------------- energy levels, bounds
@pytest.mark.parametrize(
    ("E_max", "E_unit", "levels"), [(300e3, 30e3, 10), (300e3, 300e3, 1), (100e3, 30e3, 4)]
)
def test_energy_levels(E_max: float, E_unit: float, levels: int) -> None:
    sc = Scenario(E_max=E_max, E_unit=E_unit)
    assert sc.energy_levels == levels
    sim = Simulator(sc, seed=0)
    assert (sim.reset(seed=0)["energy_level"] == levels).all()  # a full battery's level


@pytest.mark.parametrize("name", SCENARIOS)
def test_observation_highs_bound_a_rollout_and_match_its_shapes(name: str) -> None:
    from rldc.algos.rules import random_actions

    sc = Scenario(T=6, **SCENARIOS[name])
    sim = Simulator(sc, batch_size=2, seed=3)
    lead_hi, fol_hi = spaces.observation_highs(sc)
    obs = sim.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(sc.T):
        got = {**spaces.leader_observations(obs), **spaces.follower_observations(obs)}
        for d, hi in {**lead_hi, **fol_hi}.items():
            assert got[d].shape[-1] == hi.shape[0], d
            assert (got[d] >= 0).all() and (got[d] <= hi).all(), d
        sim.step(random_actions(sim, rng, p_return=0.3))
        obs = sim.observe()


def test_both_faces_use_the_one_bounds_function() -> None:
    from rldc.envs.pettingzoo import RLDCParallelEnv
    from rldc.envs.torchrl import RLDCTorchEnv

    sc = Scenario(**SCENARIOS["stay"])
    lead_hi, fol_hi = spaces.observation_highs(sc)
    pz = RLDCParallelEnv(sc, seed=0)
    assert (pz.observation_space("leader_0")["er"].high == lead_hi["er"]).all()
    assert (pz.observation_space("follower_1")["ft"].high == fol_hi["ft"]).all()
    trl = RLDCTorchEnv(sc, seed=0, obs="printed")
    high = trl.observation_spec["follower", "observation"].high.numpy()
    want = np.concatenate(list(fol_hi.values())).astype(np.float32)
    np.testing.assert_array_equal(high.reshape(-1, want.size), np.tile(want, (sc.N, 1)))


# ------------------------------------------------------------------------ one config path
BAD = {  # one out-of-range value per setting of every learner kind (a group's: group.key)
    "sigma": 1.5, "explore.epsilon": -0.1, "explore.epsilon_start": 2.0, "explore.decay": 1.5,
    "explore.guide": -0.1, "explore.anchor": -0.5,
    "beta": 0.0, "q_over": "central", "state": "global",
    "hidden": [0], "lr": 0.0, "batch_size": 0, "buffer_size": 8, "warmup": -1,
    "replay_ratio": 0.0, "target_tau": 0.0, "target_update_every": 0, "grad_clip": -1.0,
    "huber_delta": 0.0, "double": "yes", "dueling": 2, "reward_scale": float("nan"),
    "storage": "disk", "view": -1, "reward_norm": "max", "checkpoint_replay": "no",
    "order": "both", "prune": "yes", "decision_margins": [-1.0],
    "heads": "", "start": "", "demo_weight": -1.0, "demo_margin": 0.0,
    "rounds": 0, "layouts": 0, "label_slots": 0, "decisions": ["er"], "horizon": 0, "mc": 1,
    "teacher": "oracle", "window": -1, "members": 0, "epochs": 0, "margins": [-1.0],
    "validation_episodes": -1, "validation_first": -1, "shard": 0, "workers": 0,
    "engine": "spark",
    "critic": "central", "rollout_episodes": 0, "minibatch": 0, "clip": 1.0, "entropy": -0.1,
    "gae_lambda": 1.5, "critic_coef": 0.0, "mixer": "sum", "mixing_embed": 0,
}  # fmt: skip


def _settings(cls: type) -> list[str]:
    """Every setting of a learner's dataclass; a group's (a nested dataclass) as group.key."""
    out = []
    for f in dataclasses.fields(cls):
        group = f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        if dataclasses.is_dataclass(group):
            out += [f"{f.name}.{g.name}" for g in dataclasses.fields(group)]
        else:
            out.append(f.name)
    return out


def test_every_setting_has_a_bad_value_here() -> None:
    settings = {key for cls in LEARNERS.values() for key in _settings(cls)}
    assert settings - {"kind"} == set(BAD)


@pytest.mark.parametrize(
    ("kind", "key"),
    [(k, key) for k, cls in LEARNERS.items() for key in _settings(cls) if key in BAD],
)
def test_a_bad_setting_fails_once_in_one_line_naming_the_key(kind: str, key: str) -> None:
    """The run config's error is the settings dataclass' own (one check), prefixed learner."""
    settings = {"kind": kind, "batch_size": 16} if kind == "dqn" else {"kind": kind}
    group, _, leaf = key.rpartition(".")
    if group:
        settings[group] = {leaf: BAD[key]}
    else:
        settings[key] = BAD[key]
    with pytest.raises(ValueError) as own:
        learner_config(settings)
    msg = str(own.value)
    assert "\n" not in msg and msg.startswith(f"{key}=") and ": must be " in msg
    c = validate_config(settings)
    with pytest.raises(ConfigError) as run:
        validate(c)
    assert str(run.value) == f"learner.{msg}"


def validate_config(learner: dict) -> dict:
    from rldc.run.config import complete

    c = complete({"env": {"M": 2, "N": 4, "K": 20, "W": 900.0}})
    c["learner"] = learner  # the rest take their defaults
    return c


def test_cli_overrides_reach_the_learner(make_cfg) -> None:
    from rldc.run.experiment import make_learner_factory

    c = validate(make_cfg("learner=dqn", "learner.explore.guide=1.0", "learner.hidden=[16]"))
    assert c["learner"]["explore"]["guide"] == 1.0
    cfg = learner_config(c["learner"])
    assert isinstance(cfg, DQNConfig) and cfg.hidden == [16] and cfg.explore.epsilon_start == 1.0
    sim = Simulator(Scenario(M=2, N=4, K=20, W=900.0), seed=0)
    fac = make_learner_factory(c, np.random.default_rng(0), "cpu")
    lr = fac(D.decisions_of(sim)["ft"], sim)
    assert lr.head.hidden == (16,) and lr.head.cfg.sigma == c["learner"]["sigma"]


@pytest.mark.parametrize("state", ["printed", "local"])
def test_the_tabular_settings_build_their_state_function(make_cfg, state: str) -> None:
    from rldc.algos.states import STATE_FNS
    from rldc.learners.tabular import TabularLearner
    from rldc.run.experiment import build

    c = validate(make_cfg(f"learner.state={state}", "learner.beta=0.3"))
    _, coord, _ = build(c)
    assert coord.state_fn is STATE_FNS[state]
    lr = coord.learners["lt"]
    assert isinstance(lr, TabularLearner) and lr.q.beta == 0.3


def test_unknown_kind_and_key() -> None:
    with pytest.raises(ValueError, match=r"^kind='sarsa': must be tabular or dqn"):
        learner_config({"kind": "sarsa"})
    with pytest.raises(ValueError, match=r"^lr: not a setting of the tabular learner"):
        learner_config({"kind": "tabular", "lr": 0.1})
    with pytest.raises(ValueError, match=r"^kind='dqn': must be 'tabular'"):
        TabularConfig(kind="dqn")


# --------------------------------------------------------------------------------- seeds
def test_seed_streams_are_pinned() -> None:
    """The derived values every recorded run used (changing one changes every result)."""
    assert seeds.train_seed(3, 7) == 2580024465
    assert seeds.eval_seed(5) == 3749579296
    assert seeds.rules_rng(3).integers(0, 2**31, 2).tolist() == [2100730121, 543856843]
    assert seeds.learners_rng(3).integers(0, 2**31, 2).tolist() == [1813248282, 54847055]
    g = np.random.default_rng()
    g.bit_generator.state = seeds.eval_stream_state(5, 1)
    assert g.integers(0, 2**31, 2).tolist() == [888457779, 2015962097]


# -------------------------------------------------------------------------------- arrows
def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


@pytest.mark.parametrize(
    ("files", "forbidden"),
    [("rldc/learners/*.py", "rldc.sim"), ("rldc/run/config.py", "rldc.algos"),
     ("rldc/model/*.py", "rldc.sim"), ("rldc/run/seeds.py", "rldc.learners")],
)  # fmt: skip
def test_arrows_run_down(files: str, forbidden: str) -> None:
    for path in ROOT.glob(files):
        bad = [m for m in _imports(path) if m == forbidden or m.startswith(forbidden + ".")]
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


LAYERS = ("model", "sim", "envs", "algos", "learners", "run", "analysis", "cli")


def test_the_simulators_phases_read_no_private_attribute_of_it() -> None:
    """motion, demand and service get the simulator's public state and a StepState: no
    ``sim._x`` and no runtime import of rldc.sim.simulator (no circle)."""
    for name in ("motion", "demand", "service"):
        path = ROOT / "rldc" / "sim" / f"{name}.py"
        tree = ast.parse(path.read_text())
        private = [
            n.attr for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
            and n.value.id == "sim" and n.attr.startswith("_")
        ]  # fmt: skip
        assert not private, f"{name}.py reads sim.{private[0]}"
        runtime = [n for n in tree.body if isinstance(n, ast.ImportFrom)]
        assert all(n.module != "rldc.sim.simulator" for n in runtime), name  # TYPE_CHECKING only


def test_every_arrow_runs_down_the_layers() -> None:
    """A module of layer i imports (at any depth of its body: lazy imports count) no layer above
    it: model < sim < envs < algos < learners < run < analysis < cli (docs/architecture.md)."""
    bad = []
    for path in sorted((ROOT / "rldc").rglob("*.py")):
        parts = path.relative_to(ROOT / "rldc").parts
        if len(parts) < 2 or parts[0] not in LAYERS:
            continue
        level = LAYERS.index(parts[0])
        for m in _imports(path):
            top = m.split(".")
            if top[0] == "rldc" and len(top) > 1 and top[1] in LAYERS:
                if LAYERS.index(top[1]) > level:
                    bad.append(f"{path.relative_to(ROOT)} -> {m}")
    assert not bad, "arrows running up:\n" + "\n".join(bad)


def _runtime_imports(tree: ast.AST) -> set[str]:
    """Every module an AST imports at run time (lazy imports in functions included; the
    ``if TYPE_CHECKING:`` blocks, never run, left out); ``from a import b`` also as ``a.b``."""
    out: set[str] = set()
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            body = node.orelse
        else:
            body = [node]
        for n in body:
            if isinstance(n, ast.ImportFrom) and n.module:
                out |= {n.module} | {f"{n.module}.{a.name}" for a in n.names}
            elif isinstance(n, ast.Import):
                out |= {a.name for a in n.names}
            if not isinstance(n, ast.Import | ast.ImportFrom):
                out |= _runtime_imports(n)
    return out


def test_no_import_circle() -> None:
    """The graph of rldc's modules, an edge for every run-time import (lazy ones included, and
    the learner files the registry imports by name, :data:`OWN_FILE`), holds no circle: in
    particular the registry (rldc.learners.config) and the learner files are untied."""
    files = {}
    for path in (ROOT / "rldc").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    edges = {
        m: {i for i in _runtime_imports(ast.parse(p.read_text())) if i in files
            and not m.startswith(i + ".") and i != m}  # a package a module sits in: no edge
        for m, p in files.items()
    }  # fmt: skip
    edges["rldc.learners.config"] |= {where.split(":")[0] for where in OWN_FILE.values()}
    assert "rldc.learners.tabular" in edges["rldc.learners.config"]

    def circle_through(start: str) -> list[str] | None:
        """A path start -> ... -> start (depth first), or None."""
        path, todo, seen = [start], [iter(sorted(edges[start]))], {start}
        while todo:
            nxt = next(todo[-1], None)
            if nxt is None:
                todo.pop()
                path.pop()
            elif nxt == start:
                return [*path, start]
            elif nxt not in seen:
                seen.add(nxt)
                path.append(nxt)
                todo.append(iter(sorted(edges[nxt])))
        return None

    for m in sorted(edges):
        circle = circle_through(m)
        assert circle is None, "import circle: " + " -> ".join(circle)
