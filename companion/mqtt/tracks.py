"""Obstacle tracks as typed records in the planning frame, and the table that ages them.

Records are in the scenario's ENU frame and units (``unit_m`` metres per unit): positions in
units, velocities in units/s, radii in units. Times:

- ``time_s`` is on the *consumer's* clock (the one injected into :class:`~companion.mqtt.feed.TrackFeed`,
  e.g. the vehicle's ``time_boot_ms`` clock): the moment the track was observed, i.e. the clock
  at receipt minus the message's age (Unix time now minus the payload's ``time``, at least 0).
- ``ttl_s`` is real (wall-clock) seconds: a track not refreshed within ``ttl_s`` of its last
  update is dropped, whatever the consumer's clock does; staleness is about hearing the source.

Nothing here does I/O; the clocks are arguments.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from companion.mqtt.schema import RejectKind, TrackReport
from mission.geo import geodetic_to_enu
from mission.scenario import Home, Scenario

Vec3 = tuple[float, float, float]
_EMPTY = np.zeros((0, 4))
_EMPTY.flags.writeable = False


@dataclass(frozen=True)
class Frame:
    """The planning frame: ENU about ``home`` in units of ``unit_m`` metres."""

    home: Home
    unit_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.unit_m) and self.unit_m > 0):
            raise ValueError(f"Frame.unit_m must be positive, got {self.unit_m!r}")

    @classmethod
    def of(cls, scenario: Scenario, unit_m: float | None = None) -> Frame:
        """The scenario's frame, optionally flown at another scale (``--unit-m``)."""
        return cls(scenario.home, scenario.unit_m if unit_m is None else unit_m)

    def to_units(self, frame: str, points_m: np.ndarray) -> np.ndarray:
        """``(..., 3)`` wire positions (``wgs84`` lat/lon/alt or ``enu`` metres) -> ENU units."""
        if frame == "wgs84":
            return geodetic_to_enu(points_m, self.home, self.unit_m)
        return np.asarray(points_m, dtype=float) / self.unit_m


class TrackOrigin(StrEnum):
    """Where a track came from: an obstacle feed, or another companion's vehicle."""

    OBSTACLE = "obstacle"
    FLEET = "fleet"


