"""Polylines parameterised by arc length: positions, projections and the stretch ahead.

Points are ``(M, 3)`` arrays in scenario units; arc lengths in units from the first point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Polyline:
    """A piecewise-linear path through ``points`` (M >= 2, consecutive duplicates removed)."""

    points: np.ndarray
    arc: np.ndarray

    @classmethod
    def through(cls, points: np.ndarray) -> Polyline:
        """The polyline through ``points`` (M, 3); raises ``ValueError`` for fewer than 2
        distinct points or non-finite values."""
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
            raise ValueError(f"path points must be a finite (M, 3) array, got shape {pts.shape}")
        keep = np.ones(len(pts), dtype=bool)
        keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9
        pts = pts[keep]
        if len(pts) < 2:
            raise ValueError("a path needs at least two distinct points")
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        return cls(pts, np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def length(self) -> float:
        """Total length (units)."""
        return float(self.arc[-1])

    @property
    def start(self) -> np.ndarray:
        return self.points[0]

    @property
    def end(self) -> np.ndarray:
        return self.points[-1]

    def at(self, s: np.ndarray | float) -> np.ndarray:
        """Positions at arc lengths ``s`` (clipped to the path); shape ``s.shape + (3,)``."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        return np.stack([np.interp(s, self.arc, self.points[:, c]) for c in range(3)], axis=-1)

    def between(self, s0: float, s1: float) -> tuple[np.ndarray, np.ndarray]:
        """Arc lengths and points of the stretch [s0, s1]: its ends plus the vertices inside."""
        s0 = min(max(s0, 0.0), self.length)
        s1 = min(max(s1, s0), self.length)
        inner = (self.arc > s0) & (self.arc < s1)
        arcs = np.concatenate([[s0], self.arc[inner], [s1]])
        return arcs, self.at(arcs)

    def project(self, point: np.ndarray, s_from: float, s_to: float) -> tuple[float, float]:
        """Closest point of the stretch [s_from, s_to] to ``point``: ``(arc, distance)``."""
        arcs, pts = self.between(s_from, s_to)
        return closest_on_stretch(arcs, pts, point)


def closest_on_stretch(arcs: np.ndarray, pts: np.ndarray, point: np.ndarray) -> tuple[float, float]:
    """Closest point to ``point`` of the stretch through ``pts`` (S, 3) at arc lengths ``arcs``
    (S,), as returned by :meth:`Polyline.between`: ``(arc, distance)``."""
    if len(arcs) < 2 or arcs[-1] - arcs[0] < 1e-12:
        return float(arcs[0]), float(np.linalg.norm(pts[0] - point))
    a, b = pts[:-1], pts[1:]
    ab = b - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    u = np.clip(np.einsum("ij,ij->i", point - a, ab) / ab2, 0.0, 1.0)
    closest = a + ab * u[:, None]
    d = np.linalg.norm(closest - point, axis=1)
    i = int(np.argmin(d))
    return float(arcs[i] + u[i] * (arcs[i + 1] - arcs[i])), float(d[i])
