"""The slot record: every field ``Simulator.step`` returns, its shape (after the leading batch
axis B) and unit. ``Simulator.slot_record`` holds exactly these keys (tested), and rewards,
metrics and analysis read only these."""

from __future__ import annotations

from typing import NamedTuple


class Field(NamedTuple):
    shape: str  # symbolic, after the batch axis: "" is a scalar per environment
    unit: str
    meaning: str


FIELDS: dict[str, Field] = {
    # spec section 10
    "device_pos": Field("K,2", "m", "device positions (static within an episode)"),
    "requests": Field("K", "type", "requested task type, -1 for no request"),
    "served_by": Field(
        "K",
        "index",
        "serving UAV (followers 0..N-1; flat mode: leaders 0..M-1 "
        "then followers M..M+N-1), -1 outside every UAV's cell",
    ),  # fmt: skip
    "leader_pos": Field(
        "M,2", "m", "leader positions after the moves (a returning leader: the grid it left from)"
    ),  # fmt: skip
    "follower_pos": Field("N,2", "m", "follower positions after the moves"),
    "delta": Field("M,N", "bool", "membership after the slot: follower n in leader m's swarm"),
    "eps": Field("M", "bool", "leader returns to the depot this slot (chosen or forced)"),
    "phi": Field("M,N,C", "bool", "follower n delegates type c to leader m"),
    "omega_L": Field("M,C", "bool", "placement in force during the slot"),
    "omega_F": Field("N,C", "bool", "follower applications"),
    "dist_L": Field("M", "m", "leader flight: the move, or d_ret when returning"),
    "dist_F": Field("N", "m", "follower flight"),
    "t_hov_L": Field("M", "s", "leader hover time (0 when returning)"),
    "t_hov_F": Field("N", "s", "follower hover time"),
    "task_L": Field("M", "bit", "eq. (6): bits computed by each leader"),
    "task_F": Field("N", "bit", "eq. (5): bits computed by each follower"),
    "e_comp_L": Field("M", "J", "leader computing energy"),
    "e_pro_L": Field("M", "J", "eq. (7) leader propulsion (0 when returning)"),
    "e_ret_L": Field("M", "J", "E^ret, the flight to the depot (0 unless returning)"),
    "e_comp_F": Field("N", "J", "follower computing energy"),
    "e_pro_F": Field("N", "J", "eq. (8) follower propulsion"),
    "ee": Field("", "bit/J", "E^effi of the slot (0 when the energy is 0)"),
    # counts
    "drop_unserved": Field("", "requests", "requests outside every UAV's cell"),
    "drop_lost": Field("", "requests", "requests slower than the server's hover time"),
    "drop_no_app": Field(
        "", "requests", "received requests of types the server lacks, not delegated"
    ),  # fmt: skip
    "drop_leader_no_app": Field("", "requests", "delegated requests the leader cannot compute"),
    "n_forced_returns": Field("", "leaders", "returns forced by a low battery over a 'stay'"),
    "refused": Field("", "actions", "masked choices (each refused: the agent stays)"),
    "conflicts": Field("", "agents", "claims lost to a lower-index agent or to constraint (10)"),
    # extras
    "forced_return": Field("M", "bool", "forced return that overrode a 'stay'"),
    "overflow_L": Field("M", "bit", "delegated bits beyond the leader's capacity"),
    "overflow_F": Field("N", "bit", "received bits beyond the follower's capacity"),
    "dc_switch": Field("N", "bool", "executed DC switch"),
    "t_dele": Field("N,C", "s", "eq. (4) delegation time per type"),
    "e_tx_F": Field("N", "J", "p^F T^dele (in `energy` only with count_delegation_tx)"),
    "qos_violated": Field("", "bool", "constraint (11): a type no hovering leader holds"),
    "tasks": Field("", "bit", "sum of task_L and task_F"),
    "energy": Field("", "J", "system energy of the slot"),
    "E_remain": Field("M", "J", "leader batteries after the slot"),
    "bits_to_L": Field("N", "bit", "delegated bits of types the follower's leader holds"),
    "executed_er": Field("M", "bool", "ER took effect (false: a forced return overrode 'stay')"),
    "executed_ap": Field("M", "bool", "a placement was installed (the leader returned)"),
    "executed_lt": Field("M", "bool", "the leader moved (or stayed) as chosen"),
    "executed_dc": Field("N", "bool", "stayed, or switched as chosen"),
    "executed_ft": Field("N", "bool", "moved (or stayed) as chosen inside the swarm"),
    "executed_td": Field("N", "bool", "TD had an effect (the leader hovers; no swarm: TD = 0)"),
}


def shape_of(name: str, M: int, N: int, K: int, C: int) -> tuple[int, ...]:
    """The per-environment shape of a record field for a scenario's sizes."""
    sizes = {"M": M, "N": N, "K": K, "C": C, "2": 2}
    s = FIELDS[name].shape
    return tuple(sizes[d] for d in s.split(",")) if s else ()
