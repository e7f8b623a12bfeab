"""Face options shared by the PettingZoo and TorchRL faces: observation, reward, action layout,
invalid-action handling, and the per-decision rewards group.

Options (each checked at construction; a bad value fails with one line naming the allowed ones):

``obs``
  ``printed``   the paper's per-learner states (section III) as integers, as before: every leader
                sees the same global state (layout in ``rldc/envs/spaces.py``).
  ``features``  float32, normalised, egocentric, per agent: the feature vectors rldc's DQN reads
                (``rldc.envs.features.FeatureEncoder``, listed in docs/deep.md), with the
                agent's identity (index / (n - 1)), its position, energy, held applications and
                the device and request maps around it. Leaders get the ER/AP/LT vector, followers
                the DC vector (the FT/TD vector plus one block of M per-leader features). Entries
                are mostly in [0, 1]; the energy margin is in [-1, 1] and ``log1p`` counts exceed
                1 in dense cells, so the spaces are unbounded float32 boxes.
``reward``
  ``team``       every agent gets the slot's E^effi (bit/J), the paper's objective P1.
  ``decisions``  every agent gets its three per-decision rewards of the ``rewards`` group as
                 separate entries: a leader's r^ER (unitless: eps_m, or -10 on a QoS violation),
                 r^AP (tasks, bits / kappa, since the start of the episode as printed) and r^LT
                 (bit/J); a follower's r^DC, r^FT and r^TD (bit/J). A decision that was not
                 executed this slot earns 0: AP outside a return, LT on a return.
``actions``
  ``flat``      one Discrete per agent: ``P + 4`` for a leader (P "return and install placement
                p" entries, then 4 moves), ``8 M`` for a follower (``dc * 8 + ft * 2 + td``).
  ``factored``  one Discrete per decision, each with its own mask: a leader's ER (2), AP (P),
                LT (4); a follower's DC (M), FT (4), TD (2). Uniform exploration then returns to
                the depot half the time the ER mask allows it, not P / (P + 4) of the time.
``invalid``
  ``refuse``    a masked action is passed to the simulator, which refuses it (the agent stays or
                keeps its leader) and counts it in the slot record's ``refused``.
  ``raise``     a masked action raises ``InvalidActionError`` naming the agent, the environment
                and the decision values, before anything is stepped.
``rewards``
  the group of per-decision rewards read in ``decisions`` mode, one of
  ``rldc.model.rewards.GROUPS``:
  ``paper`` (eq. 18-22 and r^DC as printed: AP cumulative over the episode, TD over the
  follower's own swarm), ``aligned`` and ``team`` (beyond the paper, docs/deep.md). Units above
  are those of ``paper``; ``aligned``/``team`` rewards are efficiencies (bit/J) except r^AP.

A decision is *invalid* exactly when the simulator would refuse it: ER = stay while a return is
forced; LT masked on a stay; DC masked; FT masked while keeping the leader (FT is ignored on a
switch); TD masked (only in ``no_swarm`` mode). AP is never masked.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from rldc.model import rewards as R
from rldc.model.decisions import FOLLOWER_DECISIONS, LEADER_DECISIONS, TABLE
from rldc.sim.simulator import Simulator

OBS_MODES = ("printed", "features")
REWARD_MODES = ("team", "decisions")
ACTION_LAYOUTS = ("flat", "factored")
INVALID_MODES = ("refuse", "raise")
#: when the followers decide: with their leaders ("simultaneous", one env step a slot) or after
#: them, seeing the leaders' moves of the slot ("leaders_first", Algorithm 1's order: two steps)
ORDERS = ("simultaneous", "leaders_first")

#: rewards group -> per-decision reward modes: the groups of ``rldc.model.rewards.GROUPS`` (the one
#: place a group is looked up; a group added there is a face option here).
REWARD_GROUPS: dict[str, dict[str, str]] = R.GROUPS

#: Units of each per-decision reward (``decisions`` mode), from the decision table.
REWARD_UNITS = {s.name: s.reward_unit for s in TABLE}


class InvalidActionError(ValueError):
    """A masked action given to a face built with ``invalid="raise"``."""


def check_option(name: str, value: Any, allowed: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``allowed``; else raise one clear ``ValueError``."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name}={value!r}: must be one of {list(allowed)}")
    return value


def check_face_options(
    obs: Any, reward: Any, actions: Any, invalid: Any, rewards: Any
) -> tuple[str, str, str, str, str]:
    """The five face options, each checked against its allowed values (one clear error)."""
    reward_group(rewards)
    return (
        check_option("obs", obs, OBS_MODES),
        check_option("reward", reward, REWARD_MODES),
        check_option("actions", actions, ACTION_LAYOUTS),
        check_option("invalid", invalid, INVALID_MODES),
        rewards,
    )


def reward_group(name: str) -> dict[str, str]:
    """Keyword arguments of the per-decision reward functions of group ``name``."""
    check_option("rewards", name, tuple(REWARD_GROUPS))
    return REWARD_GROUPS[name]


class DecisionRewards:
    """Per-decision rewards of one rewards group from slot records (stateful: r^AP sums tasks)."""

    def __init__(self, sim: Simulator, group: str = "paper") -> None:
        self.modes = reward_group(group)
        self.group, self.sim = group, sim
        self.ap = R.APReward(sim.B, sim.M, sim.sc.kappa, self.modes["ap"])

    def reset(self) -> None:
        """Start of an episode."""
        self.ap.reset()

    def __call__(self, rec: dict[str, NDArray]) -> dict[str, NDArray[np.float32]]:
        """{decision: (B, M) or (B, N) float32}; 0 for a decision not executed this slot."""
        eps = rec["eps"]
        out = dict(R.decision_rewards(rec, self.sim.sc, self.modes, self.ap))
        out["ap"] = np.where(eps, out["ap"], 0.0)
        out["lt"] = np.where(eps, 0.0, out["lt"])
        return {k: np.asarray(v, dtype=np.float32) for k, v in out.items()}


class Features:
    """``features`` observations: (B, M, F_L) leader and (B, N, F_F) follower float32 arrays."""

    def __init__(self, sim: Simulator) -> None:
        from rldc.envs.features import FeatureEncoder  # lazy: only this mode needs it

        self.encoder = FeatureEncoder(sim)
        self.leader_dim = int(self.encoder.dims["er"])
        self.follower_dim = int(self.encoder.dims["dc"])

    def __call__(self, obs: dict[str, NDArray]) -> tuple[NDArray, NDArray]:
        enc = self.encoder(obs)
        return enc["er"], enc["dc"]


def _pick(mask: NDArray[np.bool_], a: NDArray[np.int64]) -> NDArray[np.bool_]:
    """mask[..., a] per agent: (B, A, n) and (B, A) -> (B, A)."""
    return np.take_along_axis(mask, a[..., None], axis=-1)[..., 0]


def invalid_leaders(obs: dict[str, NDArray], a: dict[str, NDArray]) -> NDArray[np.bool_]:
    """(B, M): the simulator would refuse this leader's (ER, AP, LT)."""
    stay = a["er"] == 0
    bad = ~_pick(obs["mask_er"], a["er"])
    bad |= stay & ~_pick(obs["mask_lt"], a["lt"])
    bad |= ~stay & ~_pick(obs["mask_ap"], a["ap"])
    return bad


