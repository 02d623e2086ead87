"""Scenario ENU <-> WGS84, about the scenario's home, with pymap3d.

Scenario points are local ENU in scenario units; ``unit_m`` metres per unit (pass a different
value to fly a scenario scaled, e.g. ``unit_m=1`` flies the paper's km cases as metres).
Geodetic altitudes are metres above the WGS84 ellipsoid-height reference that ``home.alt_m``
uses (treated as AMSL throughout, as MAVLink's ``alt`` fields are).
"""

from __future__ import annotations

import numpy as np
import pymap3d

from mission.scenario import Home


def enu_to_geodetic(points: np.ndarray, home: Home, unit_m: float) -> np.ndarray:
    """``(..., 3)`` ENU points in scenario units -> ``(..., 3)`` [lat_deg, lon_deg, alt_m]."""
    p = np.asarray(points, dtype=float) * unit_m
    lat, lon, alt = pymap3d.enu2geodetic(
        p[..., 0], p[..., 1], p[..., 2], home.lat, home.lon, home.alt_m
    )
    return np.stack(np.broadcast_arrays(lat, lon, alt), axis=-1)


def geodetic_to_enu(lla: np.ndarray, home: Home, unit_m: float) -> np.ndarray:
    """``(..., 3)`` [lat_deg, lon_deg, alt_m] -> ``(..., 3)`` ENU points in scenario units."""
    g = np.asarray(lla, dtype=float)
    e, n, u = pymap3d.geodetic2enu(g[..., 0], g[..., 1], g[..., 2], home.lat, home.lon, home.alt_m)
    return np.stack(np.broadcast_arrays(e, n, u), axis=-1) / unit_m
