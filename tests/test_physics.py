"""Tests for rldc.model.physics: every function against hand-computed values and the spec's vectors.

The expected values are worked out here with the ``math`` module from the formulas of
``shared/design/model-spec.md`` (sections 1, 2 and 5), never by calling the function under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rldc.model import physics
from rldc.model.scenario import Scenario

C_LIGHT = 299_792_458.0


# --------------------------------------------------------------------------- propulsion
def p_hand(V: float) -> float:
    """Zeng-Xu-Zhang rotary-wing power with the spec's constants, written out by hand."""
    P0, Pi, U, v0, d0, rho, s, A = 79.86, 88.63, 120.0, 4.03, 0.6, 1.225, 0.05, 0.503
    blade = P0 * (1 + 3 * V * V / (U * U))
    induced = Pi * math.sqrt(math.sqrt(1 + V**4 / (4 * v0**4)) - V * V / (2 * v0 * v0))
    return blade + induced + 0.5 * d0 * rho * s * A * V**3


@pytest.mark.parametrize(
    ("V", "watts"), [(0.0, 168.49), (10.0, 126.03), (20.0, 178.30), (30.0, 356.29)]
)
def test_propulsion_power_spec_vectors(V, watts):
    assert float(physics.propulsion_power(V)) == pytest.approx(watts, abs=0.006)


def test_propulsion_power_hover_is_p0_plus_pi():
    # At V = 0 the blade term is P0 and the induced term is Pi exactly.
    assert float(physics.propulsion_power(0.0)) == pytest.approx(79.86 + 88.63, rel=1e-12)


@pytest.mark.parametrize("V", [0.0, 3.3, 10.0, 18.3, 25.0, 40.0])
def test_propulsion_power_matches_hand_formula(V):
    assert float(physics.propulsion_power(V)) == pytest.approx(p_hand(V), rel=1e-12)


def test_propulsion_power_custom_constants():
    # P0 = 1, Pi = 0, no drag: P(V) = 1 + 3 V^2 / U^2.
    got = physics.propulsion_power(60.0, P0=1.0, Pi=0.0, U_tip=120.0, d0=0.0)
    assert float(got) == pytest.approx(1.0 + 3 * 0.25, rel=1e-12)


def test_propulsion_power_vectorised():
    V = np.array([[0.0, 10.0], [20.0, 30.0]])
    got = physics.propulsion_power(V)
    assert got.shape == (2, 2)
    np.testing.assert_allclose(got, [[p_hand(0), p_hand(10)], [p_hand(20), p_hand(30)]], rtol=1e-12)


def test_propulsion_argmin_power_and_argmin_energy_per_metre():
    V = np.linspace(0.0, 40.0, 400_001)  # 0.1 mm/s resolution
    P = physics.propulsion_power(V)
    assert V[np.argmin(P)] == pytest.approx(10.21, abs=0.006)
    Vp, Pp = V[1:], P[1:]
    assert Vp[np.argmin(Pp / Vp)] == pytest.approx(18.30, abs=0.006)


# --------------------------------------------------------------------------- path loss
def fspl_hand(d: float, f: float) -> float:
    return 20 * math.log10(4 * math.pi * d * f / C_LIGHT)


def a2g_hand(h: float, H: float, f: float = 3e9) -> float:
    a, b, eta_los, eta_nlos = 9.61, 0.16, 1.0, 20.0
    theta = math.degrees(math.atan2(H, h))
    p_los = 1 / (1 + a * math.exp(-b * (theta - a)))
    return fspl_hand(math.hypot(h, H), f) + p_los * eta_los + (1 - p_los) * eta_nlos


def test_free_space_spec_vector():
    assert float(physics.free_space_path_loss_db(30.0, 3e9)) == pytest.approx(71.53, abs=0.005)


@pytest.mark.parametrize(("d", "f"), [(1.0, 1e9), (30.0, 3e9), (104.4, 3e9), (5000.0, 2.4e9)])
def test_free_space_matches_hand_formula(d, f):
    assert float(physics.free_space_path_loss_db(d, f)) == pytest.approx(fspl_hand(d, f), 1e-12)


def test_free_space_grows_20db_per_decade():
    pl = physics.free_space_path_loss_db(np.array([10.0, 100.0, 1000.0]), 3e9)
    np.testing.assert_allclose(np.diff(pl), [20.0, 20.0], rtol=1e-12)


def test_los_probability_by_hand():
    # Straight above: theta = 90 deg.
    expect = 1 / (1 + 9.61 * math.exp(-0.16 * (90 - 9.61)))
    assert float(physics.los_probability(0.0, 120.0, 9.61, 0.16)) == pytest.approx(expect, 1e-12)
    # 45 degrees: horizontal = altitude.
    expect45 = 1 / (1 + 9.61 * math.exp(-0.16 * (45 - 9.61)))
    assert float(physics.los_probability(120.0, 120.0, 9.61, 0.16)) == pytest.approx(expect45)
    # Far away the LoS probability falls toward 1 / (1 + a exp(a b)).
    far = float(physics.los_probability(1e12, 120.0, 9.61, 0.16))
    assert far == pytest.approx(1 / (1 + 9.61 * math.exp(0.16 * 9.61)), rel=1e-6)


