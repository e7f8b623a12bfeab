"""Tests for rldc.envs.torchrl.RLDCTorchEnv (the TorchRL face of the batched simulator)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import ActionMask, Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from rldc.envs import spaces
from rldc.envs.torchrl import RLDCTorchEnv
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator

T = 20


def small(**kw) -> Scenario:
    return Scenario(K=100, T=T, **kw)


LEGACY = {"obs": "printed", "actions": "flat", "invalid": "refuse"}  # the PettingZoo defaults


def make(B: int = 1, seed: int | None = 0, **kw) -> RLDCTorchEnv:
    return RLDCTorchEnv(small(**kw), batch_size=B, seed=seed, **LEGACY)


def taken_valid(td, group: str) -> torch.Tensor:
    """Per-agent bool: the action in ``td`` is allowed by the mask stored beside it."""
    mask, act = td[group, "action_mask"], td[group, "action"]
    return mask.gather(-1, act[..., None]).squeeze(-1)


@pytest.mark.parametrize("B", [1, 16])
def test_check_env_specs(B):
    env = make(B)
    assert env.batch_size == torch.Size([B])
    check_env_specs(env, seed=0)


def test_check_env_specs_no_swarm():
    check_env_specs(make(3, no_swarm=True), seed=1)


def test_check_env_specs_stay_actions():
    """D17: a fifth LT / FT action: the flat spaces grow to P + 5 and 10 M."""
    env = make(3, leader_stay=True, follower_stay=True)
    check_env_specs(env, seed=1)
    assert (env.n_leader_actions, env.n_follower_actions) == (env.n_placements + 5, 10 * 3)


def test_spec_layout():
    env = make(2)
    sc, M, N, C = env.scenario, env.sim.M, env.sim.N, env.sim.C
    P = sc.n_placements
    obs = env.observation_spec
    assert obs["leader", "observation"].shape == (2, M, 4 * M + N)
    assert obs["leader", "action_mask"].shape == (2, M, P + 4)
    assert obs["follower", "observation"].shape == (2, N, 2 * M + 5 * N + 2 * C)
    assert obs["follower", "action_mask"].shape == (2, N, 8 * M)
    assert obs["ee"].shape == (2, 1)
    assert env.full_action_spec["leader", "action"].n == P + 4
    assert env.full_action_spec["follower", "action"].n == 8 * M
    assert env.full_reward_spec["leader", "reward"].shape == (2, M, 1)
    assert env.full_reward_spec["follower", "reward"].shape == (2, N, 1)
    assert {"done", "terminated", "truncated"} <= set(env.done_keys)
    assert ("leader", "done") in env.done_keys and ("follower", "terminated") in env.done_keys
    assert env.leader_slices["lt"].stop == 4 * M + N
    assert env.follower_slices["td"].stop == 2 * M + 5 * N + 2 * C


def test_observations_match_spaces():
    env = make(3, seed=5)
    td = env.reset()
    for _ in range(3):
        td = step_mdp(env.rand_step(td))
    raw = env.sim.observe()
    lo, fo = spaces.leader_observations(raw), spaces.follower_observations(raw)
    for name, sl in env.leader_slices.items():
        np.testing.assert_array_equal(td["leader", "observation"][..., sl].numpy(), lo[name])
    for name, sl in env.follower_slices.items():
        np.testing.assert_array_equal(td["follower", "observation"][..., sl].numpy(), fo[name])
    np.testing.assert_array_equal(td["leader", "action_mask"].numpy(), spaces.leader_mask(raw))
    np.testing.assert_array_equal(td["follower", "action_mask"].numpy(), spaces.follower_mask(raw))


@pytest.mark.parametrize("no_swarm", [False, True])
def test_random_rollout_valid_rewards_done(no_swarm):
    B = 4
    env = make(B, seed=1, no_swarm=no_swarm)
    torch.manual_seed(0)
    td = env.reset()
    assert not td["done"].any()
    obs_spec = env.observation_spec
    for t in range(T):
        leader_of = env.sim.leader_of.copy()
        td = env.rand_step(td)
        for g in ("leader", "follower"):
            assert taken_valid(td, g).all(), (t, g)
        # Valid flat actions are never refused, except (simulator quirk) the FT part of a
        # follower whose valid DC switch lost a conflict: FT is unmasked on a switch.
        dc = spaces.decode_follower(td["follower", "action"].numpy())["dc"]
        failed_switch = (dc != leader_of) & ~env.slot_record["dc_switch"]
        assert (env.slot_record["refused"] <= failed_switch.sum(axis=1)).all()
        nxt = td["next"]
        ee = torch.from_numpy(env.slot_record["ee"]).float()
        torch.testing.assert_close(nxt["ee"], ee[:, None])
        torch.testing.assert_close(nxt["leader", "reward"], ee[:, None, None].expand(B, 3, 1))
        torch.testing.assert_close(nxt["follower", "reward"], ee[:, None, None].expand(B, 9, 1))
        last = t == T - 1
        assert (nxt["done"] == last).all() and (nxt["truncated"] == last).all()
        assert not nxt["terminated"].any()
        assert obs_spec.is_in(nxt.select(*obs_spec.keys(True, True)))
        td = step_mdp(td)
    with pytest.raises(RuntimeError, match="reset"):
        env.rand_step(td)


def test_rollout_stops_at_T_and_auto_resets():
    env = make(2, seed=2)
    r = env.rollout(3 * T)  # break_when_any_done=True: stops at the episode end
    assert r.shape == (2, T)
    assert r["next", "done"][:, -1].all() and not r["next", "done"][:, :-1].any()
    r = env.rollout(2 * T + 1, break_when_any_done=False)
    assert r.shape == (2, 2 * T + 1)
    done = r["next", "done"][0, :, 0]
    assert done.nonzero().flatten().tolist() == [T - 1, 2 * T - 1]
    assert (r[:, T]["leader", "observation"] != r[:, T - 1]["next", "leader", "observation"]).any()
    for g in ("leader", "follower"):
        assert taken_valid(r, g).all()


def _rollout(env: RLDCTorchEnv, torch_seed: int = 0):
    torch.manual_seed(torch_seed)
    return env.rollout(T, break_when_any_done=False)


def test_same_seed_same_rollout():
    a = _rollout(make(3, seed=7))
    b = _rollout(make(3, seed=7))
    assert (a == b).all()
    c = _rollout(make(3, seed=8))
    assert not torch.equal(a["leader", "observation"], c["leader", "observation"])
    assert not torch.equal(a["next", "ee"], c["next", "ee"])
    # set_seed reproduces the episode of a fresh env with that seed.
    env = make(3, seed=123)
    _rollout(env)
    env.set_seed(7)
    assert (_rollout(env) == a).all()
    # The first episode is the one a bare Simulator with the same seed starts with.
    raw = Simulator(small(), batch_size=3, seed=7).observe()
    first = np.concatenate([spaces.leader_observations(raw)[k] for k in ("er", "ap", "lt")], -1)
    np.testing.assert_array_equal(a[:, 0]["leader", "observation"].numpy(), first)


def test_decoded_actions_reach_the_simulator():
    B = 2
    env = make(B, seed=3)
    td = env.reset()
    P, M, N = env.n_placements, env.sim.M, env.sim.N
    seen = {}
    inner = env.sim.step

    def spy(actions, *args, **kw):
        seen.update({k: np.array(v) for k, v in actions.items()})
        return inner(actions, *args, **kw)

    env.sim.step = spy
    lmask = td["leader", "action_mask"]
    fmask = td["follower", "action_mask"]
    a_L = torch.empty(B, M, dtype=torch.int64)
    a_L[:, 0] = 5  # return and install placement 5
    a_L[:, 1:] = P + lmask[:, 1:, P:].to(torch.int64).argmax(-1)  # first allowed move
    # Followers stay with their leader, take their first allowed move and delegate (TD = 1).
    lo = torch.from_numpy(env.sim.leader_of)
    block = fmask.view(B, N, M, 8).gather(2, lo[..., None, None].expand(B, N, 1, 8))[:, :, 0]
    a_F = lo * 8 + 2 * block[..., 1::2].to(torch.int64).argmax(-1) + 1
    td["leader", "action"], td["follower", "action"] = a_L, a_F
    nxt = env.step(td)["next"]
    dec = {**spaces.decode_leader(a_L.numpy(), P), **spaces.decode_follower(a_F.numpy())}
    assert seen.keys() == dec.keys()
    for k in dec:
        np.testing.assert_array_equal(seen[k], dec[k], err_msg=k)
    rec = env.slot_record
    assert rec["eps"][:, 0].all() and not rec["eps"][:, 1:].any()
    assert (env.sim.placement_L[:, 0] == 5).all()
    ap = nxt["leader", "observation"][..., env.leader_slices["ap"]]
    assert (ap[:, :, 0] == 5).all()  # every leader sees leader 0's new placement
    assert not rec["dc_switch"].any() and rec["refused"].sum() == 0
    assert (seen["dc"] == env.sim.leader_of).all() and (seen["td"] == 1).all()


def test_reset_mask_is_all_or_nothing():
    env = make(4, seed=0)
    td = env.reset()
    td = step_mdp(env.rand_step(td))
    before = td["leader", "observation"].clone()
    none = td.clone()
    none["_reset"] = torch.zeros(4, 1, dtype=torch.bool)
    out = env.reset(none)
    assert env.sim.t == 1
    assert torch.equal(out["leader", "observation"], before)
    part = td.empty()
    part["_reset"] = torch.tensor([[True], [False], [False], [False]])
    with pytest.raises(ValueError, match="lockstep"):
        env.reset(part)
    full = td.empty()
    full["_reset"] = torch.ones(4, 1, dtype=torch.bool)
    env.reset(full)
    assert env.sim.t == 0


def test_action_mask_transform_recipe():
    """Under a TransformedEnv the documented ActionMask transforms keep random actions valid."""
    base = make(3, seed=4)
    env = TransformedEnv(
        base,
        Compose(
            StepCounter(),
            ActionMask(("leader", "action"), ("leader", "action_mask")),
            ActionMask(("follower", "action"), ("follower", "action_mask")),
        ),
    )
    r = env.rollout(T)
    assert r.shape == (3, T)
    for g in ("leader", "follower"):
        assert taken_valid(r, g).all()
