"""Property tests over the whole action space (masked choices included) and the masks' meaning.

``tests/test_properties.py`` steps random episodes with valid actions only. Here every decision
is drawn from its whole range, so masked choices are made on most slots, and every slot checks:
the record's ``refused`` equals the number of agents that made a masked choice (read from the
masks published before the slot); leaders below the forced-return threshold (recomputed from
docs/model.md, ``tests/oracles/slot.py``) return and are recharged; a masked choice never takes
effect (``executed_<d>`` false) and ``executed_er`` / ``executed_ap`` / ``executed_dc`` /
``executed_td`` are false for nothing else than their documented causes; the paper's
constraints (``test_properties.check_*``: grid bounds, (9), (10), (12), (13), (15)-(17),
energies, E^effi, request conservation) and computing capacities hold.

``test_masks_equal_what_a_copy_refuses`` checks what a mask *means*: an action is allowed
exactly when stepping a deep copy of the simulator with it (every other agent holding an
allowed action) refuses nothing. It compares that with the masks of the observation, of both
PettingZoo layouts and of both TorchRL layouts, driven in lockstep from one seed.

Hypothesis runs derandomized (the ``ci`` profile of ``tests/conftest.py``). Scenarios reach 6
leaders, 30 followers and 150 devices.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from rldc.envs.pettingzoo import RLDCParallelEnv
from rldc.envs.torchrl import RLDCTorchEnv
from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator
from tests.oracles.slot import Geometry, SlotState, forced_threshold, oracle_masks
from tests.test_properties import check_common, check_no_swarm_slot, check_swarm_slot

SLOTS = 10
DECISIONS_L = ("er", "ap", "lt")
DECISIONS_F = ("dc", "ft", "td")


@st.composite
def scenarios(draw: st.DrawFn) -> Scenario:
    L = draw(st.integers(2, 3))
    q = draw(st.sampled_from([50.0, 100.0]))
    G = draw(st.integers(2, 4))
    W = G * L * q + draw(st.sampled_from([0.0, q / 2, q]))
    C = draw(st.integers(2, 5))
    system = draw(st.sampled_from(["swarm", "swarm", "every_uav", "followers_only", "geometry"]))
    flat = system in ("every_uav", "followers_only")
    M = draw(st.integers(1, min(6, G * G)))
    if flat:
        N = draw(st.integers(1, min(30, (int(W // q)) ** 2 - M)))
    else:
        N = draw(st.integers(M, min(30, M * L * L)))
    return Scenario(
        M=M,
        N=N,
        K=draw(st.integers(0, 150)),
        C=C,
        S_L=draw(st.integers(1, C)),
        S_F=draw(st.integers(1, C)),
        W=W,
        q=q,
        l_over_q=L,
        v=draw(st.sampled_from([10.0, 20.0, 30.0])),
        p_request=draw(st.sampled_from([0.3, 1.0])),
        kappa=draw(st.sampled_from([2e6, 10e6, 40e6])),
        follower_motion=draw(st.sampled_from(["physical", "literal"])),
        count_delegation_tx=draw(st.booleans()),
        return_round_trip=draw(st.booleans()),
        no_swarm=system != "swarm",
        no_swarm_mode={"geometry": "swarm_geometry"}.get(system, system)
        if system != "swarm"
        else "followers_only",
        tile=draw(st.sampled_from(["origin", "centred"])),
        leader_stay=draw(st.booleans()),
        follower_stay=draw(st.booleans()),
        E_max=draw(st.sampled_from([60e3, 300e3])),
        E_unit=10e3,
        T=SLOTS,
    )


def any_actions(sim: Simulator, rng: np.random.Generator, p_return: float) -> dict:
    """Every decision uniform over its whole range; ER = 1 with probability ``p_return``."""
    n, B, M, N = sim.sc.action_counts, sim.B, sim.M, sim.N
    out = {d: rng.integers(0, n[d], size=(B, M)) for d in ("ap", "lt")}
    out.update({d: rng.integers(0, n[d], size=(B, N)) for d in DECISIONS_F})
    out["er"] = (rng.random((B, M)) < p_return).astype(np.int64)
    return out


def lower_batteries(sim: Simulator, rng: np.random.Generator) -> None:
    """Bring some leaders' batteries to within 3% of their forced-return threshold."""
    sc = sim.sc
    g = Geometry.of(sc)
    if g.absent:
        return
    energy = sim.energy.copy()
    for b in range(sim.B):
        for m in range(sim.M):
            if rng.random() < 0.4:
                cell = (int(sim.leader_cell[b, m, 0]), int(sim.leader_cell[b, m, 1]))
                need = forced_threshold(sc, g, cell)
                energy[b, m] = min(energy[b, m], need * rng.uniform(0.97, 1.03))
    sim.energy = energy
    sim.refresh()


