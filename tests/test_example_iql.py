"""examples/torchrl_iql.py runs at a tiny budget, logs the project's tags and learns."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))

from torchrl_iql import config, evaluate, train  # noqa: E402

from rldc.run.writers import read_metrics_csv  # noqa: E402

TINY = ["env.M=2", "env.N=4", "env.K=60", "env.W=900.0", "train.slots=20", "eval.episodes=4"]


def test_iql_example_learns_above_uniform_random(tmp_path):
    c = config(TINY + ["train.env_slots=2400", "train.batch_envs=4", "train.updates_per_batch=8",
                       "train.lr=1e-3",
                       "tensorboard=false", f"out={tmp_path}"])  # fmt: skip
    res = train(c)
    tags = read_metrics_csv(tmp_path / "metrics.csv")
    assert {"charts/ee_episode", "eval/ee", "losses/leader", "losses/follower"} <= set(tags)
    assert res["env_slots"] == 2400 and len(res["eval_ee"]) == 4
    random_factored = np.mean(evaluate(c, None, 4))
    random_flat = np.mean(evaluate(c, None, 4, actions="flat"))
    assert res["eval_ee_mean"] > max(random_factored, random_flat)


def test_iql_config_refuses_unknown_keys():
    with pytest.raises(ValueError, match="unknown train key"):
        config(["train.lrr=1"])
    with pytest.raises(ValueError, match="needs env.actions=factored"):
        train(config(TINY + ["env.reward=decisions", "env.actions=flat"]))
