"""The PettingZoo face: API conformance, determinism, overrides, masks, spaces, rewards."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from rldc.envs import RLDCParallelEnv, parallel_env, spaces
from rldc.envs.pettingzoo import random_actions

SMALL = {"K": 100, "T": 30}


def _small(**kw) -> RLDCParallelEnv:
    return parallel_env(seed=kw.pop("seed", 0), **{**SMALL, **kw})


# ------------------------------------------------------------------------ API conformance
@pytest.mark.parametrize(
    "extra", [{}, {"no_swarm": True}, {"leader_stay": True, "follower_stay": True}]
)
def test_parallel_api(extra):
    env = _small(**extra)
    parallel_api_test(env, num_cycles=40)
    assert env.agents == []  # the test played the episode to its truncation


@pytest.mark.parametrize(
    "extra", [{}, {"no_swarm": True}, {"leader_stay": True, "follower_stay": True}]
)
def test_aec_api(extra):
    api_test(parallel_to_aec(_small(**extra)), num_cycles=40)


def test_stay_actions_widen_the_spaces():
    """D17: LT / FT with a fifth action (stay), in both layouts, from Scenario.action_counts."""
    P = _small().unwrapped.scenario.n_placements
    env = _small(follower_stay=True)
    assert env.action_space("leader_0").n == P + 4 and env.action_space("follower_0").n == 10 * 3
    both = _small(leader_stay=True, follower_stay=True, actions="factored")
    assert both.action_space("leader_0").nvec.tolist() == [2, P, 5]
    assert both.action_space("follower_0").nvec.tolist() == [3, 5, 2]
    obs, _ = env.reset(seed=1)
    mask = obs["follower_0"]["action_mask"]
    assert mask.shape == (30,)
    # a follower's own-swarm DC with FT = 4 (stay) and TD = 0 is always valid
    lo = int(env.unwrapped.sim.leader_of[0, 0])
    assert mask[spaces.encode_follower(lo, 4, 0, n_ft=5)] == 1
    acts = {a: env.action_space(a).sample() for a in env.agents}
    acts["follower_0"] = int(spaces.encode_follower(lo, 4, 0, n_ft=5))
    before = env.unwrapped.sim.follower_off[0, 0].copy()
    env.step(acts)
    assert env.unwrapped.sim.follower_off[0, 0].tolist() == before.tolist()  # kept its offset
    assert env.unwrapped.slot_record["executed_ft"][0]


def test_agents_spaces_metadata():
    env = _small()
    sc = env.unwrapped.scenario
    assert env.metadata["name"] == "rldc_v0"
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.possible_agents == [f"leader_{i}" for i in range(sc.M)] + [
        f"follower_{i}" for i in range(sc.N)
    ]
    P = sc.n_placements
    assert env.action_space("leader_0").n == P + 4
    assert env.action_space("follower_0").n == 8 * sc.M
    lsp, fsp = env.observation_space("leader_1"), env.observation_space("follower_2")
    assert set(lsp.spaces) == {"er", "ap", "lt", "action_mask"}
    assert set(fsp.spaces) == {"dc", "ft", "td", "action_mask"}
    assert lsp["er"].shape == (sc.M,) and lsp["er"].high.max() == 10  # 300 kJ / 30 kJ
    assert lsp["ap"].high.max() == P - 1
    assert lsp["lt"].shape == (2 * sc.M + sc.N,)
    assert list(lsp["lt"].high) == [sc.G - 1] * (2 * sc.M) + [sc.M - 1] * sc.N
    assert list(fsp["ft"].high) == [sc.G * sc.l_over_q - 1] * (2 * sc.N) + [sc.M - 1] * sc.N
    assert list(fsp["td"].high) == [1] * (2 * sc.C) + [sc.M - 1] * sc.N
    assert fsp["action_mask"].shape == (8 * sc.M,) and fsp["action_mask"].dtype == np.int8
    assert all(sp.dtype == np.int64 for k, sp in lsp.spaces.items() if k != "action_mask")
    assert env.observation_space("leader_1") is lsp
    assert env.action_space("follower_0") is env.action_space("follower_0")
    with pytest.raises(ValueError, match="leader_9"):
        env.action_space("leader_9")


# ---------------------------------------------------------------------------- determinism
def test_same_seed_same_actions_identical_records_200_slots():
    a, b = parallel_env(seed=7, K=100, T=200), parallel_env(seed=7, K=100, T=200)
    obs_a, _ = a.reset(seed=11)
    obs_b, _ = b.reset(seed=11)
    rng = np.random.default_rng(123)
    n_returns = 0
    requests = []
    for t in range(200):
        for agent in a.agents:
            for k in obs_a[agent]:
                assert np.array_equal(obs_a[agent][k], obs_b[agent][k]), (t, agent, k)
        actions = random_actions(a, obs_a, rng)
        obs_a, rew_a, _, trunc_a, _ = a.step(actions)
        obs_b, rew_b, _, trunc_b, _ = b.step(actions)
        ra, rb = a.slot_record, b.slot_record
        assert ra.keys() == rb.keys() and len(ra) > 20
        for k in ra:
            assert np.array_equal(ra[k], rb[k]), f"slot {t}: field {k} differs"
        assert rew_a == rew_b and trunc_a == trunc_b
        n_returns += int(ra["eps"].sum())
        requests.append(ra["requests"])
    assert a.agents == [] and b.agents == []
    assert all(trunc_a.values())
    assert n_returns > 0  # the episode exercised returns and moves, not a frozen state
    assert not np.array_equal(requests[0], requests[1])


def test_different_seed_different_devices():
    a, b = _small(seed=1), _small(seed=2)
    a.reset(seed=1)
    b.reset(seed=2)
    assert not np.array_equal(a.unwrapped.sim.device_pos, b.unwrapped.sim.device_pos)


def test_reset_with_seed_reproduces_episode_start():
    env = _small()
    obs1, _ = env.reset(seed=5)
    pos1 = env.unwrapped.sim.device_pos.copy()
    env.reset(seed=6)
    obs2, _ = env.reset(seed=5)
    assert np.array_equal(pos1, env.unwrapped.sim.device_pos)
    for agent in env.agents:
        for k in obs1[agent]:
            assert np.array_equal(obs1[agent][k], obs2[agent][k])


# ----------------------------------------------------------------------- keyword overrides
def test_keyword_overrides_reach_scenario():
    env = parallel_env(K=1000, v=30.0, q=50.0, S_L=4)
    sc = env.unwrapped.scenario
    assert (sc.K, sc.v, sc.q, sc.S_L) == (1000, 30.0, 50.0, 4)
    assert env.unwrapped.sim.device_pos.shape == (1, 1000, 2)
    assert env.action_space("leader_0").n == math.comb(10, 4) + 4
    assert parallel_env().unwrapped.scenario.K == 500


def test_unknown_keyword_refused():
    with pytest.raises(ValueError, match="bogus"):
        parallel_env(K=100, bogus=3, other=1)


def test_bad_value_refused():
    with pytest.raises(ValueError, match="N"):
        parallel_env(N=0)
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="human")


# -------------------------------------------------------------------- masks and refusals
def _find(pred, extra=None):
    """First seed whose reset state satisfies ``pred(env, obs)`` (returns env, obs, hit)."""
    for seed in range(200):
        env = _small(seed=seed, **(extra or {}))
        obs, _ = env.reset(seed=seed)
        hit = pred(env, obs)
        if hit is not None:
            return env, obs, hit
    raise AssertionError("no seed gives the wanted situation")


def _valid_stay_actions(env, obs, rng):
    """Random valid actions with every leader staying in service (no returns)."""
    P = env.n_placements
    acts = random_actions(env, obs, rng)
    for agent in env.leaders:
        acts[agent] = P + int(rng.choice(np.flatnonzero(obs[agent]["action_mask"][P:])))
    return acts


def test_masked_leader_move_refused_and_stays():
    def pred(env, obs):
        P = env.n_placements
        for i, agent in enumerate(env.leaders):
            bad = np.flatnonzero(obs[agent]["action_mask"][P:] == 0)
            if bad.size:
                return i, P + int(bad[0])
        return None

    env, obs, (i, action) = _find(pred)
    sim = env.unwrapped.sim
    before = sim.leader_cell[0, i].copy()
    acts = _valid_stay_actions(env, obs, np.random.default_rng(0))
    acts[f"leader_{i}"] = action
    env.step(acts)
    rec = env.slot_record
    assert rec["refused"] == 1
    assert np.array_equal(sim.leader_cell[0, i], before)
    assert not rec["eps"][i] and rec["dist_L"][i] == 0.0


def test_masked_follower_ft_refused_and_stays():
    def pred(env, obs):
        lo = env.unwrapped.sim.leader_of[0]
        for n, agent in enumerate(env.followers):
            m = obs[agent]["action_mask"].reshape(env.scenario.M, 4, 2)[lo[n]]
            bad = np.flatnonzero(m[:, 0] == 0)
            if bad.size:
                return n, spaces.FT_TD * int(lo[n]) + 2 * int(bad[0])
        return None

    env, obs, (n, action) = _find(pred)
    sim = env.unwrapped.sim
    off, leader = sim.follower_off[0, n].copy(), sim.leader_of[0, n]
    cell, leader_cell = sim.follower_cell()[0, n], sim.leader_cell[0, leader].copy()
    acts = _valid_stay_actions(env, obs, np.random.default_rng(0))
    acts[f"follower_{n}"] = action
    env.step(acts)
    assert env.slot_record["refused"] == 1
    assert np.array_equal(sim.follower_off[0, n], off) and sim.leader_of[0, n] == leader
    # It keeps its place in the swarm: its only displacement is its leader's move.
    shift = (sim.leader_cell[0, leader] - leader_cell) * env.scenario.l_over_q
    assert np.array_equal(sim.follower_cell()[0, n] - cell, shift)


def test_masked_follower_dc_refused_keeps_leader():
    def pred(env, obs):
        sim = env.unwrapped.sim
        lo = sim.leader_of[0]
        for n, agent in enumerate(env.followers):
            mask = obs[agent]["action_mask"].reshape(env.scenario.M, 4, 2)
            for m in range(env.scenario.M):
                if m != lo[n] and not mask[m].any():
                    ft_ok = np.flatnonzero(sim.masks["mask_ft"][0, n])
                    return n, spaces.FT_TD * m + 2 * int(ft_ok[0])
        return None

    env, obs, (n, action) = _find(pred)
    sim = env.unwrapped.sim
    leader = sim.leader_of[0, n]
    acts = _valid_stay_actions(env, obs, np.random.default_rng(0))
    acts[f"follower_{n}"] = action
    env.step(acts)
    assert env.slot_record["refused"] == 1
    assert sim.leader_of[0, n] == leader and not env.slot_record["dc_switch"][n]


def test_invalid_actions_raise():
    env = _small()
    obs, _ = env.reset(seed=0)
    good = random_actions(env, obs, np.random.default_rng(0))
    P, M = env.n_placements, env.scenario.M
    for agent, bad in (("leader_0", P + 4), ("leader_1", -1), ("follower_0", 8 * M)):
        with pytest.raises(ValueError, match=agent):
            env.step({**good, agent: bad})
    with pytest.raises(ValueError, match="follower_3"):
        env.step({k: v for k, v in good.items() if k != "follower_3"})
    with pytest.raises(ValueError, match="leader_0"):
        env.step({**good, "leader_0": 1.5})
    with pytest.raises(ValueError, match="ghost"):
        env.step({**good, "ghost": 0})
    assert env.unwrapped.sim.t == 0  # nothing was played
    env.step({k: np.int32(v) for k, v in good.items()})  # numpy integers are fine
    assert env.unwrapped.sim.t == 1


# ---------------------------------------------------------- observations, rewards, state
def test_observations_in_space_and_masks_match():
    env = _small(T=30)
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    steps = 0
    while env.agents:
        sim_obs = env.unwrapped.sim.observe()
        lm, fm = spaces.leader_mask(sim_obs)[0], spaces.follower_mask(sim_obs)[0]
        for i, agent in enumerate(env.leaders):
            assert env.observation_space(agent).contains(obs[agent]), (steps, agent)
            assert np.array_equal(obs[agent]["action_mask"], lm[i].astype(np.int8))
        for i, agent in enumerate(env.followers):
            assert env.observation_space(agent).contains(obs[agent]), (steps, agent)
            assert np.array_equal(obs[agent]["action_mask"], fm[i].astype(np.int8))
        assert env.state_space.contains(env.state())
        obs, *_ = env.step(random_actions(env, obs, rng))
        steps += 1
    assert steps == 30


def test_rewards_infos_truncation():
    env = _small(T=5)
    obs, infos = env.reset(seed=0)
    assert set(infos) == set(env.possible_agents)
    assert all(i == {"ee": 0.0, "t": 0} for i in infos.values())
    rng = np.random.default_rng(0)
    for t in range(1, 6):
        obs, rew, term, trunc, infos = env.step(random_actions(env, obs, rng))
        ee = float(env.slot_record["ee"])
        assert set(rew) == set(env.possible_agents)
        assert all(r == ee for r in rew.values())
        assert all(i == {"ee": ee, "t": t} for i in infos.values())
        assert not any(term.values())
        assert all(trunc.values()) == (t == 5) and any(trunc.values()) == (t == 5)
    assert env.agents == []
    with pytest.raises(ValueError, match="reset"):
        env.step({})


def test_slot_record_and_state():
    env = _small()
    obs, _ = env.reset(seed=0)
    assert env.slot_record == {}
    env.step(random_actions(env, obs, np.random.default_rng(0)))
    rec, sc = env.slot_record, env.scenario
    assert rec["device_pos"].shape == (sc.K, 2)
    assert rec["leader_pos"].shape == (sc.M, 2) and rec["delta"].shape == (sc.M, sc.N)
    assert rec["ee"].shape == () and rec["refused"] == 0
    assert np.isclose(rec["ee"], rec["tasks"] / rec["energy"])
    s = env.state()
    assert s.dtype == np.float64 and s.ndim == 1 and s.shape == env.state_space.shape
    assert s[0] == 1.0  # slots played
    rec["ee"][...] = -1.0  # a copy: the simulator's record is untouched
    assert env.slot_record["ee"] != -1.0
