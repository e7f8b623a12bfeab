"""The training loop learns what it should: rewards by hand, a spy learner through the
coordinator, the epsilon schedule, evaluation isolation, Algorithm 1's information order."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from rldc.algos.coordinator import DECISIONS, GUIDE_RULES, Coordinator
from rldc.algos.rules import RULES
from rldc.learners.base import ExploreConfig
from rldc.model import rewards as R
from rldc.model.scenario import Scenario
from rldc.run.experiment import train
from rldc.run.seeds import train_seed
from rldc.sim.plan import leader_next_cell, planned_cells, with_plan
from rldc.sim.simulator import MOVES, Simulator

SC = Scenario()


# ------------------------------------------------------------------ rewards by hand
def hand_record() -> dict[str, np.ndarray]:
    """2 leaders, uneven swarms (f0, f1 -> L0; f2 -> L1); L1 returns; L0 computes half of what
    f0 and f1 delegated (4 of 8 Mbit)."""
    xi, fL, fF = SC.xi, SC.f_L, SC.f_F
    task_L = np.array([[4e6, 0.0]])
    task_F = np.array([[10e6, 0.0, 5e6]])
    rec = {
        "delta": np.array([[[True, True, False], [False, False, True]]]),
        "eps": np.array([[False, True]]),
        "qos_violated": np.array([False]),
        "task_L": task_L,
        "task_F": task_F,
        "bits_to_L": np.array([[6e6, 2e6, 0.0]]),
        "t_dele": np.array([[[1.0, 0.5], [0.25, 0.0], [0.0, 0.0]]]),
        "e_comp_L": xi * fL**2 * task_L,
        "e_pro_L": np.array([[3000.0, 0.0]]),
        "e_ret_L": np.array([[0.0, 900.0]]),
        "e_comp_F": xi * fF**2 * task_F,
        "e_pro_F": np.array([[2000.0, 2100.0, 2200.0]]),
    }
    tx = SC.p_F * np.array([1.5, 0.25, 0.0])
    energy = rec["e_comp_L"].sum() + 3000 + 900 + rec["e_comp_F"].sum() + 6300
    if SC.count_delegation_tx:
        energy += tx.sum()
    rec["ee"] = np.array([(4e6 + 15e6) / energy])
    return rec


def test_every_reward_by_hand() -> None:
    rec = hand_record()
    xi, fL, fF, pF = SC.xi, SC.f_L, SC.f_F, SC.p_F
    tx = pF * np.array([1.5, 0.25, 0.0])
    eF = xi * fF**2 * np.array([10e6, 0.0, 5e6])
    eL0 = xi * fL**2 * 4e6
    share = np.array([3e6, 1e6, 0.0])  # leader 0 computed half of each follower's 6 + 2 Mbit
    np.testing.assert_allclose(R.leader_share(rec)[0], share)
    foll = (np.array([10e6, 0.0, 5e6]) + share) / (
        eF + np.array([2000.0, 2100.0, 2200.0]) + tx + xi * fL**2 * share
    )
    swarm = np.array(
        [
            (4e6 + 10e6) / (eL0 + 3000 + eF[0] + 2000 + tx[0] + eF[1] + 2100 + tx[1]),
            5e6 / (900 + eF[2] + 2200 + tx[2]),
        ]
    )
    paper = {
        "er": [0.0, 1.0],  # eps, (11) holds
        "lt": [(4e6 + 10e6) / (eL0 + 3000), 5e6 / 900.0],
        "dc": [rec["ee"][0]] * 3,
        "ft": np.array([10e6, 0.0, 5e6]) / (tx + eF + np.array([2000.0, 2100.0, 2200.0])),
        "td": [
            (10e6 + 4e6) / (tx[0] + eF[0] + eL0),
            (0.0 + 4e6) / (tx[1] + eF[1] + eL0),
            (5e6 + 0.0) / (tx[2] + eF[2] + 0.0),
        ],
    }
    aligned = {"er": swarm, "lt": swarm, "dc": foll, "ft": foll, "td": foll}
    team = {d: [rec["ee"][0]] * n for d, n in (("er", 2), ("lt", 2), ("dc", 3), ("ft", 3),
                                                ("td", 3))}  # fmt: skip
    for group, want in (("paper", paper), ("aligned", aligned), ("team", team)):
        ap = R.APReward(1, 2, SC.kappa, R.GROUPS[group]["ap"])
        got = R.decision_rewards(rec, SC, R.GROUPS[group], ap)
        for d, w in want.items():
            np.testing.assert_allclose(got[d][0], w, rtol=1e-12, err_msg=f"{group}.{d}")
    # (11) violated: every leader's printed r^ER is -10
    rec["qos_violated"] = np.array([True])
    np.testing.assert_array_equal(R.reward_er(rec)[0], [-10.0, -10.0])


def test_td_printed_reading_by_hand() -> None:
    """rewards.td=printed, eq. (22)'s double sum over leaders m and types c, on the hand record
    (C = 2): the own leader's terms carry its tasks and the delegation's transmit time per
    type; another leader's terms are Task_F / (xi f_F^2 Task_F) = 1 / (xi f_F^2), or 0 for a
    follower that computed nothing. Catches a sum over the wrong axes, a sign or a swapped
    operand in the terms (mutation survivors: only the swarm reading was checked by hand)."""
    rec = hand_record()
    xi, fL, fF, pF = SC.xi, SC.f_L, SC.f_F, SC.p_F
    eL0, eF0, eF2 = xi * fL**2 * 4e6, xi * fF**2 * 10e6, xi * fF**2 * 5e6
    other = 1.0 / (xi * fF**2)
    want = [
        sum((10e6 + 4e6) / (pF * t + eF0 + eL0) for t in (1.0, 0.5)) + 2 * other,
        sum(4e6 / (pF * t + eL0) for t in (0.25, 0.0)) + 0.0,
        2 * other + 2 * (5e6 / eF2),
    ]
    np.testing.assert_allclose(R.reward_td(rec, SC, "printed")[0], want, rtol=1e-12)
    with pytest.raises(ValueError, match="rewards.td='team'"):
        R.reward_td(rec, SC, "team")


def test_ap_reward_across_a_return() -> None:
    k = SC.kappa
    slot1 = {"task_L": np.array([[4e6, 0.0]]), "eps": np.array([[False, True]])}
    slot2 = {"task_L": np.array([[2e6, 3e6]]), "eps": np.array([[True, False]])}
    cum = R.APReward(1, 2, k, "cumulative")
    since = R.APReward(1, 2, k, "since_placement")
    np.testing.assert_allclose(cum.observe(slot1)[0], [4e6 / k, 0.0])
    np.testing.assert_allclose(since.observe(slot1)[0], [4e6 / k, 0.0])
    np.testing.assert_allclose(cum.observe(slot2)[0], [6e6 / k, 3e6 / k])
    np.testing.assert_allclose(since.observe(slot2)[0], [6e6 / k, 3e6 / k])
    slot3 = {"task_L": np.array([[1e6, 1e6]]), "eps": np.array([[False, False]])}
    np.testing.assert_allclose(cum.observe(slot3)[0], [7e6 / k, 4e6 / k])
    np.testing.assert_allclose(since.observe(slot3)[0], [1e6 / k, 4e6 / k])  # L0 returned


def test_unknown_reward_mode_is_one_clear_error() -> None:
    with pytest.raises(ValueError, match=r"rewards\.dc='bogus'"):
        R.check_modes({**R.GROUPS["paper"], "dc": "bogus"})


# ------------------------------------------------------------------ spy learner
class Spy:
    """Records every act/update call; acts from a per-call script, else the first valid."""

    def __init__(self, name: str, script: list[np.ndarray] | None = None) -> None:
        self.name, self.script = name, list(script or [])
        self.acts: list[dict[str, Any]] = []
        self.updates: list[dict[str, Any]] = []

    def act(self, state, mask, epsilon):
        a = self.script.pop(0) if self.script else np.argmax(mask, axis=-1)
        a = np.asarray(a, dtype=np.int64).reshape(mask.shape[:2])
        self.acts.append({"state": np.array(state), "action": a.copy(), "mask": mask.copy()})
        return a

    def update(self, state, action, reward, next_state, next_mask, active, done, steps=None):
        self.updates.append(
            {"state": np.array(state), "action": np.array(action), "reward": np.array(reward),
             "next_state": np.array(next_state), "active": np.array(active), "done": done,
             "steps": None if steps is None else np.array(steps)}
        )  # fmt: skip
        return {}

    def size(self) -> int:
        return 0

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, d: dict) -> None:
        pass


def tiny_sim(**kw) -> Simulator:
    sc = Scenario(M=2, N=4, K=60, W=900.0, T=3, **kw)
    return Simulator(sc, batch_size=1, seed=0)


def spy_coordinator(sim, scripts: dict[str, list] | None = None, rewards: str = "paper"):
    spies: dict[str, Spy] = {}

    def factory(decision, s):
        spies[decision.name] = Spy(decision.name, (scripts or {}).get(decision.name))
        return spies[decision.name]

    coord = Coordinator(
        sim, {d: "learn" for d in DECISIONS}, factory, rng=np.random.default_rng(0),
        rewards=rewards,
    )  # fmt: skip
    return coord, spies


def play(sim, coord, slots: int, seed: int = 1) -> list[dict]:
    obs = sim.reset(seed=seed)
    coord.reset()
    recs = []
    for t in range(slots):
        actions, states = coord.act(obs, 0.0)
        rec = sim.step(actions)
        nxt = sim.observe()
        coord.update(obs, states, actions, rec, nxt, done=t == slots - 1)
        recs.append(rec)
        obs = nxt
    return recs


def test_forced_return_er_learns_the_executed_return_and_ap_lt_activity() -> None:
    sim = tiny_sim()
    obs = sim.reset(seed=1)
    sim.energy = np.array([[1.0, sim.sc.E_max]])  # leader 0 must return
    sim.refresh()
    coord, spies = spy_coordinator(sim, {"er": [np.array([[0, 0]])]})  # both choose "stay"
    coord.reset()
    obs = sim.observe()
    assert not obs["mask_er"][0, 0, 0]
    actions, states = coord.act(obs, 0.0)
    rec = sim.step(actions)
    coord.update(obs, states, actions, rec, sim.observe(), done=True)
    assert rec["eps"][0].tolist() == [True, False]
    er = spies["er"].updates[0]
    assert er["action"][0].tolist() == [1, 0]  # the executed choice: leader 0 returned
    assert er["active"][0].tolist() == [True, True]
    ap = spies["ap"].updates[0]  # cumulative AP: learned on the return slot only
    assert ap["active"][0].tolist() == [True, False]
    lt = spies["lt"].updates[0]
    assert not lt["active"][0, 0]  # a returning leader's LT did not happen
    assert lt["active"][0, 1] == rec["executed_lt"][0, 1]
    assert all(u["done"] is False for s in spies.values() for u in s.updates)  # time limit


def test_ft_is_not_learned_on_a_dc_switch_and_followers_update_one_slot_late() -> None:
    sim = tiny_sim()
    obs = sim.reset(seed=1)
    lo = obs["leader_of"][0]
    mask_dc = obs["mask_dc"][0]
    n = next(i for i in range(sim.N) if mask_dc[i, 1 - lo[i]])  # a follower free to switch
    dc = lo.copy()
    dc[n] = 1 - lo[n]
    coord, spies = spy_coordinator(sim, {"dc": [dc[None]]})
    coord.reset()
    actions, states = coord.act(obs, 0.0)
    rec = sim.step(actions)
    coord.update(obs, states, actions, rec, sim.observe(), done=False)
    assert rec["dc_switch"][0, n]
    assert spies["ft"].updates == []  # completed at the next act, when its next state is known
    obs2 = sim.observe()
    coord.act(obs2, 0.0)
    ft = spies["ft"].updates[0]
    assert not ft["active"][0, n] and ft["active"][0].tolist() == rec["executed_ft"][0].tolist()
    assert spies["dc"].updates[0]["active"][0, n]  # the switch itself took effect
    # FT's next state is the follower state of the next act (with that slot's leader plan)
    np.testing.assert_array_equal(ft["next_state"], spies["ft"].acts[1]["state"])


def test_states_handed_to_learners_are_this_slots_and_read_only() -> None:
    """Every slot, the states each learner acts on and learns from are the state function of
    that slot's observation, recomputed here without the coordinator's cache (update's next
    state is the next slot's), and they are read-only (several learners share them). Catches
    a stale cache (states of an earlier slot) and writable shared states (mutation
    survivors)."""
    from rldc.algos.states import printed_states

    sim = Simulator(Scenario(M=2, N=4, K=60, W=900.0, T=4), batch_size=1, seed=0)
    coord, spies = spy_coordinator(sim)
    obs = sim.reset(seed=1)
    coord.reset()
    seen = []
    for t in range(4):
        actions, states = coord.act(obs, 0.0)
        seen.append(printed_states(obs, sim, "leader"))
        for d in ("er", "lt"):
            np.testing.assert_array_equal(spies[d].acts[t]["state"], seen[t][d], err_msg=f"{d} {t}")
            with pytest.raises(ValueError, match="read-only"):
                states[d][...] = 0
        rec = sim.step(actions)
        nxt = sim.observe()
        coord.update(obs, states, actions, rec, nxt, done=t == 3)
        obs = nxt
    assert seen[0]["lt"].tobytes() != seen[1]["lt"].tobytes()  # the states do change
    for t in range(3):
        np.testing.assert_array_equal(spies["lt"].updates[t]["next_state"], seen[t + 1]["lt"])


def test_td_inactive_while_the_leader_is_away() -> None:
    sim = tiny_sim()
    obs = sim.reset(seed=1)
    stay = obs["leader_of"].copy()
    coord, spies = spy_coordinator(sim, {"er": [np.array([[1, 0]])], "dc": [stay]})  # L0 returns
    coord.reset()
    actions, states = coord.act(obs, 0.0)
    rec = sim.step(actions)
    coord.update(obs, states, actions, rec, sim.observe(), done=True)
    td = spies["td"].updates[0]
    away = obs["leader_of"][0] == 0
    assert not td["active"][0][away].any() and td["active"][0][~away].all()


def test_deferred_ap_spans_k_slots() -> None:
    sim = tiny_sim()
    sim.sc = sim.sc  # T = 3
    # leader 0 returns at slots 0 and 2: the placement of slot 0 is rewarded at slot 2, k = 2
    er = [np.array([[1, 0]]), np.array([[0, 0]]), np.array([[1, 0]])]
    coord, spies = spy_coordinator(sim, {"er": er}, rewards="aligned")
    play(sim, coord, 3)
    ups = spies["ap"].updates
    first = ups[0]
    assert first["active"][0].tolist() == [True, False] and first["steps"][0, 0] == 2
    final = ups[-1]  # the episode's end: the slot-2 placement, 1 slot, reward 0
    assert final["steps"][0, 0] == 1 and final["reward"][0, 0] == 0.0


def test_deferred_ap_transition_is_the_placement_and_its_tasks_through_the_coordinator() -> None:
    """since_placement; leader 0 returns at slots 1 and 4 of T = 6 (leader 1 never) and installs
    placements 5 and 7; the other decisions follow greedy (episode seed 13: leader 0 computes
    1, 0, 2, 0, 0, 1 tasks). At slot 4 AP learns the slot-1 placement (its state and action),
    the tasks of slots 2-4 (2, not the episode's 3), the next state of slot 4 and k = 3; at the
    episode's end the slot-4 placement, the task of slot 5, k = 2. Catches a span counted
    from the wrong slot, the pending state or action not stored, the placement's tasks not
    reset at a return, and the next state of the wrong slot (mutation survivors of the
    shorter test above, whose placement is at slot 0 and tasks are 0)."""
    T = 6
    sim = Simulator(Scenario(M=2, N=4, K=60, W=900.0, T=T), batch_size=1, seed=0)
    stay, ret, keep = np.array([[0, 0]]), np.array([[1, 0]]), np.array([[0, 0]])
    scripts = {"er": [stay, ret, stay, stay, ret, stay],
               "ap": [keep, np.array([[5, 0]]), keep, keep, np.array([[7, 0]]), keep]}  # fmt: skip
    spies: dict[str, Spy] = {}

    def factory(decision, s):
        spies[decision.name] = Spy(decision.name, scripts[decision.name])
        return spies[decision.name]

    sources = {**GUIDE_RULES, "er": "learn", "ap": "learn"}
    coord = Coordinator(sim, sources, factory, rng=np.random.default_rng(0), rewards="aligned")
    recs = play(sim, coord, T, seed=13)
    states = [a["state"] for a in spies["ap"].acts]  # what AP acted on, slot by slot
    assert len(states) == T
    assert [bool(r["eps"][0, 0]) for r in recs] == [False, True, False, False, True, False]
    assert not any(r["eps"][0, 1] for r in recs)
    tasks = np.array([r["task_L"][0, 0] for r in recs]) / sim.sc.kappa
    np.testing.assert_allclose(tasks, [1, 0, 2, 0, 0, 1])  # the episode this test is about
    mid, end = spies["ap"].updates
    assert mid["active"][0].tolist() == [True, False] and mid["done"] is False
    assert mid["steps"][0, 0] == 3 and mid["action"][0, 0] == 5
    np.testing.assert_array_equal(mid["state"][0, 0], states[1][0, 0])
    np.testing.assert_allclose(mid["reward"][0, 0], 2.0)
    np.testing.assert_array_equal(mid["next_state"][0, 0], states[4][0, 0])
    assert end["active"][0].tolist() == [True, False] and end["done"] is False
    assert end["steps"][0, 0] == 2 and end["action"][0, 0] == 7
    np.testing.assert_array_equal(end["state"][0, 0], states[4][0, 0])
    np.testing.assert_allclose(end["reward"][0, 0], 1.0)


# ------------------------------------------------------------------ Algorithm 1 order
def test_leader_plan_is_where_the_leaders_go() -> None:
    rng = np.random.default_rng(3)
    sim = Simulator(Scenario(M=3, N=9, K=100, T=20), batch_size=8, seed=2)
    obs = sim.reset(seed=2)
    for _ in range(20):
        acts = {k: np.argmax(rng.random(m.shape) * m, axis=-1) for k, m in
                ((k[5:], v) for k, v in obs.items() if k.startswith("mask_"))}  # fmt: skip
        acts["er"] = (rng.random(acts["er"].shape) < 0.1).astype(np.int64)
        plan = leader_next_cell(obs, acts["er"], acts["lt"], sim.sc.G)
        assert ((plan >= 0) & (plan < sim.sc.G)).all()
        rec = sim.step(acts)
        moved = rec["executed_lt"]
        nxt = sim.observe()
        # every leader that moved is where the plan said; a planned move that did not happen
        # was lost to a conflict or a stuck leader (counted in the record)
        np.testing.assert_array_equal(nxt["leader_cell"][moved], plan[moved])
        same = (plan == obs["leader_cell"]).all(axis=-1)
        assert not (moved & same).any()
        obs = nxt


def test_anticipating_greedy_ft_scores_the_cells_of_the_next_grid() -> None:
    sim = tiny_sim()
    obs = sim.reset(seed=1)
    lt = np.zeros((1, 2), dtype=np.int64)
    ok = obs["mask_lt"][0, :, 0]  # +x where allowed
    plan = leader_next_cell(obs, np.zeros((1, 2), np.int64), lt, sim.sc.G)
    pobs = with_plan(obs, plan)
    code, cell = planned_cells(pobs, sim.L)
    for n in range(sim.N):
        m = obs["leader_of"][0, n]
        assert code[0, n] == (0 if ok[m] else 4)
        want = (obs["leader_cell"][0, m] + MOVES[0] * ok[m]) * sim.L + obs["follower_off"][0, n]
        np.testing.assert_array_equal(cell[0, n], want)
    # the rule picks the densest neighbour of the landing cell among the valid moves
    devices = np.zeros_like(obs["cell_devices"])
    n = 0
    target = cell[0, n] + MOVES[np.flatnonzero(obs["mask_ft"][0, n])[0]]
    devices[0, target[0] * sim.Gc + target[1]] = 50
    pobs["cell_devices"] = devices
    a = RULES["ft"]["greedy"](sim, pobs, np.random.default_rng(0))
    assert (cell[0, n] + MOVES[a[0, n]] == target).all()


# ------------------------------------------------------------------ schedule, seeds
def test_epsilon_over_a_fraction_of_the_budget() -> None:
    ex = ExploreConfig(epsilon_start=1.0, epsilon=0.1, decay=0.5)
    assert ex.epsilon_at(0, 1000) == 1.0
    assert ex.epsilon_at(250, 1000) == pytest.approx(0.55)
    assert ex.epsilon_at(500, 1000) == pytest.approx(0.1)
    assert ex.epsilon_at(999, 1000) == pytest.approx(0.1)
    assert ExploreConfig(epsilon_start=1.0, epsilon=0.1, decay=0.0).epsilon_at(0, 1000) == 0.1


def test_training_seeds_differ_by_episode() -> None:
    seeds = [train_seed(0, e) for e in range(50)] + [train_seed(1, e) for e in range(50)]
    assert len(set(seeds)) == 100


# ------------------------------------------------------------------ evaluation isolation
def _final_learners(path: Path) -> dict:
    from rldc.run.checkpoint import load_checkpoint

    _, payload = load_checkpoint(path / "checkpoint.pt")
    return payload


@pytest.mark.parametrize("learner", ["tabular", "dqn"])
def test_evaluation_never_changes_training(make_cfg, tmp_path: Path, learner: str) -> None:
    over = [f"learner={learner}", "train.episodes=4", "tensorboard=false"]
    if learner == "dqn":
        over += ["learner.hidden=[16]", "learner.warmup=10", "learner.batch_size=8",
                 "learner.buffer_size=500", "device=cpu"]  # fmt: skip
    a = train(make_cfg(*over, "eval.every=1"), tmp_path / "a")
    b = train(make_cfg(*over, "eval.every=4"), tmp_path / "b")
    assert a["eval_ee"] == b["eval_ee"]  # the final evaluation of the same policy
    ca, cb = _final_learners(tmp_path / "a"), _final_learners(tmp_path / "b")
    assert ca["rngs"] == cb["rngs"]
    for d, la in ca["coordinator"]["learners"].items():
        lb = cb["coordinator"]["learners"][d]
        if learner == "tabular":
            for ta, tb in zip(la["tables"], lb["tables"]):
                for k in ta:
                    np.testing.assert_array_equal(ta[k], tb[k])
        else:
            for k, v in la["head"]["net"].items():
                torch.testing.assert_close(v, lb["head"]["net"][k], rtol=0, atol=0)
            assert torch.equal(la["head"]["act_rng"], lb["head"]["act_rng"])
            assert la["head"]["counters"] == lb["head"]["counters"]


def test_record_and_unseen_logging(make_cfg, tmp_path: Path) -> None:
    from rldc.run.writers import read_metrics_csv

    train(make_cfg("train.episodes=2", "eval.every=1", "tensorboard=false"), tmp_path)
    csv = read_metrics_csv(tmp_path / "metrics.csv")
    for tag in ("record/e_pro_F_J", "record/requests", "record/captured", "record/return_rate",
                "record/delegation_rate", "record/refused", "record/captured_per_server",
                "record/share_computed", "executed/ft", "eval_record/return_rate",
                "eval_unseen/unseen_ft", "unseen/unseen_ft"):  # fmt: skip
        assert tag in csv, tag
    unseen = csv["eval_unseen/unseen_lt"][0][1]
    assert unseen == 1.0  # the untrained policy: every state is new
    assert all(0.0 <= v <= 1.0 for _, v in csv["record/return_rate"])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(summary["eval_wall_s"]) == len(summary["eval_history"]) == 3


def test_record_scalars_recomputed_per_environment() -> None:
    from rldc.algos.rules import random_actions
    from rldc.run.metrics import RecordMeans, record_scalars

    sim = Simulator(Scenario(M=2, N=4, K=200, W=900.0), batch_size=3, seed=4)
    sim.reset(seed=4)
    rng = np.random.default_rng(4)
    means = RecordMeans(sim.sc.kappa)
    recs = [sim.step(random_actions(sim, rng, p_return=0.3)) for _ in range(4)]
    for rec in recs:
        means.add(rec)
    got = record_scalars(recs[-1], sim.sc.kappa)
    rec = recs[-1]
    per_env = [
        {
            "record/requests": sum(1 for x in rec["requests"][b] if x >= 0),
            "record/captured": sum(
                1 for x, s in zip(rec["requests"][b], rec["served_by"][b]) if x >= 0 and s >= 0
            ),
            "record/e_pro_F_J": sum(rec["e_pro_F"][b]),
            "record/e_ret_L_J": sum(rec["e_ret_L"][b]),
            "record/return_rate": sum(rec["eps"][b]) / sim.M,
            "record/computed_tasks": rec["tasks"][b] / sim.sc.kappa,
        }
        for b in range(3)
    ]
    for key in per_env[0]:
        assert got[key] == pytest.approx(np.mean([e[key] for e in per_env]), rel=1e-12), key
    ep = means.means(serving_uavs=sim.N)
    assert ep["record/captured_per_server"] == pytest.approx(ep["record/captured"] / sim.N)
    cap = ep["record/captured"]
    assert ep["record/share_computed"] == pytest.approx(ep["record/computed_tasks"] / cap)


def test_guide_replaces_learned_actions_by_the_rule_and_evaluation_ignores_it() -> None:
    from rldc.algos.coordinator import GUIDE_RULES

    sim = tiny_sim()
    obs = sim.reset(seed=1)
    coord, spies = spy_coordinator(sim)
    coord.reset()
    rule_rng = np.random.default_rng(0)
    coord.rng = np.random.default_rng(0)
    guided, _ = coord.act(obs, 0.0, guide=1.0)
    # with guide 1 every learned decision is the greedy rule's action (rules drawn in order)
    for d in ("er", "ap", "lt"):
        want = RULES[d][GUIDE_RULES[d]](sim, obs, rule_rng)
        rule_rng.random(want.shape)  # the guide's own draw
        np.testing.assert_array_equal(guided[d], want, err_msg=d)
    coord.rng = np.random.default_rng(0)
    plain, _ = coord.act(obs, 0.0, guide=0.0)
    for d in DECISIONS:  # guide 0: the learner's own (the spy's first valid action)
        np.testing.assert_array_equal(plain[d], spies[d].acts[-1]["action"], err_msg=d)
    ex = ExploreConfig(guide=1.0, decay=0.5)
    assert ex.guide_at(0, 100) == 1.0 and ex.guide_at(25, 100) == 0.5
    assert ex.guide_at(50, 100) == 0.0 and ExploreConfig(decay=0.5).guide_at(0, 100) == 0.0


def test_the_guide_is_the_greedy_algorithm() -> None:
    """GUIDE_RULES (the guide, the greedy heuristic) is algo=greedy."""
    from omegaconf import OmegaConf

    from rldc.algos.coordinator import GUIDE_RULES
    from rldc.cli.train import CONFIG_DIR, compose_config

    for algo in ("greedy", "distilled", "rollout"):  # they select the rules, none restates them
        text = (Path(CONFIG_DIR) / "algo" / f"{algo}.yaml").read_text()
        rules = ("er:", "ap:", "dc:", "ft:", "td:")
        assert not any(line.startswith(rules) for line in text.splitlines())
    greedy = OmegaConf.to_container(compose_config(["algo=greedy"]).algo)
    assert GUIDE_RULES == {d: greedy[d] for d in DECISIONS}
