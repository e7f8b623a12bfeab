"""The TensorBoard tags of a run, and slot record -> scalars (the ``record/...`` tags).

Every tag a run writes is named here: the loop's (``charts/...``, ``eval/...``, ``hparam/...``),
the per-decision tags of what the coordinator and the learners report (they name quantities,
e.g. ``("reward", "ft")`` or ``("loss", "ft")``; :func:`decision_tag` makes the tag), and the
``record/...`` tags of what a policy does per slot: means over the B environments of per-slot
totals (counts, bits, J), averaged over an episode's slots by :class:`RecordMeans`.
"""

from __future__ import annotations

import math

import numpy as np

from rldc.model.scenario import Scenario

# ---------------------------------------------------------------------- the loop's tags
EE_EPISODE = "charts/ee_episode"  # a training episode's time-average E^effi (bit/J)
EE_SUM = "charts/ee_sum"  # ... and Algorithm 1's per-episode sum
EPSILON = "charts/epsilon"  # the exploration rate at the episode's last slot
GUIDE = "charts/guide"  # the probability of heuristic-guided exploration, likewise
SPS = "charts/sps"  # env-slots per second of the episode
EVAL_EE = "eval/ee"  # mean greedy evaluation E^effi
HPARAM_EVAL_EE = "hparam/eval_ee"  # the final evaluation, in TensorBoard's HParams table
EVAL = "eval_"  # prefix of the greedy evaluation's record/... and unseen/... tags
UNSEEN = "unseen"  # group of the learners' stats() (tabular: share of unseen states)

# Per decision d: what the coordinator (reward, executed), the loop (table_size) and the learners
# (DQN heads: replay, grad_steps, loss, q, grad_norm) report -> the tag.
DECISION_TAGS = {
    "reward": "rewards/{d}",  # mean reward over the decision's active agents
    "executed": "executed/{d}",  # share of agents whose decision took effect
    "deviate": "anchor/{d}",  # anchored acting: share of agents whose action is not the rule's
    "plan": "plan/changes_{d}",  # algo.plan: the rollout planner's changes per slot
    "table_size": "tables/{d}",  # Q-table entries (tabular) or replay transitions (DQN)
    "replay": "replay/{d}",  # transitions in the replay buffer
    "grad_steps": "charts/grad_steps_{d}",  # gradient steps of the update
    "loss": "losses/{d}",
    "q": "q/{d}",  # mean Q(s, a) of the sampled batches (normalised units)
    "grad_norm": "grad_norm/{d}",  # before clipping
}

# TensorBoard's Custom Scalars layout of a run: {category: {chart title: [tag regexes]}}.
LAYOUT = {
    "rldc": {
        "energy efficiency (bit/J)": [EE_EPISODE, EVAL_EE],
        "rewards": ["rewards/.*"],
        "learners": ["tables/.*", "losses/.*", "q/.*", "grad_norm/.*", "replay/.*"],
        "policy (per slot)": ["record/.*"],
        "executed share": ["executed/.*"],
        "off the heuristic (anchored acting)": ["anchor/.*"],
        "rollout planner (changes per slot)": ["plan/.*"],
        "unseen tabular states": [f"{UNSEEN}/.*", f"{EVAL}{UNSEEN}/.*"],
    }
}


def decision_tag(quantity: str, decision: str) -> str:
    """The tag of a per-decision quantity: ``decision_tag("loss", "ft") == "losses/ft"``."""
    return DECISION_TAGS[quantity].format(d=decision)


def decision_scalars(values: dict[tuple[str, str], float]) -> dict[str, float]:
    """``{(quantity, decision): value}`` (what the coordinator reports) -> ``{tag: value}``."""
    return {decision_tag(q, d): v for (q, d), v in values.items()}


def stats_tag(group: str, stat: str, decision: str) -> str:
    """The tag of a learner's ``stats()`` entry: ``stats_tag(UNSEEN, "unseen", "ft")``."""
    return f"{group}/{stat}_{decision}"


ENERGY_TERMS = ("e_comp_L", "e_pro_L", "e_ret_L", "e_comp_F", "e_pro_F", "e_tx_F")
DROPS = ("drop_unserved", "drop_lost", "drop_no_app", "drop_leader_no_app")


