"""``algo=rollout``: decision-time rollout planning over the greedy rules through the app. Its
evaluation equals the planner driven by hand (rldc.analysis.headroom's episode, the same
seeds and streams); bad planning settings fail with the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rldc.analysis.decomposition import RoleMeans
from rldc.analysis.headroom import episode
from rldc.run.config import ConfigError, scenario_from_cfg, validate
from rldc.run.experiment import build, evaluate_run, train
from rldc.run.writers import read_metrics_csv

PLAN = ("algo=rollout", "algo.plan.mc=2", "algo.plan.horizon=2", "train.episodes=1",
        "eval.every=1")  # fmt: skip


def test_rollout_algo_composes_and_builds_a_planner(make_cfg) -> None:
    c = validate(make_cfg(*PLAN))
    assert c["algo"]["plan"]["decisions"] == ["lt", "dc", "ft", "td"]
    _, coord, _ = build(c)
    assert coord.planner is not None and coord.planner.mc == 2 and coord.planner.horizon == 2
    _, plain, _ = build(validate(make_cfg("algo=greedy")))
    assert plain.planner is None  # every other algo: no planning


def test_rollout_algo_evaluation_equals_the_planner_by_hand(make_cfg, tmp_path: Path) -> None:
    c = validate(make_cfg(*PLAN))
    summary = train(c, tmp_path)
    sc = scenario_from_cfg(c)
    by_hand = [episode(sc, i, True, 2, 2, RoleMeans(sc))[0] for i in range(2)]
    greedy = [episode(sc, i, False, 2, 2, RoleMeans(sc))[0] for i in range(2)]
    np.testing.assert_allclose(summary["eval_ee"], by_hand, rtol=1e-12)
    assert not np.allclose(by_hand, greedy)  # the planner changed something
    tags = set(read_metrics_csv(tmp_path))
    assert {"plan/changes_ft", "plan/changes_dc", "plan/changes_lt"} <= tags
    # rldc-eval of the saved run plans again (the planner is rebuilt from algo.plan)
    np.testing.assert_allclose(evaluate_run(tmp_path, episodes=2)["eval_ee"], by_hand, rtol=1e-12)


@pytest.mark.parametrize(
    "override, match",
    [
        ("algo.plan.mc=1", r"algo\.plan\.mc=1: must be an integer >= 2"),
        ("algo.plan.horizon=0", r"algo\.plan\.horizon=0: must be an integer >= 1"),
        ("algo.plan.decisions=[er]", r"algo\.plan\.decisions=\['er'\]: must be distinct"),
        ("algo.plan.decisions=[ft,ft]", r"algo\.plan\.decisions=\['ft', 'ft'\]"),
        ("algo.plan.popularity=psychic", r"algo\.plan\.popularity='psychic': must be one of"),
        ("algo.plan.positions=gps", r"algo\.plan\.positions='gps': must be one of"),
        ("algo.ft=learn", r"algo\.plan\.decisions=.*planning needs fixed rules"),
        ("train.batch_envs=2", r"train\.batch_envs=2: must be 1 with algo\.plan"),
    ],
)
def test_bad_plan_settings_refused_with_the_key(make_cfg, override: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        validate(make_cfg("algo=rollout", override))
