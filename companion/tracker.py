"""The obstacle tracker: every moving obstacle known now, whatever reported it.

Sources insert or refresh a track with :meth:`ObstacleTracker.update` ``(track_id, source,
time_s, position, velocity, radius)``: ADS-B (:mod:`companion.obstacle_feeds`, ids
``adsb:XXXXXX``), the range sensor (``range:...``), and later MQTT. A track is keyed by its id
alone, so the same id from two sources is one obstacle: the newest observation (by ``time_s``)
sets its state, older ones are ignored (counted in ``stats.out_of_order``).

Frames and units: scenario ENU (x east, y north, z up) in scenario units, velocities in
units/s, radii in units. Times are on the supervisor's clock (vehicle seconds, see
:mod:`companion.vehicle_clock`). A track whose newest observation is older than its source's
staleness timeout is dropped (:meth:`ObstacleTracker.expire`, also done by every read).
Between observations an obstacle is predicted at constant velocity.
"""

from __future__ import annotations

import math
from collections.abc import Container, Mapping
from dataclasses import dataclass, field

import numpy as np

from mission.binn import Obstacles

DEFAULT_STALE_AFTER_S = 3.0
"""Vehicle seconds without news after which a track is dropped (ADS-B reports at 1-2 Hz)."""


@dataclass(frozen=True, eq=False)
class Observation:
    """One obstacle seen at ``time_s``: ``position`` (3,) units, ``velocity`` (3,) units/s,
    ``radius`` units, reported by ``source`` under ``track_id``."""

    track_id: str
    source: str
    time_s: float
    position: np.ndarray
    velocity: np.ndarray
    radius: float


@dataclass(frozen=True, eq=False)
class Track(Observation):
    """One obstacle as last observed (the newest :class:`Observation` of its id), and every
    ``sources`` that ever reported this id."""

    sources: frozenset[str] = field(default_factory=frozenset)

    def position_at(self, t_s: float) -> np.ndarray:
        """Constant-velocity prediction at ``t_s`` (units)."""
        return self.position + self.velocity * (t_s - self.time_s)


@dataclass
class TrackerStats:
    updates: int = 0
    out_of_order: int = 0
    """Observations older than the track's newest, ignored."""
    refused_full: int = 0
    """New tracks refused because ``max_tracks`` were already known."""
    expired: int = 0


class ObstacleTracker:
    """Tracks by id (see the module docstring).

    ``stale_after_s``: default staleness timeout (vehicle seconds); ``source_stale_after_s``
    overrides it per source name; ``max_tracks`` bounds memory against floods.
    """

    def __init__(
        self,
        *,
        stale_after_s: float = DEFAULT_STALE_AFTER_S,
        source_stale_after_s: Mapping[str, float] | None = None,
        max_tracks: int = 256,
    ) -> None:
        timeouts = dict(source_stale_after_s or {})
        for name, value in [("stale_after_s", stale_after_s), *timeouts.items()]:
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"staleness timeout {name} must be positive, got {value!r}")
        if max_tracks < 1:
            raise ValueError(f"max_tracks must be at least 1, got {max_tracks}")
        self.stale_after_s = stale_after_s
        self.source_stale_after_s = timeouts
        self.max_tracks = max_tracks
        self.stats = TrackerStats()
        self.version = 0
        """Incremented by every accepted observation and every removal."""
        self._tracks: dict[str, Track] = {}

    def __len__(self) -> int:
        return len(self._tracks)

    def __contains__(self, track_id: object) -> bool:
        return track_id in self._tracks

    def get(self, track_id: str) -> Track | None:
        return self._tracks.get(track_id)

    def timeout_for(self, source: str) -> float:
        return self.source_stale_after_s.get(source, self.stale_after_s)

    def update(
        self,
        track_id: str,
        source: str,
        time_s: float,
        position: np.ndarray,
        velocity: np.ndarray,
        radius: float,
    ) -> bool:
        """Insert or refresh ``track_id``; returns False when the observation was ignored (older
        than the one known, or the table is full). ``ValueError`` for malformed values."""
        if not track_id:
            raise ValueError("track_id must not be empty")
        p = np.asarray(position, dtype=float).reshape(-1)
        v = np.asarray(velocity, dtype=float).reshape(-1)
        if (
            p.shape != (3,)
            or v.shape != (3,)
            or not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)))
        ):
            raise ValueError(f"track {track_id}: position and velocity must be 3 finite numbers")
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"track {track_id}: radius must be positive, got {radius!r}")
        if not math.isfinite(time_s):
            raise ValueError(f"track {track_id}: time_s must be finite, got {time_s!r}")
        old = self._tracks.get(track_id)
        if old is not None and time_s < old.time_s:
            self.stats.out_of_order += 1
            return False
        if old is None and len(self._tracks) >= self.max_tracks:
            self.stats.refused_full += 1
            return False
        sources = frozenset({source}) if old is None else old.sources | {source}
        self._tracks[track_id] = Track(
            track_id, source, float(time_s), p, v, float(radius), sources
        )
        self.stats.updates += 1
        self.version += 1
        return True

    def observe(self, obs: Observation) -> bool:
        """:meth:`update` with an :class:`Observation`."""
        return self.update(
            obs.track_id, obs.source, obs.time_s, obs.position, obs.velocity, obs.radius
        )

    def remove(self, track_id: str) -> bool:
        if self._tracks.pop(track_id, None) is None:
            return False
        self.version += 1
        return True

    def expire(self, now_s: float) -> list[str]:
        """Drop the tracks that went stale by ``now_s``; returns their ids."""
        gone = [
            tid
            for tid, tr in self._tracks.items()
            if now_s - tr.time_s > self.timeout_for(tr.source)
        ]
        for tid in gone:
            del self._tracks[tid]
        if gone:
            self.stats.expired += len(gone)
            self.version += 1
        return gone

    def tracks(self, now_s: float) -> list[Track]:
        """The live tracks at ``now_s`` (stale ones dropped first), in id order."""
        self.expire(now_s)
        return [self._tracks[k] for k in sorted(self._tracks)]

    def obstacles(
        self, now_s: float, *, exclude: Container[str] = ()
    ) -> tuple[Obstacles, list[str]]:
        """The live tracks predicted to ``now_s`` as :class:`mission.binn.Obstacles`, and their
        ids in the same order; ``exclude`` leaves ids out."""
        live = [t for t in self.tracks(now_s) if t.track_id not in exclude]
        if not live:
            return Obstacles.none(), []
        dt = np.array([now_s - t.time_s for t in live])
        pos = (
            np.array([t.position for t in live])
            + np.array([t.velocity for t in live]) * dt[:, None]
        )
        vel = np.array([t.velocity for t in live])
        radii = np.array([t.radius for t in live])
        return Obstacles(pos, vel, radii), [t.track_id for t in live]
