"""Fixed (non-learned) policies for each decision, vectorised over (B, agents).

Each rule maps (observation, rng) to an int array of actions; masks are always respected.
These are the baselines' and ablations' building blocks (spec section 9, the ablations).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from rldc.model.decisions import DECISIONS, SPECS
from rldc.sim.plan import planned_cells
from rldc.sim.simulator import STEPS, Simulator

Obs = dict[str, np.ndarray]
Rule = Callable[[Simulator, Obs, np.random.Generator], NDArray[np.int64]]


def random_valid(mask: NDArray[np.bool_], rng: np.random.Generator) -> NDArray[np.int64]:
    """Uniform random valid action per row of a (..., A) mask."""
    return np.argmax(rng.random(mask.shape) * mask, axis=-1)


def random_actions(
    sim: Simulator, rng: np.random.Generator, p_return: float = 0.05
) -> dict[str, NDArray[np.int64]]:
    """Simulator actions drawn uniformly among the valid ones, except ER: return with probability
    ``p_return`` (or when forced). Uniform ER would send leaders home every other slot."""
    out = {
        key: random_valid(sim.masks[f"mask_{key}"], rng) for key in ("ap", "lt", "dc", "ft", "td")
    }
    forced = ~sim.masks["mask_er"][..., 0]
    out["er"] = ((rng.random(forced.shape) < p_return) | forced).astype(np.int64)
    return out


def _masked_argmax(score: NDArray, mask: NDArray[np.bool_], rng: np.random.Generator) -> NDArray:
    """Argmax of score over valid actions, ties broken at random."""
    noisy = np.where(mask, score + 1e-9 * rng.random(score.shape), -np.inf)
    return np.argmax(noisy, axis=-1)


# ------------------------------------------------------------------------------------- ER
def er_random(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return random_valid(obs["mask_er"], rng)


def er_never(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    """Return only when forced by the battery (the simulator's safety rule)."""
    return (~obs["mask_er"][..., 0]).astype(np.int64)


def er_threshold(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    """Return when the energy level is at most 2 units (or when forced)."""
    low = obs["energy_level"] <= 2
    return (low | ~obs["mask_er"][..., 0]).astype(np.int64)


# ------------------------------------------------------------------------------------- AP
def ap_random(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return random_valid(obs["mask_ap"], rng)


def ap_keep(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return obs["placement_L"].copy()


def ap_popularity(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    """Install the placement covering most of last slot's requests (ties at random)."""
    req = sim.slot_record.get("requests") if sim.slot_record else None
    B, M = obs["placement_L"].shape
    if req is None:
        counts = np.zeros((B, sim.C))
    else:
        C1 = sim.C + 1  # one bincount over all rows: type + 1 in row b's block, column 0 = -1
        flat = (req + (np.arange(B)[:, None] * C1 + 1)).ravel()
        counts = np.bincount(flat, minlength=B * C1).reshape(B, C1)[:, 1:].astype(float)
    score = counts @ sim.placements.T.astype(float)  # (B, P)
    score = np.broadcast_to(score[:, None, :], (B, M, score.shape[1]))
    return _masked_argmax(score, obs["mask_ap"], rng)


# ------------------------------------------------------------------------------------- LT
def lt_random(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return random_valid(obs["mask_lt"], rng)


def _neighbour_demand(
    sim: Simulator, cells: NDArray, side: int, per: int, demand: NDArray, n: int = 4
) -> NDArray:
    """Demand in each of the 4 neighbouring cells of a side x side lattice of blocks of per x per
    small cells (and, with ``n`` = 5, the own cell: the stay action); demand is (B, Gc*Gc).
    Returns (B, A, n)."""
    B = demand.shape[0]
    grid = demand.reshape(B, sim.Gc, sim.Gc)
    if per > 1:
        g = side * per
        grid = grid[:, :g, :g].reshape(B, side, per, side, per).sum(axis=(2, 4))
    target = cells[:, :, None, :] + STEPS[None, None, :n]
    inside = ((target >= 0) & (target < side)).all(axis=-1)
    tx = np.clip(target[..., 0], 0, side - 1)
    ty = np.clip(target[..., 1], 0, side - 1)
    vals = grid[np.arange(B)[:, None, None], tx, ty]
    return np.where(inside, vals, -1.0)


def lt_greedy(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    """Move toward the neighbouring large grid with the most devices (or stay, with
    ``leader_stay``, where its own grid has the most)."""
    n = obs["mask_lt"].shape[-1]
    if sim.sc.flat:
        score = _neighbour_demand(sim, obs["leader_cell"], sim.Gc, 1, obs["cell_devices"], n)
    else:
        score = _neighbour_demand(sim, obs["leader_cell"], sim.sc.G, sim.L, obs["cell_devices"], n)
    return _masked_argmax(score.astype(float), obs["mask_lt"], rng)


# ------------------------------------------------------------------------------------- DC
def dc_stay(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return obs["leader_of"].copy()


def dc_random(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return random_valid(obs["mask_dc"], rng)


# ------------------------------------------------------------------------------------- FT
def ft_random(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return random_valid(obs["mask_ft"], rng)


def ft_greedy(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    """Move toward the neighbouring small cell with the most devices (inside the swarm),
    anticipating the leader's move: the cells scored are those around where the follower lands
    in the swarm's next large grid (``leader_next_cell``, set by the coordinator)."""
    _, cell = planned_cells(obs, sim.L, sim.sc.flat)
    n = obs["mask_ft"].shape[-1]  # 4 moves, or 5 with follower_stay
    score = _neighbour_demand(sim, cell, sim.Gc, 1, obs["cell_devices"], n)
    return _masked_argmax(score.astype(float), obs["mask_ft"], rng)


def ft_myopic(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    """The myopic greedy FT (``algo.ft=myopic``): scores the cells around the follower's current
    cell, blind to its leader's move (a baseline for the anticipating rule)."""
    n = obs["mask_ft"].shape[-1]
    score = _neighbour_demand(sim, obs["follower_cell"], sim.Gc, 1, obs["cell_devices"], n)
    return _masked_argmax(score.astype(float), obs["mask_ft"], rng)


# ------------------------------------------------------------------------------------- TD
def td_always(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return np.where(obs["mask_td"][..., 1], 1, 0)


def td_never(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return np.zeros(obs["leader_of"].shape, dtype=np.int64)


def td_random(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    return random_valid(obs["mask_td"], rng)


def td_greedy(sim: Simulator, obs: Obs, rng: np.random.Generator) -> NDArray[np.int64]:
    """Delegate when the leader holds a type the follower lacks."""
    lead = np.take_along_axis(obs["omega_L"], obs["leader_of"][..., None], axis=1)
    useful = (lead & ~obs["omega_F"]).any(axis=2)
    return np.where(useful & obs["mask_td"][..., 1], 1, 0)


# The rule names are the vocabulary's (rldc.model.decisions: TABLE); each is the function
# ``<decision>_<name>`` of this module (a name without its function fails at import).
RULES: dict[str, dict[str, Rule]] = {
    d: {name: globals()[f"{d}_{name}"] for name in SPECS[d].rules} for d in DECISIONS
}
