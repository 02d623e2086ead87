"""The planning frame on the wire: WGS84 / NED centimetres <-> scenario ENU units.

A :class:`LocalFrame` is the scenario's ENU frame about its ``home`` with ``unit_m`` metres per
unit (``--unit-m`` flies a scenario scaled). Positions go through :mod:`mission.geo` (pymap3d);
MAVLink velocities in cm/s NED (``GLOBAL_POSITION_INT``) or speed and heading (``ADSB_VEHICLE``)
become ENU units/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission.geo import enu_to_geodetic, geodetic_to_enu
from mission.scenario import Home, Scenario


@dataclass(frozen=True)
class LocalFrame:
    """ENU about ``home`` in units of ``unit_m`` metres."""

    home: Home
    unit_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.unit_m) and self.unit_m > 0):
            raise ValueError(f"LocalFrame.unit_m must be positive, got {self.unit_m!r}")

    @classmethod
    def of(cls, scenario: Scenario, unit_m: float | None = None) -> LocalFrame:
        """The scenario's frame, at its own scale or at ``unit_m``."""
        return cls(scenario.home, scenario.unit_m if unit_m is None else float(unit_m))

    def to_enu(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        """(3,) ENU units of a WGS84 point (altitude metres AMSL)."""
        return geodetic_to_enu(np.array([lat_deg, lon_deg, alt_m]), self.home, self.unit_m)

    def to_geodetic(self, enu: np.ndarray) -> np.ndarray:
        """(..., 3) ENU units -> (..., 3) [lat deg, lon deg, alt m AMSL]."""
        return enu_to_geodetic(np.asarray(enu, dtype=float), self.home, self.unit_m)

    def ned_cm_s_to_enu(self, vx: float, vy: float, vz: float) -> np.ndarray:
        """``GLOBAL_POSITION_INT`` velocity (cm/s north, east, down) -> (3,) ENU units/s."""
        return np.array([vy, vx, -vz], dtype=float) / (100.0 * self.unit_m)

    def linearized(self, enu_ref: np.ndarray) -> Linearization:
        """A first-order ENU -> WGS84 map about ``enu_ref`` (see :class:`Linearization`)."""
        return Linearization.about(self, enu_ref)

    def metres(self, units: float) -> float:
        return units * self.unit_m

    def units(self, metres: float) -> float:
        return metres / self.unit_m


@dataclass(frozen=True, eq=False)
class Linearization:
    """ENU units -> [lat deg, lon deg, alt m] to first order about ``enu_ref``.

    pymap3d's exact ``enu2geodetic`` costs about 0.2 ms per point (an iterative ECEF inversion);
    setpoints stream at 20 Hz or more per vehicle and lie within a few units of the vehicle, so
    they are converted with the Jacobian at a nearby reference point instead. The error grows
    with the square of the offset over the Earth's radius: 0.01 m at 500 m, 0.3 m at 2 km.
    """

    enu_ref: np.ndarray
    lla_ref: np.ndarray
    jacobian: np.ndarray

    @classmethod
    def about(cls, frame: LocalFrame, enu_ref: np.ndarray) -> Linearization:
        p = np.asarray(enu_ref, dtype=float)
        probes = p + np.vstack([np.zeros(3), np.eye(3)])
        lla = frame.to_geodetic(probes)
        return cls(p.copy(), lla[0], (lla[1:] - lla[0]).T)

    def to_geodetic(self, enu: np.ndarray) -> np.ndarray:
        return self.lla_ref + self.jacobian @ (np.asarray(enu, dtype=float) - self.enu_ref)

    def distance(self, enu: np.ndarray) -> float:
        """How far (units) ``enu`` is from the reference point."""
        return float(np.linalg.norm(np.asarray(enu, dtype=float) - self.enu_ref))
