"""MAVLink obstacle telemetry -> observations for the :class:`~companion.tracker.ObstacleTracker`.

``ADSB_VEHICLE``: one observation per report, id ``adsb:XXXXXX`` (the 24-bit ICAO address in
six upper-case hex digits: the id ``simlink --mqtt`` publishes the same obstacle under, so an
MQTT feed and ADS-B make one track). Position from lat/lon (degE7) and altitude (mm; geometric and pressure altitude are
both taken as AMSL); velocity from heading (cdeg clockwise from north), horizontal speed and
vertical speed (cm/s, up positive). The observation time is the receipt time minus ``tslc``
(seconds since the transponder was last heard). ADS-B carries no size: every report gets the
radius given to the converter (``--obstacle-radius``, default the scenario's obstacle radius).
Reports without valid coordinates or altitude are ignored; without a valid heading or velocity
the horizontal velocity is taken as zero.

``OBSTACLE_DISTANCE``: a horizontal range scan (72 sectors of 5 deg in the emulator) at the
vehicle's altitude, sector angles clockwise from the nose in ``MAV_FRAME_BODY_FRD`` (from north
in the NED/global frames), distances in cm, ``max_distance + 1`` meaning nothing seen and
``UINT16_MAX`` unknown. :class:`RangeScanTracks` turns a scan into obstacles:

1. every sector with a hit becomes a point at the vehicle's altitude;
2. points of neighbouring sectors whose distances differ by less than ``jump`` form a cluster;
3. a cluster whose points lie on a known obstacle (a sphere from another source, or one of the
   fleet's vehicles, within ``gate``) is that obstacle and adds nothing;
4. any other cluster is an obstacle seen only by the range sensor: a sphere at the vehicle's
   altitude whose radius follows from the cluster's angular width ``2a`` and nearest distance
   ``d``, ``r = d sin(a) / (1 - sin(a))``, at least ``min_radius``; it is matched to the
   nearest range track of this vehicle within ``gate + r`` (else a new one, id
   ``range:<sysid>:<n>``), whose velocity is the finite difference of consecutive centres,
   smoothed exponentially with weight ``smoothing``.

All outputs are in scenario ENU units (via :class:`~companion.local_frame.LocalFrame`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.dialect import Message, mavlink
from companion.local_frame import LocalFrame
from companion.tracker import Observation

ADSB_SOURCE = "adsb"
RANGE_SOURCE = "range"
UINT16_MAX = 65535


def adsb_track_id(icao_address: int) -> str:
    """The tracker id of an ADS-B aircraft: ``adsb:`` and six upper-case hex digits."""
    return f"adsb:{int(icao_address) & 0xFFFFFF:06X}"


def adsb_observation(
    msg: Message, frame: LocalFrame, *, radius: float, received_s: float
) -> Observation | None:
    """An ``ADSB_VEHICLE`` report as an observation (None when it has no usable position)."""
    flags = int(msg.flags)
    if not (flags & mavlink.ADSB_FLAGS_VALID_COORDS and flags & mavlink.ADSB_FLAGS_VALID_ALTITUDE):
        return None
    lat, lon = msg.lat / 1e7, msg.lon / 1e7
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        return None
    position = frame.to_enu(lat, lon, msg.altitude / 1000.0)
    velocity = np.zeros(3)
    if flags & mavlink.ADSB_FLAGS_VALID_HEADING and flags & mavlink.ADSB_FLAGS_VALID_VELOCITY:
        heading = math.radians(msg.heading / 100.0)
        speed = msg.hor_velocity / 100.0
        velocity[0] = speed * math.sin(heading)
        velocity[1] = speed * math.cos(heading)
    if flags & mavlink.ADSB_FLAGS_VERTICAL_VELOCITY_VALID:
        velocity[2] = msg.ver_velocity / 100.0
    velocity /= frame.unit_m
    age = float(msg.tslc) if 0 <= msg.tslc < 255 else 0.0
    if not np.all(np.isfinite(position)):
        return None
    return Observation(
        adsb_track_id(msg.ICAO_address),
        ADSB_SOURCE,
        received_s - age,
        position,
        velocity,
        float(radius),
    )


# -- OBSTACLE_DISTANCE ------------------------------------------------------------------------

BODY_FRAMES = {mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_BODY_NED}


def scan_points(
    msg: Message, position: np.ndarray, heading_rad: float, frame: LocalFrame
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hits of an ``OBSTACLE_DISTANCE`` scan taken at ``position`` (ENU units) with the nose at
    ``heading_rad`` (clockwise from north): ``(sector index (K,), distance (K,) units, point (K,
    3) units)`` for every sector that saw something within its range."""
    cm = np.asarray(msg.distances, dtype=float)
    increment = float(msg.increment_f) if msg.increment_f > 0 else float(msg.increment)
    if increment <= 0:
        return np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, 3))
    count = min(len(cm), max(1, round(360.0 / increment)))
    cm = cm[:count]
    hit = (cm >= msg.min_distance) & (cm <= msg.max_distance) & (cm != UINT16_MAX)
    idx = np.flatnonzero(hit)
    offset = heading_rad if int(msg.frame) in BODY_FRAMES else 0.0
    bearing = offset + np.radians(float(msg.angle_offset) + increment * idx)
    dist = cm[idx] / 100.0 / frame.unit_m
    p = np.asarray(position, dtype=float)
    pts = np.column_stack(
        [p[0] + dist * np.sin(bearing), p[1] + dist * np.cos(bearing), np.full(len(idx), p[2])]
    )
    return idx, dist, pts


