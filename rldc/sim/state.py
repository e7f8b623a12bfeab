"""The step state: what the simulator's phases share, handed to them as one object.

A :class:`StepState` holds the hot path's caches of one :class:`rldc.sim.simulator.Simulator`:
index bases and templates built once per simulator (copied each slot: ``np.ones``/``np.full``
cost more than a copy), the agents' cell keys and what follows from them (:func:`set_positions`),
and the coming slot's masks as ``motion.resolve`` reads them (written by
``motion.update_masks``). The phases (``motion``, ``demand``, ``service``) read and write these
fields and read the simulator's public state (scenario, tables, positions, batteries,
placements); they never touch the simulator's own attributes, and nothing here imports it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

IntArray = NDArray[np.int64]


class StepState:
    """The phases' shared caches (leading batch axis B; A = M + N agents, leaders first; W the
    move caches' width: 4 moves, or 5 with a stay). Flat-index bases address rows of
    C-contiguous arrays: row (b, agent) of a (B, X, k) array starts at (b * X + agent) * k."""

    __slots__ = (
        # built once per simulator
        "b",  # (B, 1) batch index
        "bM",  # (B, 1) b * M: flat (env, leader)
        "W",  # width of the (B, A, W) move caches
        "stay",  # W == 5
        "stay_col",  # (1, A, 5): column 4 (stay) allowed to those who have it
        "nostay",  # (1, A, 1): stuck without a stay of their own (all-true mask, D4)
        "action_n",  # Scenario.action_counts
        "absent_L",  # D15 followers_only: leaders take no part
        "no_dele",  # D15 swarm_geometry: DC stays, TD = 0
        "n_srv",  # server rows (leaders serve only under every_uav)
        "k",  # constants of the hot path as 0-d arrays (a Python scalar costs a ufunc call)
        "zipf_bins",  # demand.zipf_rank's table
        "iM",  # (1, M) arange
        "iN",  # (1, N) arange
        "iaA",  # (B, A) flat base into (B, A, W)
        "iaNM",  # (B, N) flat base into (B, N, M)
        "arM3",  # (1, M, 1) arange
        "boff_free",  # (B, 1) row offsets of the flat (B, keys + 1) maps
        "boff_map",  # (B, 1) row offsets of the flat (B, Gc^2 + 1) cell map
        "boff_C",  # (B, 1) row offsets of (B, C)
        "zeros_B",  # (B,) int zeros
        "neg1_M",  # (B * M,) -1
        "inf_M",  # (B * M,) inf
        "inf_srv",  # (B * n_srv,) inf
        "cellmap0",  # (B * (Gc^2 + 1),) -1: server per cell
        "claim0",  # (B * (keys + 1),) int max: motion.lost_claims' map
        "claim_idx",  # {A: tiled arange}, motion.lost_claims
        "free0",  # (B, keys + 1) occupancy template (the last column: the off-lattice sentinel)
        "er0",  # (B, M, 2) ER mask template
        "ap0",  # (B, M, P) AP mask template
        "td0",  # (B, N, 2) TD mask template
        # the devices (Simulator.set_devices)
        "rx_F",  # (B, K) eq. (1) received power at a follower server
        "rx_L",  # (B, K) at a leader server
        "dev_map",  # (B * K,) each device's entry in the flat cell map
        "boff_K",  # (B * K,) env offset of the servers
        # the agents' keys (set_positions)
        "key",  # (B, A) flat cell keys
        "lo2",  # (B, N) flat (env, leader) of each follower
        "flat_lo",  # lo2.ravel() (swarm mode)
        "okey",  # (B, N) offset keys (swarm mode)
        "gk",  # (B, N) (grid, offset) table index (swarm mode)
        "size",  # (B * M,) swarm sizes (swarm mode)
        # the coming slot (motion.update_masks)
        "forced",  # (B, M) forced returns
        "nbr",  # (B, A, W) neighbour keys, -1 off the lattice
        "raw",  # (B, A, W) legal and free moves
        "mask",  # (B, A, W) published move mask
        "mask_dc",  # (B, N, M)
        "dck",  # (B, N, M) DC target keys
    )

    def __init__(self, **fields: Any) -> None:
        for name, value in fields.items():
            setattr(self, name, value)


def set_positions(st: StepState, tab: Any, flat: bool, key: IntArray, lo: IntArray) -> None:
    """Cache the agent keys (B, A) and what follows from them; ``lo`` (B, N) is each follower's
    leader, ``tab`` the scenario's tables (``rldc.sim.tables``), ``flat`` the no-swarm lattice."""
    st.key = key
    st.lo2 = st.bM + lo
    if not flat:
        M = key.shape[1] - lo.shape[1]
        st.flat_lo = st.lo2.ravel()
        st.okey = tab.okey_of_key[key[:, M:]]
        st.gk = (key[:, :M] * st.k.L2).ravel()[st.lo2] + st.okey  # (grid, offset)
        st.size = np.bincount(st.flat_lo, minlength=key.shape[0] * M)  # swarm sizes
