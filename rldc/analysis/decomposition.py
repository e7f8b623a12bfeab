"""Where the energy goes and what is served, per slot and per role (leader, follower, no-swarm
UAV): one slot record -> per-role quantities, their means over slots and evaluation episodes,
and the markdown table (``scripts/decompose.py``, docs/model.md "Where the energy goes").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from rldc.model.scenario import Scenario
from rldc.run.experiment import evaluate_episodes, evaluator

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


def decompose(
    sim: Any, coord: Any, rngs: dict, episodes: int, first: int = 0
) -> tuple[Scenario, dict[str, dict[str, float]], list[float]]:
    """:class:`RoleMeans` means of ``episodes`` greedy evaluation episodes from ``first`` (B = 1,
    the common evaluation seeds and streams) of a policy (``coord``, a Coordinator) on ``sim``'s
    scenario; returns (scenario, means, each episode's time-average E^effi in bit/J)."""
    sim, coord = evaluator(sim, coord)
    roles = RoleMeans(sim.sc)
    res = evaluate_episodes(sim, coord, episodes, rngs, first, on_record=roles.add)
    return sim.sc, roles.means(), [r["ee_mean"] for r in res]
