"""Path encodings and polyline geometry.

A path is the polyline start -> K waypoints -> goal. An autopilot flies straight legs between
mission items, so the straight polyline *is* the flown curve; nothing here smooths it.

A decision vector of dimension D = 3 K holds three numbers per waypoint. Three encodings read
it (``docs/planning.md`` compares them):

* ``"axis"`` (default): waypoint k (1-based) belongs to the k-th of K equal slots along the
  horizontal start -> goal axis. Its numbers ``(u, v, w)``, each in [-1, 1], place it ``u``
  half-slots from the slot's centre along the axis, ``v`` times the distance from the slot's
  centre to the space's wall across the axis (``v > 0`` to the left of the direction of
  flight; the point is then clipped to the space) and at altitude ``z = (w + 1) / 2 * Z``. The
  zero vector is the straight line at mid-height; waypoints are always in axis order and
  always inside the space.
* ``"free"``: the waypoint's own ``(x, y, z)`` relative to the centre of the space (so the
  bounds are symmetric, ``+-size / 2``), flown in vector order.
* ``"sorted"``: like ``"free"``, flown in the order of the waypoints' projections on the
  horizontal start -> goal axis.

Why the origin matters: HHO's moves are not translation invariant (Eq. 13 and the jumps
``J X_prey`` scale positions about the origin), so the point the optimizer is drawn to is the
decision space's zero. With ``"free"`` coordinates measured from the space's corner HHO
collapses the waypoints onto that corner; measured from the centre, onto the centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission.scenario import Space

ENCODINGS = ("axis", "free", "sorted")


@dataclass(frozen=True)
class PathEncoding:
    """How ``(P, 3K)`` decision vectors become paths; see the module docstring.

    Attributes:
        kind: one of :data:`ENCODINGS`.
        waypoints: K, the number of waypoints between start and goal (D = 3 K).
    """

    kind: str = "axis"
    waypoints: int = 10

    def __post_init__(self) -> None:
        if self.kind not in ENCODINGS:
            raise ValueError(f"kind must be one of {list(ENCODINGS)}, got {self.kind!r}")
        if isinstance(self.waypoints, bool) or not isinstance(self.waypoints, int):
            raise ValueError(f"waypoints must be an integer, got {self.waypoints!r}")
        if self.waypoints < 1:
            raise ValueError(f"waypoints must be at least 1, got {self.waypoints}")

    @classmethod
    def for_dimension(cls, dimension: int, kind: str = "axis") -> PathEncoding:
        """The encoding with D = ``dimension`` (a positive multiple of 3)."""
        if dimension < 3 or dimension % 3:
            raise ValueError(f"dimension must be a positive multiple of 3, got {dimension}")
        return cls(kind=kind, waypoints=dimension // 3)

    @property
    def dimension(self) -> int:
        """D = 3 K."""
        return 3 * self.waypoints

    def codec(self, start: np.ndarray, goal: np.ndarray, space: Space) -> PathCodec:
        """The encoding bound to one UAV's start and goal in ``space``."""
        return PathCodec(self, start, goal, space)


