"""Tests for rldc.model.scenario.Scenario: defaults, derived geometry and every validation rule.

Each refusal must be a ValueError whose message names the parameter and its value.
"""

from __future__ import annotations

import math

import pytest

from rldc.model.scenario import Scenario
from rldc.sim.simulator import Simulator


# --------------------------------------------------------------------------- defaults
def test_defaults_are_table_one():
    sc = Scenario()
    assert (sc.M, sc.N, sc.K, sc.C, sc.S_L, sc.S_F) == (3, 9, 500, 10, 6, 4)
    assert (sc.W, sc.q, sc.H_L, sc.H_F, sc.v, sc.tau) == (2500, 100, 150, 120, 20, 30)
    assert (sc.B, sc.f_c, sc.N0_dbm_hz, sc.p_F, sc.p_L) == (10e6, 3e9, -174, 0.2, 2.0)
    assert (sc.kappa, sc.f_L, sc.f_F, sc.xi) == (10e6, 2e6, 2e6, 1e-18)
    assert (sc.follower_motion, sc.count_delegation_tx, sc.no_swarm) == ("physical", False, False)


def test_derived_geometry():
    sc = Scenario()
    assert sc.l == 300.0
    assert sc.G == 8  # 8 x 8 large grids; the strip past 2400 m holds none
    assert sc.cells_per_swarm == 9
    assert sc.depot == (1250.0, 0.0)
    assert sc.n_placements == math.comb(10, 6) == 210
    assert sc.noise_w == pytest.approx(10 ** (-13.4), rel=1e-12)
    assert Scenario(W=900.0).G == 3
    assert Scenario(W=600.0, M=1, N=1).G == 2
    assert Scenario(q=50.0, l_over_q=2).l == 100.0


def test_validate_returns_self_and_roundtrip():
    sc = Scenario(M=2, N=5, K=7)
    assert sc.validate() is sc
    again = Scenario.from_dict(sc.to_dict())
    assert again == sc


# --------------------------------------------------------------------------- refusals
REFUSALS = [
    # counts
    (dict(N=0), r"N=0\b.*>= 1"),
    (dict(M=0), r"M=0\b.*>= 1"),
    (dict(K=-1), r"K=-1\b.*>= 0"),
    (dict(C=0), r"C=0\b"),
    (dict(T=0), r"T=0\b"),
    (dict(shift_every=0), r"shift_every=0\b"),
    (dict(l_over_q=0), r"l_over_q=0\b"),
    # more leaders than large grids (8 x 8 = 64 at the defaults)
    (dict(M=65, N=65), r"M=65: must be in \[1, 64\]"),
    (dict(W=600.0, M=5, N=5), r"M=5: must be in \[1, 4\]"),
    # more followers than M (l/q)^2 free cells in the swarms, fewer than M
    (dict(M=1, N=10), r"N=10: must be <= M \* \(l/q\)\^2 = 9"),
    (dict(M=3, N=28), r"N=28: .*= 27"),
    (dict(M=3, N=2), r"N=2: must be >= M=3"),
    # storage
    (dict(S_L=11), r"S_L=11: must be in \[1, C=10\]"),
    (dict(S_F=11), r"S_F=11: must be in \[1, C=10\]"),
    (dict(C=5, S_L=6), r"S_L=6: .*C=5"),
    (dict(S_F=0), r"S_F=0\b"),
    # speeds and sizes
    (dict(v=0.0), r"v=0\.0: must be a finite number > 0"),
    (dict(v=-20.0), r"v=-20\.0: must be a finite number > 0"),
    (dict(v=math.inf), r"v=inf"),
    (dict(q=0.0), r"q=0\.0: must be a finite number > 0"),
    (dict(q=-100.0), r"q=-100\.0"),
    (dict(tau=0.0), r"tau=0\.0"),
    (dict(W=math.nan), r"W=nan"),
    (dict(kappa=0.0), r"kappa=0\.0"),
    (dict(P0=-1.0), r"P0=-1\.0: must be a finite number >= 0"),
    (dict(N0_dbm_hz=math.inf), r"N0_dbm_hz=inf"),
    # the region must hold one large grid
    (dict(W=250.0), r"W=250\.0: must cover at least one large grid \(l = .* = 300\.0 m\)"),
    (dict(q=1000.0), r"W=2500\.0: must cover at least one large grid"),
    # demand
    (dict(p_request=-0.1), r"p_request=-0\.1: must be in \[0, 1\]"),
    (dict(p_request=1.5), r"p_request=1\.5: must be in \[0, 1\]"),
    (dict(p_request=math.nan), r"p_request=nan"),
    (dict(zipf_s=-1.0), r"zipf_s=-1\.0"),
    (dict(layout="grid"), r"layout='grid'"),
    # non-integer counts
    (dict(M=2.0), r"M=2\.0: must be an integer, not a float"),
    (dict(M="3"), r"M='3': must be an integer"),
    (dict(N=9.5), r"N=9\.5: must be an integer"),
    (dict(K=True), r"K=True: must be an integer"),
    (dict(T=None), r"T=None: must be an integer"),
    # switches
    (dict(follower_motion="lazy"), r"follower_motion='lazy'"),
    (dict(no_swarm=1), r"no_swarm=1: must be true or false"),
    (dict(count_delegation_tx="yes"), r"count_delegation_tx='yes'"),
    # altitudes and batteries
    (dict(H_L=120.0), r"H_L=120\.0: must be > H_F=120\.0"),
    (dict(E_unit=400e3), r"E_unit=400000\.0: must be in \(0, E_max=300000\.0\]"),
    (dict(E_max=0.0), r"E_max=0\.0"),
    # no_swarm: M + N UAVs must fit the small cells (25 x 25 = 625)
    (dict(no_swarm=True, M=3, N=623), r"N=623: M \+ N must be <= 625"),
    # readings (D15, D16); swarm_geometry keeps the swarms' constraints
    (
        dict(no_swarm_mode="all"),
        r"no_swarm_mode='all': must be one of \['followers_only', 'every_uav', 'swarm_geometry'\]",
    ),
    (dict(tile="corner"), r"tile='corner': must be one of \['origin', 'centred'\]"),
    (dict(leader_stay="yes"), r"leader_stay='yes': must be true or false"),
    (dict(follower_stay=1), r"follower_stay=1: must be true or false"),
    (dict(no_swarm=True, no_swarm_mode="swarm_geometry", M=3, N=2), r"N=2: must be >= M=3"),
]


