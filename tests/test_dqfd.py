"""``learner=dqfd``: DQN heads started from a ``learner=expert`` run's heads and fine-tuned by TD
with its labels as demonstrations. The start plays the expert's argmax; the demonstrations are
the planner's choices (hand-computed); the large-margin loss by hand; a zero weight is plain TD;
a resumed run is the uninterrupted one; bad settings fail with the key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rldc.learners.deep import DQNConfig
from rldc.learners.dqfd import DQfDConfig, DQfDFactory, demonstrations
from rldc.learners.expert import LABELS, load_labels, save_labels
from rldc.run.config import ConfigError, validate
from rldc.run.experiment import train


@pytest.fixture(scope="module")
def start(tmp_path_factory) -> Path:
    """A one-round expert run on the tiny scenario (LT and FT learned): heads.pt, labels.npz."""
    root = tmp_path_factory.mktemp("dqfd")
    cfg = {"env": {"M": 2, "N": 4, "K": 60, "W": 900.0}, "train": {"slots": 10},
           "learner": {"kind": "expert", "rounds": 1, "layouts": 2, "shard": 2,
                       "label_slots": 3, "mc": 2, "horizon": 2, "epochs": 2, "hidden": 16,
                       "margins": [0.0], "decisions": ["lt", "ft"]},
           "eval": {"episodes": 2}, "progress": "off", "tensorboard": False}  # fmt: skip
    train(cfg, root / "expert")
    return root / "expert"


def _over(start: Path, *extra: str) -> list[str]:
    return ["learner=dqfd", "algo=distilled", "algo.ft=learn", f"learner.start={start}",
            "learner.hidden=[16,16]", "learner.warmup=10", "learner.batch_size=8",
            "learner.buffer_size=200", "eval.every=1", *extra]  # fmt: skip


def test_demonstrations_are_the_planners_choices_by_hand() -> None:
    """Per agent-slot: the best valid action whose gain is > 0 and > 2 SE, else greedy's; rows
    without a valid action dropped; inputs are the features then the rule block."""
    g = np.array([[[0.0, 5.0, 9.0]], [[0.0, 3.0, np.nan]], [[0.0, -1.0, -2.0]],
                  [[np.nan, np.nan, np.nan]], [[0.0, 4.0, 6.0]]])  # fmt: skip
    s = np.array([[[0.0, 1.0, 5.0]], [[0.0, 1.0, 0.0]], [[0.0, 0.1, 0.1]], [[0.0, 0.0, 0.0]],
                  [[0.0, 1.0, 1.0]]])  # fmt: skip
    m = np.array([[[1, 1, 1]], [[1, 1, 0]], [[1, 1, 1]], [[0, 0, 0]], [[1, 0, 1]]], dtype=bool)
    a = np.array([[0], [0], [2], [1], [0]])
    x = np.arange(5, dtype=np.float32).reshape(5, 1, 1)
    r = np.full((5, 1, 2), 7.0, dtype=np.float32)
    X, A, M = demonstrations({"x": x, "r": r, "g": g, "s": s, "m": m, "a": a})
    # row 0: action 2 has 9 < 2 x 5, action 1 has 5 > 2 x 1 -> 1; row 1: 3 > 2 -> 1;
    # row 2: no gain -> greedy's 2; row 3: no valid action, dropped; row 4: action 1 masked -> 2
    assert A.tolist() == [1, 1, 2, 2]
    assert X.tolist() == [[0, 7, 7], [1, 7, 7], [2, 7, 7], [4, 7, 7]]
    assert M.tolist() == [[1, 1, 1], [1, 1, 0], [1, 1, 1], [1, 0, 1]]


def test_the_large_margin_loss_by_hand() -> None:
    """J_E = max_a [Q(s, a) + l [a != a_E]] - Q(s, a_E), over the valid actions only."""
    from rldc.learners.dqn import DQNHead

    head = DQNHead(2, 3, DQNConfig(hidden=[4, 4], batch_size=2, buffer_size=2, warmup=0))
    obs = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    q = head.net(obs).detach()
    mask = torch.tensor([[True, True, True], [True, False, True]])
    head.set_demos(obs, torch.tensor([0, 2]), mask, weight=1.0, margin=0.5)
    want = [max(q[0, 0].item(), q[0, 1].item() + 0.5, q[0, 2].item() + 0.5) - q[0, 0].item(),
            max(q[1, 0].item() + 0.5, q[1, 2].item()) - q[1, 2].item()]  # fmt: skip
    got = head.demo_loss(torch.tensor([0, 1])).item()
    assert got == pytest.approx(np.mean(want), rel=1e-6)
    with pytest.raises(ValueError, match="masked in its own row"):
        head.set_demos(obs, torch.tensor([0, 1]), mask, weight=1.0, margin=0.5)
    with pytest.raises(ValueError, match="margin"):
        head.set_demos(obs, torch.tensor([0, 2]), mask, weight=1.0, margin=0.0)


def test_demos_alone_teach_the_demonstrated_action() -> None:
    """Gradient steps on the demonstrations alone (no reward signal: every reward 0) make the
    demonstrated action the argmax on the demonstrated states."""
    from rldc.learners.dqn import DQNHead

    cfg = DQNConfig(hidden=[32, 32], batch_size=16, buffer_size=64, warmup=0, lr=1e-2)
    head = DQNHead(4, 4, cfg, seed=3)
    obs = torch.rand(32, 4, generator=torch.Generator().manual_seed(0))
    a = obs.argmax(1)  # a demonstrator the network can represent
    mask = torch.ones(32, 4, dtype=torch.bool)
    head.set_demos(obs, a, mask, weight=1.0, margin=0.8)
    head.store(obs, a, torch.zeros(32), obs, mask, torch.zeros(32, dtype=torch.bool))
    before = (head.q_values(obs, mask).argmax(1) == a).float().mean().item()
    out = head.update(steps=300)
    after = (head.q_values(obs, mask).argmax(1) == a).float().mean().item()
    assert before < 0.5 and after == 1.0 and out["demo_loss"] >= 0.0


def test_labels_file_round_trips_and_bad_files_fail(tmp_path: Path) -> None:
    cols = {c: np.arange(6, dtype=np.float32).reshape(2, 1, 3) for c in ("x", "r", "g", "s")}
    cols["m"] = np.ones((2, 1, 3), dtype=bool)
    cols["a"] = np.zeros((2, 1), dtype=np.int64)
    save_labels([{"lt": cols}, {"lt": cols}], tmp_path / LABELS)
    back = load_labels(tmp_path / LABELS)
    assert set(back) == {"lt"} and back["lt"]["x"].shape == (4, 1, 3)
    np.testing.assert_array_equal(back["lt"]["m"][2:], cols["m"])
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    for path, match in ((tmp_path / "none.npz", "no such labels file"),
                        (tmp_path / "bad.npz", "not a labels file")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            load_labels(path)


def test_the_start_plays_the_expert_argmax(make_cfg, start, tmp_path) -> None:
    """The heads start as the expert's: the evaluation before any training (eval_history's
    first point) equals the expert run's own evaluation at margin 0; the demonstrations are
    the expert's LT and FT labels; training moves the heads."""
    summary = train(validate(make_cfg(*_over(start), "train.episodes=1")), tmp_path / "run")
    own = json.loads((start / "summary.json").read_text())
    assert summary["eval_history"][0][1] == pytest.approx(np.mean(own["eval_ee"]), rel=1e-12)
    factory = DQfDFactory(DQfDConfig(hidden=[16, 16], start=str(start)), lambda d: 0)
    assert set(factory.labels) == {"lt", "ft"}
    from rldc.run.checkpoint import load_checkpoint

    heads = torch.load(start / "heads.pt", weights_only=True)
    learners = load_checkpoint(tmp_path / "run" / "checkpoint.pt")[1]["coordinator"]["learners"]
    for d in ("lt", "ft"):
        net = learners[d]["head"]["net"]
        assert learners[d]["head"]["counters"]["n_updates"] > 0
        assert not torch.equal(net["4.weight"], heads[d]["net"]["4.weight"])