def pick(mask: np.ndarray, a: np.ndarray) -> np.ndarray:
    return np.take_along_axis(mask, a[..., None], axis=-1)[..., 0]


def check_full_space_slot(sim: Simulator, masks: dict, acts: dict, rec: dict, E0) -> None:
    sc = sim.sc
    g = Geometry.of(sc)
    lo0 = masks["leader_of"]
    # --- masked choices, per decision and per agent (LT counts when staying in service, FT
    # when keeping the leader: both are ignored otherwise).
    er_bad = ~pick(masks["mask_er"], acts["er"])
    stays = acts["er"] == 0
    lt_bad = stays & ~er_bad & ~pick(masks["mask_lt"], acts["lt"])
    ap_bad = ~stays & ~er_bad & ~pick(masks["mask_ap"], acts["ap"])
    attempt = acts["dc"] != lo0
    dc_bad = ~pick(masks["mask_dc"], acts["dc"])
    ft_bad = ~attempt & ~pick(masks["mask_ft"], acts["ft"])
    td_bad = ~pick(masks["mask_td"], acts["td"])
    n_bad = (er_bad | lt_bad | ap_bad).sum(axis=1) + (dc_bad | ft_bad | td_bad).sum(axis=1)
    np.testing.assert_array_equal(rec["refused"], n_bad)
    assert not ap_bad.any()  # AP is never masked
    # --- forced leaders: threshold recomputed from the formulas; they return and recharge.
    forced = np.zeros((sim.B, sim.M), bool)
    for b in range(sim.B):
        for m in range(sim.M):
            cell = (int(masks["leader_cell"][b, m, 0]), int(masks["leader_cell"][b, m, 1]))
            forced[b, m] = E0[b, m] < forced_threshold(sc, g, cell)
    np.testing.assert_array_equal(masks["mask_er"][..., 0], ~forced)
    assert rec["eps"][forced].all()
    assert (rec["E_remain"][forced] == sc.E_max).all()
    np.testing.assert_array_equal(rec["forced_return"], forced & stays)
    np.testing.assert_array_equal(rec["n_forced_returns"], (forced & stays).sum(axis=1))
    if g.absent:
        assert not rec["eps"].any()
    else:
        np.testing.assert_array_equal(rec["eps"], forced | ~stays)
    # --- a masked choice never takes effect; the flags' other causes are the documented ones.
    assert not rec["executed_lt"][lt_bad].any()
    assert not rec["executed_dc"][attempt & dc_bad].any()
    assert not rec["dc_switch"][dc_bad].any()
    assert not rec["executed_ft"][ft_bad].any()
    assert not rec["executed_td"][td_bad].any()
    np.testing.assert_array_equal(rec["executed_er"], ~er_bad)
    np.testing.assert_array_equal(rec["executed_ap"], rec["eps"])
    np.testing.assert_array_equal(rec["executed_dc"], ~attempt | rec["dc_switch"])
    if not sc.no_swarm:  # TD takes effect while the (new) leader hovers
        hovers = ~np.take_along_axis(rec["eps"], sim.leader_of, axis=1)
        np.testing.assert_array_equal(rec["executed_td"], hovers)
    else:
        np.testing.assert_array_equal(rec["executed_td"], ~td_bad)
    # a leader that stays in service with a valid LT moved unless stuck, beaten or staying
    moved = np.abs(sim.leader_cell - masks["leader_cell"]).sum(axis=-1) > 0
    np.testing.assert_array_equal(rec["executed_lt"] & (acts["lt"] < 4), moved)
    # --- capacities (eq. 5-6) and placements.
    assert (rec["task_F"] <= sc.f_F * rec["t_hov_F"] * (1 + 1e-12) + 1e-9).all()
    assert (rec["task_L"] <= sc.f_L * rec["t_hov_L"] * (1 + 1e-12) + 1e-9).all()
    assert (rec["omega_L"].sum(axis=-1) == sc.S_L).all()
    assert (rec["omega_F"].sum(axis=-1) == sc.S_F).all()
    np.testing.assert_array_equal(
        sim.placement_L, np.where(rec["eps"], acts["ap"], masks["placement_L"])
    )


