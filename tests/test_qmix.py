"""learner=qmix (QMIX / VDN on the TorchRL face): the mixers' monotonicity and sum, the packed
heads' masked maxima, masked exploration, the toy game's best joint action, exact resume after
a kill (replay included), one-line refusals."""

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

from rldc.learners.qmix import QMIXConfig, QMIXLearner, build_qmix, pack_actions
from rldc.learners.torchrl_parts import heads, make_collector
from rldc.run.config import ConfigError, complete, validate

from .marl_toy import (
    BEST,
    CRASH,
    MASK,
    ToyGame,
    greedy_joint,
    rldc_train,
    same_metrics,
    subprocess_env,
)


def _built(mixer: str, B: int = 8):  # noqa: ANN202
    torch.manual_seed(0)
    env = ToyGame(B=B)
    return env, build_qmix(env, QMIXConfig(mixer=mixer, hidden=[8], mixing_embed=4))


# ------------------------------------------------------------------------------ mixers
def test_the_qmix_mixer_is_monotonic_in_every_local_value() -> None:
    env, (_, _, _, local, mixer, _) = _built("qmix")
    for p in mixer.parameters():  # weights of either sign: monotonicity must not depend on them
        p.data.normal_(0.0, 3.0)
    td = env.reset()
    local(td)
    q = (torch.randn(8, 2, 1) * 5).requires_grad_(True)
    td["agents", "chosen_action_value"] = q
    td["state"] = torch.randn(8, 2) * 5
    mixer(td)
    (grad,) = torch.autograd.grad(td["chosen_action_value"].sum(), q)
    assert (grad >= 0).all() and (grad > 0).any()


def test_vdn_sums_the_local_values() -> None:
    env, (_, _, _, local, mixer, _) = _built("vdn")
    td = env.reset()
    local(td)
    q = torch.randn(8, 2, 1, requires_grad=True)
    td["agents", "chosen_action_value"] = q
    mixer(td)
    assert torch.allclose(td["chosen_action_value"], q.sum(dim=-2))
    (grad,) = torch.autograd.grad(td["chosen_action_value"].sum(), q)
    assert torch.equal(grad, torch.ones_like(q))


def test_the_packed_heads_give_each_heads_masked_maximum() -> None:
    """The hand-written packing: each agent-decision's local value is the max of its own head
    over its valid actions (never a padded or masked entry), its action the head's own."""
    env, (_, _, nets, local, _, _) = _built("vdn")
    td = env.reset()
    local(td)
    x = td["leader", "observation"]
    for i, (g, d) in enumerate(heads(env)):
        want = nets[g, d](x).masked_fill(~MASK[g], -torch.inf).max(-1).values
        assert torch.allclose(td["agents", "chosen_action_value"][:, i : i + 1, 0], want)
    td["leader", "x", "action"] = torch.full((8, 1), 2)
    td["follower", "y", "action"] = torch.full((8, 1), 1)
    pack_actions(td, heads(env))
    assert td["agents", "action"].tolist() == [[2, 1]] * 8


@functools.cache
def _explorer(B: int):  # noqa: ANN202
    env, (policy, explore, *_) = _built("vdn", B)
    for m in explore:
        m.eps.fill_(1.0)  # every action a uniform draw from the mask
    return env, policy


@settings(max_examples=30, deadline=None)
@given(st.lists(st.lists(st.booleans(), min_size=3, max_size=3).filter(any), min_size=16,
                max_size=16), st.integers(0, 2**16))  # fmt: skip
def test_exploration_never_picks_an_invalid_action(masks, seed) -> None:
    env, policy = _explorer(len(masks))
    torch.manual_seed(seed)
    m = torch.tensor(masks).view(len(masks), 1, 3)
    for _ in range(10):
        td = env.reset()
        td["leader", "x", "action_mask"] = m
        td["follower", "y", "action_mask"] = m
        policy(td)
        for g, d in (("leader", "x"), ("follower", "y")):
            assert m.gather(-1, td[g, d, "action"][..., None]).all()


# ----------------------------------------------------------------------- the toy game
@pytest.mark.parametrize("mixer", ["qmix", "vdn"])
@pytest.mark.parametrize("seed", [0, 1])  # two seeds whose untrained heads miss the best
def test_the_toy_games_best_joint_action_within_12_rollouts(mixer: str, seed: int) -> None:
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env = ToyGame(B=16, T=2)
    cfg = QMIXConfig(mixer=mixer, hidden=[16], lr=3e-3, batch_size=32, buffer_size=2000,
                     warmup=64, reward_scale=1.0, target_tau=0.1)  # fmt: skip
    lr = QMIXLearner(env, cfg)
    assert greedy_joint(lr.nets) != BEST
    col = make_collector(env, lr.policy, 64)
    for i in range(12):
        lr.set_epsilon(max(0.05, 1.0 - i / 6))
        lr.add(col.rollout().clone())
        if len(lr.rb) >= cfg.warmup:
            lr.learn(4)
    assert greedy_joint(lr.nets) == BEST


