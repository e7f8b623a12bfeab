"""Tests for the deep Q-learning head (rldc.learners.dqn)."""

from __future__ import annotations

import io
import math

import pytest
import torch
import torch.nn.functional as F

from rldc.learners.deep import DQNConfig
from rldc.learners.dqn import DQNHead
from tests.oracles.dqn_reference import torchrl_reference_loss

BACKENDS = [
    pytest.param({"replay": "ring"}, id="ring"),
    pytest.param({"replay": "torchrl"}, id="torchrl"),
    pytest.param({"replay": "torchrl", "storage": "memmap"}, id="torchrl-memmap"),
]

DEVICES = [
    pytest.param("cpu", id="cpu"),
    pytest.param(
        "cuda",
        id="cuda",
        marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device"),
    ),
]

SMALL = {
    "hidden": (32, 32),
    "batch_size": 32,
    "buffer_size": 512,
    "warmup": 64,
    "replay_ratio": 3.2,
}


def _head(obs_dim: int, n_actions: int, settings: dict, **kw) -> DQNHead:
    """A head of ``settings`` (DQNConfig fields, plus the head's ``replay`` backend)."""
    s = dict(settings)
    replay = s.pop("replay", None)
    return DQNHead(obs_dim, n_actions, DQNConfig(**s), replay=replay, **kw)


def _random_batch(g: torch.Generator, n: int, obs_dim: int, n_actions: int) -> dict:
    mask = torch.rand(n, n_actions, generator=g) < 0.6
    mask[torch.arange(n), torch.randint(0, n_actions, (n,), generator=g)] = True
    obs = torch.randn(n, obs_dim, generator=g)
    return {
        "obs": obs,
        "action": torch.randint(0, n_actions, (n,), generator=g),
        "reward": torch.randn(n, generator=g),
        "next_obs": torch.randn(n, obs_dim, generator=g),
        "next_mask": mask,
        "done": torch.rand(n, generator=g) < 0.2,
    }


def _fill(head: DQNHead, calls: int, n: int, seed: int = 1) -> None:
    g = torch.Generator().manual_seed(seed)
    for _ in range(calls):
        head.store(**_random_batch(g, n, head.obs_dim, head.n_actions))


# ------------------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("batch_size", 0),
        ("sigma", 1.5),
        ("sigma", -0.1),
        ("lr", 0.0),
        ("target_tau", 0.0),
        ("target_tau", 1.5),
        ("buffer_size", 8),
        ("warmup", 10**9),
        ("hidden", (0,)),
        ("hidden", "64"),
        ("replay_ratio", -1.0),
        ("replay_ratio", 0.0),
        ("storage", "disk"),
        ("reward_norm", "max"),
        ("view", -1),
        ("explore.epsilon", 1.5),
        ("double", 1),
        ("huber_delta", 0.0),
        ("grad_clip", float("nan")),
        ("target_update_every", 0),
    ],
)
def test_config_validation_names_key(key: str, value: object) -> None:
    group, _, leaf = key.rpartition(".")  # a key of a group (explore.epsilon) is set in it
    settings = {group: {leaf: value}} if group else {key: value}
    with pytest.raises(ValueError, match=rf"^{key}=.*: must be "):
        DQNConfig(**{"batch_size": 16, **settings})


def test_config_normalises_hidden_tuple() -> None:
    assert DQNConfig(hidden=(8, 4)).hidden == [8, 4]
    assert DQNHead(3, 2, DQNConfig(hidden=(8, 4))).hidden == (8, 4)


