"""What a learned advantage over the greedy heuristic is relative to: the rule block.

A distilled head (:mod:`rldc.learners.distilled`) predicts every action's gain over the greedy
rule's action; its inputs end with that action (and, for FT, the crowding of its target), so it
need not re-derive the rule from the features.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from rldc.algos.coordinator import GUIDE_RULES
from rldc.algos.rules import RULES
from rldc.sim.plan import planned_cells
from rldc.sim.tables import STEPS

__all__ = ["rule_block"]


def rule_block(sim: Any, obs: dict, d: str) -> NDArray[np.float32]:
    """What the advantage is relative to, as features (B, n_agents, A + 1): the one-hot of the
    greedy rule's action (ties broken by a fixed generator, so collection and acting agree) and,
    for FT, how many other followers' greedy targets are the same small cell (0 elsewhere)."""
    a = RULES[d][GUIDE_RULES[d]](sim, obs, np.random.default_rng(0))
    out = np.zeros((*a.shape, sim.sc.action_counts[d] + 1), dtype=np.float32)
    np.put_along_axis(out, a[..., None], 1.0, axis=-1)
    if d == "ft":
        _, cell = planned_cells(obs, sim.L, sim.sc.flat)
        tgt = cell + STEPS[a]
        out[..., -1] = (tgt[:, :, None] == tgt[:, None, :]).all(axis=-1).sum(axis=-1) - 1
    return out