@pytest.mark.parametrize(("kwargs", "match"), REFUSALS, ids=[str(k) for k, _ in REFUSALS])
def test_refusal_names_parameter(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Scenario(**kwargs)


@pytest.mark.parametrize(("kwargs", "match"), REFUSALS[:8], ids=[str(k) for k, _ in REFUSALS[:8]])
def test_validate_after_mutation(kwargs, match):
    sc = Scenario()
    for key, val in kwargs.items():
        setattr(sc, key, val)
    with pytest.raises(ValueError, match=match):
        sc.validate()


def test_accepts_edges():
    Scenario(p_request=0.0)
    Scenario(p_request=1.0)
    Scenario(K=0)
    Scenario(M=1, N=9)  # one full swarm
    Scenario(M=64, N=64)  # every large grid has a leader
    Scenario(no_swarm=True, M=3, N=622)
    Scenario(no_swarm=True, M=3, N=1)  # no_swarm needs no follower per leader
    Scenario(no_swarm=True, no_swarm_mode="every_uav", M=3, N=622)


def test_reading_properties():
    """D15/D16: which UAVs serve, which lattice, where it starts (W = 2500 m, G l = 2400 m)."""
    sc = Scenario()
    assert (sc.no_swarm_mode, sc.tile, sc.flat, sc.n_serving) == (
        "followers_only",
        "origin",
        False,
        9,
    )
    assert Scenario(no_swarm=True).n_serving == 9 and Scenario(no_swarm=True).flat
    assert Scenario(no_swarm=True, no_swarm_mode="every_uav").n_serving == 12
    geo = Scenario(no_swarm=True, no_swarm_mode="swarm_geometry")
    assert not geo.flat and geo.n_serving == 9 and not geo.leaders_absent
    assert Scenario(no_swarm_mode="every_uav").n_serving == 9  # ignored without no_swarm
    assert Scenario(tile="centred").lattice_origin == 50.0
    assert Scenario(tile="centred", no_swarm=True).lattice_origin == 0.0  # 25 x 100 m = W
    assert Scenario(tile="centred", no_swarm=True, W=2550.0).lattice_origin == 25.0
    Scenario(S_L=10, S_F=10)
    Scenario(W=300.0, M=1, N=1)  # exactly one large grid


def test_from_dict_refuses_unknown_keys():
    with pytest.raises(ValueError, match=r"unknown scenario parameter\(s\) \['bogus', 'zz'\]"):
        Scenario.from_dict({"M": 3, "bogus": 1, "zz": 2})


def test_from_dict_validates_values():
    with pytest.raises(ValueError, match=r"M='3'"):
        Scenario.from_dict({"M": "3"})
    assert Scenario.from_dict({"K": 7}).K == 7


def test_simulator_refuses_too_small_battery():
    with pytest.raises(ValueError, match=r"E_max=20000\.0: must exceed one slot plus the flight"):
        Simulator(Scenario(E_max=20e3, E_unit=1e3))
    # Returning both ways doubles the home leg and so needs a larger battery.
    Simulator(Scenario(E_max=50e3, E_unit=1e3))
    with pytest.raises(ValueError, match=r"E_max=50000\.0"):
        Simulator(Scenario(E_max=50e3, E_unit=1e3, return_round_trip=True))


@pytest.mark.parametrize("bad", [0, -1, 2.0, True, "4"])
def test_simulator_refuses_bad_batch_size(bad):
    with pytest.raises(ValueError, match=r"batch_size="):
        Simulator(Scenario(), batch_size=bad)


# --------------------------------------------------------------------------- types
@pytest.mark.parametrize("kwargs", [dict(p_request="0.5"), dict(zipf_s="1"), dict(N0_dbm_hz="x")])
def test_non_numeric_float_parameters_refused_by_name(kwargs):
    (name,) = kwargs
    with pytest.raises(ValueError, match=rf"{name}="):
        Scenario(**kwargs)


def test_bool_is_not_a_speed():
    with pytest.raises(ValueError, match=r"v=True"):
        Scenario(v=True)