def test_zero_weight_is_plain_td_from_the_start(make_cfg, start, tmp_path) -> None:
    """demo_weight=0 and demo_weight>0 differ (the demonstrations act), and demo_weight=0 is the
    same run whether or not the labels are loaded (the demonstrations' draws touch no other
    stream)."""
    runs = {}
    for name, w in (("td", "0"), ("demo", "1.0")):
        c = validate(make_cfg(*_over(start, f"learner.demo_weight={w}"), "train.episodes=2"))
        runs[name] = train(c, tmp_path / name)["eval_ee"]
    assert runs["td"] != runs["demo"]
    from rldc.learners.dqn import DQNHead

    cfg = DQNConfig(hidden=[8], batch_size=4, buffer_size=16, warmup=0)
    a, b = DQNHead(2, 2, cfg, seed=1), DQNHead(2, 2, cfg, seed=1)
    obs, mask = torch.rand(8, 2), torch.ones(8, 2, dtype=torch.bool)
    b.set_demos(obs, torch.zeros(8, dtype=torch.long), mask, weight=0.0, margin=0.8)
    for h in (a, b):
        h.store(obs, torch.ones(8, dtype=torch.long), torch.rand(8, generator=torch.Generator()
                .manual_seed(5)), obs, mask, torch.zeros(8, dtype=torch.bool))  # fmt: skip
        h.update(steps=5)
    for k, v in a.net.state_dict().items():
        assert torch.equal(v, b.net.state_dict()[k])