def test_air_to_ground_spec_vectors():
    assert float(physics.air_to_ground_path_loss_db(0.0, 120.0, 3e9)) == pytest.approx(
        84.57, abs=0.005
    )
    assert float(physics.air_to_ground_path_loss_db(100.0, 120.0, 3e9)) == pytest.approx(
        87.14, abs=0.005
    )


@pytest.mark.parametrize(("h", "H"), [(0.0, 120.0), (35.0, 120.0), (70.7, 150.0), (400.0, 120.0)])
def test_air_to_ground_matches_hand_formula(h, H):
    got = float(physics.air_to_ground_path_loss_db(h, H, 3e9))
    assert got == pytest.approx(a2g_hand(h, H), rel=1e-12)


def test_air_to_ground_excess_loss_parameters():
    # With eta_LoS = eta_NLoS = 0 it is pure free space at the 3-D distance.
    got = float(physics.air_to_ground_path_loss_db(90.0, 120.0, 3e9, eta_los_db=0, eta_nlos_db=0))
    assert got == pytest.approx(fspl_hand(150.0, 3e9), rel=1e-12)
    # With eta_LoS = eta_NLoS = 7 dB it is free space + 7 dB whatever P_LoS is.
    got = float(physics.air_to_ground_path_loss_db(90.0, 120.0, 3e9, eta_los_db=7, eta_nlos_db=7))
    assert got == pytest.approx(fspl_hand(150.0, 3e9) + 7, rel=1e-12)


def test_air_to_ground_vectorised_and_monotone():
    h = np.linspace(0.0, 70.8, 50)
    pl = physics.air_to_ground_path_loss_db(h, 120.0, 3e9)
    assert pl.shape == (50,)
    assert np.all(np.diff(pl) > 0)


def test_air_to_air_is_free_space_at_3d_distance():
    assert float(physics.air_to_air_path_loss_db(0.0, 30.0, 3e9)) == pytest.approx(71.53, abs=0.005)
    got = float(physics.air_to_air_path_loss_db(40.0, 30.0, 3e9))
    assert got == pytest.approx(fspl_hand(50.0, 3e9), rel=1e-12)


def test_db_to_gain():
    np.testing.assert_allclose(
        physics.db_to_gain(np.array([0.0, 10.0, 30.0, 84.57])),
        [1.0, 0.1, 1e-3, 10 ** (-8.457)],
        rtol=1e-12,
    )


# --------------------------------------------------------------------------- radio
def test_noise_power_is_minus_104_dbm_at_10_mhz():
    sc = Scenario()
    expect_w = 10 ** (-104 / 10) * 1e-3  # -104 dBm in W
    assert sc.noise_w == pytest.approx(expect_w, rel=1e-12)
    assert 10 * math.log10(sc.noise_w * 1e3) == pytest.approx(-104.0, abs=1e-9)


def test_sinr_by_hand():
    assert float(physics.sinr(1e-10, 2e-11, 1e-13)) == pytest.approx(1e-10 / 2.01e-11, rel=1e-12)
    # No interference: plain SNR.
    assert float(physics.sinr(4e-13, 0.0, 1e-13)) == pytest.approx(4.0, rel=1e-12)
    got = physics.sinr(np.array([1.0, 2.0]), np.array([1.0, 0.0]), 1.0)
    np.testing.assert_allclose(got, [0.5, 2.0], rtol=1e-12)


def test_shannon_rate_by_hand():
    assert float(physics.shannon_rate(10e6, 3.0)) == pytest.approx(20e6, rel=1e-12)
    assert float(physics.shannon_rate(10e6, 0.0)) == 0.0
    got = physics.shannon_rate(1e6, np.array([1.0, 7.0, 1023.0]))
    np.testing.assert_allclose(got, [1e6, 3e6, 10e6], rtol=1e-12)


def test_uplink_chain_by_hand():
    """Eq. (1) and (3) for one device with one interferer, every step by hand."""
    sc = Scenario()
    g_k = 10 ** (-a2g_hand(30.0, 120.0) / 10)
    g_i = 10 ** (-a2g_hand(60.0, 120.0) / 10)
    noise = 10 ** ((-174 - 30) / 10) * 10e6
    gamma = 0.2 * g_k / (0.2 * g_i + noise)
    rate = 10e6 * math.log2(1 + gamma)
    t_off = 10e6 / rate
    got_gamma = physics.sinr(
        0.2 * physics.db_to_gain(physics.air_to_ground_path_loss_db(30.0, 120.0, 3e9)),
        0.2 * physics.db_to_gain(physics.air_to_ground_path_loss_db(60.0, 120.0, 3e9)),
        sc.noise_w,
    )
    assert float(got_gamma) == pytest.approx(gamma, rel=1e-12)
    got_rate = physics.shannon_rate(sc.B, got_gamma)
    assert float(got_rate) == pytest.approx(rate, rel=1e-12)
    assert float(physics.transfer_time(sc.kappa, got_rate)) == pytest.approx(t_off, rel=1e-12)