class PathCodec:
    """Decision vectors <-> paths for one start, goal and space.

    Attributes:
        lower, upper: ``(D,)`` bounds of the decision space.
    """

    def __init__(
        self, encoding: PathEncoding, start: np.ndarray, goal: np.ndarray, space: Space
    ) -> None:
        self.encoding = encoding
        self.start = np.array(start, dtype=float)
        self.goal = np.array(goal, dtype=float)
        self.size = np.asarray(space.size, dtype=float)
        k = encoding.waypoints
        self._k = k
        delta = self.goal[:2] - self.start[:2]
        self.axis_length = math.hypot(delta[0], delta[1])
        self.axis = delta / self.axis_length if self.axis_length > 0 else np.array([1.0, 0.0])
        self.normal = np.array([-self.axis[1], self.axis[0]])
        if encoding.kind == "axis":
            self.lower, self.upper = -np.ones(3 * k), np.ones(3 * k)
            slot = self.axis_length / k
            self._half_slot = 0.5 * slot
            along = (np.arange(k) + 0.5) * slot  # slot centres, units from the start
            cx = self.start[0] + along * self.axis[0]
            cy = self.start[1] + along * self.axis[1]
            self._slot_centres = np.stack([cx, cy])[:, None, :]  # (2, 1, K)
            self._room_left, self._room_right = self._room(cx, cy)
            self._size_xy = self.size[:2, None, None]
        else:
            half = np.tile(self.size / 2.0, k)
            self.lower, self.upper = -half, half
            self._centre = self.size / 2.0

    def decode(self, x: np.ndarray) -> np.ndarray:
        """``(P, D)`` decision vectors -> ``(P, K + 2, 3)`` vertices (start, waypoints, goal)."""
        return np.moveaxis(self.decode_components(x), 0, 2)

    def decode_components(self, x: np.ndarray) -> np.ndarray:
        """``(P, D)`` decision vectors -> ``(3, P, K + 2)``: the x, y and z coordinates of the
        vertices (start, waypoints, goal) as three planes."""
        p = x.shape[0]
        k = self._k
        out = np.empty((3, p, k + 2))
        out[:, :, 0] = self.start[:, None]
        out[:, :, -1] = self.goal[:, None]
        uvw = np.ascontiguousarray(x.reshape(p, k, 3).transpose(2, 0, 1))  # (3, P, K)
        kind = self.encoding.kind
        if kind == "axis":
            out[:, :, 1:-1] = self._decode_axis(uvw)
            return out
        wps = uvw + self._centre[:, None, None]
        if kind == "sorted":
            proj = wps[0] * self.axis[0] + wps[1] * self.axis[1]
            order = np.argsort(proj, axis=1)
            wps = np.take_along_axis(wps, order[None], axis=2)
        out[:, :, 1:-1] = wps
        return out

    def _decode_axis(self, uvw: np.ndarray) -> np.ndarray:
        u, v, w = uvw
        # Across the axis: v times the room on that side (units).
        offset = np.maximum(v, 0.0) * self._room_left
        offset += np.minimum(v, 0.0) * self._room_right
        xyz = np.empty_like(uvw)
        xy = xyz[:2]
        np.multiply(u * self._half_slot, self.axis[:, None, None], out=xy)
        xy += self._slot_centres
        xy += offset * self.normal[:, None, None]
        np.maximum(xy, 0.0, out=xy)
        np.minimum(xy, self._size_xy, out=xy)
        np.multiply(w + 1.0, 0.5 * self.size[2], out=xyz[2])
        return xyz

    def _room(self, bx: np.ndarray, by: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances (units, >= 0) from points inside the space's footprint to its walls along
        +normal and -normal."""
        reach_pos = np.full(bx.shape, np.inf)
        reach_neg = np.full(bx.shape, np.inf)
        for coord, n, top in (
            (bx, self.normal[0], self.size[0]),
            (by, self.normal[1], self.size[1]),
        ):
            if n > 0:
                reach_pos = np.minimum(reach_pos, (top - coord) / n)
                reach_neg = np.minimum(reach_neg, coord / n)
            elif n < 0:
                reach_pos = np.minimum(reach_pos, coord / -n)
                reach_neg = np.minimum(reach_neg, (top - coord) / -n)
        return np.maximum(reach_pos, 0.0), np.maximum(reach_neg, 0.0)

    def initial_population(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``(count, D)`` starting vectors: uniform in the bounds; for ``"free"`` the
        waypoints are then stored in the order of their projection on the start -> goal axis
        (so that even that encoding starts from paths that do not double back)."""
        x = self.lower + rng.random((count, self.lower.size)) * (self.upper - self.lower)
        if self.encoding.kind != "free":
            return x
        wps = x.reshape(count, self._k, 3)
        order = np.argsort(wps[:, :, 0] * self.axis[0] + wps[:, :, 1] * self.axis[1], axis=1)
        return np.take_along_axis(wps, order[:, :, None], axis=1).reshape(count, -1)


# ---------------------------------------------------------------------------------------------
# Polyline geometry (one path)


def leg_lengths(vertices: np.ndarray) -> np.ndarray:
    """``(V, 3)`` vertices -> ``(V - 1,)`` straight leg lengths (units)."""
    v = np.asarray(vertices, dtype=float)
    return np.sqrt(np.sum(np.diff(v, axis=0) ** 2, axis=-1))


def densify(vertices: np.ndarray, spacing: float = 1.0) -> np.ndarray:
    """``(V, 3)`` vertices -> ``(M, 3)`` points along the polyline, every vertex included, each
    leg cut into ``ceil(length / spacing)`` equal parts, so consecutive points are at most
    ``spacing`` units apart. Zero-length legs add no points."""
    v = np.asarray(vertices, dtype=float)
    lengths = leg_lengths(v)
    parts = np.ceil(lengths / spacing).astype(np.intp)
    keep = parts > 0
    v0, d, parts = v[:-1][keep], np.diff(v, axis=0)[keep], parts[keep]
    leg = np.repeat(np.arange(len(parts)), parts)
    first = np.cumsum(parts) - parts
    t = (np.arange(len(leg)) - first[leg]) / parts[leg]
    pts = v0[leg] + t[:, None] * d[leg]
    return np.concatenate([pts, v[-1:]]) if len(pts) else v[:1].copy()


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """``(M, 3)`` points -> ``(M,)`` cumulative distance along them from the first (units)."""
    return np.concatenate([[0.0], np.cumsum(leg_lengths(points))])
