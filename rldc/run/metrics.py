"""The TensorBoard tags of a run, and slot record -> scalars (the ``record/...`` tags).

Every tag a run writes is named here: the loop's (``charts/...``, ``eval/...``, ``hparam/...``),
the per-decision tags of what the coordinator and the learners report (they name quantities,
e.g. ``("reward", "ft")`` or ``("loss", "ft")``; :func:`decision_tag` makes the tag), and the
``record/...`` tags of what a policy does per slot: means over the B environments of per-slot
totals (counts, bits, J), averaged over an episode's slots by :class:`RecordMeans`.
"""

from __future__ import annotations

import numpy as np

# ---------------------------------------------------------------------- the loop's tags
EE_EPISODE = "charts/ee_episode"  # a training episode's time-average E^effi (bit/J)
EE_SUM = "charts/ee_sum"  # ... and Algorithm 1's per-episode sum
EPSILON = "charts/epsilon"  # the exploration rate at the episode's last slot
GUIDE = "charts/guide"  # the probability of heuristic-guided exploration, likewise
SPS = "charts/sps"  # env-slots per second of the episode
EVAL_EE = "eval/ee"  # mean greedy evaluation E^effi
HPARAM_EVAL_EE = "hparam/eval_ee"  # the final evaluation, in TensorBoard's HParams table
EVAL = "eval_"  # prefix of the greedy evaluation's record/... and unseen/... tags
UNSEEN = "unseen"  # group of the learners' stats() (tabular: share of unseen states)

# Per decision d: what the coordinator (reward, executed), the loop (table_size) and the learners
# (DQN heads: replay, grad_steps, loss, q, grad_norm) report -> the tag.
DECISION_TAGS = {
    "reward": "rewards/{d}",  # mean reward over the decision's active agents
    "executed": "executed/{d}",  # share of agents whose decision took effect
    "deviate": "anchor/{d}",  # anchored acting: share of agents whose action is not the rule's
    "plan": "plan/changes_{d}",  # algo.plan: the rollout planner's changes per slot
    "table_size": "tables/{d}",  # Q-table entries (tabular learners only)
    "replay": "replay/{d}",  # transitions in the replay buffer
    "grad_steps": "charts/grad_steps_{d}",  # gradient steps of the update
    "loss": "losses/{d}",
    "demo": "losses/demo_{d}",  # learner=dqfd: the large-margin loss on the demonstrations
    "q": "q/{d}",  # mean Q(s, a) of the sampled batches (normalised units)
    "grad_norm": "grad_norm/{d}",  # before clipping
}

# TensorBoard's Custom Scalars layout of a run: {category: {chart title: [tag regexes]}}.
LAYOUT = {
    "rldc": {
        "energy efficiency (bit/J)": [EE_EPISODE, EVAL_EE],
        "rewards": ["rewards/.*"],
        "learners": ["tables/.*", "losses/.*", "q/.*", "grad_norm/.*", "replay/.*"],
        "policy (per slot)": ["record/.*"],
        "executed share": ["executed/.*"],
        "off the heuristic (anchored acting)": ["anchor/.*"],
        "rollout planner (changes per slot)": ["plan/.*"],
        "unseen tabular states": [f"{UNSEEN}/.*", f"{EVAL}{UNSEEN}/.*"],
    }
}


def decision_tag(quantity: str, decision: str) -> str:
    """The tag of a per-decision quantity: ``decision_tag("loss", "ft") == "losses/ft"``."""
    return DECISION_TAGS[quantity].format(d=decision)


def decision_scalars(values: dict[tuple[str, str], float]) -> dict[str, float]:
    """``{(quantity, decision): value}`` (what the coordinator reports) -> ``{tag: value}``."""
    return {decision_tag(q, d): v for (q, d), v in values.items()}


def stats_tag(group: str, stat: str, decision: str) -> str:
    """The tag of a learner's ``stats()`` entry: ``stats_tag(UNSEEN, "unseen", "ft")``."""
    return f"{group}/{stat}_{decision}"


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
