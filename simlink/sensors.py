"""Simulated obstacle sensors: an ADS-B receiver and a 360-degree horizontal range sensor.

Positions are ENU metres, velocities m/s. ADS-B reports every dynamic obstacle within the
receiver range of the vehicle, and with ADS-B Out the fleet's other vehicles too (as their
transponders would be heard). The range sensor casts ``SECTORS`` horizontal rays at the
vehicle's altitude, clockwise from the nose (MAV_FRAME_BODY_FRD), and hits obstacle spheres
(their circular cross-section at that altitude) and other vehicles (spheres of the body
radius); terrain is not sensed.
"""

from __future__ import annotations

import numpy as np

from simlink.mavlink_codec import MAVLinkMessage, mavlink

SECTORS = 72
INCREMENT_DEG = 360.0 / SECTORS
ICAO_BASE = 0xC0FFE0
"""Obstacle k is reported with ICAO address ``ICAO_BASE + k``."""
FLEET_ICAO_BASE = 0xF1EE00
"""With ADS-B Out (``--adsb-out``) vehicle ``sysid`` transmits ICAO address
``FLEET_ICAO_BASE + sysid``, call sign ``UAV<sysid>``."""

ADSB_FLAGS = (
    mavlink.ADSB_FLAGS_VALID_COORDS
    | mavlink.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink.ADSB_FLAGS_VALID_HEADING
    | mavlink.ADSB_FLAGS_VALID_VELOCITY
    | mavlink.ADSB_FLAGS_VALID_CALLSIGN
    | mavlink.ADSB_FLAGS_SIMULATED
    | mavlink.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
)


def adsb_messages(
    obstacle_lla: np.ndarray,
    obstacle_vel: np.ndarray,
    in_range: np.ndarray,
    *,
    numbers: np.ndarray | None = None,
    icao_base: int = ICAO_BASE,
    callsign: str = "OBST",
) -> list[MAVLinkMessage]:
    """ADSB_VEHICLE for every aircraft with ``in_range``; ``obstacle_lla`` (M, 3) deg, deg, m
    AMSL; ``obstacle_vel`` (M, 3) m/s ENU. Aircraft ``k`` is number ``numbers[k]`` (default
    ``k``): ICAO address ``icao_base`` plus its number, call sign ``callsign`` and its number.
    Speeds beyond the fields' ranges are clamped."""
    out = []
    for k in np.flatnonzero(in_range):
        number = int(numbers[k]) if numbers is not None else int(k)
        lat, lon, alt = obstacle_lla[k]
        ve, vn, vu = obstacle_vel[k]
        heading = (np.degrees(np.arctan2(ve, vn)) % 360.0) * 100
        hor = min(_int(np.hypot(ve, vn) * 100), 65535)
        ver = int(np.clip(round(vu * 100), -32768, 32767))
        out.append(
            mavlink.MAVLink_adsb_vehicle_message(
                icao_base + number,
                _int(lat * 1e7),
                _int(lon * 1e7),
                mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC,
                _int(alt * 1000),
                int(heading) % 36000,
                hor,
                ver,
                f"{callsign}{number}".encode(),
                mavlink.ADSB_EMITTER_TYPE_UAV,
                0,
                ADSB_FLAGS,
                0,
            )
        )
    return out


def range_scan(
    position: np.ndarray,
    heading: float,
    centers: np.ndarray,
    radii: np.ndarray,
    max_range_m: float,
) -> np.ndarray:
    """Distances (m) along ``SECTORS`` horizontal rays from ``position``; ``inf`` where the
    ray hits nothing within ``max_range_m``. ``centers`` (K, 3) m, ``radii`` (K,) m spheres."""
    dz = centers[:, 2] - position[2]
    r2 = radii**2 - dz**2
    visible = r2 > 0
    c = centers[visible, :2] - position[:2]
    r2 = r2[visible]
    angles = heading + np.radians(np.arange(SECTORS) * INCREMENT_DEG)
    u = np.stack([np.sin(angles), np.cos(angles)], axis=-1)  # ENU x (east), y (north)
    if len(c) == 0:
        return np.full(SECTORS, np.inf)
    proj = u @ c.T  # (S, K)
    perp2 = np.sum(c**2, axis=1)[None, :] - proj**2
    half = np.sqrt(np.maximum(r2[None, :] - perp2, 0.0))
    inside = np.sum(c**2, axis=1) <= r2
    hit = (perp2 <= r2[None, :]) & (proj + half > 0)
    dist = np.where(inside[None, :], 0.0, proj - half)
    dist = np.where(hit & (dist >= 0), dist, np.inf)
    d = dist.min(axis=1)
    return np.where(d <= max_range_m, d, np.inf)


def obstacle_distance_message(
    distances_m: np.ndarray, time_usec: int, max_range_m: float, min_range_m: float = 0.2
) -> MAVLinkMessage:
    """OBSTACLE_DISTANCE in cm (no obstacle: max_distance + 1), body frame FRD."""
    max_cm = int(min(max_range_m * 100, 65534))
    min_cm = int(min(min_range_m * 100, max_cm))
    cm = np.where(np.isfinite(distances_m), np.round(distances_m * 100), max_cm + 1)
    cm = np.clip(cm, min_cm, max_cm + 1).astype(int)
    return mavlink.MAVLink_obstacle_distance_message(
        time_usec,
        mavlink.MAV_DISTANCE_SENSOR_LASER,
        [int(v) for v in cm],
        int(INCREMENT_DEG),
        min_cm,
        max_cm,
        float(INCREMENT_DEG),
        0.0,
        mavlink.MAV_FRAME_BODY_FRD,
    )


def _int(x: float) -> int:
    """Nearest integer of a Python or numpy float."""
    return int(np.rint(x))
