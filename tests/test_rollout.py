"""rldc.algos.rollout: the batched rollout planner copies the state exactly, scores candidates
against a batch-1 oracle, uses common random numbers, never touches the real environment and
proposes only valid changes of the decided decisions; scripts/rollout_headroom.py runs."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from rldc.algos.coordinator import GUIDE_RULES, Coordinator
from rldc.algos.rollout import DECIDED, CommonDraws, RolloutPlanner, load_state
from rldc.analysis.decomposition import RoleMeans
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator

from .conftest import load_script

SC = Scenario(M=2, N=4, K=60, W=900.0, T=6)


def _setup(slots: int = 2):
    sim = Simulator(SC, batch_size=1, seed=0)
    obs = sim.reset(seed=3)
    greedy = Coordinator(sim, dict(GUIDE_RULES), None, rng=np.random.default_rng(1))
    for _ in range(slots):  # leave the start state: energies, requests, placements move
        a, _ = greedy.act(obs, 0.0)
        sim.step(a)
        obs = sim.observe()
    actions, _ = greedy.act(obs, 0.0)
    return sim, greedy, obs, actions


def _state(sim: Simulator) -> dict:
    keep = {k: copy.deepcopy(v) for k, v in vars(sim).items() if k not in ("tab", "sc", "st")}
    slots = [n for n in type(sim.st).__slots__ if hasattr(sim.st, n)]  # the phases' caches too
    keep.update({f"st.{n}": copy.deepcopy(getattr(sim.st, n)) for n in slots})
    keep["rng"] = sim.rng.bit_generator.state
    return keep


def test_load_state_makes_every_row_step_like_the_source() -> None:
    sim, _, obs, actions = _setup()
    dst = Simulator(SC, batch_size=3, seed=9)
    load_state(dst, sim)
    got = dst.observe()
    for k, v in obs.items():
        for r in range(3):
            np.testing.assert_array_equal(got[k][r], v[0], err_msg=k)
    req = np.random.default_rng(0).integers(-1, SC.C, size=(1, SC.K))
    ref = copy.deepcopy(sim).step(actions, requests=req)
    rec = dst.step({k: np.repeat(v, 3, 0) for k, v in actions.items()}, np.repeat(req, 3, 0))
    for k in ("ee", "energy", "tasks", "e_pro_L", "e_comp_F", "E_remain", "task_F"):
        for r in range(3):
            np.testing.assert_array_equal(rec[k][r], ref[k][0], err_msg=k)


def test_common_draws_repeat_each_future_for_every_candidate() -> None:
    u = CommonDraws(np.random.default_rng(0), 2).random((6, 3))
    np.testing.assert_array_equal(u[0::2], np.repeat(u[:1], 3, 0))  # future 0 rows
    np.testing.assert_array_equal(u[1::2], np.repeat(u[1:2], 3, 0))
    assert not np.array_equal(u[0], u[1])
    with pytest.raises(ValueError, match="multiple"):
        CommonDraws(np.random.default_rng(0), 4).random((6, 3))


def test_one_slot_gains_equal_a_batch_one_oracle() -> None:
    sim, greedy, obs, actions = _setup()
    pl = RolloutPlanner(sim, greedy, horizon=1, mc=3)
    g = pl.gains(sim, obs, actions)
    req, _ = pl._futures(sim, 1)

    def value(acts: dict) -> np.ndarray:
        return np.array([copy.deepcopy(sim).step(acts, req[j, :1])["ee"][0] for j in range(3)])

    v0 = value(actions)
    for d in DECIDED:
        mask = obs[f"mask_{d}"][0]
        assert np.isnan(g.mean[d][~mask]).all(), d
        assert (g.mean[d][np.arange(mask.shape[0]), actions[d][0]] == 0.0).all(), d
        for i, a in zip(*np.nonzero(mask)):
            if a == actions[d][0, i]:
                continue
            trial = {k: v.copy() for k, v in actions.items()}
            trial[d][0, i] = a
            diff = value(trial) - v0
            np.testing.assert_allclose(g.mean[d][i, a], diff.mean(), rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(g.se[d][i, a], diff.std(ddof=1) / np.sqrt(3), atol=1e-9)


def test_rollouts_are_paired_repeatable_and_leave_the_real_environment() -> None:
    sim, greedy, obs, actions = _setup()
    before = _state(sim)
    pl = RolloutPlanner(sim, greedy, horizon=3, mc=2)
    a = pl.gains(sim, obs, actions)
    v = pl.last_values
    # masked candidates play the base action: with common random numbers their rows equal it
    filled = np.concatenate([~obs[f"mask_{d}"][0][i, :].compress(
        np.arange(obs[f"mask_{d}"].shape[-1]) != actions[d][0, i]) for d in DECIDED
        for i in range(obs[f"mask_{d}"].shape[1])])  # fmt: skip
    assert filled.any()
    np.testing.assert_array_equal(v[1:][filled], np.repeat(v[:1], filled.sum(), 0))
    b = pl.gains(sim, obs, actions)
    for d in DECIDED:
        np.testing.assert_array_equal(a.mean[d], b.mean[d])
    after = _state(sim)
    for k in before:
        if isinstance(before[k], np.ndarray):
            np.testing.assert_array_equal(after[k], before[k], err_msg=k)
    assert after["rng"] == before["rng"] and after["t"] == before["t"]


def test_improvements_are_the_best_significant_valid_changes() -> None:
    sim, greedy, obs, actions = _setup()
    out, changed, g = RolloutPlanner(sim, greedy, horizon=2, mc=3).improve(sim, obs, actions)
    assert set(out) == set(actions)
    for d, a in out.items():
        assert a.shape == actions[d].shape and a.dtype == actions[d].dtype
        chosen = np.take_along_axis(obs[f"mask_{d}"], a[..., None], axis=-1)[..., 0]
        assert chosen.all(), d
        moved = a[0] != actions[d][0]
        if d not in DECIDED:
            assert not moved.any(), f"{d} is left to its rule"
            continue
        assert moved.sum() == changed[d]
        m, se = g.mean[d], g.se[d]
        sig = np.where((m > 0) & (m > 2 * se), m, -np.inf)
        for i in range(a.shape[1]):
            if moved[i]:
                assert sig[i, a[0, i]] == sig[i].max() > 0
            else:
                assert not np.isfinite(sig[i]).any()


def test_planner_refuses_bad_settings() -> None:
    sim, greedy, _, _ = _setup(0)
    with pytest.raises(ValueError, match="mc=1"):
        RolloutPlanner(sim, greedy, mc=1)
    with pytest.raises(ValueError, match="horizon=0"):
        RolloutPlanner(sim, greedy, horizon=0)
    with pytest.raises(ValueError, match="only"):
        RolloutPlanner(sim, greedy, decisions=("er",))
    with pytest.raises(ValueError, match="batch_size=2"):
        RolloutPlanner(Simulator(SC, batch_size=2, seed=0), greedy)


def test_headroom_script_runs_an_episode() -> None:
    mod = load_script("rollout_headroom")
    roles = RoleMeans(SC)
    ee, changed = mod.episode(SC, 0, True, horizon=2, mc=2, roles=roles)
    assert np.isfinite(ee) and ee > 0 and set(changed) == set(DECIDED)


def test_the_futures_ranking_is_hidden_estimated_or_drawn() -> None:
    sim, greedy, obs, actions = _setup()
    rng = np.random.default_rng(0)
    known = RolloutPlanner(sim, greedy, popularity="known")._ranking(sim, rng)
    np.testing.assert_array_equal(known, sim.popularity[0])
    est = RolloutPlanner(sim, greedy, popularity="estimated")._ranking(sim, rng)
    req = sim.slot_record["requests"][0]
    counts = np.bincount(req[req >= 0], minlength=SC.C)
    assert sorted(est) == list(range(SC.C))
    assert (np.diff(counts[est]) <= 0).all()  # most requested type first
    drawn = [RolloutPlanner(sim, greedy, popularity="unknown")._ranking(sim, rng) for _ in range(3)]
    assert all(sorted(d) == list(range(SC.C)) for d in drawn)
    assert not all(np.array_equal(drawn[0], d) for d in drawn[1:])
    with pytest.raises(ValueError, match="popularity='hidden'"):
        RolloutPlanner(sim, greedy, popularity="hidden")


def test_cell_positions_keep_the_counts_and_forget_the_positions() -> None:
    """positions="cell": every row's devices lie in the small cell the real device is counted in
    (so every row's cell counts equal the observation's), the futures differ from each other and
    from the exact positions, the draw is redone for a new episode only, and the real
    environment is untouched. Catches a planner that copies exact positions (what the option
    claims not to read) or redraws devices in other cells."""
    sim, greedy, obs, actions = _setup()
    before = sim.device_pos.copy()
    planner = RolloutPlanner(sim, greedy, horizon=2, mc=3, positions="cell")
    planner.gains(sim, obs, actions)
    b = planner.batch
    np.testing.assert_array_equal(sim.device_pos, before)
    np.testing.assert_array_equal(b.device_cell, np.repeat(sim.device_cell, b.B, axis=0))
    np.testing.assert_array_equal(b.cell_devices, np.repeat(sim.cell_devices, b.B, axis=0))
    inside = sim.device_cell[0] >= 0
    assert inside.any()
    pos = b.device_pos.reshape(b.B // 3, 3, SC.K, 2)  # (valid candidates, futures, ...)
    assert (pos == pos[:1]).all()  # the same draw for every candidate of a future
    assert not np.allclose(pos[0, 0][inside], pos[0, 1][inside])  # futures differ
    assert not np.allclose(pos[0, 0][inside], before[0][inside])  # not the exact positions
    np.testing.assert_array_equal(pos[0, 0][~inside], before[0][~inside])
    drawn = b.device_pos.copy()
    planner.gains(sim, obs, actions)  # same episode: no new draw
    np.testing.assert_array_equal(planner.batch.device_pos, drawn)
    sim.reset(seed=4)  # new episode: new devices, new draw in their cells
    planner.gains(sim, sim.observe(), greedy.act(sim.observe(), 0.0)[0])
    b = planner.batch
    np.testing.assert_array_equal(b.device_cell, np.repeat(sim.device_cell, b.B, axis=0))
    with pytest.raises(ValueError, match="positions='gps'"):
        RolloutPlanner(sim, greedy, positions="gps")


def test_improve_takes_the_best_of_several_significant_changes(monkeypatch) -> None:
    """Hand-made gains: an agent with two changes past the 2-SE bar gets the larger; a large gain
    within its noise (20 +- 15) and a gain below 0 are not taken; masked (NaN) never."""
    from rldc.algos.rollout import Gains

    sim, greedy, obs, actions = _setup(0)
    pl = RolloutPlanner(sim, greedy, horizon=1, mc=2, decisions=("lt",))
    k, A = pl.width["lt"]
    mean, se = np.full((k, A), np.nan), np.full((k, A), np.nan)
    base = np.full(k, A - 1)  # the base action: the last one for both leaders
    actions = {**actions, "lt": base[None].copy()}
    mean[0, :4], se[0, :4] = [5.0, 9.0, 20.0, -1.0], [1.0, 1.0, 15.0, 0.1]
    mean[1, :3], se[1, :3] = [20.0, -3.0, 0.5], [15.0, 0.1, 0.1]
    mean[:, -1], se[:, -1] = 0.0, 0.0
    g = Gains({"lt": mean}, {"lt": se}, {"lt": base})
    monkeypatch.setattr(pl, "gains", lambda *a: g)
    out, changed, _ = pl.improve(sim, obs, actions)
    # leader 0: 9 > 5, both past the bar; leader 1: 0.5 > 2 x 0.1, and 20 +- 15 is noise
    np.testing.assert_array_equal(out["lt"][0], [1, 2])
    assert changed["lt"] == 2


def test_compact_batches_give_the_full_batchs_values_with_fewer_rows() -> None:
    """Only the valid candidates are rows (``compact``, the default): every gain, SE and row
    value equals the full batch's (which replays the base action for a masked change) bit for
    bit, slot after slot of an episode, for exact and in-cell positions; the rows simulated are
    fewer. Catches rows mapped back to the wrong candidate and a batch holding another size's
    devices."""
    for positions in ("exact", "cell"):
        sim, greedy, obs, _ = _setup(0)
        full = RolloutPlanner(sim, greedy, 3, 3, popularity="estimated", positions=positions,
                              compact=False)  # fmt: skip
        lean = RolloutPlanner(sim, greedy, 3, 3, popularity="estimated", positions=positions)
        masked = rows_full = rows_lean = 0
        for t in range(SC.T):
            base, _ = greedy.act(obs, 0.0)
            gf, gl = full.gains(sim, obs, base), lean.gains(sim, obs, base)
            rows_full, rows_lean = rows_full + full.last_rows, rows_lean + lean.last_rows
            for d in gf.mean:
                np.testing.assert_array_equal(gf.mean[d], gl.mean[d], err_msg=f"{d} t={t}")
                np.testing.assert_array_equal(gf.se[d], gl.se[d], err_msg=f"{d} t={t}")
                masked += int(np.isnan(gf.mean[d]).sum())
            np.testing.assert_array_equal(full.last_values, lean.last_values)
            sim.step(base)
            obs = sim.observe()
        assert masked > 0 and rows_lean < rows_full, (masked, rows_lean, rows_full)
