"""Rewards of the six stochastic games (eq. 18-22 and r^DC), computed from the slot record only.

All arrays carry the leading batch axis B. Units: r^LT, r^DC, r^FT, r^TD in bit/J; r^ER unitless;
r^AP in tasks (bits / kappa).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rldc.model.decisions import SPECS
from rldc.model.scenario import Scenario

AP_MODES = ("cumulative", "since_placement")
TD_MODES = ("swarm", "printed", "follower", "team")
ER_MODES = ("printed", "swarm", "team")
LT_MODES = ("printed", "swarm", "team")
DC_MODES = ("team", "follower")
FT_MODES = ("printed", "follower", "team")
MODES = {"er": ER_MODES, "ap": AP_MODES, "lt": LT_MODES, "dc": DC_MODES, "ft": FT_MODES,
         "td": TD_MODES}  # fmt: skip
# Named reward groups (the Hydra ``rewards`` group): decision -> mode.
GROUPS: dict[str, dict[str, str]] = {
    # As printed: eq. (18)-(22) and r^DC = E^effi (the tabular reproduction uses it).
    "paper": {"er": "printed", "ap": "cumulative", "lt": "printed", "dc": "team",
              "ft": "printed", "td": "swarm"},
    # Beyond the paper: every reward moves with the objective (docs/deep.md).
    "aligned": {"er": "swarm", "ap": "since_placement", "lt": "swarm", "dc": "follower",
                "ft": "follower", "td": "follower"},
    # Beyond the paper: every decision is rewarded with the slot's E^effi.
    "team": {"er": "team", "ap": "since_placement", "lt": "team", "dc": "team",
             "ft": "team", "td": "team"},
}  # fmt: skip

Float = NDArray[np.float64]


def _ratio(num: Float, den: Float) -> Float:
    """num / den with 0 where den == 0 (an idle UAV earns 0, never NaN)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)


def team(rec: dict[str, np.ndarray], n: int) -> Float:
    """E^effi(t) (bit/J) for each of n agents: the objective of P1 itself."""
    return np.broadcast_to(rec["ee"][:, None], (rec["ee"].shape[0], n)).astype(np.float64)


def leader_share(rec: dict[str, np.ndarray]) -> Float:
    """Bits each follower's delegation got computed by its leader (B, N): the leader's task
    split in proportion to the computable bits each follower sent (eq. 6 caps it)."""
    delta = rec["delta"].astype(np.float64)  # (B, M, N)
    sent = rec["bits_to_L"]  # (B, N)
    vol = np.einsum("bmn,bn->bm", delta, sent)
    frac = _ratio(rec["task_L"], vol)  # computed share of the volume, per leader
    return sent * np.einsum("bmn,bm->bn", delta, frac)


def follower_efficiency(rec: dict[str, np.ndarray], sc: Scenario) -> Float:
    """A follower's own efficiency counting what delegation changes (bit/J): its tasks plus
    the bits its leader computed for it, over its propulsion, computing and transmit energy
    plus the leader's computing energy for its bits."""
    share = leader_share(rec)
    tx = sc.p_F * rec["t_dele"].sum(axis=2)
    e = rec["e_comp_F"] + rec["e_pro_F"] + tx + sc.xi * sc.f_L**2 * share
    return _ratio(rec["task_F"] + share, e)


def swarm_efficiency(rec: dict[str, np.ndarray], sc: Scenario) -> Float:
    """Each leader's swarm efficiency (bit/J): tasks of the leader and its followers over
    their whole energy this slot, the leader's return flight (E^ret) included."""
    delta = rec["delta"].astype(np.float64)
    tx = sc.p_F * rec["t_dele"].sum(axis=2)
    tasks = rec["task_L"] + np.einsum("bmn,bn->bm", delta, rec["task_F"])
    e_F = rec["e_comp_F"] + rec["e_pro_F"] + tx
    e = rec["e_comp_L"] + rec["e_pro_L"] + rec["e_ret_L"] + np.einsum("bmn,bn->bm", delta, e_F)
    return _ratio(tasks, e)


def reward_er(rec: dict[str, np.ndarray]) -> Float:
    """Eq. (18): -10 for every leader if constraint (11) is violated, else eps_m."""
    eps = rec["eps"].astype(np.float64)
    return np.where(rec["qos_violated"][:, None], -10.0, eps)


def reward_lt(rec: dict[str, np.ndarray]) -> Float:
    """Eq. (20): tasks of the swarm over the leader's energy spent this slot (bit/J)."""
    swarm_F = np.einsum("bmn,bn->bm", rec["delta"].astype(np.float64), rec["task_F"])
    spent = rec["e_comp_L"] + rec["e_pro_L"] + rec["e_ret_L"]
    return _ratio(rec["task_L"] + swarm_F, spent)


def reward_dc(rec: dict[str, np.ndarray], N: int) -> Float:
    """r^DC = E^effi(t) for every follower."""
    return team(rec, N)


def reward_ft(rec: dict[str, np.ndarray], sc: Scenario) -> Float:
    """Eq. (21): follower tasks over its delegation, computing and propulsion energy (bit/J)."""
    tx = sc.p_F * rec["t_dele"].sum(axis=2)
    return _ratio(rec["task_F"], tx + rec["e_comp_F"] + rec["e_pro_F"])


