"""Pure, vectorised physics of the system model (SI units). Each function is one equation.

Equation numbers refer to the paper; readings follow ``shared/design/model-spec.md`` and are
documented in ``docs/model.md``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

SPEED_OF_LIGHT = 299_792_458.0  # m/s

Array = NDArray[np.float64]


def propulsion_power(
    V: ArrayLike,
    P0: float = 79.86,
    Pi: float = 88.63,
    U_tip: float = 120.0,
    v0: float = 4.03,
    d0: float = 0.6,
    rho: float = 1.225,
    s: float = 0.05,
    A: float = 0.503,
) -> Array:
    """Rotary-wing propulsion power P(V) in W at forward speed V in m/s (Zeng, Xu, Zhang 2019).

    P(V) = P0 (1 + 3V^2/U_tip^2) + Pi (sqrt(1 + V^4/(4 v0^4)) - V^2/(2 v0^2))^(1/2)
           + d0 rho s A V^3 / 2.
    """
    V = np.asarray(V, dtype=np.float64)
    blade = P0 * (1.0 + 3.0 * V**2 / U_tip**2)
    induced = Pi * np.sqrt(np.sqrt(1.0 + V**4 / (4.0 * v0**4)) - V**2 / (2.0 * v0**2))
    parasite = 0.5 * d0 * rho * s * A * V**3
    return blade + induced + parasite


def free_space_path_loss_db(d: ArrayLike, f_c: float) -> Array:
    """Free-space path loss in dB at 3-D distance d (m), carrier f_c (Hz): 20 log10(4 pi d f/c)."""
    d = np.asarray(d, dtype=np.float64)
    return 20.0 * np.log10(4.0 * np.pi * d * f_c / SPEED_OF_LIGHT)


def los_probability(horizontal: ArrayLike, altitude: float, a: float, b: float) -> Array:
    """Al-Hourani LoS probability 1 / (1 + a exp(-b (theta - a))), theta the elevation (deg)."""
    theta = np.degrees(np.arctan2(altitude, np.asarray(horizontal, dtype=np.float64)))
    return 1.0 / (1.0 + a * np.exp(-b * (theta - a)))


def air_to_ground_path_loss_db(
    horizontal: ArrayLike,
    altitude: float,
    f_c: float,
    a: float = 9.61,
    b: float = 0.16,
    eta_los_db: float = 1.0,
    eta_nlos_db: float = 20.0,
) -> Array:
    """Mean IoT -> UAV path loss lambda_{n,k} in dB (probabilistic LoS, Al-Hourani et al. 2014).

    PL = FSPL(d, f_c) + P_LoS eta_LoS + (1 - P_LoS) eta_NLoS, d = sqrt(horizontal^2 + altitude^2).
    """
    h = np.asarray(horizontal, dtype=np.float64)
    d = np.sqrt(h**2 + altitude**2)
    p = los_probability(h, altitude, a, b)
    return free_space_path_loss_db(d, f_c) + p * eta_los_db + (1.0 - p) * eta_nlos_db


def air_to_air_path_loss_db(horizontal: ArrayLike, vertical: float, f_c: float) -> Array:
    """Follower -> leader path loss lambda_{m,n} in dB: free space at the 3-D distance."""
    h = np.asarray(horizontal, dtype=np.float64)
    return free_space_path_loss_db(np.sqrt(h**2 + vertical**2), f_c)


def db_to_gain(loss_db: ArrayLike) -> Array:
    """Linear channel gain 10^(-loss/10) of a path loss in dB."""
    return 10.0 ** (-np.asarray(loss_db, dtype=np.float64) / 10.0)


def sinr(signal_w: ArrayLike, interference_w: ArrayLike, noise_w: float) -> Array:
    """Eq. (1)/(2): SINR = received signal / (interference + noise), all in W.

    In eq. (1) the interference is sum_{i in G_n \\ k} p_i 10^(-lambda_{n,i}/10): each interferer
    uses its own path loss (the printed lambda_{n,k} is a typo, spec 2).
    """
    return np.asarray(signal_w, dtype=np.float64) / (np.asarray(interference_w) + noise_w)


def shannon_rate(bandwidth: float, sinr_linear: ArrayLike) -> Array:
    """Achievable rate B log2(1 + SINR) in bit/s."""
    return bandwidth * np.log2(1.0 + np.asarray(sinr_linear, dtype=np.float64))


def offload_time(kappa: ArrayLike, rate: ArrayLike) -> Array:
    """Eq. (3): T^off = kappa / (B log2(1 + gamma)), seconds to upload one task of kappa bit."""
    return kappa / rate


def transfer_time(bits: ArrayLike, rate: ArrayLike, where: ArrayLike | None = None) -> Array:
    """Eq. (4): T^dele = bits / rate in s, 0 s where nothing is sent (``bits`` = 0, or outside
    ``where`` when given: the entries that carry a delegation)."""
    bits = np.asarray(bits, dtype=np.float64)
    if where is None:
        where = bits > 0
    return np.divide(bits, rate, out=np.zeros(np.broadcast_shapes(bits.shape, np.shape(rate))),
                     where=where)  # fmt: skip


def processed_bits(volume: ArrayLike, f: ArrayLike, t_hov: ArrayLike, t_first: ArrayLike) -> Array:
    """Eqs. (5)/(6): Task = min(volume, f (T^hov - t_first)^+) in bit, the bits a UAV computes in
    a slot: what it holds (``volume``) capped by its rate ``f`` (bit/s) over the hover time left
    after its first input arrived (``t_first``: min T^off for a follower, eq. (5); min T^dele for a
    leader, eq. (6); inf when nothing arrived, which makes the capacity 0)."""
    return np.minimum(volume, f * np.maximum(0.0, t_hov - t_first))


def computing_energy(xi: float, f: float, task_bits: ArrayLike) -> Array:
    """E_comp = xi f^2 Task in J (Table I read literally: 1e-18 * (2e6)^2 = 4e-6 J/bit)."""
    return xi * f**2 * np.asarray(task_bits, dtype=np.float64)


def return_energy(d_ret: ArrayLike, p_fly: float, v: float, factor: float = 1.0) -> Array:
    """E^ret = factor P(v) d_ret / v in J: the flight to the depot at d_ret m (factor 2 counts the
    way back too, ``return_round_trip``)."""
    return factor * p_fly * np.asarray(d_ret, dtype=np.float64) / v


def energy_efficiency(tasks: ArrayLike, energy: ArrayLike) -> Array:
    """E^effi = computed bits / consumed energy in bit/J, per environment; 0 where the energy is 0
    (never NaN)."""
    tasks, energy = np.asarray(tasks, dtype=np.float64), np.asarray(energy, dtype=np.float64)
    if energy.all():  # energy >= 0, so > 0 everywhere
        return tasks / energy
    return np.divide(tasks, energy, out=np.zeros(energy.shape), where=energy > 0)


def hover_time(distance: ArrayLike, v: float, tau: float) -> Array:
    """T_hov = max(0, tau - distance / v) in s."""
    return np.maximum(0.0, tau - np.asarray(distance, dtype=np.float64) / v)


def propulsion_energy(
    distance: ArrayLike, t_hov: ArrayLike, p_fly: float, p_hover: float, v: float
) -> Array:
    """Eq. (7)/(8) shape: P(v) * distance / v + P(0) * T_hov, in J."""
    return p_fly * np.asarray(distance, dtype=np.float64) / v + p_hover * np.asarray(t_hov)