def test_delegation_chain_by_hand():
    """Eq. (2) and (4): follower 100 m off the leader's vertical, 30 m below."""
    g = 10 ** (-fspl_hand(math.hypot(100.0, 30.0), 3e9) / 10)
    noise = 10 ** ((-174 - 30) / 10) * 10e6
    rate = 10e6 * math.log2(1 + 0.2 * g / noise)
    pl = physics.air_to_air_path_loss_db(100.0, 30.0, 3e9)
    r = physics.shannon_rate(10e6, physics.sinr(0.2 * physics.db_to_gain(pl), 0.0, noise))
    assert float(r) == pytest.approx(rate, rel=1e-12)
    assert float(physics.transfer_time(2 * 10e6, r)) == pytest.approx(2e7 / rate, rel=1e-12)


def test_transfer_time():
    assert float(physics.transfer_time(10e6, 20e6)) == pytest.approx(0.5, rel=1e-12)
    # Zero bits take zero seconds, even over a dead link (no NaN, no warning).
    with np.errstate(all="raise"):
        got = physics.transfer_time(np.array([0.0, 10e6, 0.0]), np.array([0.0, 5e6, 1e6]))
    np.testing.assert_array_equal(got, [0.0, 2.0, 0.0])


# --------------------------------------------------------------------------- energy
def test_computing_energy_is_4e_minus_6_joule_per_bit():
    assert float(physics.computing_energy(1e-18, 2e6, 1.0)) == pytest.approx(4e-6, rel=1e-12)
    # Same as kappa_cpu c f_cpu^2 = 1e-27 * 1000 * (2e9)^2.
    assert float(physics.computing_energy(1e-18, 2e6, 1.0)) == pytest.approx(1e-27 * 1e3 * 4e18)
    assert float(physics.computing_energy(1e-18, 2e6, 10e6)) == pytest.approx(40.0, rel=1e-12)
    np.testing.assert_allclose(
        physics.computing_energy(1e-18, 1e6, np.array([0.0, 5e6])), [0.0, 5.0], rtol=1e-12
    )


def test_hover_time():
    np.testing.assert_allclose(
        physics.hover_time(np.array([0.0, 100.0, 300.0, 600.0, 700.0]), 20.0, 30.0),
        [30.0, 25.0, 15.0, 0.0, 0.0],
    )
    assert float(physics.hover_time(math.hypot(300, 100), 20.0, 30.0)) == pytest.approx(
        30 - math.sqrt(1e5) / 20
    )


def test_propulsion_energy():
    # 300 m at 20 m/s (15 s of flight) then 15 s of hover.
    got = physics.propulsion_energy(300.0, 15.0, p_hand(20.0), p_hand(0.0), 20.0)
    assert float(got) == pytest.approx(15 * p_hand(20.0) + 15 * p_hand(0.0), rel=1e-12)
    got = physics.propulsion_energy(np.array([0.0, 100.0]), np.array([30.0, 25.0]), 2.0, 1.0, 10.0)
    np.testing.assert_allclose(got, [30.0, 20.0 + 25.0], rtol=1e-12)


def test_processed_bits_eqs_5_6_by_hand() -> None:
    # 30 s hover, first input after 5 s at 2 Mbit/s: capacity 50 Mbit; volume 40 Mbit fits.
    assert float(physics.processed_bits(40e6, 2e6, 30.0, 5.0)) == 40e6
    assert float(physics.processed_bits(80e6, 2e6, 30.0, 5.0)) == 50e6  # capped by capacity
    assert float(physics.processed_bits(80e6, 2e6, 30.0, 31.0)) == 0.0  # arrived too late
    assert float(physics.processed_bits(0.0, 2e6, 30.0, np.inf)) == 0.0  # nothing arrived


def test_return_energy_and_efficiency_by_hand() -> None:
    assert float(physics.return_energy(1000.0, 178.3, 20.0)) == pytest.approx(8915.0)
    assert float(physics.return_energy(1000.0, 178.3, 20.0, 2.0)) == pytest.approx(17830.0)
    ee = physics.energy_efficiency(np.array([10e6, 5e6]), np.array([2e4, 0.0]))
    assert ee.tolist() == [500.0, 0.0]  # 0 bit/J, not NaN, where nothing was spent
    assert physics.energy_efficiency(np.array([3.0]), np.array([2.0])).tolist() == [1.5]


def test_offload_and_masked_transfer_time() -> None:
    assert float(physics.offload_time(10e6, 20e6)) == 0.5
    t = physics.transfer_time(
        np.array([[10e6, 4e6]]), np.array([[2e6]]), where=np.array([[True, False]])
    )
    assert t.tolist() == [[5.0, 0.0]]