def cluster_sectors(
    idx: np.ndarray, dist: np.ndarray, sectors: int, jump: float
) -> list[np.ndarray]:
    """Groups of positions into ``idx`` (sorted sector indices with hits) that are neighbours
    (wrapping around at ``sectors``) with distances within ``jump`` units of each other."""
    if len(idx) == 0:
        return []
    breaks = (np.diff(idx) != 1) | (np.abs(np.diff(dist)) > jump)
    groups = np.split(np.arange(len(idx)), np.flatnonzero(breaks) + 1)
    if (
        len(groups) > 1
        and idx[0] == 0
        and idx[-1] == sectors - 1
        and abs(dist[0] - dist[-1]) <= jump
    ):
        groups[0] = np.concatenate([groups[-1], groups[0]])
        groups.pop()
    return groups


@dataclass
class _RangeTrack:
    track_id: str
    time_s: float
    center: np.ndarray
    velocity: np.ndarray
    radius: float


@dataclass
class RangeScanTracks:
    """Obstacles seen only by one vehicle's range sensor (see the module docstring).

    Distances in units: ``jump`` splits clusters, ``gate`` associates, ``min_radius`` bounds the
    estimated size; ``smoothing`` in (0, 1] weighs the newest velocity estimate.
    """

    sysid: int
    jump: float = 1.0
    gate: float = 1.5
    min_radius: float = 0.5
    smoothing: float = 0.4
    forget_s: float = 1.0
    _tracks: list[_RangeTrack] = field(default_factory=list)
    _next: int = 1

    def __post_init__(self) -> None:
        for name in ("jump", "gate", "min_radius", "forget_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RangeScanTracks.{name} must be positive")
        if not 0 < self.smoothing <= 1:
            raise ValueError("RangeScanTracks.smoothing must be in (0, 1]")

    @property
    def track_ids(self) -> set[str]:
        """Ids of the range tracks this vehicle's sensor currently holds."""
        return {t.track_id for t in self._tracks}

    def observe(
        self,
        msg: Message,
        *,
        position: np.ndarray,
        heading_rad: float,
        frame: LocalFrame,
        known_centers: np.ndarray,
        known_radii: np.ndarray,
        time_s: float,
    ) -> list[Observation]:
        """Observations of the obstacles in ``msg`` that no known sphere (``known_centers`` (K,
        3), ``known_radii`` (K,), units) explains."""
        idx, dist, pts = scan_points(msg, position, heading_rad, frame)
        self._tracks = [t for t in self._tracks if time_s - t.time_s <= self.forget_s]
        if len(idx) == 0:
            return []
        increment = float(msg.increment_f) if msg.increment_f > 0 else float(msg.increment)
        sectors = max(1, round(360.0 / increment))
        out = []
        centers = np.asarray(known_centers, dtype=float).reshape(-1, 3)
        radii = np.asarray(known_radii, dtype=float).reshape(-1)
        for group in cluster_sectors(idx, dist, sectors, self.jump):
            gp = pts[group]
            if len(centers):
                d = np.linalg.norm(gp[:, None, :] - centers[None], axis=2) - radii
                if np.any(np.all(d <= self.gate, axis=0) | (np.median(d, axis=0) <= self.gate)):
                    continue
            out.append(self._estimate(gp, dist[group], position, increment, time_s))
        return out

    def _estimate(
        self,
        points: np.ndarray,
        dist: np.ndarray,
        position: np.ndarray,
        increment_deg: float,
        time_s: float,
    ) -> Observation:
        half = math.radians(min(increment_deg * len(points) / 2.0, 80.0))
        near = float(dist.min())
        s = math.sin(half)
        radius = max(near * s / (1.0 - s), self.min_radius)
        p = np.asarray(position, dtype=float)
        mid = points.mean(axis=0)
        direction = mid - p
        norm = float(np.linalg.norm(direction[:2]))
        direction = direction / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
        center = p + direction * (near + radius)
        center[2] = p[2]
        track = self._match(center, radius)
        if track is None:
            track = _RangeTrack(
                f"{RANGE_SOURCE}:{self.sysid}:{self._next}", time_s, center, np.zeros(3), radius
            )
            self._next += 1
            self._tracks.append(track)
        else:
            dt = time_s - track.time_s
            if dt > 1e-6:
                raw = (center - track.center) / dt
                track.velocity = self.smoothing * raw + (1.0 - self.smoothing) * track.velocity
            track.center, track.time_s, track.radius = center, time_s, radius
        return Observation(
            track.track_id, RANGE_SOURCE, time_s, center.copy(), track.velocity.copy(), radius
        )

    def _match(self, center: np.ndarray, radius: float) -> _RangeTrack | None:
        best, best_d = None, math.inf
        for t in self._tracks:
            d = float(np.linalg.norm(t.center - center))
            if d <= self.gate + max(radius, t.radius) and d < best_d:
                best, best_d = t, d
        return best