@pytest.mark.parametrize(
    ("replay", "storage", "match"),
    [("nope", "memory", r"replay='nope'"), ("ring", "memmap", r"storage='memmap' needs")],
)
def test_head_refuses_a_bad_replay_backend(replay: str, storage: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        DQNHead(3, 2, DQNConfig(hidden=[4], storage=storage), replay=replay)


# ------------------------------------------------------------------------------------ acting


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("eps", [0.0, 0.5, 1.0])
def test_masked_actions_never_chosen(eps: float, device: str) -> None:
    obs_dim, n_actions, n = 5, 7, 256
    head = DQNHead(obs_dim, n_actions, DQNConfig(hidden=(16,)), device=device, seed=3)
    g = torch.Generator().manual_seed(0)
    for _ in range(40):
        b = _random_batch(g, n, obs_dim, n_actions)
        a = head.act(b["obs"], b["next_mask"], eps)
        assert a.dtype == torch.int64 and a.shape == (n,)
        assert bool(b["next_mask"][torch.arange(n), a].all())
        q = head.q_values(b["obs"], b["next_mask"])
        assert bool(torch.isneginf(q[~b["next_mask"]]).all())
        assert bool(torch.isfinite(q[b["next_mask"]]).all())


def test_random_actions_uniform_over_valid() -> None:
    head = DQNHead(4, 6, DQNConfig(hidden=(8,)), seed=5)
    n = 24_000
    mask = torch.zeros(n, 6, dtype=torch.bool)
    mask[:, [0, 2, 3, 5]] = True
    a = head.act(torch.randn(n, 4), mask, 1.0)
    counts = torch.bincount(a, minlength=6)
    assert counts[1] == 0 and counts[4] == 0
    valid = counts[[0, 2, 3, 5]].float() / n
    assert bool((valid > 0.23).all() and (valid < 0.27).all()), counts
    # single-valid rows always pick that action; greedy too
    one = torch.zeros(10, 6, dtype=torch.bool)
    one[:, 4] = True
    assert head.act(torch.randn(10, 4), one, 1.0).eq(4).all()
    assert head.act(torch.randn(10, 4), one, 0.0).eq(4).all()


def test_act_rejects_rows_without_valid_action() -> None:
    head = DQNHead(2, 3, DQNConfig(hidden=(4,)))
    with pytest.raises(ValueError, match="valid action"):
        head.act(torch.zeros(2, 2), torch.tensor([[True, False, False], [False] * 3]), 0.0)


# ------------------------------------------------------------------------------------ target


def _set_linear(head: DQNHead, w_online: list, b_online: list, w_t: list, b_t: list) -> None:
    with torch.no_grad():
        head.net[0].weight.copy_(torch.tensor(w_online))
        head.net[0].bias.copy_(torch.tensor(b_online))
        head.target[0].weight.copy_(torch.tensor(w_t))
        head.target[0].bias.copy_(torch.tensor(b_t))


@pytest.mark.parametrize("double", [True, False])
def test_masked_double_dqn_target_by_hand(double: bool) -> None:
    # Linear Q-nets (hidden=()) on 2-d obs, 3 actions: Q(s) = W s + b.
    cfg = DQNConfig(hidden=(), sigma=0.5, reward_scale=2.0, double=double, batch_size=1)
    head = DQNHead(2, 3, cfg)
    # online Q(s'=[1, 0]) = [1, 3, 2]; target Q(s'=[1, 0]) = [10, 20, 30]
    _set_linear(head, [[1, 0], [3, 0], [2, 0]], [0, 0, 0], [[10, 0], [20, 0], [30, 0]], [0, 0, 0])
    s1 = [1.0, 0.0]
    next_obs = torch.tensor([s1] * 6)
    next_mask = torch.tensor(
        [
            [True, True, True],  # double: online argmax a=1 -> 20; plain: target argmax a=2 -> 30
            [True, False, True],  # double: a=2 (online 2 > 1) -> 30; plain: a=2 -> 30
            [True, False, False],  # only a=0 -> 10
            [False, False, False],  # no valid action -> bootstrap 0
            [True, True, True],  # terminal (discount 0) -> bootstrap 0
            [True, True, True],  # a two-slot transition: discount gamma^2 = 0.25
        ]
    )
    discount = torch.tensor([0.5, 0.5, 0.5, 0.5, 0.0, 0.25])
    reward = torch.tensor([1.0, -1.0, 0.5, 3.0, 4.0, 1.0])
    y = head.td_target(reward, next_obs, next_mask, discount)
    first = 20.0 if double else 30.0
    expected = torch.tensor(
        [2 * 1 + 0.5 * first, 2 * -1 + 0.5 * 30, 2 * 0.5 + 0.5 * 10, 2 * 3.0, 2 * 4.0,
         2 * 1 + 0.25 * first]
    )  # fmt: skip
    torch.testing.assert_close(y, expected)


def test_store_discount_is_gamma_to_the_steps() -> None:
    head = DQNHead(2, 2, DQNConfig(hidden=(), sigma=0.5, batch_size=1, buffer_size=8, warmup=1))
    n = 4
    head.store(
        torch.zeros(n, 2), torch.zeros(n, dtype=torch.int64), torch.zeros(n), torch.zeros(n, 2),
        torch.ones(n, 2, dtype=torch.bool), torch.tensor([False, False, True, False]),
        steps=torch.tensor([1, 3, 2, 2]),
    )  # fmt: skip
    got = head._replay.contents()["discount"]
    torch.testing.assert_close(got, torch.tensor([0.5, 0.125, 0.0, 0.25]))
    with pytest.raises(ValueError, match="steps"):
        head.store(
            torch.zeros(1, 2), torch.zeros(1, dtype=torch.int64), torch.zeros(1),
            torch.zeros(1, 2), torch.ones(1, 2, dtype=torch.bool), torch.tensor([False]),
            steps=torch.tensor([0]),
        )  # fmt: skip


def test_first_update_loss_by_hand() -> None:
    cfg = DQNConfig(hidden=(), sigma=0.5, batch_size=1, buffer_size=1, warmup=1, replay_ratio=1.0)
    head = DQNHead(2, 3, cfg)
    _set_linear(head, [[1, 0], [3, 0], [2, 0]], [0, 0, 0], [[10, 0], [20, 0], [30, 0]], [0, 0, 0])
    # Q(s=[0, 1], a=0) = 0; target = 1 + 0.5 * Q_t(s', argmax_online valid) = 1 + 0.5 * 20 = 11
    head.store(
        obs=torch.tensor([[0.0, 1.0]]),
        action=torch.tensor([0]),
        reward=torch.tensor([1.0]),
        next_obs=torch.tensor([[1.0, 0.0]]),
        next_mask=torch.tensor([[True, True, True]]),
        done=torch.tensor([False]),
    )
    out = head.update()
    assert out is not None
    assert out["loss"] == pytest.approx(11.0 - 0.5)  # Huber(delta=1) of error 11
    assert out["q_mean"] == pytest.approx(0.0)
    assert out["steps"] == 1.0


def test_hand_loss_matches_torchrl_dqnloss() -> None:
    head = DQNHead(6, 5, DQNConfig(**SMALL, reward_scale=0.5), seed=2)
    _fill(head, 8, 32)
    head.update(steps=20)  # online != target
    b = head._replay.sample(128)
    y = head.td_target(b["reward"], b["next_obs"], b["next_mask"], b["discount"])
    q = head.net(b["obs"]).gather(1, b["action"][:, None]).squeeze(1)
    ref = torchrl_reference_loss(head)(b)
    torch.testing.assert_close(F.huber_loss(q, y), ref)


# ------------------------------------------------------------------------------------ learning


def test_loss_decreases_on_fixed_dataset() -> None:
    obs_dim, n_actions = 8, 4
    cfg = DQNConfig(hidden=(64, 64), lr=1e-3, batch_size=128, buffer_size=512, warmup=512)
    head = DQNHead(obs_dim, n_actions, cfg, seed=0)
    g = torch.Generator().manual_seed(0)
    b = _random_batch(g, 512, obs_dim, n_actions)
    b["reward"] = 3.0 * b["obs"][torch.arange(512), b["action"]] + 1.0  # learnable reward
    head.store(**b)
    first = head.update(steps=1)
    assert first is not None
    for _ in range(198):
        head.update(steps=1)
    last = head.update(steps=1)
    assert last is not None
    assert last["loss"] < 0.5 * first["loss"], (first, last)
    assert head.n_updates == 200


def test_contextual_bandit_learns_optimal_masked_policy() -> None:
    # 4 states (one-hot), 4 actions; the best valid action differs per state, and in every
    # state a masked action would pay more than the best valid one.
    rewards = torch.tensor(
        [
            [1.0, 0.2, 5.0, 0.0],
            [0.0, 1.0, 0.3, 5.0],
            [5.0, 0.1, 0.0, 1.0],
            [0.3, 5.0, 1.0, 0.2],
        ]
    )
    masks = torch.tensor(
        [
            [True, True, False, True],
            [True, True, True, False],
            [False, True, True, True],
            [True, False, True, True],
        ]
    )
    best = rewards.masked_fill(~masks, -1e9).argmax(1)  # [0, 1, 3, 2]
    cfg = DQNConfig(
        hidden=(32,), lr=5e-3, batch_size=64, buffer_size=2048, warmup=128, replay_ratio=4.0,
    )  # fmt: skip
    head = DQNHead(4, 4, cfg, seed=7)
    g = torch.Generator().manual_seed(7)
    n = 16
    for step in range(500):
        s = torch.randint(0, 4, (n,), generator=g)
        obs = F.one_hot(s, 4).float()
        a = head.act(obs, masks[s], 1.0 - 0.95 * min(step / 300, 1.0))  # 1 -> 0.05 in 300
        assert bool(masks[s, a].all())
        r = rewards[s, a] + 0.1 * torch.randn(n, generator=g)
        head.store(obs, a, r, obs, masks[s], torch.ones(n, dtype=torch.bool))
        head.update()
    greedy = head.act(torch.eye(4), masks, 0.0)
    assert greedy.tolist() == best.tolist()
    q = head.q_values(torch.eye(4), masks)
    torch.testing.assert_close(q.max(1).values, rewards[torch.arange(4), best], atol=0.3, rtol=0)


# ------------------------------------------------------------------------------------ replay


@pytest.mark.parametrize("backend", BACKENDS)
def test_warmup_returns_none(backend: dict) -> None:
    head = _head(3, 2, {**SMALL, "warmup": 100, **backend})
    g = torch.Generator().manual_seed(0)
    for _ in range(9):
        head.store(**_random_batch(g, 10, 3, 2))
        assert head.update() is None
        assert head.update(steps=3) is None
    head.store(**_random_batch(g, 10, 3, 2))
    assert head.replay_size() == 100
    out = head.update()
    assert out is not None and out["steps"] == 1.0
    assert all(math.isfinite(v) for v in out.values())


def test_fractional_replay_ratio_schedule() -> None:
    # 0.96 samples per transition, batches of 32, 10 rows per store: 0.3 steps per store
    head = DQNHead(3, 2, DQNConfig(**{**SMALL, "warmup": 10, "replay_ratio": 0.96}))
    g = torch.Generator().manual_seed(0)
    steps = 0
    for _ in range(20):
        head.store(**_random_batch(g, 10, 3, 2))
        out = head.update()
        steps += 0 if out is None else int(out["steps"])
    assert steps == math.floor(0.3 * 20) == head.n_updates


@pytest.mark.parametrize("backend", BACKENDS)
def test_replay_bounded_keeps_newest(backend: dict) -> None:
    cap = 64
    head = _head(1, 2, {**SMALL, "batch_size": 8, "buffer_size": cap, **backend})
    ids = torch.arange(3 * cap, dtype=torch.float32)
    for chunk in ids.split(24):  # 24 does not divide 64: wraps mid-chunk
        k = chunk.numel()
        head.store(
            chunk[:, None], torch.zeros(k, dtype=torch.long), torch.zeros(k), chunk[:, None],
            torch.ones(k, 2, dtype=torch.bool), torch.zeros(k, dtype=torch.bool),
        )  # fmt: skip
    assert head.replay_size() == cap
    kept = head._replay.contents()["obs"][:, 0]
    assert kept.numel() == cap
    assert sorted(kept.tolist()) == ids[-cap:].tolist()
    # one oversized store keeps only its newest rows
    big = torch.arange(1000.0, 1000.0 + 2 * cap)
    k = big.numel()
    head.store(
        big[:, None], torch.zeros(k, dtype=torch.long), torch.zeros(k), big[:, None],
        torch.ones(k, 2, dtype=torch.bool), torch.zeros(k, dtype=torch.bool),
    )  # fmt: skip
    assert head.replay_size() == cap
    assert sorted(head._replay.contents()["obs"][:, 0].tolist()) == big[-cap:].tolist()


@pytest.mark.parametrize("device", DEVICES)
def test_backends_give_identical_training(device: str) -> None:
    outs = []
    for backend in ({"replay": "ring"}, {"replay": "torchrl"}):
        head = _head(4, 3, {**SMALL, "buffer_size": 100, **backend}, device=device, seed=11)
        g = torch.Generator().manual_seed(4)
        res = []
        for _ in range(12):
            head.store(**_random_batch(g, 20, 4, 3))
            res.append(head.update())
        outs.append((res, head.q_values(torch.ones(2, 4), torch.ones(2, 3, dtype=torch.bool))))
    assert outs[0][0] == outs[1][0]
    torch.testing.assert_close(outs[0][1], outs[1][1], rtol=0, atol=0)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_global_rng_untouched_and_seed_determinism(backend: dict, device: str) -> None:
    def run() -> tuple:
        head = _head(4, 3, {**SMALL, **backend}, device=device, seed=9)
        g = torch.Generator().manual_seed(2)
        acts, res = [], []
        for _ in range(6):
            b = _random_batch(g, 32, 4, 3)
            acts.append(head.act(b["obs"], b["next_mask"], 0.5))
            head.store(**b)
            res.append(head.update())
        return torch.cat(acts), res

    torch.manual_seed(123)
    state = torch.get_rng_state()
    cuda_state = torch.cuda.get_rng_state() if device == "cuda" else None
    a1, r1 = run()
    assert torch.equal(torch.get_rng_state(), state)
    if cuda_state is not None:
        assert torch.equal(torch.cuda.get_rng_state(), cuda_state)
    torch.manual_seed(999)  # a different global state must not matter
    a2, r2 = run()
    assert torch.equal(a1, a2) and r1 == r2


# ------------------------------------------------------------------------------------ checkpoint


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("backend", BACKENDS)
def test_checkpoint_round_trip(backend: dict, device: str) -> None:
    settings = {**SMALL, "replay_ratio": 1.6, **backend}
    head = _head(5, 4, settings, device=device, seed=1)
    _fill(head, 10, 16)
    for _ in range(10):
        head.update()
    buf = io.BytesIO()
    torch.save(head.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)

    other = _head(5, 4, settings, device=device, seed=12345)  # everything must come from `state`
    other.load_state_dict(state)
    g = torch.Generator().manual_seed(8)
    b = _random_batch(g, 64, 5, 4)
    torch.testing.assert_close(
        head.q_values(b["obs"], b["next_mask"]), other.q_values(b["obs"], b["next_mask"])
    )
    assert torch.equal(
        head.act(b["obs"], b["next_mask"], 0.5), other.act(b["obs"], b["next_mask"], 0.5)
    )
    assert other.replay_size() == head.replay_size() and other.steps_due() == head.steps_due()
    for h in (head, other):
        h.store(**b)
    r1, r2 = head.update(steps=3), other.update(steps=3)
    assert r1 is not None and r1 == r2
    torch.testing.assert_close(
        head.q_values(b["obs"], b["next_mask"]), other.q_values(b["obs"], b["next_mask"])
    )


def test_checkpoint_is_a_snapshot_and_replay_optional() -> None:
    head = DQNHead(3, 2, DQNConfig(**SMALL), seed=1)
    _fill(head, 6, 16)
    state = head.state_dict()
    w = state["net"]["0.weight"].clone()
    head.update(steps=5)
    assert torch.equal(state["net"]["0.weight"], w)  # not a live view
    light = head.state_dict(include_replay=False)
    assert "data" not in light["replay"]
    fresh = DQNHead(3, 2, DQNConfig(**SMALL), seed=2)
    fresh.load_state_dict(light)
    assert fresh.replay_size() == 0 and fresh.n_updates == head.n_updates


@pytest.mark.parametrize(
    ("obs_dim", "n_actions", "hidden", "field"),
    [(4, 2, (32, 32), "obs_dim"), (3, 5, (32, 32), "n_actions"), (3, 2, (16,), "hidden")],
)
def test_checkpoint_mismatch_names_field(
    obs_dim: int, n_actions: int, hidden: tuple, field: str
) -> None:
    state = DQNHead(3, 2, DQNConfig(**SMALL)).state_dict()
    other = DQNHead(obs_dim, n_actions, DQNConfig(**{**SMALL, "hidden": hidden}))
    with pytest.raises(ValueError, match=field):
        other.load_state_dict(state)


def test_checkpoint_buffer_size_mismatch_leaves_head_untouched() -> None:
    src = DQNHead(3, 2, DQNConfig(**SMALL), seed=1)
    _fill(src, 4, 16)
    src.update(steps=3)
    dst = DQNHead(3, 2, DQNConfig(**{**SMALL, "buffer_size": 256}), seed=2)
    before = _clone_params(dst)
    with pytest.raises(ValueError, match="buffer_size"):
        dst.load_state_dict(src.state_dict())
    assert all(torch.equal(a, b) for a, b in zip(before, _clone_params(dst)))
    dst.load_state_dict(src.state_dict(include_replay=False))  # networks only: fine
    assert all(torch.equal(a, b) for a, b in zip(_clone_params(src), _clone_params(dst)))


def _clone_params(head: DQNHead) -> list[torch.Tensor]:
    return [p.detach().clone() for p in head.net.parameters()]


def test_hard_target_update_every_k_steps() -> None:
    head = DQNHead(3, 2, DQNConfig(**SMALL, target_tau=1.0, target_update_every=3), seed=0)
    _fill(head, 5, 16)
    t0 = [p.clone() for p in head.target.parameters()]
    for step in range(1, 7):
        head.update(steps=1)
        online = list(head.net.parameters())
        target = list(head.target.parameters())
        if step % 3 == 0:
            assert all(torch.equal(t, o) for t, o in zip(target, online))
            t0 = [p.clone() for p in target]
        else:
            assert all(torch.equal(t, s) for t, s in zip(target, t0))
            assert not all(torch.equal(t, o) for t, o in zip(target, online))


def test_polyak_target_update() -> None:
    head = DQNHead(3, 2, DQNConfig(**SMALL, target_tau=0.25), seed=0)
    _fill(head, 5, 16)
    t0 = [p.clone() for p in head.target.parameters()]
    head.update(steps=1)
    for t, a, o in zip(head.target.parameters(), t0, head.net.parameters()):
        torch.testing.assert_close(t, 0.75 * a + 0.25 * o)


def test_dueling_head_is_value_plus_centred_advantage_per_row() -> None:
    """Q(s, a) = V(s) + A(s, a) - mean_a A(s, a), row by row: a batch gives each row's own
    values (no mean over the batch), and Q minus its mean over actions is A's."""
    from rldc.learners.dqn import _Dueling

    torch.manual_seed(0)
    net = _Dueling(5, 4, (8,))
    x = torch.randn(6, 5)
    q = net(x)
    for i in range(6):
        torch.testing.assert_close(q[i : i + 1], net(x[i : i + 1]))
    z = net.trunk(x)
    a = net.adv(z)
    torch.testing.assert_close(q - q.mean(-1, keepdim=True), a - a.mean(-1, keepdim=True))
    torch.testing.assert_close(q.mean(-1, keepdim=True), net.value(z))