def reward_td(rec: dict[str, np.ndarray], sc: Scenario, mode: str = "swarm") -> Float:
    """Eq. (22). ``swarm`` (default): (Task_F + Task_L of its leader) over the delegation
    transmit energy plus both computing energies. ``printed``: the paper's double sum over m and
    c, whose terms for other leaders reduce to the constant 1/(xi f_F^2) (see docs/model.md)."""
    delta = rec["delta"].astype(np.float64)  # (B, M, N)
    task_F, task_L = rec["task_F"], rec["task_L"]
    e_F = sc.xi * sc.f_F**2 * task_F
    e_L = sc.xi * sc.f_L**2 * task_L
    if mode == "swarm":
        own_L = np.einsum("bmn,bm->bn", delta, task_L)
        own_eL = np.einsum("bmn,bm->bn", delta, e_L)
        tx = sc.p_F * rec["t_dele"].sum(axis=2)
        return _ratio(task_F + own_L, tx + e_F + own_eL)
    if mode == "printed":
        # term[b,m,n,c] = (Task_F + d Task_L) / (p_F T_dele + xi f^2 Task_F + d xi f^2 Task_L)
        tx = sc.p_F * delta[..., None] * rec["t_dele"][:, None, :, :]  # (B, M, N, C)
        num = task_F[:, None, :, None] + (delta * task_L[:, :, None])[..., None]
        den = tx + e_F[:, None, :, None] + (delta * e_L[:, :, None])[..., None]
        return _ratio(num, den).sum(axis=(1, 3))
    raise ValueError(f"rewards.td={mode!r}: eq. (22) is read as 'swarm' or 'printed'")


def decision_rewards(
    rec: dict[str, np.ndarray], sc: Scenario, modes: dict[str, str], ap: APReward
) -> dict[str, Float]:
    """The six decisions' rewards of one slot under ``modes`` (decision -> mode, see GROUPS).

    ``ap`` holds the AP bookkeeping (its own mode) and is advanced by one slot.
    """
    M, N = rec["task_L"].shape[1], rec["task_F"].shape[1]
    leader_swarm = "swarm" in (modes["er"], modes["lt"])  # TD's 'swarm' is eq. (22)'s reading
    shared = {  # computed once, whichever decisions read them
        "swarm": swarm_efficiency(rec, sc) if leader_swarm else None,
        "follower": follower_efficiency(rec, sc) if "follower" in modes.values() else None,
    }
    printed: dict[str, Callable[[], Float]] = {  # each decision's reward as printed
        "er": lambda: reward_er(rec),
        "lt": lambda: reward_lt(rec),
        "dc": lambda: reward_dc(rec, N),
        "ft": lambda: reward_ft(rec, sc),
        "td": lambda: reward_td(rec, sc, modes["td"]),  # 'swarm' or 'printed' reading
    }
    out: dict[str, Float] = {"ap": ap.observe(rec)}
    for d, own in printed.items():
        mode = modes[d]
        if mode == "team":
            out[d] = team(rec, M if SPECS[d].role == "leader" else N)
        elif mode == "follower" or (mode == "swarm" and SPECS[d].role == "leader"):
            out[d] = shared[mode]  # type: ignore[assignment]
        else:
            out[d] = own()
    return out


def check_mode(decision: str, mode: Any) -> str:
    """``mode`` if it is one of the decision's reward modes (:data:`MODES`), else one ValueError
    ``rewards.<decision>=<mode>: must be one of [...]`` (the one check of a reward mode)."""
    if mode not in MODES[decision]:
        raise ValueError(f"rewards.{decision}={mode!r}: must be one of {list(MODES[decision])}")
    return mode


def check_modes(modes: dict[str, str]) -> None:
    """Raise ValueError naming the first decision whose reward mode is unknown."""
    for d in MODES:
        check_mode(d, modes.get(d))


class APReward:
    """Eq. (19) bookkeeping: tasks computed by each leader, per episode or since its placement.

    ``cumulative`` (as printed): r^AP_m(t) = tasks computed by leader m in slots 1..t.
    ``since_placement``: tasks computed by m under its current placement (reset at each return).
    """

    def __init__(self, batch: int, M: int, kappa: float, mode: str = "cumulative") -> None:
        self.mode, self.kappa = check_mode("ap", mode), kappa
        self.total = np.zeros((batch, M))
        self.since = np.zeros((batch, M))

    def reset(self) -> None:
        self.total[:] = 0.0
        self.since[:] = 0.0

    def observe(self, rec: dict[str, np.ndarray]) -> Float:
        """Add this slot's tasks; return the reward of each leader (B, M) for this slot."""
        tasks = rec["task_L"] / self.kappa
        self.total += tasks
        self.since += tasks
        reward = self.total.copy() if self.mode == "cumulative" else self.since.copy()
        self.since[rec["eps"]] = 0.0  # a return starts a new placement
        return reward

    def state_dict(self) -> dict:
        return {"total": self.total.copy(), "since": self.since.copy()}

    def load_state_dict(self, d: dict) -> None:
        self.total[:] = d["total"]
        self.since[:] = d["since"]