def invalid_followers(obs: dict[str, NDArray], a: dict[str, NDArray]) -> NDArray[np.bool_]:
    """(B, N): the simulator would refuse this follower's (DC, FT, TD)."""
    keep = a["dc"] == obs["leader_of"]
    bad = ~_pick(obs["mask_dc"], a["dc"])
    bad |= keep & ~_pick(obs["mask_ft"], a["ft"])
    bad |= ~_pick(obs["mask_td"], a["td"])
    return bad


def check_valid(
    obs: dict[str, NDArray],
    actions: dict[str, NDArray],
    leader_names: list[str] | None = None,
    follower_names: list[str] | None = None,
    roles: tuple[str, ...] = ("leader", "follower"),
) -> None:
    """Raise ``InvalidActionError`` for the first agent whose decisions are masked (of the
    ``roles`` given: ``actions`` needs only their decisions)."""
    for keys, fn, names, kind in (
        (LEADER_DECISIONS, invalid_leaders, leader_names, "leader"),
        (FOLLOWER_DECISIONS, invalid_followers, follower_names, "follower"),
    ):
        if kind not in roles:
            continue
        bad = fn(obs, actions)
        if bad.any():
            b, i = (int(x[0]) for x in np.nonzero(bad))
            agent = names[i] if names else f"{kind}_{i}"
            values = ", ".join(f"{k}={int(actions[k][b, i])}" for k in keys)
            raise InvalidActionError(
                f"invalid action of agent {agent!r} (env {b}): {values} is masked "
                f"(n_invalid={int(bad.sum())}; use the action masks, or invalid='refuse')"
            )
