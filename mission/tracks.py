"""Timed flight along a polyline at constant speed, and the separation between two flights.

A UAV waits at its first vertex until ``departure_s``, flies the straight legs at ``speed``
units/s and then holds at its last vertex forever. Times are seconds after the first UAV's
departure (the plan's t = 0); positions are scenario units, local ENU.
"""

from __future__ import annotations

import math

import numpy as np

from mission.paths import arc_lengths


class TimedTrack:
    """One UAV's flight: ``vertices`` ``(V, 3)``, ``speed`` (units/s), ``departure_s`` (s)."""

    def __init__(self, vertices: np.ndarray, speed: float, departure_s: float = 0.0) -> None:
        v = np.array(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 2:
            raise ValueError(f"vertices must have shape (V >= 2, 3), got {v.shape}")
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be positive and finite, got {speed!r}")
        if not (math.isfinite(departure_s) and departure_s >= 0):
            raise ValueError(f"departure_s must be non-negative and finite, got {departure_s!r}")
        self.vertices = v
        self.speed = float(speed)
        self.departure_s = float(departure_s)
        self.arc = arc_lengths(v)
        self.times = self.departure_s + self.arc / self.speed
        """``(V,)`` time (s) at which each vertex is passed."""

    @property
    def arrival_s(self) -> float:
        """Time (s) at which the last vertex is reached."""
        return float(self.times[-1])

    def positions(self, t: np.ndarray) -> np.ndarray:
        """``(M,)`` times (s) -> ``(M, 3)`` positions (holding before departure and after
        arrival)."""
        t = np.asarray(t, dtype=float)
        return np.stack([np.interp(t, self.times, self.vertices[:, k]) for k in range(3)], -1)


def min_separation(a: TimedTrack, b: TimedTrack) -> tuple[float, float]:
    """Exact smallest distance (units) between two flights over all time, and when (s).

    Between consecutive breakpoints of either flight both move linearly, so the relative
    position is linear and its smallest norm on the interval has a closed form.
    """
    t = np.union1d(a.times, b.times)
    r = a.positions(t) - b.positions(t)
    if len(t) == 1:
        return float(np.linalg.norm(r[0])), float(t[0])
    r0, dr = r[:-1], np.diff(r, axis=0)
    dd = np.sum(dr * dr, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.where(dd > 0, np.clip(-np.sum(r0 * dr, axis=-1) / dd, 0.0, 1.0), 0.0)
    closest = r0 + tau[:, None] * dr
    dist = np.sqrt(np.sum(closest * closest, axis=-1))
    i = int(np.argmin(dist))
    end = float(np.linalg.norm(r[-1]))
    if end < dist[i]:
        return end, float(t[-1])
    return float(dist[i]), float(t[i] + tau[i] * (t[i + 1] - t[i]))


def pairwise_min_separation(tracks: list[TimedTrack]) -> np.ndarray:
    """``(U, U)``: the smallest distance (units) over all time between every two flights of a
    fleet (``inf`` on the diagonal). Each pair is computed once: :func:`min_separation` is
    symmetric to the bit (swapping the flights negates every relative position exactly)."""
    n = len(tracks)
    out = np.full((n, n), math.inf)
    for i in range(n):
        for j in range(i + 1, n):
            out[i, j] = out[j, i] = min_separation(tracks[i], tracks[j])[0]
    return out


def fleet_min_separation(tracks: list[TimedTrack]) -> float:
    """Smallest pairwise distance (units) over all time in a fleet; ``inf`` for one UAV."""
    return float(pairwise_min_separation(tracks).min(initial=math.inf))
