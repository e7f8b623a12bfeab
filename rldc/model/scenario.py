"""The paper's scenario parameters (Table I plus the spec's readings), derived geometry, validation.

Every parameter is named as in the paper where the paper names it. Units are SI unless the name
says otherwise (``N0_dbm_hz`` in dBm/Hz, ``eta_*_db`` in dB). ``Scenario`` doubles as the Hydra
schema of the ``env`` config group (see ``rldc/run/config.py``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

FOLLOWER_MOTION = ("physical", "literal")
LAYOUTS = ("uniform", "hotspot")
NO_SWARM_MODES = ("followers_only", "every_uav", "swarm_geometry")
TILES = ("origin", "centred")


@dataclass
class Scenario:
    """One UAV-swarm MEC scenario. Defaults: Table I of the paper and model-spec.md."""

    # --- population (Table I)
    M: int = 3  # leader UAVs
    N: int = 9  # follower UAVs
    K: int = 500  # IoT devices
    C: int = 10  # task / application types
    S_L: int = 6  # leader storage (applications)
    S_F: int = 4  # follower storage (applications)
    # --- geometry and motion
    W: float = 2500.0  # region side (m)
    q: float = 100.0  # small grid side (m)
    l_over_q: int = 3  # large grid side l = l_over_q * q (spec 1)
    H_L: float = 150.0  # leader altitude (m)
    H_F: float = 120.0  # follower altitude (m)
    v: float = 20.0  # flight speed (m/s)
    tau: float = 30.0  # slot length (s)
    T: int = 100  # slots per episode
    # --- radio
    B: float = 10e6  # bandwidth (Hz)
    f_c: float = 3e9  # carrier frequency (Hz), Table I's "f"
    N0_dbm_hz: float = -174.0  # noise power spectral density (dBm/Hz), Table I's varpi
    p_I: float = 0.2  # IoT transmit power (W)
    p_F: float = 0.2  # follower transmit power (W)
    p_L: float = 2.0  # leader transmit power (W); appears in no equation
    los_a: float = 9.61  # Al-Hourani urban a
    los_b: float = 0.16  # Al-Hourani urban b
    eta_los_db: float = 1.0  # excess loss, LoS (dB)
    eta_nlos_db: float = 20.0  # excess loss, NLoS (dB)
    # --- computing
    kappa: float = 10e6  # task size (bit)
    f_L: float = 2e6  # leader computing rate (bit/s), Table I "2 Mbps"
    f_F: float = 2e6  # follower computing rate (bit/s)
    xi: float = 1e-18  # effective capacitance; E_comp = xi f^2 Task (J)
    # --- propulsion (Zeng, Xu, Zhang 2019)
    P0: float = 79.86  # blade profile power (W)
    Pi: float = 88.63  # induced power in hover (W)
    U_tip: float = 120.0  # rotor tip speed (m/s)
    v0: float = 4.03  # mean rotor induced velocity in hover (m/s)
    d0: float = 0.6  # fuselage drag ratio
    rho: float = 1.225  # air density (kg/m^3)
    s: float = 0.05  # rotor solidity
    A: float = 0.503  # rotor disc area (m^2)
    # --- batteries
    E_max: float = 300e3  # leader battery (J)
    E_unit: float = 30e3  # ER energy level unit (J)
    # --- demand (spec 3; calibrated in docs/model.md)
    p_request: float = 0.5  # per-device, per-slot request probability
    zipf_s: float = 0.8  # Zipf exponent of type popularity
    shift_every: int = 10  # slots between popularity re-rankings
    layout: str = "uniform"  # "uniform" or "hotspot"
    n_hotspots: int = 4  # hotspot layout: cluster count
    hotspot_sigma: float = 200.0  # hotspot layout: cluster std dev (m)
    # --- model switches (spec 1, 5, 6)
    follower_motion: str = "physical"  # "physical" or "literal" eq. (8)
    count_delegation_tx: bool = False  # add p_F T_dele to the system energy
    return_round_trip: bool = False  # charge the way back from the depot too
    no_swarm: bool = False  # baseline: no leader-follower structure (spec 9)
    # --- readings (docs/model.md D15-D17)
    no_swarm_mode: str = "followers_only"  # with no_swarm: "followers_only", "every_uav",
    # "swarm_geometry" (D15; ignored without no_swarm)
    tile: str = "origin"  # "origin" or "centred": where the UAVs' lattice lies in the region (D16)
    # --- beyond the paper (sensitivity study only, D17): a fifth LT / FT action 4 = stay
    leader_stay: bool = False
    follower_stay: bool = False

    # ------------------------------------------------------------------ derived
    @property
    def l(self) -> float:  # noqa: E743 - the paper's symbol
        """Large grid side (m)."""
        return self.l_over_q * self.q

    @property
    def G(self) -> int:
        """Large grids per axis (they tile from the origin; a leftover strip holds none)."""
        return int(math.floor(self.W / self.l + 1e-9))

    @property
    def flat(self) -> bool:
        """UAVs fly alone on the small-cell lattice: ``no_swarm`` in a mode other than
        ``swarm_geometry`` (which keeps the swarms' geometry and only forbids delegation)."""
        return self.no_swarm and self.no_swarm_mode != "swarm_geometry"

    @property
    def leaders_absent(self) -> bool:
        """``no_swarm`` + ``followers_only``: leaders neither serve, move, return nor spend."""
        return self.no_swarm and self.no_swarm_mode == "followers_only"

    @property
    def leaders_serve(self) -> bool:
        """Leaders have an IoT uplink (``no_swarm`` + ``every_uav``; never in the paper)."""
        return self.no_swarm and self.no_swarm_mode == "every_uav"

    @property
    def n_serving(self) -> int:
        """UAVs that serve IoT devices: the followers, plus the leaders under ``every_uav``."""
        return self.N + (self.M if self.leaders_serve else 0)

    @property
    def Gc(self) -> int:
        """Small cells per region side (the no-swarm lattice; devices are mapped on it)."""
        return int(math.floor(self.W / self.q + 1e-9))

    @property
    def lattice_origin(self) -> float:
        """Where the UAVs' lattice starts on both axes (m): 0 with ``tile=origin``; with
        ``tile=centred`` half the uncovered margin, W - G l (swarms) or W - Gc q (``flat``)."""
        if self.tile == "origin":
            return 0.0
        covered = self.Gc * self.q if self.flat else self.G * self.l
        return (self.W - covered) / 2.0

    @property
    def action_counts(self) -> dict[str, int]:
        """Choices per decision (the one place every consumer reads them from): LT and FT have
        the 4 moves of eq. (12)-(13), plus 4 = stay with ``leader_stay`` / ``follower_stay``."""
        return {
            "er": 2, "ap": self.n_placements, "lt": 5 if self.leader_stay else 4,
            "dc": self.M, "ft": 5 if self.follower_stay else 4, "td": 2,
        }  # fmt: skip

    @property
    def energy_levels(self) -> int:
        """Highest ER state: a full battery's energy level (``energy_level(E_max)``), so the ER
        observation lies in [0, energy_levels]."""
        return int(self.energy_level(self.E_max))

    def energy_level(self, energy: Any) -> Any:
        """ER state of a battery holding ``energy`` J: ceil(E / E_unit), int64 (the 1e-9 keeps an
        exact multiple of E_unit on its level despite rounding)."""
        return np.ceil(np.asarray(energy) / self.E_unit - 1e-9).astype(np.int64)

    @property
    def cells_per_swarm(self) -> int:
        """Small cells in one large grid."""
        return self.l_over_q**2

    @property
    def noise_w(self) -> float:
        """Noise power N0 * B (W)."""
        return 10 ** ((self.N0_dbm_hz - 30.0) / 10.0) * self.B

    @property
    def depot(self) -> tuple[float, float]:
        """Depot position (m): the middle of the y = 0 edge."""
        return (self.W / 2.0, 0.0)

    @property
    def n_placements(self) -> int:
        """Leader placements C(C, S_L): the AP action count."""
        return math.comb(self.C, self.S_L)

    # --------------------------------------------------------------- validation
    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> Scenario:
        """Raise ValueError naming the first bad parameter, its value and the allowed range."""
        self._check_types()
        self._check_values()
        self._check_geometry()
        return self

    def _check_types(self) -> None:
        """Integers, switches and numbers, and the counts' lower bounds."""
        ints = ("M", "N", "K", "C", "S_L", "S_F", "l_over_q", "T", "shift_every", "n_hotspots")
        for name in ints:
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, int):
                if isinstance(val, float) and val.is_integer():
                    raise ValueError(f"{name}={val!r}: must be an integer, not a float")
                raise ValueError(f"{name}={val!r}: must be an integer")
        switches = ("count_delegation_tx", "return_round_trip", "no_swarm", "leader_stay",
                    "follower_stay")  # fmt: skip
        for name in switches:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r}: must be true or false")
        for name, lo in (("M", 1), ("N", 1), ("K", 0), ("C", 1), ("S_L", 1), ("S_F", 1)):
            _at_least(name, getattr(self, name), lo)
        _at_least("l_over_q", self.l_over_q, 1)
        _at_least("T", self.T, 1)
        _at_least("shift_every", self.shift_every, 1)
        _at_least("n_hotspots", self.n_hotspots, 1)
        floats = ("W", "q", "H_L", "H_F", "v", "tau", "B", "f_c", "N0_dbm_hz", "p_I", "p_F", "p_L",
                  "los_a", "los_b", "eta_los_db", "eta_nlos_db", "kappa", "f_L", "f_F", "xi",
                  "P0", "Pi", "U_tip", "v0", "d0", "rho", "s", "A", "E_max", "E_unit",
                  "p_request", "zipf_s", "hotspot_sigma")  # fmt: skip
        for name in floats:
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, int | float):
                raise ValueError(f"{name}={val!r}: must be a number")

    def _check_values(self) -> None:
        """Each parameter's own range (signs, probabilities, the named choices)."""
        positive = (
            "W", "q", "H_L", "H_F", "v", "tau", "B", "f_c", "p_I", "p_F", "kappa", "f_L", "f_F",
            "xi", "U_tip", "v0", "rho", "s", "A", "E_max", "E_unit", "hotspot_sigma",
        )  # fmt: skip
        for name in positive:
            val = getattr(self, name)
            if not isinstance(val, int | float) or not math.isfinite(val) or val <= 0:
                raise ValueError(f"{name}={val!r}: must be a finite number > 0")
        for name in ("P0", "Pi", "d0", "p_L", "eta_los_db", "eta_nlos_db", "los_a", "los_b"):
            val = getattr(self, name)
            if not isinstance(val, int | float) or not math.isfinite(val) or val < 0:
                raise ValueError(f"{name}={val!r}: must be a finite number >= 0")
        if not math.isfinite(self.N0_dbm_hz):
            raise ValueError(f"N0_dbm_hz={self.N0_dbm_hz!r}: must be finite")
        if self.S_L > self.C:
            raise ValueError(f"S_L={self.S_L}: must be in [1, C={self.C}]")
        if self.S_F > self.C:
            raise ValueError(f"S_F={self.S_F}: must be in [1, C={self.C}]")
        if not 0.0 <= self.p_request <= 1.0:
            raise ValueError(f"p_request={self.p_request!r}: must be in [0, 1]")
        if not math.isfinite(self.zipf_s) or self.zipf_s < 0:
            raise ValueError(f"zipf_s={self.zipf_s!r}: must be a finite number >= 0")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout={self.layout!r}: must be one of {LAYOUTS}")
        if self.no_swarm_mode not in NO_SWARM_MODES:
            raise ValueError(
                f"no_swarm_mode={self.no_swarm_mode!r}: must be one of {list(NO_SWARM_MODES)}"
            )
        if self.tile not in TILES:
            raise ValueError(f"tile={self.tile!r}: must be one of {list(TILES)}")
        if self.follower_motion not in FOLLOWER_MOTION:
            raise ValueError(
                f"follower_motion={self.follower_motion!r}: must be one of {FOLLOWER_MOTION}"
            )

    def _check_geometry(self) -> None:
        """What the parameters must satisfy together: altitudes, grids, swarms, battery."""
        if self.H_L <= self.H_F:
            raise ValueError(
                f"H_L={self.H_L}: must be > H_F={self.H_F} (leaders fly above followers)"
            )
        if self.G < 1:
            raise ValueError(
                f"W={self.W}: must cover at least one large grid (l = l_over_q * q = {self.l} m)"
            )
        if self.M > self.G**2:
            raise ValueError(f"M={self.M}: must be in [1, {self.G**2}] (the number of large grids)")
        if self.flat:
            cells = self.Gc**2
            if self.M + self.N > cells:
                raise ValueError(f"N={self.N}: M + N must be <= {cells} small cells (no_swarm)")
        else:
            if self.N < self.M:
                raise ValueError(
                    f"N={self.N}: must be >= M={self.M} (constraint (10): a follower per swarm)"
                )
            cap = self.M * self.cells_per_swarm
            if self.N > cap:
                raise ValueError(
                    f"N={self.N}: must be <= M * (l/q)^2 = {cap} free small cells in the swarms"
                )
        if self.E_unit > self.E_max:
            raise ValueError(f"E_unit={self.E_unit}: must be in (0, E_max={self.E_max}]")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of every parameter."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        """Build from a mapping; unknown keys are refused with their names."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown scenario parameter(s) {unknown}; known: {sorted(known)}")
        return cls(**dict(d))


def _at_least(name: str, val: int, lo: int) -> None:
    if val < lo:
        raise ValueError(f"{name}={val}: must be an integer >= {lo}")
