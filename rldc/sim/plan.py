"""Algorithm 1's information structure: leaders decide first, followers see their moves.

The coordinator adds ``leader_next_cell`` to the observation the followers act on; state
functions and fixed rules read it through :func:`planned_cells`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rldc.sim.tables import MOVES, STEPS


def leader_next_cell(
    obs: dict[str, np.ndarray], er: NDArray[np.int64], lt: NDArray[np.int64], side: int
) -> NDArray[np.int64]:
    """Where each leader will be after this slot's moves, as its decisions say (B, M, 2): the
    neighbouring cell of an allowed LT move, else (returning, forced home, masked move, the
    lattice's edge) its own cell. ``side``: cells per side of the leaders' lattice. A lost
    conflict or a stuck leader (all moves blocked: its mask is all true) is not foreseen."""
    allowed = np.take_along_axis(obs["mask_lt"], lt[..., None], axis=2)[..., 0]
    target = obs["leader_cell"] + STEPS[lt]  # LT = 4 (leader_stay, D17): its own cell
    inside = ((target >= 0) & (target < side)).all(axis=-1)
    moves = allowed & inside & (er == 0) & obs["mask_er"][..., 0]
    return np.where(moves[..., None], target, obs["leader_cell"])


def with_plan(obs: dict[str, np.ndarray], plan: NDArray[np.int64]) -> dict[str, np.ndarray]:
    """The observation followers act on (Algorithm 1: leaders act first): ``obs`` plus
    ``leader_next_cell`` (B, M, 2), the large grid each swarm is heading for."""
    out = dict(obs)
    out["leader_next_cell"] = plan
    return out


def planned_cells(
    obs: dict[str, np.ndarray], L: int, no_swarm: bool = False
) -> tuple[NDArray, NDArray]:
    """Per follower: its leader's planned move (0-3 as MOVES, 4 = none) and the small cell it
    will occupy before its own FT move, from ``leader_next_cell`` (Algorithm 1: leaders act
    first). ``L``: small cells per large-grid side. Without a plan in ``obs`` (or without
    swarms): 4 and its current cell."""
    cell = obs["follower_cell"]
    nxt = obs.get("leader_next_cell")
    B, N = obs["leader_of"].shape
    if nxt is None or no_swarm:
        return np.full((B, N), 4, dtype=np.int64), cell
    b = np.arange(B)[:, None]
    lo = obs["leader_of"]
    step = (nxt - obs["leader_cell"])[b, lo]  # (B, N, 2) in large grids
    code = (MOVES[None, None] == step[:, :, None, :]).all(axis=-1)  # (B, N, 4)
    plan = np.where(code.any(axis=-1), code.argmax(axis=-1), 4)
    return plan, nxt[b, lo] * L + obs["follower_off"]