def record_scalars(rec: dict[str, np.ndarray], kappa: float) -> dict[str, float]:
    """Per-slot scalars of one record (means over the batch). Units: J, tasks (bits / kappa),
    counts, rates in [0, 1]. (One reduction per field: this runs every slot.)"""
    B = rec["ee"].shape[0]
    inv = 1.0 / B
    out: dict[str, float] = {f"record/{k}_J": float(rec[k].sum()) * inv for k in ENERGY_TERMS}
    out["record/energy_J"] = float(rec["energy"].sum()) * inv
    asked = rec["requests"] >= 0
    out["record/requests"] = np.count_nonzero(asked) * inv
    out["record/captured"] = np.count_nonzero(asked & (rec["served_by"] >= 0)) * inv
    out["record/computed_tasks"] = float(rec["tasks"].sum()) * inv / kappa
    for k in DROPS:
        out[f"record/{k}"] = float(rec[k].sum()) * inv
    over = float(rec["overflow_L"].sum()) + float(rec["overflow_F"].sum())
    out["record/overflow_tasks"] = over * inv / kappa
    out["record/return_rate"] = np.count_nonzero(rec["eps"]) / rec["eps"].size
    out["record/forced_returns"] = float(rec["n_forced_returns"].sum()) * inv
    out["record/delegation_rate"] = np.count_nonzero(rec["bits_to_L"]) / rec["bits_to_L"].size
    out["record/dc_switch_rate"] = np.count_nonzero(rec["dc_switch"]) / rec["dc_switch"].size
    out["record/refused"] = float(rec["refused"].sum()) * inv
    out["record/conflicts"] = float(rec["conflicts"].sum()) * inv
    return out


class RecordMeans:
    """Running per-slot means of :func:`record_scalars` over an episode, plus the key ratios."""

    def __init__(self, kappa: float) -> None:
        self.kappa = kappa
        self.sums: dict[str, float] = {}
        self.n = 0

    def add(self, rec: dict[str, np.ndarray]) -> None:
        for k, v in record_scalars(rec, self.kappa).items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.n += 1

    def means(self, serving_uavs: int) -> dict[str, float]:
        """Episode means, with ``record/captured_per_server`` (captured requests per serving
        UAV and slot) and ``record/share_computed`` (computed tasks over captured requests)."""
        if self.n == 0:
            return {}
        out = {k: v / self.n for k, v in self.sums.items()}
        out["record/captured_per_server"] = out["record/captured"] / max(serving_uavs, 1)
        cap = out["record/captured"]
        out["record/share_computed"] = out["record/computed_tasks"] / cap if cap > 0 else 0.0
        return out


# ------------------------------------------------------------------- per-role decomposition
ROLES = ("leader", "follower")
#: Quantities of :func:`role_decomposition`, per slot and role (or for the whole system, "all"):
#: counts of requests (tasks), metres, seconds, J. ``ee_bit_per_J`` is computed bits over energy.
ROLE_ROWS = (
    "uavs", "serving", "requests", "captured", "computed_tasks", "delegated_tasks",
    "overflow_tasks", "drop_unserved", "drop_lost", "drop_no_app", "drop_leader_no_app",
    "dist_m", "hover_s", "e_comp_J", "e_pro_J", "e_ret_J", "e_tx_J", "energy_J",
)  # fmt: skip


