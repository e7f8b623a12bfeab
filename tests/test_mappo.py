"""learner=mappo (MAPPO / IPPO on the TorchRL face): GAE against a hand-computed example, masked
sampling, the toy game's best joint action, exact resume after a kill, one-line refusals."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from rldc.learners.mappo import MAPPOConfig, MAPPOLearner, build_mappo, group_gae
from rldc.learners.torchrl_parts import make_collector
from rldc.run.config import ConfigError, complete, validate

from .marl_toy import BEST, CRASH, ToyGame, greedy_joint, rldc_train, same_metrics, subprocess_env


# ------------------------------------------------------------------------------- GAE
def _gae_on(values: list[float], last: float, done: list[bool], term: list[bool]) -> TensorDict:
    """A (1, 3) rollout of one agent whose observation is its value (an identity critic)."""
    r = torch.tensor([1.0, 2.0, 3.0]).view(1, 3, 1, 1)
    v = torch.tensor(values).view(1, 3, 1, 1)
    nxt = torch.tensor([*values[1:], last]).view(1, 3, 1, 1)
    d = torch.tensor(done).view(1, 3, 1, 1)
    t = torch.tensor(term).view(1, 3, 1, 1)
    g = {"observation": v, "done": d, "terminated": t}
    nx = {"observation": nxt, "reward": r, "done": d, "terminated": t}
    return TensorDict({"g": TensorDict(g, [1, 3, 1]),
                       "next": {"g": TensorDict(nx, [1, 3, 1])}}, [1, 3])  # fmt: skip


@pytest.mark.parametrize(
    ("done", "term", "advantage"),
    [
        # gamma 0.9, lambda 0.8: delta = (1.4, 2.35, 3.3) with V = (.5, 1, 1.5), V(s_3) = 2;
        # A2 = 3.3, A1 = 2.35 + 0.72 A2, A0 = 1.4 + 0.72 A1
        ([False, False, True], [False] * 3, [4.80272, 4.726, 3.3]),
        # an episode truncated after slot 1: bootstrapped there, the trace cut
        ([False, True, True], [False] * 3, [1.4 + 0.72 * 2.35, 2.35, 3.3]),
        # terminated after slot 1: no bootstrap (delta1 = 2 - 1), the trace cut
        ([False, True, True], [False, True, False], [1.4 + 0.72 * 1.0, 1.0, 3.3]),
    ],
)
def test_gae_against_a_hand_computed_example(done, term, advantage) -> None:
    critic = TensorDictModule(torch.nn.Identity(), in_keys=[("g", "observation")],
                              out_keys=[("g", "state_value")])  # fmt: skip
    td = _gae_on([0.5, 1.0, 1.5], 2.0, done, term)
    group_gae(critic, "g", 0.9, 0.8)(td)
    got = td["g", "advantage"].flatten().tolist()
    assert got == pytest.approx(advantage, abs=1e-5)
    target = td["g", "value_target"].flatten().tolist()
    assert target == pytest.approx([a + v for a, v in zip(advantage, [0.5, 1.0, 1.5])], abs=1e-5)


# --------------------------------------------------------------------- masked sampling
@functools.cache
def _toy_policy(B: int):  # noqa: ANN202
    torch.manual_seed(0)
    env = ToyGame(B=B)
    policy, nets, *_ = build_mappo(env, MAPPOConfig(critic="decentralised", hidden=[8]))
    for net in nets.values():  # large logits: a masked action would win if masks were ignored
        for p in net.parameters():
            p.data.mul_(20.0)
    return env, policy


@settings(max_examples=30, deadline=None)
@given(st.lists(st.lists(st.booleans(), min_size=3, max_size=3).filter(any), min_size=16,
                max_size=16), st.integers(0, 2**16))  # fmt: skip
def test_the_masked_actor_never_samples_an_invalid_action(masks, seed) -> None:
    env, policy = _toy_policy(len(masks))
    torch.manual_seed(seed)
    td = env.reset()
    m = torch.tensor(masks).view(len(masks), 1, 3)
    td["leader", "x", "action_mask"] = m
    td["follower", "y", "action_mask"] = m
    for _ in range(10):
        policy(td)
        for g, d in (("leader", "x"), ("follower", "y")):
            a = td[g, d, "action"]
            assert m.gather(-1, a[..., None]).all()


# ----------------------------------------------------------------------- the toy game
@pytest.mark.parametrize("critic", ["centralised", "decentralised"])
@pytest.mark.parametrize("seed", [0, 1])  # two seeds whose untrained heads miss the best
def test_the_toy_games_best_joint_action_within_12_rollouts(critic: str, seed: int) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env = ToyGame(B=16, T=2)
    cfg = MAPPOConfig(critic=critic, minibatch=32, epochs=4, hidden=[16], lr=3e-3,
                      reward_scale=1.0)  # fmt: skip
    lr = MAPPOLearner(env, cfg)
    assert greedy_joint(lr.nets) != BEST
    col = make_collector(env, lr.policy, 64)
    for _ in range(12):
        lr.update(col.rollout().clone())
    assert greedy_joint(lr.nets) == BEST


# ------------------------------------------------------------------------ refusals
def test_a_centralised_critic_needs_a_face_with_a_global_state() -> None:
    from rldc.envs.torchrl import RLDCTorchEnv
    from rldc.model.scenario import Scenario

    env = RLDCTorchEnv(Scenario(M=2, N=4, K=60, W=900.0, T=5), batch_size=1, seed=0)
    with pytest.raises(ValueError) as err:
        build_mappo(env, MAPPOConfig())
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("learner.critic='centralised': must be decentr")


def _cfg(learner: dict, **train) -> dict:
    return complete({"env": {"M": 2, "N": 4, "K": 60, "W": 900.0}, "learner": learner,
                     "train": {"slots": 10, **train}})  # fmt: skip


@pytest.mark.parametrize(
    ("learner", "train", "line"),
    [
        ({"critic": "central"}, {}, "learner.critic='central': must be centralised or decentr"),
        ({"minibatch": 30}, {"episodes": 4},
         "learner.minibatch=30: must be a divisor of a rollout's 40 env-slots"),
        ({"rollout_episodes": 3}, {"episodes": 4},
         "learner.rollout_episodes=3: must be a divisor of train.episodes=4"),
        ({"explore": {"anchor": 0.5}}, {},
         "learner.explore.anchor=0.5: must be 0 with learner=mappo"),
    ],
)  # fmt: skip
def test_bad_settings_are_one_line_naming_the_key(learner, train, line) -> None:
    with pytest.raises(ConfigError) as err:
        validate(_cfg({"kind": "mappo", **learner}, **train))
    assert "\n" not in str(err.value) and str(err.value).startswith(line)


TINY = ["env=tiny", "train.slots=10", "train.episodes=4", "train.checkpoint_every=1",
        "eval.episodes=2", "eval.every=2", "progress=off", "learner=mappo",
        "learner.rollout_episodes=1", "learner.minibatch=5", "learner.hidden=[16]"]  # fmt: skip


def test_bad_command_line_exits_2_in_one_line_writing_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert rldc_train([*TINY, "learner.minibatch=7", f"hydra.run.dir={out}"]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "learner.minibatch=7: must be a divisor" in lines[0], lines
    assert not out.exists()


# --------------------------------------------------------------------------- resume
def _metrics(run: Path) -> list[tuple[str, str, str]]:
    rows = [ln.split(",") for ln in (run / "metrics.csv").read_text().splitlines()[1:]]
    timed = ("charts/sps", "charts/collect_s", "charts/update_s")
    return [(s, t, v) for s, t, v, _ in rows if t not in timed]


def test_resume_after_a_kill_gives_identical_numbers(tmp_path: Path) -> None:
    args = [*TINY, "learner.critic=decentralised"]
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert rldc_train([*args, f"hydra.run.dir={full}"]) == 0
    r = subprocess.run([sys.executable, CRASH, "2", *args, f"hydra.run.dir={cut}"],
                       cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert r.returncode == 3 and not (cut / "summary.json").exists(), r.stderr
    assert rldc_train([f"train.resume={cut}"]) == 0
    a, b = (json.loads((run / "summary.json").read_text()) for run in (full, cut))
    for key in ("eval_ee", "eval_history", "train_slots", "greedy_ee", "rollouts"):
        assert b[key] == a[key], key
    assert same_metrics(cut, full)
    tags = {ln.split(",")[1] for ln in (full / "metrics.csv").read_text().splitlines()[1:]}
    families = ("charts/", "losses/", "eval/", "eval_record/", "grad_norm/", "hparam/")
    assert all(t.startswith(families) for t in tags), sorted(tags)
    assert {"eval/ee", "eval/greedy_ee", "eval_record/return_rate", "charts/sps"} <= tags
    assert set(a["eval_record"]) == set(a["greedy_record"]) and a["eval_record"]


def test_the_tags_are_the_run_systems() -> None:
    import rldc.learners.torchrl_parts as P
    from rldc.run import metrics as M

    assert (P.EVAL_EE, P.EE_EPISODE, P.SPS, P.EVAL) == (M.EVAL_EE, M.EE_EPISODE, M.SPS, M.EVAL)
