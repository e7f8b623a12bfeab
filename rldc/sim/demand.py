"""Demand phase: each device requests with probability p_request a task type drawn from the
Zipf popularity (spec 4; the ranking is re-drawn every ``shift_every`` slots by the simulator)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from rldc.sim.simulator import Simulator
    from rldc.sim.state import StepState

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


def zipf_rank(
    cdf: FloatArray, bins: tuple[FloatArray, IntArray, FloatArray] | None, u: FloatArray
) -> IntArray:
    """``cdf.searchsorted(u, side="right")`` (the rank drawn by inverse CDF) without branches:
    u * R is exact for R a power of two, so u's bin is exact; the rank is the count below the bin
    plus one if u reaches the bin's own value (``tables.rank_bins``). Binary search mispredicts on
    random u."""
    if bins is None:
        return cdf.searchsorted(u, side="right")
    R, below, inside = bins
    j = (u * R).astype(np.intp)
    return below[j] + (u >= inside[j])


def draw(
    sim: Simulator, st: StepState, override: IntArray | None = None
) -> tuple[IntArray, NDArray[np.bool_]]:
    """This slot's requests (B, K): a task type per device or -1, and who requests. ``override``
    replaces the draw; the generator still advances, so the episode's later draws are unchanged,
    unless ``sim.draw_under_override`` is False (a batch whose every slot's requests are given,
    as the rollout planner's: the draw would be thrown away)."""
    if override is not None and not sim.draw_under_override:
        return override, override >= 0
    B, k = sim.B, st.k
    u = sim.rng.random((2, B, sim.K))
    requesting = u[0] < k.p_request
    rank = zipf_rank(sim.zipf_cdf, st.zipf_bins, u[1])  # < C: u < 1 = zipf_cdf[-1]
    rtype = sim.popularity.ravel()[rank if B == 1 else rank + st.boff_C]
    requests = np.where(requesting, rtype, k.minus1)
    if override is not None:
        requests = override
        requesting = requests >= 0
    return requests, requesting
