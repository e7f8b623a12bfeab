"""scripts/rollout_headroom.py: the rollout planner over the heuristic never touches the real
environment, scores with common random numbers and proposes only valid changes."""

from __future__ import annotations

import copy
import importlib.util

import numpy as np

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator

from .conftest import REPO


def _script():
    path = REPO / "scripts" / "rollout_headroom.py"
    spec = importlib.util.spec_from_file_location("rollout_headroom", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _setup():
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=6)
    sim = Simulator(sc, batch_size=1, seed=0)
    obs = sim.reset(seed=3)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(1))
    actions, _ = greedy.act(obs, 0.0)
    return sim, greedy, obs, actions


def _state(sim: Simulator) -> dict:
    keep = {k: copy.deepcopy(v) for k, v in vars(sim).items() if k not in ("tab", "sc")}
    keep["rng"] = sim.rng.bit_generator.state
    return keep


def test_rollouts_leave_the_real_environment_and_repeat_exactly() -> None:
    mod = _script()
    sim, greedy, obs, actions = _setup()
    before = _state(sim)
    a = mod._value(sim, greedy, actions, 3, seed=5)
    b = mod._value(sim, greedy, actions, 3, seed=5)
    assert a == b and np.isfinite(a) and a > 0  # the same future: the same score
    assert mod._value(sim, greedy, actions, 3, seed=6) != a  # another future
    after = _state(sim)
    assert after.keys() == before.keys()
    for k in before:
        if isinstance(before[k], np.ndarray):
            np.testing.assert_array_equal(after[k], before[k], err_msg=k)
    assert after["rng"] == before["rng"] and after["t"] == before["t"]


def test_improvements_are_valid_changes_of_the_decided_decisions_only() -> None:
    mod = _script()
    sim, greedy, obs, actions = _setup()
    out, changed = mod.improve(sim, greedy, obs, actions, horizon=2, mc=3, t=0)
    assert set(out) == set(actions)
    for d, a in out.items():
        assert a.shape == actions[d].shape and a.dtype == actions[d].dtype
        chosen = np.take_along_axis(obs[f"mask_{d}"], a[..., None], axis=-1)[..., 0]
        assert chosen.all(), d
        n_diff = int((a != actions[d]).sum())
        if d in mod.DECIDED:
            assert n_diff == changed[d]
        else:
            assert n_diff == 0, f"{d} is left to its rule"
