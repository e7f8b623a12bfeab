"""Tests for rldc.learners.tabular.TabularQ (paper eq. 25, epsilon-greedy, joint-action mode)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from rldc.learners.tabular import JOINT_LIMIT, TabularQ


def key(*state: int) -> bytes:
    return np.asarray(state, np.int16).tobytes()


S0, S1, S2 = key(0), key(1), key(2)


def make(n_agents=1, n_actions=2, *, beta=0.1, sigma=0.9, q_over="independent", seed=0):
    return TabularQ(
        n_agents,
        n_actions,
        beta=beta,
        sigma=sigma,
        q_over=q_over,
        rng=np.random.default_rng(seed),
    )


def approx(expected, **kwargs):
    """pytest.approx for (nested) lists of floats."""
    return pytest.approx(np.asarray(expected, dtype=np.float64), **kwargs)


def ones(n_agents, n_actions):
    return np.ones((n_agents, n_actions), dtype=bool)


def a(*xs):
    return np.asarray(xs, dtype=np.int64)


def r(*xs):
    return np.asarray(xs, dtype=np.float64)


# ---------------------------------------------------------------- update rule


def test_update_sequence_matches_hand_computation():
    q = make()
    m = ones(1, 2)
    td = q.update([S0], a(1), r(1.0), [S1], m)
    # 0 + 0.1 * (1 + 0.9 * 0 - 0) = 0.1
    assert td == approx([1.0])
    assert q.q_values([S0]) == approx([[0.0, 0.1]])
    td = q.update([S1], a(0), r(2.0), [S0], m)
    # 0 + 0.1 * (2 + 0.9 * 0.1 - 0) = 0.209
    assert td == approx([2.09])
    assert q.q_values([S1]) == approx([[0.209, 0.0]])
    td = q.update([S0], a(1), r(1.0), [S1], m)
    # 0.1 + 0.1 * (1 + 0.9 * 0.209 - 0.1) = 0.20881
    assert td == approx([1.0881])
    assert q.q_values([S0]) == approx([[0.0, 0.20881]])


def test_done_drops_bootstrap():
    q = make()
    q.update([S1], a(0), r(5.0), [S2], ones(1, 2), done=True)  # Q(S1, 0) = 0.5
    td = q.update([S0], a(1), r(1.0), [S1], ones(1, 2), done=True)
    assert td == approx([1.0])
    assert q.q_values([S0]) == approx([[0.0, 0.1]])
    # Same transition without done bootstraps on Q(S1, 0) = 0.5.
    td = q.update([S0], a(1), r(1.0), [S1], ones(1, 2))
    assert td == approx([1.0 + 0.9 * 0.5 - 0.1])


def test_bootstrap_uses_only_valid_next_actions():
    q = make()
    q.update([S1], a(0), r(10.0), [S2], ones(1, 2), done=True)  # Q(S1) = [1.0, 0.0]
    q.update([S1], a(1), r(-5.0), [S2], ones(1, 2), done=True)  # Q(S1) = [1.0, -0.5]
    masked = np.array([[False, True]])
    td = q.update([S0], a(0), r(1.0), [S1], masked)
    # The larger Q(S1, 0) = 1.0 is masked; max over valid is Q(S1, 1) = -0.5.
    assert td == approx([1.0 + 0.9 * -0.5])
    assert q.q_values([S0]) == approx([[0.1 * (1.0 - 0.45), 0.0]])


def test_sigma_zero_and_beta_one():
    q = make(beta=1.0, sigma=0.0)
    q.update([S1], a(0), r(3.0), [S2], ones(1, 2))
    q.update([S0], a(1), r(2.0), [S1], ones(1, 2))
    assert q.q_values([S0]) == approx([[0.0, 2.0]])
    assert q.q_values([S1]) == approx([[3.0, 0.0]])


# ---------------------------------------------------------------- sparsity and activity


def test_inactive_agents_untouched_and_not_inserted():
    q = make(n_agents=3, n_actions=2)
    td = q.update(
        [S0, S0, S1],
        a(1, 0, 1),
        r(1.0, 2.0, 3.0),
        [S1, S1, S2],
        ones(3, 2),
        active=np.array([True, False, True]),
    )
    assert td == approx([1.0, 0.0, 3.0])
    assert q.table_size() == 2
    assert q.q_values([S0, S0, S1]) == approx([[0.0, 0.1], [0.0, 0.0], [0.0, 0.3]])
    sd = q.state_dict()
    assert [len(t) for t in sd["tables"]] == [1, 0, 1]
    assert list(sd["tables"][0]) == [S0] and list(sd["tables"][2]) == [S1]
    td = q.update([S0] * 3, a(0, 0, 0), r(1, 1, 1), [S0] * 3, ones(3, 2), active=np.zeros(3, bool))
    assert td == approx([0.0, 0.0, 0.0])
    assert q.table_size() == 2


def test_reading_does_not_insert_and_tables_are_per_agent():
    q = make(n_agents=2, n_actions=3)
    assert q.table_size() == 0
    assert q.q_values([S0, S1]) == approx(np.zeros((2, 3)))
    q.act([S0, S1], ones(2, 3), 0.0)
    q.act([S0, S1], ones(2, 3), 1.0)
    assert q.table_size() == 0
    # A shared key: separate tables per agent.
    q.update([S0, S0], a(2, 1), r(1.0, -1.0), [S1, S1], ones(2, 3))
    assert q.table_size() == 2
    assert q.q_values([S0, S0]) == approx([[0.0, 0.0, 0.1], [0.0, -0.1, 0.0]])
    # Next states S1 were only read: still absent.
    assert all(S1 not in t for t in q.state_dict()["tables"])
    q.update([S0, S0], a(2, 1), r(1.0, -1.0), [S1, S1], ones(2, 3))
    assert q.table_size() == 2


# ---------------------------------------------------------------- acting


def test_masked_actions_never_chosen():
    q = make(n_agents=3, n_actions=4, seed=1)
    # Make the masked actions the most attractive ones so greedy would pick them if it could.
    q.update([S0] * 3, a(0, 3, 1), r(100, 100, 100), [S0] * 3, ones(3, 4), done=True)
    mask = np.array([[False, True, True, False], [True, False, True, False], [False] * 3 + [True]])
    for eps in (0.0, 1.0, 0.5):
        acts = np.stack([q.act([S0] * 3, mask, eps) for _ in range(500)])
        assert acts.dtype == np.int64 and acts.shape == (500, 3)
        assert mask[np.arange(3), acts].all()
        assert (acts[:, 2] == 3).all()
    acts = np.stack([q.act([S0] * 3, mask, 1.0) for _ in range(500)])
    # Uniform over valid: every valid action of agents 0 and 1 appears, in roughly equal share.
    assert set(acts[:, 0]) == {1, 2} and set(acts[:, 1]) == {0, 2}
    assert 0.4 < np.mean(acts[:, 0] == 1) < 0.6


def test_ties_broken_randomly_and_greedy_picks_max():
    q = make(n_agents=2, n_actions=3, seed=2)
    acts = np.stack([q.act([S0, S0], ones(2, 3), 0.0) for _ in range(300)])
    for i in range(2):
        assert set(acts[:, i]) == {0, 1, 2}
    # Agent 0: actions 1 and 2 tied at the max; agent 1: action 1 strictly best.
    q.update([S0, S0], a(1, 1), r(1.0, 1.0), [S1, S1], ones(2, 3), done=True)
    q.update([S0, S1], a(2, 0), r(1.0, 0.0), [S1, S1], ones(2, 3), done=True)
    assert q.q_values([S0, S0]) == approx([[0.0, 0.1, 0.1], [0.0, 0.1, 0.0]])
    acts = np.stack([q.act([S0, S0], ones(2, 3), 0.0) for _ in range(300)])
    assert set(acts[:, 0]) == {1, 2}
    assert (acts[:, 1] == 1).all()
    # Masking the best action makes greedy pick the best remaining one.
    mask = np.array([[True, True, False], [True, False, True]])
    q.update([S0, S0], a(0, 0), r(0.0, -1.0), [S1, S1], ones(2, 3), done=True)
    acts = np.stack([q.act([S0, S0], mask, 0.0) for _ in range(100)])
    assert (acts[:, 0] == 1).all() and (acts[:, 1] == 2).all()


def test_epsilon_explores_at_the_given_rate():
    q = make(n_agents=1, n_actions=2, seed=3)
    q.update([S0], a(1), r(1.0), [S1], ones(1, 2), done=True)
    acts = np.array([q.act([S0], ones(1, 2), 0.2)[0] for _ in range(4000)])
    # Action 0 only through exploration: probability eps / 2 = 0.1.
    assert 0.08 < np.mean(acts == 0) < 0.12


# ---------------------------------------------------------------- joint mode


def test_joint_update_and_component_selection():
    q = make(n_agents=2, n_actions=2, q_over="joint", seed=4)
    td = q.update([S0, S0], a(1, 0), r(1.0, -1.0), [S1, S1], ones(2, 2))
    assert td == approx([1.0, -1.0])
    sd = q.state_dict()
    # Joint index of (1, 0) is 2.
    assert sd["tables"][0][S0] == approx([0.0, 0.0, 0.1, 0.0])
    assert sd["tables"][1][S0] == approx([0.0, 0.0, -0.1, 0.0])

    sd["tables"] = [{S0: np.array([0.0, 0.0, 2.0, 5.0])}, {S0: np.array([0.0, 3.0, 0.0, 0.0])}]
    q.load_state_dict(sd)
    # Marginal best joint value given own action.
    assert q.q_values([S0, S0]) == approx([[0.0, 5.0], [0.0, 3.0]])
    # Agent 0's best joint action (1, 1) -> plays 1; agent 1's best (0, 1) -> plays 1.
    for _ in range(50):
        assert q.act([S0, S0], ones(2, 2), 0.0).tolist() == [1, 1]
    # Agent 1 restricted to action 0: valid joint actions (0, 0) and (1, 0) only.
    mask = np.array([[True, True], [True, False]])
    for _ in range(50):
        assert q.act([S0, S0], mask, 0.0).tolist() == [1, 0]

    # Bootstrap over valid joint actions only: agent 0's max over {(0,0), (1,0)} is 2.0, not 5.0.
    td = q.update([S1, S1], a(0, 1), r(1.0, 1.0), [S0, S0], mask)
    assert td == approx([1.0 + 0.9 * 2.0, 1.0 + 0.9 * 0.0])
    tables = q.state_dict()["tables"]
    assert tables[0][S1] == approx([0.0, 0.28, 0.0, 0.0])
    assert tables[1][S1] == approx([0.0, 0.1, 0.0, 0.0])


def test_joint_active_and_exploration():
    q = make(n_agents=3, n_actions=2, q_over="joint", seed=5)
    q.update(
        [S0] * 3, a(1, 1, 0), r(1, 1, 1), [S1] * 3, ones(3, 2), active=np.array([False, True, True])
    )
    assert [len(t) for t in q.state_dict()["tables"]] == [0, 1, 1]
    assert q.table_size() == 2
    mask = np.array([[True, False], [True, True], [False, True]])
    acts = np.stack([q.act([S0] * 3, mask, 1.0) for _ in range(300)])
    assert mask[np.arange(3), acts].all()
    assert set(acts[:, 1]) == {0, 1}


def test_joint_input_validation():
    q = make(n_agents=2, n_actions=2, q_over="joint")
    dead = np.array([[True, True], [False, False]])
    with pytest.raises(ValueError, match="no valid action"):
        q.act([S0, S0], dead, 0.0)
    # Joint mode needs a valid next joint action, so every agent's next row must have one.
    with pytest.raises(ValueError, match="next_mask"):
        q.update([S0, S0], a(0, 1), r(1, 1), [S1, S1], dead)
    with pytest.raises(ValueError, match="rewards"):
        q.update([S0, S0], a(0, 1), r(np.inf, 1), [S1, S1], ones(2, 2))
    assert q.table_size() == 0
    q.update([S0, S0], a(0, 1), r(1, 1), [S1, S1], dead, done=True)
    assert q.state_dict()["tables"][0][S0] == approx([0.0, 0.1, 0.0, 0.0])


def test_joint_refused_above_limit():
    assert 4**7 > JOINT_LIMIT >= 4**6
    with pytest.raises(ValueError, match=r"q_over.*16384.*10000"):
        make(n_agents=7, n_actions=4, q_over="joint")
    q = make(n_agents=6, n_actions=4, q_over="joint")
    assert q.q_values([S0] * 6).shape == (6, 4)
    # The same size is fine when independent.
    assert make(n_agents=7, n_actions=4).q_values([S0] * 7).shape == (7, 4)


# ---------------------------------------------------------------- persistence


@pytest.mark.parametrize("q_over", ["independent", "joint"])
def test_state_dict_round_trip(q_over):
    src = make(n_agents=3, n_actions=3, q_over=q_over, seed=6)
    data_rng = np.random.default_rng(7)
    keys = [key(int(s)) for s in range(4)]
    for _ in range(200):
        ks = [keys[i] for i in data_rng.integers(0, 4, 3)]
        nks = [keys[i] for i in data_rng.integers(0, 4, 3)]
        acts = src.act(ks, ones(3, 3), 0.5)
        src.update(ks, acts, data_rng.normal(size=3), nks, ones(3, 3))
    sd = pickle.loads(pickle.dumps(src.state_dict()))
    dst = make(n_agents=3, n_actions=3, q_over=q_over, seed=99)
    dst.load_state_dict(sd)
    assert dst.table_size() == src.table_size()
    for k in keys:
        np.testing.assert_array_equal(dst.q_values([k] * 3), src.q_values([k] * 3))
    # Same rng state -> identical subsequent actions.
    state = np.random.default_rng(8).bit_generator.state
    src._rng.bit_generator.state = state
    dst._rng.bit_generator.state = state
    for k in keys * 20:
        np.testing.assert_array_equal(
            src.act([k] * 3, ones(3, 3), 0.3), dst.act([k] * 3, ones(3, 3), 0.3)
        )
    # The loaded copy is independent of the source.
    dst.update([keys[0]] * 3, a(0, 0, 0), r(9, 9, 9), [keys[1]] * 3, ones(3, 3))
    assert not np.array_equal(dst.q_values([keys[0]] * 3), src.q_values([keys[0]] * 3))
    assert sd["tables"] != [] and all(isinstance(k, bytes) for t in sd["tables"] for k in t)


def test_mismatched_state_dict_refused():
    sd = make(n_agents=2, n_actions=2).state_dict()
    with pytest.raises(ValueError, match="n_agents"):
        make(n_agents=3, n_actions=2).load_state_dict(sd)
    with pytest.raises(ValueError, match="n_actions"):
        make(n_agents=2, n_actions=3).load_state_dict(sd)
    with pytest.raises(ValueError, match="q_over"):
        make(n_agents=2, n_actions=2, q_over="joint").load_state_dict(sd)
    bad = dict(sd, tables=[{S0: np.zeros(5)}, {}])
    with pytest.raises(ValueError, match="tables"):
        make(n_agents=2, n_actions=2).load_state_dict(bad)


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"n_agents": 0}, "n_agents"),
        ({"n_actions": 0}, "n_actions"),
        ({"beta": 0.0}, "beta"),
        ({"beta": 1.5}, "beta"),
        ({"sigma": -0.1}, "sigma"),
        ({"sigma": 1.1}, "sigma"),
        ({"q_over": "central"}, "q_over"),
    ],
)
def test_constructor_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        make(**kwargs)


def test_input_validation():
    q = make(n_agents=2, n_actions=3)
    m = ones(2, 3)
    with pytest.raises(ValueError, match="keys"):
        q.act([S0], m, 0.1)
    with pytest.raises(ValueError, match="mask"):
        q.act([S0, S0], ones(2, 2), 0.1)
    with pytest.raises(ValueError, match="mask"):
        q.act([S0, S0], m.astype(int), 0.1)
    with pytest.raises(ValueError, match="no valid action"):
        q.act([S0, S0], np.array([[True] * 3, [False] * 3]), 0.1)
    with pytest.raises(ValueError, match="epsilon"):
        q.act([S0, S0], m, 1.5)
    with pytest.raises(ValueError, match="actions"):
        q.update([S0, S0], a(0, 3), r(0, 0), [S1, S1], m)
    with pytest.raises(ValueError, match="actions"):
        q.update([S0, S0], np.array([0.0, 1.0]), r(0, 0), [S1, S1], m)
    with pytest.raises(ValueError, match="rewards"):
        q.update([S0, S0], a(0, 1), r(0), [S1, S1], m)
    with pytest.raises(ValueError, match="rewards"):
        q.update([S0, S0], a(0, 1), r(0, np.nan), [S1, S1], m)
    with pytest.raises(ValueError, match="next_keys"):
        q.update([S0, S0], a(0, 1), r(0, 0), [S1], m)
    with pytest.raises(ValueError, match="active"):
        q.update([S0, S0], a(0, 1), r(0, 0), [S1, S1], m, active=np.array([1, 0]))
    with pytest.raises(ValueError, match="next_mask"):
        q.update([S0, S0], a(0, 1), r(0, 0), [S1, S1], np.array([[True] * 3, [False] * 3]))
    assert q.table_size() == 0
    # An all-False next row is fine for an inactive agent or a terminal step.
    dead = np.array([[True] * 3, [False] * 3])
    q.update([S0, S0], a(0, 1), r(1, 1), [S1, S1], dead, active=np.array([True, False]))
    q.update([S0, S0], a(0, 1), r(1, 1), [S1, S1], dead, done=True)
    assert q.q_values([S0, S0]) == approx([[0.19, 0.0, 0.0], [0.0, 0.1, 0.0]])


# ---------------------------------------------------------------- learning


@pytest.mark.parametrize("q_over", ["independent", "joint"])
def test_learns_optimal_policy_on_two_state_chain(q_over):
    """Two states; action 1 pays 1 and switches state, action 0 pays 0 and stays.

    Optimal values: Q*(s, 1) = 1 / (1 - 0.9) = 10, Q*(s, 0) = 0.9 * 10 = 9 in both states.
    Two independent agents each run their own copy of the chain.
    """
    q = make(n_agents=2, n_actions=2, beta=0.2, q_over=q_over, seed=10)
    states = np.array([0, 1])
    m = ones(2, 2)
    for _ in range(6000):
        keys = [key(int(s)) for s in states]
        acts = q.act(keys, m, 0.5)
        nxt = np.where(acts == 1, 1 - states, states)
        q.update(keys, acts, acts.astype(float), [key(int(s)) for s in nxt], m)
        states = nxt
    for s in (0, 1):
        assert q.act([key(s)] * 2, m, 0.0).tolist() == [1, 1]
        if q_over == "independent":
            assert q.q_values([key(s)] * 2) == approx([[9.0, 10.0]] * 2, abs=0.05)
