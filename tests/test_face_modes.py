"""Face options of both faces (rldc.envs.modes): observation, reward, action layout, invalid
actions, TorchRL conventions (group_map, per-group done, unbatched form), PettingZooWrapper."""

from __future__ import annotations

import copy
import itertools

import numpy as np
import pytest
import torch
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec
from torchrl.envs.utils import check_env_specs, step_mdp

from rldc.envs import modes, parallel_env
from rldc.envs.modes import InvalidActionError
from rldc.envs.pettingzoo import random_actions
from rldc.envs.torchrl import RLDCTorchEnv
from rldc.model import rewards as R
from rldc.model.scenario import Scenario

T = 6
TINY = {"M": 2, "N": 4, "K": 60, "W": 900.0, "T": T}
MODES = list(itertools.product(modes.OBS_MODES, modes.REWARD_MODES, modes.ACTION_LAYOUTS))


def tenv(B=2, **kw) -> RLDCTorchEnv:
    sc = Scenario(**{**TINY, **kw.pop("scenario", {})})
    return RLDCTorchEnv(sc, batch_size=B, seed=kw.pop("seed", 0), **kw)


# ------------------------------------------------------------------ API tests, every mode
@pytest.mark.parametrize("obs,reward,actions", MODES)
def test_torchrl_check_env_specs_every_mode_batched_and_unbatched(obs, reward, actions):
    for B in (None, 3):
        env = tenv(B, obs=obs, reward=reward, actions=actions)
        assert env.batch_size == (torch.Size([]) if B is None else torch.Size([B]))
        check_env_specs(env, seed=0)
        r = env.rollout(T + 2, break_when_any_done=False)  # through an automatic reset
        assert r["next", "done"].sum() == (1 if B is None else B)
        assert r["next", "leader", "done"].shape[-2:] == (2, 1)
        assert (r["next", "leader", "done"][..., 0] == r["next", "done"]).all()


@pytest.mark.parametrize("obs,reward,actions", MODES)
def test_pettingzoo_api_every_mode(obs, reward, actions):
    kw = {"obs": obs, "reward": reward, "actions": actions, "seed": 0, **TINY}
    parallel_api_test(parallel_env(**kw), num_cycles=T + 2)
    api_test(parallel_to_aec(parallel_env(**kw)), num_cycles=T + 2)


def test_pettingzoo_through_torchrl_wrapper():
    from torchrl.envs import PettingZooWrapper

    env = PettingZooWrapper(
        parallel_env(seed=0, **TINY), use_mask=True, categorical_actions=True, done_on_any=False
    )
    check_env_specs(env, seed=0)
    r = env.rollout(T)
    assert r["next", "done"][-1].all()


# -------------------------------------------------------------------------- options
@pytest.mark.parametrize(
    "kw,name", [({"obs": "raw"}, "obs"), ({"reward": "ee"}, "reward"),
                ({"actions": "multi"}, "actions"), ({"invalid": "skip"}, "invalid"),
                ({"rewards": "nope"}, "rewards")],
)  # fmt: skip
def test_bad_option_one_clear_line(kw, name):
    for make in (lambda: tenv(**kw), lambda: parallel_env(**TINY, **kw)):
        with pytest.raises(ValueError, match=rf"^{name}=.*must be one of \["):
            make()


def test_group_map_and_n_agents():
    env = tenv(1)
    assert env.group_map == {"leader": ["leader_0", "leader_1"],
                             "follower": [f"follower_{i}" for i in range(4)]}  # fmt: skip
    assert env.n_agents == {"leader": 2, "follower": 4}
    assert env.full_action_spec["leader", "ap", "action"].n == env.n_placements
    assert env.full_action_spec["follower", "dc", "action"].n == 2


