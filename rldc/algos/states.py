"""State encoders for tabular learners: observation -> per-decision integer state (B, agents, d).

``printed``: the paper's states (section III), as in ``rldc.envs.spaces``: ER all energy levels,
AP all placements, LT and DC all leader positions and delta, FT all follower positions and delta,
TD its leader's and its own applications and delta. They grow with the joint configuration, so a
table rarely revisits a state at the paper's size (see docs/results.md).

``local``: a compact, egocentric reading (beyond the paper) whose tables stay small:
  ER  (own energy level, 1 if the other hovering leaders already hold every type)
  AP  (bitmask of the types the other leaders hold,)
  LT  (own large-grid x, y, own swarm size)
  DC  (own leader, own leader's swarm size, own cell offset)
  FT  (own cell offset x, y, devices in the cell it lands on before its move capped at 3,
       its leader's planned move: Algorithm 1 has leaders act first)
  TD  (own placement bitmask, own leader's placement bitmask)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rldc.envs import spaces
from rldc.sim.plan import planned_cells
from rldc.sim.simulator import Simulator


def printed_states(
    obs: dict[str, np.ndarray], sim: Simulator, role: str | None = None
) -> dict[str, NDArray]:
    """The paper's per-learner states (of one role's decisions, or all six for ``None``)."""
    out: dict[str, NDArray] = {}
    if role in (None, "leader"):
        out.update(spaces.leader_observations(obs))
    if role in (None, "follower"):
        out.update(spaces.follower_observations(obs))
    return out


def _bitmask(omega: NDArray[np.bool_]) -> NDArray[np.int64]:
    return (omega.astype(np.int64) << np.arange(omega.shape[-1])).sum(axis=-1)


def local_states(
    obs: dict[str, np.ndarray], sim: Simulator, role: str | None = None
) -> dict[str, NDArray]:
    """Compact egocentric states (module docstring) of one role's decisions (all for None)."""
    B, M, N = sim.B, sim.M, sim.N
    b = np.arange(B)[:, None]
    omega_L, lo = obs["omega_L"], obs["leader_of"]
    held = omega_L.astype(np.int64)
    others = held.sum(axis=1, keepdims=True) - held  # (B, M, C) copies held by the others
    covered = (others > 0).all(axis=2)
    size = np.zeros((B, M), dtype=np.int64)
    np.add.at(size, (np.broadcast_to(b, (B, N)), lo), 1)
    out: dict[str, NDArray] = {}
    if role in (None, "leader"):
        out["er"] = np.stack([obs["energy_level"], covered.astype(np.int64)], axis=2)
        out["ap"] = _bitmask(others > 0)[..., None]
        out["lt"] = np.concatenate([obs["leader_cell"], size[..., None]], axis=2)
    if role in (None, "follower"):
        off = obs["follower_off"]
        plan, cell = planned_cells(obs, sim.L, sim.sc.flat)
        dev = obs["cell_devices"][b, cell[..., 0] * sim.Gc + cell[..., 1]]
        off_idx = off[..., 0] * sim.L + off[..., 1]
        out["dc"] = np.stack([lo, size[b, lo], off_idx], axis=2)
        out["ft"] = np.stack([off[..., 0], off[..., 1], np.minimum(dev, 3), plan], axis=2)
        out["td"] = np.stack([_bitmask(obs["omega_F"]), _bitmask(omega_L)[b, lo]], axis=2)
    return out


STATE_FNS = {"printed": printed_states, "local": local_states}