@dataclass(frozen=True)
class ObstacleTrack:
    """One obstacle, as last reported. See the module docstring for frames and clocks.

    ``trajectory`` is ``(N, 4)`` rows ``[t_s, x, y, z]`` (consumer clock, units): the planned
    future path of a fleet vehicle, empty for plain obstacles.
    """

    track_id: str
    source: str
    origin: TrackOrigin
    time_s: float
    position: Vec3
    velocity: Vec3
    radius: float
    ttl_s: float
    trajectory: np.ndarray = field(default_factory=lambda: _EMPTY, compare=False, repr=False)
    priority: int | None = None
    """Fleet tracks: the vehicle's right-of-way rank (lower goes first), if its companion sent one."""
    flown_velocity: Vec3 | None = None
    """Fleet tracks: the velocity the vehicle reports (units/s) when ``velocity`` is where its
    companion's setpoints take it, if sent."""
    icao: int | None = None
    """Fleet tracks: the vehicle's ADS-B Out address, if sent."""

    def __post_init__(self) -> None:
        if not self.track_id:
            raise ValueError("ObstacleTrack.track_id must not be empty")
        for name in ("position", "velocity"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ValueError(f"ObstacleTrack.{name} must be 3 finite numbers, got {v!r}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"ObstacleTrack.radius must be positive, got {self.radius!r}")
        if not (math.isfinite(self.ttl_s) and self.ttl_s > 0):
            raise ValueError(f"ObstacleTrack.ttl_s must be positive, got {self.ttl_s!r}")
        if not math.isfinite(self.time_s):
            raise ValueError(f"ObstacleTrack.time_s must be finite, got {self.time_s!r}")
        if self.trajectory.ndim != 2 or self.trajectory.shape[1] != 4:
            raise ValueError(
                f"ObstacleTrack.trajectory must be (N, 4), got {self.trajectory.shape}"
            )

    @property
    def companion(self) -> str | None:
        """The companion flying this vehicle (fleet tracks), else ``None``."""
        return self.source if self.origin is TrackOrigin.FLEET else None

    def position_at(self, t_s: float) -> np.ndarray:
        """Constant-velocity prediction at consumer time ``t_s`` (units)."""
        return np.asarray(self.position) + np.asarray(self.velocity) * (t_s - self.time_s)


class LossReason(StrEnum):
    STALE = "stale"
    """Not refreshed within its time-to-live (the source fell silent, or the broker is down)."""
    OFFLINE = "offline"
    """Its companion announced (or its last will said) that it went offline."""


@dataclass(frozen=True)
class TrackLost:
    """A track that must no longer be used; ``time_s`` on the consumer's clock."""

    track_id: str
    reason: LossReason
    time_s: float


TrackEvent = ObstacleTrack | TrackLost


def track_from_report(
    report: TrackReport, frame: Frame, *, origin: TrackOrigin, time_s: float, ttl_s: float
) -> ObstacleTrack:
    """Convert a decoded wire report to the planning frame (``time_s`` already mapped)."""
    position = frame.to_units(report.frame, np.asarray(report.position))
    velocity = np.asarray(report.velocity_m_s) / frame.unit_m
    trajectory = _EMPTY
    if len(report.trajectory):
        rows = report.trajectory
        trajectory = np.empty((len(rows), 4))
        trajectory[:, 0] = time_s + rows[:, 0]
        trajectory[:, 1:] = frame.to_units(report.frame, rows[:, 1:])
        trajectory.flags.writeable = False
    return ObstacleTrack(
        track_id=report.track_id,
        source=report.source,
        origin=origin,
        time_s=time_s,
        position=(float(position[0]), float(position[1]), float(position[2])),
        velocity=(float(velocity[0]), float(velocity[1]), float(velocity[2])),
        radius=report.radius_m / frame.unit_m,
        ttl_s=ttl_s,
        trajectory=trajectory,
        priority=report.priority,
        flown_velocity=None
        if report.flown_velocity_m_s is None
        else tuple(float(c) / frame.unit_m for c in report.flown_velocity_m_s),
        icao=report.icao,
    )


@dataclass
class TokenBucket:
    """``rate_hz`` tokens per second, at most ``burst`` saved; one token per message."""

    rate_hz: float
    burst: float
    tokens: float = -1.0
    stamp_s: float = -math.inf

    def __post_init__(self) -> None:
        if not (self.rate_hz > 0 and self.burst >= 1):
            raise ValueError(
                f"TokenBucket needs rate_hz > 0 and burst >= 1, got {self.rate_hz}, {self.burst}"
            )
        if self.tokens < 0:
            self.tokens = self.burst

    def allow(self, now_s: float) -> bool:
        if now_s > self.stamp_s:
            if math.isfinite(self.stamp_s):
                self.tokens = min(self.burst, self.tokens + (now_s - self.stamp_s) * self.rate_hz)
            self.stamp_s = now_s
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class RejectCounter:
    """Counts rejected messages per :class:`RejectKind`; logs the first of each kind as a
    warning (with its detail and topic) and the rest at debug level only."""

    def __init__(self, logger: logging.Logger, what: str = "MQTT") -> None:
        self.counts: dict[RejectKind, int] = {}
        self._logger = logger
        self._what = what

    def __call__(self, kind: RejectKind, detail: str, topic: str) -> None:
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        if n == 1:
            self._logger.warning(
                "%s: dropped a message on %s (%s: %s); further '%s' drops are counted, not logged",
                self._what,
                topic[:120],
                kind.value,
                detail,
                kind.value,
            )
        else:
            self._logger.debug(
                "%s: dropped %s on %s (%s)", self._what, kind.value, topic[:120], detail
            )

    @property
    def total(self) -> int:
        return sum(self.counts.values())


@dataclass
class _Entry:
    track: ObstacleTrack
    expires_at: float
    bucket: TokenBucket


class TrackTable:
    """Live tracks keyed by id, each expiring ``ttl_s`` real seconds after its last update.

    ``now`` arguments are real (monotonic) seconds; see :class:`ObstacleTrack` for the rest.
    """

    def __init__(
        self, *, max_tracks: int, per_track_rate_hz: float, per_track_burst: float
    ) -> None:
        if max_tracks < 1:
            raise ValueError(f"max_tracks must be >= 1, got {max_tracks}")
        self.max_tracks = max_tracks
        self._per_track = (per_track_rate_hz, per_track_burst)
        TokenBucket(*self._per_track)  # raises ValueError on bad rates
        self._entries: dict[str, _Entry] = {}

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, track_id: str) -> bool:
        return track_id in self._entries

    def allow(self, track_id: str, now: float) -> bool:
        """Rate limit per track (only tracks already known have a budget)."""
        entry = self._entries.get(track_id)
        return entry is None or entry.bucket.allow(now)

    def has_room_for(self, track_id: str) -> bool:
        return track_id in self._entries or len(self._entries) < self.max_tracks

    def put(self, track: ObstacleTrack, now: float) -> None:
        entry = self._entries.get(track.track_id)
        if entry is None:
            if len(self._entries) >= self.max_tracks:
                raise ValueError("track table is full")
            bucket = TokenBucket(*self._per_track)
            bucket.allow(now)
            self._entries[track.track_id] = _Entry(track, now + track.ttl_s, bucket)
        else:
            entry.track = track
            entry.expires_at = now + track.ttl_s

    def expire(self, now: float) -> list[str]:
        """Remove and return the ids of tracks whose time-to-live has run out."""
        gone = [k for k, e in self._entries.items() if e.expires_at <= now]
        for k in gone:
            del self._entries[k]
        return gone

    def remove_where(self, predicate: Callable[[ObstacleTrack], bool]) -> list[str]:
        gone = [k for k, e in self._entries.items() if predicate(e.track)]
        for k in gone:
            del self._entries[k]
        return gone

    def next_expiry(self) -> float:
        """The earliest expiry time, ``inf`` when empty."""
        return min((e.expires_at for e in self._entries.values()), default=math.inf)

    def tracks(self) -> dict[str, ObstacleTrack]:
        return {k: e.track for k, e in self._entries.items()}
