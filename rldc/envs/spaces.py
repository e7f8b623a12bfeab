"""Flat per-agent action and observation encodings shared by the PettingZoo and TorchRL faces.

A leader's flat action is one of ``P + n_lt`` (P = C(C, S_L) placements, n_lt = 4 moves, or 5
with ``leader_stay``; ``Scenario.action_counts``):
  ``a < P``   return to the depot this slot and install placement ``a`` (ER = 1, AP = a);
  ``a >= P``  stay in service and move in direction ``a - P`` (ER = 0, LT = a - P;
              0:+x 1:-x 2:+y 3:-y, 4: stay).
A follower's flat action is one of ``2 n_ft M`` (n_ft = 4, or 5 with ``follower_stay``):
``a = dc * 2 n_ft + ft * 2 + td`` (DC = leader to follow, FT = move inside the swarm, ignored on
a switch, TD = delegate or not).

Per-agent observations are the paper's per-learner states (section III), as integer vectors:
  leader  ``er``: energy levels of all leaders (M,); ``ap``: placement indices of all leaders (M,);
          ``lt``: leader large-grid cells (2M,) then each follower's leader (N,).
  follower ``dc``: as ``lt``; ``ft``: follower small cells (2N,), then each follower's leader
          (N,);
          ``td``: its leader's applications (C,), its own (C,), each follower's leader (N,).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rldc.model.scenario import Scenario

FT_TD = 8  # follower actions per DC choice: 4 moves x 2 delegation choices (no stay action)


def leader_action_count(n_placements: int, n_lt: int = 4) -> int:
    """Size of a leader's flat action space (``n_lt`` LT choices)."""
    return n_placements + n_lt


def follower_action_count(M: int, n_ft: int = 4) -> int:
    """Size of a follower's flat action space (``n_ft`` FT choices)."""
    return 2 * n_ft * M


def decode_leader(flat: NDArray[np.int64], n_placements: int) -> dict[str, NDArray[np.int64]]:
    """Flat leader actions (..., M) -> ER, AP, LT arrays of the same shape."""
    flat = np.asarray(flat, dtype=np.int64)
    ret = flat < n_placements
    return {
        "er": ret.astype(np.int64),
        "ap": np.where(ret, flat, 0),
        "lt": np.where(ret, 0, flat - n_placements),
    }


def encode_leader(er: NDArray, ap: NDArray, lt: NDArray, n_placements: int) -> NDArray[np.int64]:
    """Inverse of ``decode_leader``."""
    return np.where(np.asarray(er) == 1, ap, n_placements + np.asarray(lt)).astype(np.int64)


def decode_follower(flat: NDArray[np.int64], n_ft: int = 4) -> dict[str, NDArray[np.int64]]:
    """Flat follower actions (..., N) -> DC, FT, TD arrays of the same shape."""
    flat = np.asarray(flat, dtype=np.int64)
    per = 2 * n_ft
    return {"dc": flat // per, "ft": (flat % per) // 2, "td": flat % 2}


def encode_follower(dc: NDArray, ft: NDArray, td: NDArray, n_ft: int = 4) -> NDArray[np.int64]:
    """Inverse of ``decode_follower``."""
    return (np.asarray(dc) * 2 * n_ft + np.asarray(ft) * 2 + np.asarray(td)).astype(np.int64)


def leader_mask(obs: dict[str, NDArray]) -> NDArray[np.bool_]:
    """(B, M, P + n_lt) flat leader mask from the simulator's per-decision masks."""
    er, ap, lt = obs["mask_er"], obs["mask_ap"], obs["mask_lt"]
    return np.concatenate([ap & er[..., 1:2], lt & er[..., 0:1]], axis=-1)


def follower_mask(obs: dict[str, NDArray]) -> NDArray[np.bool_]:
    """(B, N, 2 n_ft M) flat follower mask: DC allowed, and FT allowed unless the DC choice
    switches (n_ft: the width of ``mask_ft``)."""
    dc, ft, td = obs["mask_dc"], obs["mask_ft"], obs["mask_td"]
    B, N, M = dc.shape
    switch = np.arange(M)[None, None, :] != obs["leader_of"][..., None]  # (B, N, M)
    ft_any = ft[:, :, None, :] | switch[..., None]  # (B, N, M, n_ft)
    full = dc[..., None, None] & ft_any[..., None] & td[:, :, None, None, :]
    return full.reshape(B, N, M * 2 * ft.shape[-1])


def observation_highs(sc: Scenario) -> tuple[dict[str, NDArray], dict[str, NDArray]]:
    """Inclusive upper bounds (int64) of every printed observation entry, per decision: the
    leaders' ``er``, ``ap``, ``lt`` and the followers' ``dc``, ``ft``, ``td`` (lower bounds are 0).

    Leader cells lie in [0, G - 1] ([0, Gc - 1] when ``flat``), follower cells in [0, G l/q - 1]
    ([0, Gc - 1]), energy levels in [0, ``sc.energy_levels``], placements in [0, P - 1], held
    applications in {0, 1} and each follower's leader in [0, M - 1]."""
    M, N, C = sc.M, sc.N, sc.C
    lead_side = sc.Gc if sc.flat else sc.G
    fol_side = sc.Gc if sc.flat else sc.G * sc.l_over_q

    def full(n: int, hi: int) -> NDArray:
        return np.full(n, hi, dtype=np.int64)

    lt = np.concatenate([full(2 * M, lead_side - 1), full(N, M - 1)])
    leader = {"er": full(M, sc.energy_levels), "ap": full(M, sc.n_placements - 1), "lt": lt}
    follower = {
        "dc": lt.copy(),
        "ft": np.concatenate([full(2 * N, fol_side - 1), full(N, M - 1)]),
        "td": np.concatenate([full(2 * C, 1), full(N, M - 1)]),
    }
    return leader, follower


def leader_observations(obs: dict[str, NDArray]) -> dict[str, NDArray[np.int64]]:
    """Per-learner leader states, each (B, M, d) (every leader sees the same global state)."""
    B, M = obs["energy_level"].shape
    lt = np.concatenate([obs["leader_cell"].reshape(B, -1), obs["leader_of"]], axis=1)
    return {
        "er": np.broadcast_to(obs["energy_level"][:, None, :], (B, M, M)),
        "ap": np.broadcast_to(obs["placement_L"][:, None, :], (B, M, M)),
        "lt": np.broadcast_to(lt[:, None, :], (B, M, lt.shape[1])),
    }


def follower_observations(obs: dict[str, NDArray]) -> dict[str, NDArray[np.int64]]:
    """Per-learner follower states, each (B, N, d)."""
    B, N = obs["leader_of"].shape
    lo = obs["leader_of"]
    dc = np.concatenate([obs["leader_cell"].reshape(B, -1), lo], axis=1)
    ft = np.concatenate([obs["follower_cell"].reshape(B, -1), lo], axis=1)
    own_L = np.take_along_axis(obs["omega_L"], lo[..., None], axis=1)
    td = np.concatenate(
        [own_L, obs["omega_F"], np.broadcast_to(lo[:, None, :], (B, N, N))], axis=2
    ).astype(np.int64)
    return {
        "dc": np.broadcast_to(dc[:, None, :], (B, N, dc.shape[1])),
        "ft": np.broadcast_to(ft[:, None, :], (B, N, ft.shape[1])),
        "td": td,
    }