@settings(max_examples=150)
@given(
    sc=scenarios(),
    seed=st.integers(0, 2**31 - 1),
    B=st.integers(1, 3),
    p_return=st.sampled_from([0.1, 0.5]),
)
def test_whole_action_space_every_slot(sc: Scenario, seed: int, B: int, p_return: float) -> None:
    sim = Simulator(sc, batch_size=B, seed=seed)
    rng = np.random.default_rng(seed + 1)
    n_refused = 0
    for t in range(SLOTS):
        if t % 3 == 1:
            lower_batteries(sim, rng)
        obs = sim.observe()
        masks = {k: np.copy(v) for k, v in obs.items()}
        masks["placement_L"] = sim.placement_L.copy()
        pre = {k: masks[k] for k in ("leader_cell", "follower_off", "leader_of")}
        acts = any_actions(sim, rng, p_return)
        rec = sim.step(acts)
        check_full_space_slot(sim, masks, acts, rec, masks["energy"])
        check_common(sim, rec, masks["energy"])
        if sc.flat:
            check_no_swarm_slot(sim, pre, acts, rec)
        else:
            check_swarm_slot(sim, pre, acts, rec)
        n_refused += int(rec["refused"].sum())
    assert n_refused > 0


# ------------------------------------------------------------------ masks against a copy
def safe_actions(sim: Simulator) -> dict[str, np.ndarray]:
    """An allowed action for every agent, from the oracle's masks (independent of the
    simulator's): present leaders return (placement 0), absent ones stay in service with an
    allowed LT; followers keep their leader, take an allowed FT and do not delegate."""
    B, M, N = sim.B, sim.M, sim.N
    out = {d: np.zeros((B, M), np.int64) for d in DECISIONS_L}
    out.update({d: np.zeros((B, N), np.int64) for d in DECISIONS_F})
    for b in range(B):
        st_b = SlotState.of(sim, b)
        mk = oracle_masks(sim.sc, st_b)
        for m in range(M):
            out["er"][b, m] = 1 if mk.er[m][1] else 0
            out["lt"][b, m] = mk.lt[m].index(True)
        for n in range(N):
            out["dc"][b, n] = st_b.leader_of[n]
            out["ft"][b, n] = mk.ft[n].index(True)
    return out


def refuses_nothing(sim: Simulator, acts: dict) -> bool:
    return bool(copy.deepcopy(sim).step(acts)["refused"][0] == 0)


def with_agent(safe: dict, role: str, i: int, **values: int) -> dict:
    acts = {k: v.copy() for k, v in safe.items()}
    for d, v in values.items():
        acts[d][0, i] = v
    return acts


