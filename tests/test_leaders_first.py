"""The leaders-first face (``RLDCTorchEnv(order="leaders_first")``, ``learner.order``): two env
steps a slot, the followers seeing their leaders' moves of the slot as the coordinator's do."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rldc.envs.modes import Features
from rldc.envs.torchrl import RLDCTorchEnv
from rldc.model.decisions import BY_ROLE
from rldc.model.scenario import Scenario
from rldc.sim.plan import leader_next_cell, with_plan

SC = Scenario(K=100, T=6)
FACE = {"obs": "features", "actions": "factored", "reward": "team", "invalid": "raise"}


def face(order: str, B: int = 3, seed: int = 4, **kw) -> RLDCTorchEnv:
    return RLDCTorchEnv(SC, batch_size=B, seed=seed, order=order, **{**FACE, **kw})


def sample(td, gen: torch.Generator) -> None:
    """A uniformly random valid action of every decision, written into ``td``."""
    for g, ds in BY_ROLE.items():
        for d in ds:
            m = td[g, d, "action_mask"].float()
            a = torch.multinomial(m.reshape(-1, m.shape[-1]), 1, generator=gen)
            td[g, d, "action"] = a.reshape(m.shape[:-1])


def side(env: RLDCTorchEnv) -> int:
    return env.sim.Gc if env.sim.sc.flat else env.sim.sc.G


def test_a_slot_is_two_steps_and_the_followers_see_the_leaders_moves() -> None:
    env = face("leaders_first")
    feats = Features(env.sim)
    gen = torch.Generator().manual_seed(0)
    td = env.reset()
    assert env.steps_per_slot == 2
    for _ in range(SC.T):
        obs, t = env.sim.observe(), env.sim.t
        lead0, fol0 = feats(obs)
        assert np.array_equal(td["leader", "observation"][..., : lead0.shape[-1]].numpy(), lead0)
        assert np.array_equal(td["follower", "observation"][..., :-1].numpy(), fol0)
        assert (td["leader", "observation"][..., -1] == 1).all()
        assert (td["follower", "observation"][..., -1] == 0).all()
        for d in BY_ROLE["follower"]:  # the idle group: action 0 only
            m = td["follower", d, "action_mask"]
            assert m[..., 0].all() and not m[..., 1:].any()
        sample(td, gen)
        er, lt = (td["leader", d, "action"].numpy() for d in ("er", "lt"))
        nxt = env.step(td)["next"]
        assert env.sim.t == t  # the slot is not played yet
        assert (nxt["follower", "reward"] == 0).all() and (nxt["ee"] == 0).all()
        pobs = with_plan(obs, leader_next_cell(obs, er, lt, side(env)))
        want = feats.encoder(pobs, role="follower")["dc"]
        assert np.array_equal(nxt["follower", "observation"][..., :-1].numpy(), want)
        assert not np.array_equal(want, fol0)  # the plan changes what the followers read
        assert (nxt["follower", "observation"][..., -1] == 1).all()
        assert (nxt["leader", "observation"][..., -1] == 0).all()
        F = lead0.shape[-1]  # the leaders: their slot features, then what they chose
        assert np.array_equal(nxt["leader", "observation"][..., :F].numpy(), lead0)
        assert not td["leader", "observation"][..., F:-1].any()  # nothing held at stage 0
        start = F
        for d in BY_ROLE["leader"]:
            n = SC.action_counts[d]
            block = nxt["leader", "observation"][..., start : start + n]
            want_1h = torch.nn.functional.one_hot(td["leader", d, "action"], n).float()
            assert torch.equal(block, want_1h), d
            start += n
        assert start == nxt["leader", "observation"].shape[-1] - 1
        for d in BY_ROLE["follower"]:
            assert torch.equal(nxt["follower", d, "action_mask"],
                               torch.as_tensor(obs[f"mask_{d}"]))  # fmt: skip
        for d in BY_ROLE["leader"]:
            m = nxt["leader", d, "action_mask"]
            assert m[..., 0].all() and not m[..., 1:].any()
        td = nxt
        sample(td, gen)
        for d in BY_ROLE["leader"]:  # ignored at the followers' step
            td["leader", d, "action"] = torch.zeros_like(td["leader", d, "action"])
        nxt = env.step(td)["next"]
        assert env.sim.t == t + 1
        assert torch.allclose(nxt["ee"], torch.as_tensor(env.sim.slot_record["ee"]).float()
                              .reshape(-1, 1))  # fmt: skip
        td = nxt
    assert bool(td["done"].all())


def test_the_slots_are_the_simultaneous_faces_for_the_same_actions() -> None:
    """The staging changes what the followers read, not the dynamics: the same actions give
    the same slots as on the one-step face."""
    one, two = face("simultaneous"), face("leaders_first")
    gen = torch.Generator().manual_seed(1)
    a, b = one.reset(), two.reset()
    for _ in range(SC.T):
        sample(a, gen)
        for d in BY_ROLE["leader"]:
            b["leader", d, "action"] = a["leader", d, "action"]
        b = two.step(b)["next"]
        for d in BY_ROLE["follower"]:
            b["follower", d, "action"] = a["follower", d, "action"]
        a, b = one.step(a)["next"], two.step(b)["next"]
        assert torch.equal(a["follower", "reward"], b["follower", "reward"])
        for k in ("leader_cell", "follower_cell", "leader_of"):
            assert np.array_equal(one.sim.observe()[k], two.sim.observe()[k])


def test_a_masked_leader_action_raises_at_the_leaders_step() -> None:
    from rldc.envs.modes import InvalidActionError

    env = face("leaders_first", B=1)
    td = env.reset()
    sample(td, torch.Generator().manual_seed(0))
    td["leader", "er", "action"][0, 0] = 0  # stay: the LT move is checked
    m = td["leader", "lt", "action_mask"][0, 0]
    assert not m.all()  # a leader starts at the lattice's edge: a move off it is masked
    td["leader", "lt", "action"][0, 0] = int(torch.nonzero(~m)[0])
    with pytest.raises(InvalidActionError, match="leader_0"):
        env.step(td)
    assert env.sim.t == 0


@pytest.mark.parametrize(
    ("kw", "key"),
    [({"order": "followers_first"}, "order"), ({"order": "leaders_first", "obs": "printed"}, "obs"),
     ({"order": "leaders_first", "actions": "flat"}, "actions"),
     ({"order": "leaders_first", "reward": "decisions"}, "reward")],
)  # fmt: skip
def test_bad_face_options_name_the_key(kw, key) -> None:
    opts = {**FACE, **kw}
    with pytest.raises(ValueError, match=rf"^{key}="):
        RLDCTorchEnv(SC, batch_size=1, seed=0, **opts)


def test_the_policy_acts_as_the_faces_agents_would() -> None:
    """HeadsPolicy(order=leaders_first), the evaluated policy, is the argmax of the heads on the
    face's two steps: leaders on the first, followers on the second given the leaders' moves."""
    from rldc.learners.torchrl_parts import HeadsPolicy, head_mlp, heads

    env = face("leaders_first", B=2, seed=9)
    torch.manual_seed(0)
    nets = {(g, d): head_mlp(env, g, env.full_action_spec[g, d, "action"].space.n, [16])
            for g, d in heads(env)}  # fmt: skip
    pol = HeadsPolicy(env.sim, nets, "cpu", order="leaders_first")
    td = env.reset()
    for _ in range(3):
        obs = env.sim.observe()
        got, _ = pol.act(obs)
        with torch.no_grad():
            for g in ("leader", "follower"):  # the face's two steps, in order
                for d in BY_ROLE[g]:
                    q = nets[g, d](td[g, "observation"])
                    q = q.masked_fill(~td[g, d, "action_mask"], -torch.inf)
                    td[g, d, "action"] = q.argmax(-1)
                    assert np.array_equal(got[d], q.argmax(-1).numpy())
                td = env.step(td)["next"]


def test_the_learners_discount_a_slot_by_sigma() -> None:
    from rldc.learners.mappo import MAPPOConfig, build_mappo
    from rldc.learners.qmix import QMIXConfig, build_qmix

    for order, root in (("simultaneous", 1.0), ("leaders_first", 0.5)):
        env = face(order, B=1, state=True)
        q = QMIXConfig(sigma=0.81, order=order)
        loss = build_qmix(env, q)[-1]
        assert float(loss.value_estimator.gamma) == pytest.approx(0.81**root)
        m = MAPPOConfig(sigma=0.81, gae_lambda=0.64, order=order)
        gae = build_mappo(env, m)[3]["leader"]
        assert float(gae.gamma) == pytest.approx(0.81**root)
        assert float(gae.lmbda) == pytest.approx(0.64**root)


@pytest.mark.parametrize("kind", ["qmix", "mappo"])
def test_old_runs_keep_their_fingerprint_and_a_bad_order_is_one_line(kind: str) -> None:
    from rldc.run.config import ConfigError, complete, validate
    from rldc.run.rundir import run_meta

    c = complete({"learner": {"kind": kind}})
    old = {**c, "learner": {k: v for k, v in c["learner"].items() if k != "order"}}
    staged = {**c, "learner": {**c["learner"], "order": "leaders_first"}}
    fp = [run_meta(x)["fingerprint"] for x in (c, old, staged)]
    assert c["learner"]["order"] == "simultaneous" and fp[0] == fp[1] != fp[2]
    with pytest.raises(ConfigError) as err:
        validate(complete({"learner": {"kind": kind, "order": "both"}}))
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("learner.order='both': must be one of")


@pytest.mark.parametrize("order", ["simultaneous", "leaders_first"])
def test_a_rollout_counts_slots_and_reports_the_slots_efficiency(order: str) -> None:
    """A unit of a leaders_first run is twice the env steps of its env-slots; its budget and
    its logged E^effi are of the played slots (the followers' steps), not of the half steps."""
    from rldc.run.config import complete, validate
    from rldc.run.loop import make_trainer

    c = complete({"env": {"M": 2, "N": 4, "K": 60, "W": 900.0}, "learner": {
        "kind": "qmix", "mixer": "vdn", "order": order, "hidden": [8], "warmup": 0,
        "batch_size": 8}, "train": {"slots": 5, "episodes": 2, "batch_envs": 2},
        "eval": {"episodes": 0}})  # fmt: skip
    validate(c)
    tr = make_trainer(c, "cpu")
    seen, logged = [], []
    update = tr.update
    tr.update = lambda batch, u: (seen.append(batch.clone()), update(batch, u))[1]

    class Ctx:
        def log(self, step, scalars):
            logged.append(scalars)

    shown = tr.step(Ctx())
    (batch,) = seen
    s = 2 if order == "leaders_first" else 1
    assert batch.shape == (2, 5 * s) and tr.global_step == 2 * 5
    played = (
        batch["follower", "observation"][..., 0, -1] == 1
        if s == 2
        else torch.ones(2, 5, dtype=bool)
    )
    want = float(batch["next", "ee"][played].mean())
    assert shown["ee"] == pytest.approx(want) and logged[-1]["charts/ee_episode"] == shown["ee"]
    assert want > 0


def test_a_reset_of_no_environment_between_the_two_steps_keeps_the_followers_view() -> None:
    from tensordict import TensorDict

    env = face("leaders_first", B=2)
    td = env.reset()
    sample(td, torch.Generator().manual_seed(3))
    nxt = env.step(td)["next"]
    # the face's own _reset (EnvBase.reset fills the entries of the environments it does not
    # reset from its input instead)
    keep = env._reset(TensorDict({"_reset": torch.zeros(2, 1, dtype=torch.bool)}, batch_size=[2]))
    for g in ("leader", "follower"):
        assert torch.equal(keep[g, "observation"], nxt[g, "observation"])
        for d in BY_ROLE[g]:
            assert torch.equal(keep[g, d, "action_mask"], nxt[g, d, "action_mask"])


def test_the_state_after_the_leaders_step_says_what_they_chose() -> None:
    """Two leader actions that plan the same cells (they differ in AP only) lead to different
    states: the followers' step's TD target or value reads the leaders' choice."""
    env = face("leaders_first", B=1, state=True)
    td = env.reset()
    sample(td, torch.Generator().manual_seed(5))
    td["leader", "er", "action"][:] = 0
    a, b = td.clone(), td.clone()
    m = td["leader", "ap", "action_mask"][0, 0]
    a["leader", "ap", "action"][0, 0] = int(torch.nonzero(m)[0])
    b["leader", "ap", "action"][0, 0] = int(torch.nonzero(m)[-1])
    sa = env.step(a)["next"]
    env._stage = 0  # the same slot again: the leaders' step only moved the stage
    sb = env.step(b)["next"]
    assert torch.equal(sa["follower", "observation"], sb["follower", "observation"])
    assert not torch.equal(sa["state"], sb["state"])