# ------------------------------------------------------------------------ refusals
def test_a_qmix_mixer_needs_a_face_with_a_global_state() -> None:
    from rldc.envs.torchrl import RLDCTorchEnv
    from rldc.model.scenario import Scenario

    env = RLDCTorchEnv(Scenario(M=2, N=4, K=60, W=900.0, T=5), batch_size=1, seed=0)
    with pytest.raises(ValueError) as err:
        build_qmix(env, QMIXConfig())
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("learner.mixer='qmix': must be vdn on a face without")


@pytest.mark.parametrize(
    ("learner", "train", "line"),
    [
        ({"mixer": "sum"}, {}, "learner.mixer='sum': must be qmix or vdn"),
        ({"rollout_episodes": 3}, {"episodes": 4},
         "learner.rollout_episodes=3: must be a divisor of train.episodes=4"),
        ({"buffer_size": 64}, {}, "learner.buffer_size=64: must be >= batch_size=128"),
        ({"explore": {"guide": 0.5}}, {},
         "learner.explore.guide=0.5: must be 0 with learner=qmix"),
        ({}, {}, None),
    ],
)  # fmt: skip
def test_bad_settings_are_one_line_naming_the_key(learner, train, line) -> None:
    c = complete({"env": {"M": 2, "N": 4, "K": 60, "W": 900.0}, "learner": {"kind": "qmix",
                  **learner}, "train": {"slots": 10, **train}})  # fmt: skip
    if line is None:
        validate(c)
        return
    with pytest.raises(ConfigError) as err:
        validate(c)
    assert "\n" not in str(err.value) and str(err.value).startswith(line)
    c = complete({"learner": {"kind": "qmix"}, "algo": {"ft": "greedy"}})
    with pytest.raises(ConfigError, match=r"^algo\.ft='greedy': must be 'learn' with learner=qmix"):
        validate(c)


# buffer_size=15: the replay has wrapped when the run is killed (20 env-slots in)
TINY = ["env=tiny", "train.slots=10", "train.episodes=4", "train.checkpoint_every=1",
        "eval.episodes=2", "eval.every=2", "progress=off", "learner=qmix", "learner.hidden=[16]",
        "learner.batch_size=8", "learner.warmup=10", "learner.buffer_size=15"]  # fmt: skip


def test_bad_command_line_exits_2_in_one_line_writing_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert rldc_train([*TINY, "learner.mixer=sum", f"hydra.run.dir={out}"]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "learner.mixer='sum': must be qmix or vdn" in lines[0], lines
    assert not out.exists()


# --------------------------------------------------------------------------- resume
def test_resume_after_a_kill_gives_identical_numbers(tmp_path: Path) -> None:
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert rldc_train([*TINY, f"hydra.run.dir={full}"]) == 0
    r = subprocess.run([sys.executable, CRASH, "2", *TINY, f"hydra.run.dir={cut}"],
                       cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert r.returncode == 3 and not (cut / "summary.json").exists(), r.stderr
    assert rldc_train([f"train.resume={cut}"]) == 0
    a, b = (json.loads((run / "summary.json").read_text()) for run in (full, cut))
    for key in ("eval_ee", "eval_history", "train_slots", "greedy_ee", "rollouts"):
        assert b[key] == a[key], key
    assert same_metrics(cut, full)


def test_lean_checkpoint_omits_the_replay_and_keeps_the_nets(tmp_path: Path) -> None:
    """learner.checkpoint_replay=false: the same training (the nets equal the full run's), a
    checkpoint without the replay rows; a resume from it runs (on a refilled replay)."""
    from rldc.run.checkpoint import load_checkpoint

    full, lean = tmp_path / "full", tmp_path / "lean"
    assert rldc_train([*TINY, f"hydra.run.dir={full}"]) == 0
    assert rldc_train([*TINY, "learner.checkpoint_replay=false", f"hydra.run.dir={lean}"]) == 0
    a, b = (load_checkpoint(run / "checkpoint.pt")[1] for run in (full, lean))
    assert a["parts"]["rows"] is not None and b["parts"]["rows"] is None
    for k, v in a["parts"]["loss"].items():
        assert torch.equal(v, b["parts"]["loss"][k]), k
    assert (lean / "checkpoint.pt").stat().st_size < (full / "checkpoint.pt").stat().st_size
    more = [*TINY, "train.episodes=6", "learner.checkpoint_replay=false"]
    assert rldc_train([*more, f"train.resume={lean}"]) == 0
    assert json.loads((lean / "summary.json").read_text())["train_episodes"] == 6
