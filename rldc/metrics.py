"""Slot record -> scalars: what a policy does, per slot (the ``record/...`` TensorBoard tags).

Every tag is named here. Values are means over the B environments of per-slot totals (counts,
bits, J), averaged over an episode's slots by :class:`RecordMeans`.
"""

from __future__ import annotations

import numpy as np

ENERGY_TERMS = ("e_comp_L", "e_pro_L", "e_ret_L", "e_comp_F", "e_pro_F", "e_tx_F")
DROPS = ("drop_unserved", "drop_lost", "drop_no_app", "drop_leader_no_app")


def record_scalars(rec: dict[str, np.ndarray], kappa: float) -> dict[str, float]:
    """Per-slot scalars of one record (means over the batch). Units: J, tasks (bits / kappa),
    counts, rates in [0, 1]. (One reduction per field: this runs every slot.)"""
    B = rec["ee"].shape[0]
    inv = 1.0 / B
    out: dict[str, float] = {f"record/{k}_J": float(rec[k].sum()) * inv for k in ENERGY_TERMS}
    out["record/energy_J"] = float(rec["energy"].sum()) * inv
    asked = rec["requests"] >= 0
    out["record/requests"] = np.count_nonzero(asked) * inv
    out["record/captured"] = np.count_nonzero(asked & (rec["served_by"] >= 0)) * inv
    out["record/computed_tasks"] = float(rec["tasks"].sum()) * inv / kappa
    for k in DROPS:
        out[f"record/{k}"] = float(rec[k].sum()) * inv
    over = float(rec["overflow_L"].sum()) + float(rec["overflow_F"].sum())
    out["record/overflow_tasks"] = over * inv / kappa
    out["record/return_rate"] = np.count_nonzero(rec["eps"]) / rec["eps"].size
    out["record/forced_returns"] = float(rec["n_forced_returns"].sum()) * inv
    out["record/delegation_rate"] = np.count_nonzero(rec["bits_to_L"]) / rec["bits_to_L"].size
    out["record/dc_switch_rate"] = np.count_nonzero(rec["dc_switch"]) / rec["dc_switch"].size
    out["record/refused"] = float(rec["refused"].sum()) * inv
    out["record/conflicts"] = float(rec["conflicts"].sum()) * inv
    return out


class RecordMeans:
    """Running per-slot means of :func:`record_scalars` over an episode, plus the key ratios."""

    def __init__(self, kappa: float) -> None:
        self.kappa = kappa
        self.sums: dict[str, float] = {}
        self.n = 0

    def add(self, rec: dict[str, np.ndarray]) -> None:
        for k, v in record_scalars(rec, self.kappa).items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.n += 1

    def means(self, serving_uavs: int) -> dict[str, float]:
        """Episode means, with ``record/captured_per_server`` (captured requests per serving
        UAV and slot) and ``record/share_computed`` (computed tasks over captured requests)."""
        if self.n == 0:
            return {}
        out = {k: v / self.n for k, v in self.sums.items()}
        out["record/captured_per_server"] = out["record/captured"] / max(serving_uavs, 1)
        cap = out["record/captured"]
        out["record/share_computed"] = out["record/computed_tasks"] / cap if cap > 0 else 0.0
        return out
