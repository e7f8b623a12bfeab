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
  FT  (own cell offset x, y, devices in own cell capped at 3)
  TD  (own placement bitmask, own leader's placement bitmask)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rldc.envs import spaces
from rldc.envs.simulator import Simulator

STATE_KINDS = ("printed", "local")


def printed_states(obs: dict[str, np.ndarray], sim: Simulator) -> dict[str, NDArray]:
    """The paper's per-learner states."""
    return {**spaces.leader_observations(obs), **spaces.follower_observations(obs)}


def _bitmask(omega: NDArray[np.bool_]) -> NDArray[np.int64]:
    return (omega.astype(np.int64) << np.arange(omega.shape[-1])).sum(axis=-1)


def local_states(obs: dict[str, np.ndarray], sim: Simulator) -> dict[str, NDArray]:
    """Compact egocentric states (module docstring)."""
    B, M, N = sim.B, sim.M, sim.N
    b = np.arange(B)[:, None]
    omega_L, lo = obs["omega_L"], obs["leader_of"]
    held = omega_L.astype(np.int64)
    others = held.sum(axis=1, keepdims=True) - held  # (B, M, C) copies held by the others
    covered = (others > 0).all(axis=2)
    size = np.zeros((B, M), dtype=np.int64)
    np.add.at(size, (np.broadcast_to(b, (B, N)), lo), 1)
    off = obs["follower_off"]
    cell = obs["follower_cell"]
    dev = obs["cell_devices"][b, cell[..., 0] * sim.Gc + cell[..., 1]]
    off_idx = off[..., 0] * sim.L + off[..., 1]
    return {
        "er": np.stack([obs["energy_level"], covered.astype(np.int64)], axis=2),
        "ap": _bitmask(others > 0)[..., None],
        "lt": np.concatenate([obs["leader_cell"], size[..., None]], axis=2),
        "dc": np.stack([lo, size[b, lo], off_idx], axis=2),
        "ft": np.stack([off[..., 0], off[..., 1], np.minimum(dev, 3)], axis=2),
        "td": np.stack([_bitmask(obs["omega_F"]), _bitmask(omega_L)[b, lo]], axis=2),
    }


STATE_FNS = {"printed": printed_states, "local": local_states}