def test_resumed_run_matches_an_uninterrupted_one(make_cfg, start, tmp_path) -> None:
    over = _over(start, "learner.explore.decay=0")
    full = train(validate(make_cfg(*over, "train.episodes=2")), tmp_path / "full")
    train(validate(make_cfg(*over, "train.episodes=1")), tmp_path / "part")
    again = validate(make_cfg(*over, "train.episodes=2", f"train.resume={tmp_path / 'part'}"))
    resumed = train(again, tmp_path / "part")
    assert resumed["eval_ee"] == full["eval_ee"]


@pytest.mark.parametrize(
    "extra, match",
    [
        (
            ["learner.start=/no/such/run"],
            r"learner\.start='/no/such/run': must be a "
            "learner=expert run directory holding heads\\.pt",
        ),
        (["learner.demo_weight=-1"], r"learner\.demo_weight=-1(\.0)?: must be >= 0"),
        (["learner.demo_margin=0"], r"learner\.demo_margin=0(\.0)?: must be > 0"),
        (["learner.dueling=true"], r"learner\.dueling=True: must be false"),
        (
            ["algo.dc=learn"],
            r"algo\.dc='learn': must be a rule: learner\.start holds heads "
            r"of \['ft', 'lt'\] only",
        ),
        (
            ["learner.hidden=[32,32]"],
            r"learner\.hidden=\[32, 32\]: must be the expert heads' "
            r"widths \[16, 16\]",
        ),
        (["env.C=12"], r"learner\.start=.*head 'lt' reads \d+ inputs .* fitted on another"),
    ],
)
def test_bad_settings_refused_with_the_key(make_cfg, start, extra, match) -> None:
    with pytest.raises(ConfigError, match=match):
        validate(make_cfg(*_over(start), *extra))


def test_a_start_without_labels_needs_a_zero_weight(make_cfg, start, tmp_path) -> None:
    import shutil

    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copyfile(start / "heads.pt", bare / "heads.pt")
    with pytest.raises(ConfigError, match=r"learner\.start=.*holding labels\.npz when "
                       "demo_weight > 0"):  # fmt: skip
        validate(make_cfg(*_over(bare)))
    c = validate(make_cfg(*_over(bare, "learner.demo_weight=0")))
    assert c["learner"]["start"] == str(bare.resolve())