# --------------------------------------------------------------------- observations
def test_features_are_the_encoder_per_agent_with_identity():
    from rldc.envs.features import FeatureEncoder

    env = tenv(2, obs="features")
    td = step_mdp(env.rand_step(env.reset()))
    enc = FeatureEncoder(copy.deepcopy(env.sim))(env.sim.observe())
    np.testing.assert_allclose(td["leader", "observation"].numpy(), enc["er"])
    np.testing.assert_allclose(td["follower", "observation"].numpy(), enc["dc"])
    ident = td["leader", "observation"][..., env.leader_slices["index / (M-1)"]]
    assert ident[0, :, 0].tolist() == [0.0, 1.0]  # leaders no longer see identical vectors
    assert not torch.equal(td["leader", "observation"][:, 0], td["leader", "observation"][:, 1])
    assert td["leader", "observation"].dtype == torch.float32
    assert td["leader", "observation"].abs().max() < 20


# -------------------------------------------------------------------------- rewards
def test_decision_rewards_hand_checked():
    env = tenv(2, reward="decisions", obs="printed", invalid="refuse", scenario={"K": 2000}, seed=3)
    td = env.reset()
    sc = env.scenario
    tasks0 = np.zeros(2)
    for t in range(3):  # two slots where everyone stays and delegates, then leader 0 returns
        lt = td["leader", "lt", "action_mask"].to(torch.int64).argmax(-1)
        ft = td["follower", "ft", "action_mask"].to(torch.int64).argmax(-1)
        td["leader", "er", "action"] = torch.tensor([[int(t == 2), 0]] * 2)
        td["leader", "ap", "action"] = torch.full((2, 2), 3)
        td["leader", "lt", "action"] = lt
        td["follower", "dc", "action"] = torch.from_numpy(env.sim.leader_of.copy())
        td["follower", "ft", "action"] = ft
        td["follower", "td", "action"] = torch.ones(2, 4, dtype=torch.int64)
        td = env.step(td)
        nxt = td["next"]
        tasks0 += env.slot_record["task_L"][:, 0] / sc.kappa
        td = step_mdp(td)
        if t == 1:
            assert (nxt["leader", "ap", "reward"] == 0).all()  # nobody returned: AP not executed
    rec = env.slot_record
    assert (tasks0 > 0).all() and (rec["task_L"][:, 1] > 0).all()
    got = {d: nxt["leader", d, "reward"][..., 0].numpy() for d in ("er", "ap", "lt")}
    got.update({d: nxt["follower", d, "reward"][..., 0].numpy() for d in ("dc", "ft", "td")})
    # By hand: r^AP = tasks computed by the returning leader over the episode (bits / kappa),
    # 0 for the one that stayed; r^LT = 0 for the returning one.
    np.testing.assert_allclose(got["ap"][:, 0], tasks0, rtol=1e-5)
    assert (got["ap"][:, 1] == 0).all() and (got["lt"][:, 0] == 0).all()
    spent = rec["e_comp_L"][:, 1] + rec["e_pro_L"][:, 1] + rec["e_ret_L"][:, 1]
    swarm = (rec["delta"][:, 1] * rec["task_F"]).sum(-1)
    np.testing.assert_allclose(got["lt"][:, 1], (rec["task_L"][:, 1] + swarm) / spent, rtol=1e-5)
    np.testing.assert_allclose(got["er"], np.where(rec["qos_violated"][:, None], -10.0, rec["eps"]))
    np.testing.assert_allclose(got["dc"], np.repeat(rec["ee"][:, None], 4, 1), rtol=1e-6)
    np.testing.assert_allclose(got["ft"], R.reward_ft(rec, sc), rtol=1e-6)
    np.testing.assert_allclose(got["td"], R.reward_td(rec, sc, "swarm"), rtol=1e-6)