def flat_truth(sim: Simulator, safe: dict) -> tuple[np.ndarray, np.ndarray]:
    """(M, P + n_lt), (N, 2 n_ft M): flat actions (encodings of rldc/envs/spaces.py's
    docstring) that refuse nothing on a copy."""
    n = sim.sc.action_counts
    P, n_lt, n_ft = n["ap"], n["lt"], n["ft"]
    lead = np.zeros((sim.M, P + n_lt), bool)
    for m in range(sim.M):
        for a in range(P + n_lt):
            dec = dict(er=1, ap=a, lt=0) if a < P else dict(er=0, ap=0, lt=a - P)
            lead[m, a] = refuses_nothing(sim, with_agent(safe, "L", m, **dec))
    fol = np.zeros((sim.N, 2 * n_ft * sim.M), bool)
    for f in range(sim.N):
        for a in range(fol.shape[1]):
            dec = dict(dc=a // (2 * n_ft), ft=(a % (2 * n_ft)) // 2, td=a % 2)
            fol[f, a] = refuses_nothing(sim, with_agent(safe, "F", f, **dec))
    return lead, fol


def factored_truth(sim: Simulator, safe: dict) -> dict[str, np.ndarray]:
    """Per decision (agents, choices): the value refuses nothing on a copy, the agent's other
    decisions set so that the decision counts (AP with ER = 1, LT with ER = 0, FT keeping the
    leader). Rows where that condition itself is refused (AP of an absent leader, LT of a
    forced one) are -1: the decision has no effect there, its mask is not read."""
    n = sim.sc.action_counts
    out = {d: np.zeros((sim.M if d in DECISIONS_L else sim.N, n[d]), np.int64) for d in n}
    for m in range(sim.M):
        for v in range(2):
            out["er"][m, v] = refuses_nothing(sim, with_agent(safe, "L", m, er=v))
        for d, er in (("ap", 1), ("lt", 0)):
            if not out["er"][m, er]:
                out[d][m] = -1
                continue
            for v in range(n[d]):
                out[d][m, v] = refuses_nothing(sim, with_agent(safe, "L", m, er=er, **{d: v}))
    for f in range(sim.N):
        own = int(sim.leader_of[0, f])
        for d in DECISIONS_F:
            for v in range(n[d]):
                dec = {"dc": own, "td": 0, d: v}
                out[d][f, v] = refuses_nothing(sim, with_agent(safe, "F", f, **dec))
    return out


def check_factored(truth: dict, masks: dict, where: str) -> None:
    for d, want in truth.items():
        got = np.asarray(masks[d], dtype=bool)
        read = want >= 0
        np.testing.assert_array_equal(got[read], want[read].astype(bool), err_msg=f"{where} {d}")


class Faces:
    """The four faces (PettingZoo and TorchRL, flat and factored) on one seed, in lockstep."""

    def __init__(self, sc: Scenario, seed: int):
        self.pz = {lay: RLDCParallelEnv(sc, seed=seed, actions=lay) for lay in ("flat", "factored")}
        self.trl = {
            lay: RLDCTorchEnv(sc, batch_size=None, seed=seed, obs="printed", actions=lay,
                              invalid="refuse")
            for lay in ("flat", "factored")
        }  # fmt: skip
        self.pz_obs = {lay: env.reset(seed=seed)[0] for lay, env in self.pz.items()}
        self.trl_td = {lay: env.reset() for lay, env in self.trl.items()}
        n = sc.action_counts
        self.P, self.n_ft = n["ap"], n["ft"]

    @property
    def sims(self) -> list[Simulator]:
        return [e.sim for e in (*self.pz.values(), *self.trl.values())]

    def step(self, acts: dict) -> None:
        a = {k: v[0] for k, v in acts.items()}
        flat_L = np.where(a["er"] == 1, a["ap"], self.P + a["lt"])
        flat_F = a["dc"] * 2 * self.n_ft + a["ft"] * 2 + a["td"]
        fact_L = np.stack([a[d] for d in DECISIONS_L], axis=-1)
        fact_F = np.stack([a[d] for d in DECISIONS_F], axis=-1)
        for lay, env in self.pz.items():
            L, F = (flat_L, flat_F) if lay == "flat" else (fact_L, fact_F)
            joint = {ag: L[i] for i, ag in enumerate(env.leaders)}
            joint.update({ag: F[i] for i, ag in enumerate(env.followers)})
            self.pz_obs[lay] = env.step(joint)[0]
        for lay, env in self.trl.items():
            td = self.trl_td[lay]
            if lay == "flat":
                td["leader", "action"] = torch.as_tensor(flat_L)
                td["follower", "action"] = torch.as_tensor(flat_F)
            else:
                for d in DECISIONS_L:
                    td["leader", d, "action"] = torch.as_tensor(a[d])
                for d in DECISIONS_F:
                    td["follower", d, "action"] = torch.as_tensor(a[d])
            self.trl_td[lay] = env.step(td)["next"]

    def check(self, sim: Simulator) -> None:
        """Every face's masks against the copies of ``sim`` (the faces' common state)."""
        safe = safe_actions(sim)
        assert copy.deepcopy(sim).step(safe)["refused"][0] == 0, "the safe actions are refused"
        lead, fol = flat_truth(sim, safe)
        fac = factored_truth(sim, safe)
        obs = sim.observe()
        check_factored(fac, {d: obs[f"mask_{d}"][0] for d in fac}, "observation")
        env = self.pz["flat"]
        for i, ag in enumerate(env.leaders):
            np.testing.assert_array_equal(self.pz_obs["flat"][ag]["action_mask"], lead[i], ag)
        for i, ag in enumerate(env.followers):
            np.testing.assert_array_equal(self.pz_obs["flat"][ag]["action_mask"], fol[i], ag)
        env = self.pz["factored"]
        for role, agents, ds in (
            ("L", env.leaders, DECISIONS_L),
            ("F", env.followers, DECISIONS_F),
        ):
            got = {d: np.stack([self.pz_obs["factored"][ag]["action_mask"][j] for ag in agents])
                   for j, d in enumerate(ds)}  # fmt: skip
            check_factored({d: fac[d] for d in ds}, got, f"pettingzoo factored {role}")
        td = self.trl_td["flat"]
        np.testing.assert_array_equal(td["leader", "action_mask"].numpy(), lead, "torchrl flat")
        np.testing.assert_array_equal(td["follower", "action_mask"].numpy(), fol, "torchrl flat")
        td = self.trl_td["factored"]
        for g, ds in (("leader", DECISIONS_L), ("follower", DECISIONS_F)):
            got = {d: td[g, d, "action_mask"].numpy() for d in ds}
            check_factored({d: fac[d] for d in ds}, got, f"torchrl factored {g}")


@settings(max_examples=12)
@given(sc=scenarios(), seed=st.integers(0, 2**31 - 1), p_return=st.sampled_from([0.1, 0.5]))
def test_masks_equal_what_a_copy_refuses(sc: Scenario, seed: int, p_return: float) -> None:
    faces = Faces(sc, seed)
    rng = np.random.default_rng(seed + 2)
    checked = {0, int(rng.choice([2, 5, 8]))}  # slot 0, and one just after low batteries
    for t in range(SLOTS - 1):
        sims = faces.sims
        for s in sims[1:]:
            for a in ("leader_cell", "follower_off", "leader_of", "energy", "placement_L"):
                np.testing.assert_array_equal(getattr(s, a), getattr(sims[0], a), err_msg=a)
        if t in checked:  # the faces' observations are those of the last step (or reset)
            faces.check(sims[0])
        if t % 3 == 1:  # the same low batteries everywhere (the faces re-observe at the step)
            lower_batteries(sims[0], rng)
            for s in sims[1:]:
                s.energy = sims[0].energy.copy()
                s.refresh()
        acts = any_actions(sims[0], rng, p_return)
        # A flat "stay" carries no AP: a forced return then installs placement 0 (decode_leader)
        acts["ap"] = np.where(acts["er"] == 1, acts["ap"], 0)
        faces.step(acts)


def test_forced_return_threshold_is_strict() -> None:
    """A leader whose battery is exactly what one more slot and the flight home from one grid
    further need may stay (the oracle's formula gives that energy); one joule below, it must
    return. Catches the comparison made non-strict (a mutation survivor: random batteries
    never land on the threshold)."""
    sim = Simulator(Scenario(M=2, N=4, K=60, W=900.0, T=4), batch_size=1, seed=0)
    sim.reset(seed=3)
    sc, g = sim.sc, Geometry.of(sim.sc)
    cell = (int(sim.leader_cell[0, 0, 0]), int(sim.leader_cell[0, 0, 1]))
    need = sim.tab.need[sim.st.key[0, 0]]  # the simulator's threshold at the leader's cell
    np.testing.assert_allclose(need, forced_threshold(sc, g, cell), rtol=1e-12)
    for energy, may_stay in ((need, True), (need - 1.0, False)):
        e = sim.energy.copy()
        e[0, 0] = energy
        sim.energy = e
        sim.refresh()
        assert bool(sim.masks["mask_er"][0, 0, 0]) is may_stay, energy
