"""``learner=distilled``: fitted heads (a ``heads.pt``, as ``learner=expert`` writes in its run
directory) played by the app. Their evaluation equals the expert run's own evaluation of the same
heads (the same seeds and streams, another code path: the expert's policy against the app's
factory); bad heads settings fail with the key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rldc.learners.distilled import DistilledConfig
from rldc.run.config import ConfigError, validate
from rldc.run.experiment import evaluate_run, train


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> dict[str, Path]:
    """Two one-round expert runs on the tiny scenario (env=tiny, train.slots=10), evaluated by
    themselves on evaluation episodes 0-1 at margin 0: LT + FT heads (with the rule block), and
    an LT ensemble of 3 members; and a hand-made LT head without the rule block."""
    import torch

    from rldc.envs.features import FeatureEncoder
    from rldc.learners.distilled import AdvantageHead
    from rldc.model.scenario import Scenario
    from rldc.sim.simulator import Simulator

    root = tmp_path_factory.mktemp("distil")
    runs = {"ltft": {"decisions": ["lt", "ft"]}, "ens": {"decisions": ["lt"], "members": 3}}
    for name, extra in runs.items():
        cfg = {"env": {"M": 2, "N": 4, "K": 60, "W": 900.0}, "train": {"slots": 10},
               "learner": {"kind": "expert", "rounds": 1, "layouts": 2, "shard": 2,
                           "label_slots": 2, "mc": 2, "horizon": 2, "epochs": 2,
                           "margins": [0.0], **extra},
               "eval": {"episodes": 2}, "progress": "off", "tensorboard": False}  # fmt: skip
        train(cfg, root / name)
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=10)
    enc = FeatureEncoder(Simulator(sc, batch_size=1, seed=0))
    (root / "norule").mkdir()
    head = AdvantageHead(enc.dims["lt"], sc.action_counts["lt"], 8, seed=0, rule=False)
    torch.save({"lt": head.state_dict()}, root / "norule" / "heads.pt")
    return {**{k: root / k for k in runs}, "norule": root / "norule"}


def _own(run: Path, key: str = "eval_ee") -> list[float]:
    return json.loads((run / "summary.json").read_text())[key]


@pytest.mark.parametrize("run, learn", [("ltft", ("lt", "ft")), ("ens", ("lt",))])
def test_app_evaluation_equals_the_expert_runs(make_cfg, fitted, tmp_path, run, learn) -> None:
    """The app's evaluation of the heads (margin 0: their argmax) equals the expert's; at an
    unreachable margin (learner.explore.anchor) it is greedy's. The evaluation follows a training
    episode, so it also catches heads that change in training (update must learn nothing), and
    the app's inputs missing the rule block (or adding it to a head fitted without), and an
    ensemble read back as one of its members."""
    heads = fitted[run]
    over = [f"learner.heads={heads / 'heads.pt'}", *(f"algo.{d}=learn" for d in learn)]
    c = validate(make_cfg("algo=distilled", "learner=distilled", "train.episodes=1",
                          "eval.every=1", *over))  # fmt: skip
    summary = train(c, tmp_path / "run")
    np.testing.assert_allclose(summary["eval_ee"], _own(heads), rtol=1e-12)
    greedy = _own(heads, "greedy_ee")
    assert not np.allclose(summary["eval_ee"], greedy)  # the heads changed something
    c = validate(make_cfg("algo=distilled", "learner=distilled", "train.episodes=1",
                          "eval.every=1", "learner.explore.anchor=1e12", *over))  # fmt: skip
    np.testing.assert_allclose(train(c, tmp_path / "anchored")["eval_ee"], greedy, rtol=1e-12)
    # rldc-eval of the saved run plays the same heads again
    ev = evaluate_run(tmp_path / "run", episodes=2)["eval_ee"]
    np.testing.assert_allclose(ev, _own(heads), rtol=1e-12)


@pytest.mark.parametrize(
    "override, match",
    [
        (
            "learner.heads=/no/such/heads.pt",
            r"learner\.heads='/no/such/heads\.pt': must be an "
            "existing heads\\.pt",
        ),
        (
            "algo.dc=learn",
            r"algo\.dc='learn': must be a rule: learner\.heads holds heads of "
            r"\['ft', 'lt'\] only",
        ),
        (
            "algo.lt=greedy algo.ft=greedy",
            r"algo\.ft='greedy': must be learn: learner=distilled "
            "needs a learned decision",
        ),
        ("env.C=12", r"learner\.heads=.*head 'lt' reads \d+ inputs; this scenario's lt features"),
    ],
)
def test_bad_heads_settings_refused_with_the_key(make_cfg, fitted, override, match) -> None:
    path = fitted["ltft"] / "heads.pt"
    with pytest.raises(ConfigError, match=match):
        validate(make_cfg("algo=distilled", "learner=distilled", f"learner.heads={path}",
                          "algo.ft=learn", *override.split()))  # fmt: skip


def test_heads_setting_required_and_file_checked(make_cfg, tmp_path) -> None:
    with pytest.raises(ValueError, match=r"heads='': must be the path of a heads\.pt"):
        DistilledConfig()
    junk = tmp_path / "heads.pt"
    junk.write_text("not a torch file")
    with pytest.raises(ConfigError, match=r"learner\.heads=.*: not a heads\.pt "):
        validate(make_cfg("algo=distilled", "learner=distilled", f"learner.heads={tmp_path}"))


def test_algo_distilled_needs_the_distilled_learner(make_cfg) -> None:
    with pytest.raises(
        ConfigError, match=r"learner='tabular': must be distilled or dqfd with algo="
    ):
        validate(make_cfg("algo=distilled"))


def test_heads_path_saved_absolute(make_cfg, fitted, monkeypatch) -> None:
    """A relative learner.heads (or a run directory) is saved as the file's absolute path, so a
    saved run reads the same file from any working directory."""
    monkeypatch.chdir(fitted["ltft"].parent)
    c = validate(make_cfg("algo=distilled", "learner=distilled", "learner.heads=ltft"))
    assert c["learner"]["heads"] == str((fitted["ltft"] / "heads.pt").resolve())


def test_heads_on_rules_are_not_read_and_the_rule_flag_is_kept(fitted, tmp_path) -> None:
    """Only learned decisions' inputs get the rule block (an FT head on its rule is unused);
    the rule flag saved with a head decides its width (a head recorded as reading the rule block
    but as wide as the features alone is refused)."""
    import torch

    from rldc.learners.distilled import AdvantageHead, DistilledFactory, load_heads
    from rldc.model.decisions import decisions_of
    from rldc.model.scenario import Scenario
    from rldc.sim.simulator import Simulator

    heads = load_heads(fitted["ltft"] / "heads.pt")
    assert heads["lt"].rule is True and load_heads(fitted["norule"])["lt"].rule is False
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=10)
    sim = Simulator(sc, batch_size=1, seed=0)
    f = DistilledFactory(DistilledConfig(heads=str(fitted["ltft"] / "heads.pt")))
    f(decisions_of(sc)["lt"], sim)  # LT learned, FT on its rule
    x = f.state_fn(sim.reset(seed=0), sim)
    dims = f.encoder(sim).dims
    assert x["lt"].shape[-1] == dims["lt"] + sc.action_counts["lt"] + 1
    assert x["ft"].shape[-1] == dims["ft"]
    bad = AdvantageHead(dims["lt"], sc.action_counts["lt"], 8, rule=True)
    torch.save({"lt": bad.state_dict()}, tmp_path / "heads.pt")
    g = DistilledFactory(DistilledConfig(heads=str(tmp_path / "heads.pt")))
    with pytest.raises(ValueError, match=r"head 'lt' reads \d+ inputs"):
        g(decisions_of(sc)["lt"], sim)