def test_pettingzoo_decision_rewards_in_infos_and_team_reward():
    env = parallel_env(seed=0, reward="decisions", **TINY)
    obs, infos = env.reset(seed=1)
    assert infos["leader_0"]["rewards"] == {"er": 0.0, "ap": 0.0, "lt": 0.0}
    obs, rew, _, _, infos = env.step(random_actions(env, obs, np.random.default_rng(0)))
    rec = env.slot_record
    assert rew["follower_2"] == pytest.approx(float(rec["ee"]))
    assert infos["follower_2"]["rewards"]["ft"] == pytest.approx(
        float(R.reward_ft({k: v[None] for k, v in rec.items()}, env.scenario)[0, 2]), rel=1e-6
    )


# ------------------------------------------------------------ masks and invalid actions
def _unmasked(rng, env, B):
    M, N, P = env.sim.M, env.sim.N, env.n_placements
    return {"er": rng.integers(0, 2, (B, M)), "ap": rng.integers(0, P, (B, M)),
            "lt": rng.integers(0, 4, (B, M)), "dc": rng.integers(0, M, (B, N)),
            "ft": rng.integers(0, 4, (B, N)), "td": rng.integers(0, 2, (B, N))}  # fmt: skip


@pytest.mark.parametrize("no_swarm", [False, True])
def test_invalid_flags_equal_the_simulators_refusals(no_swarm):
    """The face's notion of an invalid action against stepping a copy of the simulator."""
    B = 8
    env = tenv(B, scenario={"no_swarm": no_swarm, "E_max": 2.2e5 if not no_swarm else 3e5})
    rng = np.random.default_rng(1)
    td = env.reset()
    n_bad = 0
    for _ in range(T):
        a = _unmasked(rng, env, B)
        obs = env.sim.observe()
        bad = modes.invalid_leaders(obs, a).sum(1) + modes.invalid_followers(obs, a).sum(1)
        twin = copy.deepcopy(env.sim)
        rec = twin.step({k: v.copy() for k, v in a.items()})
        np.testing.assert_array_equal(bad, rec["refused"])
        n_bad += int(bad.sum())
        td = step_mdp(env.rand_step(td))  # valid actions of the factored masks: never refused
        assert env.slot_record["refused"].sum() == 0
    assert n_bad > 0


def test_invalid_raise_names_agent_and_action():
    env = tenv(1, actions="flat", obs="printed")
    td = env.reset()
    mask = td["follower", "action_mask"]
    a = mask.to(torch.int64).argmax(-1)
    bad = (~mask[0, 2]).nonzero()
    if len(bad):
        a[0, 2] = bad[0, 0]
        td["leader", "action"] = td["leader", "action_mask"].to(torch.int64).argmax(-1)
        td["follower", "action"] = a
        with pytest.raises(
            InvalidActionError, match=r"'follower_2' \(env 0\): dc=\d, ft=\d, td=\d"
        ):
            env.step(td)
        assert env.sim.t == 0  # nothing was stepped
    pz = parallel_env(seed=0, invalid="raise", actions="factored", **TINY)
    obs, _ = pz.reset(seed=0)
    acts = random_actions(pz, obs, np.random.default_rng(0))
    lt_mask = obs["leader_1"]["action_mask"][2]
    if not lt_mask.all():
        acts["leader_1"] = np.array([0, 0, int(np.flatnonzero(lt_mask == 0)[0])])
        with pytest.raises(InvalidActionError, match="'leader_1'"):
            pz.step(acts)


def test_factored_uniform_exploration_returns_half_the_time():
    env = tenv(16, scenario={"T": 40})
    r = env.rollout(40)
    er = r["leader", "er", "action"].float()
    allowed = r["leader", "er", "action_mask"].all(-1)
    assert 0.4 < er[allowed].mean() < 0.6  # flat uniform: P / (P + 4) = 0.9
    assert env.full_action_spec["leader", "er", "action"].n == 2


def test_every_rewards_group_of_rewards_py_is_a_face_option():
    assert set(modes.REWARD_GROUPS) == set(R.GROUPS)
    for group in R.GROUPS:
        env = tenv(2, reward="decisions", rewards=group)
        check_env_specs(env, seed=0)