def role_decomposition(rec: dict[str, np.ndarray], sc: Scenario) -> dict[str, dict[str, float]]:
    """One slot record -> ``{role: {quantity: value}}`` for the roles ``leader``, ``follower`` and
    ``all`` (means over the batch of per-slot totals; quantities :data:`ROLE_ROWS`).

    The roles' values add up to ``all`` for every additive quantity. ``requests`` and the drops
    before capture (``drop_unserved``) belong to no UAV (NaN per role); ``drop_lost`` and
    ``drop_no_app`` go to the capturing role, and are NaN per role when leaders capture too
    (``no_swarm_mode=every_uav``: the record does not split them); ``drop_leader_no_app`` goes to
    leaders. ``e_tx_J`` (delegation
    transmit energy) is in ``energy_J`` only with ``count_delegation_tx``, as in E^effi.
    """
    M = rec["task_L"].shape[1]
    N = rec["task_F"].shape[1]
    mean = _batch_mean
    req = rec["requests"] >= 0
    srv = rec["served_by"]
    cap = req & (srv >= 0)
    if sc.flat:  # server rows: leaders 0..M-1, followers M..M+N-1
        cap_L, cap_F = (cap & (srv < M)).sum(axis=1), (cap & (srv >= M)).sum(axis=1)
    else:
        cap_L, cap_F = np.zeros(len(srv)), cap.sum(axis=1)
    e_L = rec["e_comp_L"] + rec["e_pro_L"] + rec["e_ret_L"]
    e_F = rec["e_comp_F"] + rec["e_pro_F"]
    if sc.count_delegation_tx:
        e_F = e_F + rec["e_tx_F"]
    kappa = sc.kappa
    lead = {
        "uavs": 0.0 if sc.leaders_absent else float(M),
        "serving": float(M) if sc.leaders_serve else 0.0,
        "requests": math.nan,  # requests and drop_unserved belong to no UAV
        "captured": mean(cap_L),
        "computed_tasks": mean(rec["task_L"].sum(axis=1)) / kappa,
        "delegated_tasks": 0.0,
        "overflow_tasks": mean(rec["overflow_L"].sum(axis=1)) / kappa,
        "drop_unserved": math.nan,
        "drop_leader_no_app": mean(rec["drop_leader_no_app"]),
        "dist_m": mean(rec["dist_L"].sum(axis=1)),
        "hover_s": mean(rec["t_hov_L"].sum(axis=1)),
        "e_comp_J": mean(rec["e_comp_L"].sum(axis=1)),
        "e_pro_J": mean(rec["e_pro_L"].sum(axis=1)),
        "e_ret_J": mean(rec["e_ret_L"].sum(axis=1)),
        "e_tx_J": 0.0,
        "energy_J": mean(e_L.sum(axis=1)),
    }
    foll = {
        "uavs": float(N),
        "serving": float(N),
        "requests": math.nan,
        "captured": mean(cap_F),
        "computed_tasks": mean(rec["task_F"].sum(axis=1)) / kappa,
        "delegated_tasks": mean(rec["bits_to_L"].sum(axis=1)) / kappa,
        "overflow_tasks": mean(rec["overflow_F"].sum(axis=1)) / kappa,
        "drop_unserved": math.nan,
        "drop_leader_no_app": 0.0,
        "dist_m": mean(rec["dist_F"].sum(axis=1)),
        "hover_s": mean(rec["t_hov_F"].sum(axis=1)),
        "e_comp_J": mean(rec["e_comp_F"].sum(axis=1)),
        "e_pro_J": mean(rec["e_pro_F"].sum(axis=1)),
        "e_ret_J": 0.0,
        "e_tx_J": mean(rec["e_tx_F"].sum(axis=1)),
        "energy_J": mean(e_F.sum(axis=1)),
    }
    for k in ("drop_lost", "drop_no_app"):
        split = sc.leaders_serve  # both roles capture: the record holds only the total
        lead[k] = math.nan if split else 0.0
        foll[k] = math.nan if split else mean(rec[k])
    total = {k: lead[k] + foll[k] for k in ROLE_ROWS}
    total["requests"] = mean(req.sum(axis=1))
    total["drop_unserved"] = mean(rec["drop_unserved"])
    total["drop_lost"] = mean(rec["drop_lost"])
    total["drop_no_app"] = mean(rec["drop_no_app"])
    total["energy_J"] = mean(rec["energy"])
    total["delegated_tasks"] = foll["delegated_tasks"]  # follower -> leader: counted once
    total["ee_slot_mean"] = mean(rec["ee"])
    return {"leader": lead, "follower": foll, "all": total}


def _batch_mean(x: np.ndarray) -> float:
    return float(np.asarray(x, dtype=np.float64).mean())


class RoleMeans:
    """Per-slot means of :func:`role_decomposition` over the slots added, plus E^effi per role
    (``ee_bit_per_J``: mean computed bits over mean energy) and per UAV of the role
    (``<quantity>_per_uav``)."""

    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.sums: dict[str, dict[str, float]] = {}
        self.n = 0

    def add(self, rec: dict[str, np.ndarray]) -> None:
        for role, vals in role_decomposition(rec, self.sc).items():
            acc = self.sums.setdefault(role, {})
            for k, v in vals.items():
                acc[k] = acc.get(k, 0.0) + v
        self.n += 1

    def means(self) -> dict[str, dict[str, float]]:
        if self.n == 0:
            return {}
        out = {r: {k: v / self.n for k, v in vals.items()} for r, vals in self.sums.items()}
        for vals in out.values():
            e = vals["energy_J"]
            vals["ee_bit_per_J"] = vals["computed_tasks"] * self.sc.kappa / e if e > 0 else 0.0
        return out


def role_labels(sc: Scenario) -> dict[str, str]:
    """Column headers of the roles in this system (swarm, or the no-swarm reading)."""
    if not sc.flat:
        lead = "leader" if not sc.no_swarm else "leader (no delegation)"
        return {"leader": lead, "follower": "follower", "all": "all"}
    lead = "leader (absent)" if sc.leaders_absent else "leader (no-swarm UAV at H_L)"
    return {"leader": lead, "follower": "no-swarm UAV", "all": "all"}


def decomposition_markdown(means: dict[str, dict[str, float]], sc: Scenario) -> str:
    """Markdown table of :class:`RoleMeans` means: per slot, per role, per UAV of the role."""
    labels = role_labels(sc)
    roles = ("leader", "follower", "all")
    head = ["quantity (per slot)"]
    for r in roles:
        head += [labels[r], f"{labels[r]} per UAV"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in (*ROLE_ROWS, "ee_bit_per_J", "ee_slot_mean"):
        row = [k]
        for r in roles:
            v = means[r].get(k, math.nan)
            n = means[r]["uavs"]
            per = v / n if n > 0 and k not in ("uavs", "ee_bit_per_J", "ee_slot_mean") else math.nan
            row += [_fmt(v), _fmt(per)]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "–"
    return f"{v:,.3f}" if abs(v) < 100 else f"{v:,.0f}"