def test_export_start_writes_the_runs_labels(start, tmp_path) -> None:
    """A start directory made from a run's checkpoint holds the labels the run wrote itself."""
    from rldc.analysis.expert import export_start

    out = export_start(start, tmp_path / "s")
    a, b = load_labels(out / LABELS), load_labels(start / LABELS)
    for d in ("lt", "ft"):
        for c, v in b[d].items():
            np.testing.assert_array_equal(a[d][c], v)
    assert (out / "heads.pt").read_bytes() == (start / "heads.pt").read_bytes()
    with pytest.raises(ValueError, match="exists"):
        export_start(start, out)


def test_a_built_head_starts_as_the_expert_in_both_nets_with_its_settings(start) -> None:
    """Online and target nets are the expert head's weights; the demonstrations are the labels'
    planner choices with the configured weight and margin."""
    from rldc.learners.distilled import load_heads
    from rldc.model.decisions import decisions_of
    from rldc.model.scenario import Scenario
    from rldc.sim.simulator import Simulator

    sc = Scenario(M=2, N=4, K=60, W=900.0, T=10)
    sim = Simulator(sc, batch_size=1, seed=0)
    cfg = DQfDConfig(hidden=[16, 16], start=str(start), demo_weight=0.3, demo_margin=0.6)
    learner = DQfDFactory(cfg, lambda d: 0)(decisions_of(sc)["lt"], sim)
    h, expert = learner.head, load_heads(start)["lt"].net.state_dict()
    for k, v in expert.items():
        assert torch.equal(h.net.state_dict()[k], v) and torch.equal(h.target.state_dict()[k], v)
    assert (h.demo_weight, h.demo_margin) == (0.3, 0.6)
    x, a, _ = demonstrations(load_labels(start / LABELS)["lt"])
    assert torch.equal(h._demo["action"], torch.from_numpy(a)) and h._demo["obs"].shape == x.shape


def test_bad_labels_and_ensembles_are_refused_before_a_run(make_cfg, start, tmp_path) -> None:
    """A corrupt labels.npz, or an ensemble head, fails validation in one line (nothing run)."""
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(start, bad)
    (bad / LABELS).write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match=r"learner\.start=.*not a labels file"):
        validate(make_cfg(*_over(bad)))
    heads = torch.load(start / "heads.pt", weights_only=True)
    heads["lt"]["members"] = [heads["lt"]["net"]]
    torch.save(heads, bad / "heads.pt")
    with pytest.raises(ConfigError, match=r"learner\.start=.*an ensemble of 2 networks"):
        validate(make_cfg(*_over(bad, "learner.demo_weight=0")))


def test_off_rule_of_a_flat_head_is_zero_and_plays_greedy(start, tmp_path) -> None:
    """A head predicting the same gain for every action leaves every tie to greedy's rule: no
    agent-slot off the rule, and greedy's E^effi on the same episodes (the expert run's own
    greedy evaluation); the expert's fitted head does leave the rule."""
    import shutil

    from rldc.analysis.expert import off_rule

    flat = tmp_path / "flat"
    flat.mkdir()
    shutil.copyfile(start / "config.json", flat / "config.json")
    heads = torch.load(start / "heads.pt", weights_only=True)
    for sd in heads.values():
        sd["net"] = {k: torch.zeros_like(v) for k, v in sd["net"].items()}
    torch.save(heads, flat / "heads.pt")
    own = json.loads((start / "summary.json").read_text())
    out = off_rule(flat, episodes=2)
    assert out["off_rule"] == 0.0 and out["ee"] == pytest.approx(np.mean(own["greedy_ee"]))
    assert off_rule(start, episodes=2)["off_rule"] > 0.0
