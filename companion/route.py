"""Checking and resampling flight routes against a scenario's constraints (ENU, scenario units).

An autopilot flies straight lines between mission items, so a route is only as good as its
straight legs. :func:`check_legs` samples every leg at most ``step`` apart (vectorized over all
legs at once) and reports, per leg, whether it leaves the space, comes closer to the terrain
than the clearance, enters a threat hemisphere or climbs/descends steeper than the maximum
angle. :func:`resample_route` keeps a plan's waypoints and, where a straight leg between two of
them breaks a constraint (or strays more than ``max_deviation`` from the planned trajectory),
inserts points of the dense trajectory by recursive splitting at the point farthest from the
leg, until every leg is good or cannot be split further.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.scenario import Scenario

CLEARANCE_TOLERANCE = 1e-6
"""Units of slack when comparing heights, so a point exactly at the clearance passes."""


@dataclass(frozen=True)
class LegReport:
    """Per-leg findings of :func:`check_legs` (arrays of length ``n_points - 1``).

    ``min_clearance``: lowest height above terrain along the leg (units); ``outside``: some
    sample lies outside the space; ``threat``: index of a threat entered (-1 none) and
    ``threat_depth`` how far inside (units); ``too_steep``: climb angle above the maximum.
    """

    min_clearance: np.ndarray
    outside: np.ndarray
    threat: np.ndarray
    threat_depth: np.ndarray
    too_steep: np.ndarray
    clearance: float

    @property
    def ok(self) -> np.ndarray:
        """Boolean per leg: satisfies every constraint."""
        return (
            (self.min_clearance >= self.clearance - CLEARANCE_TOLERANCE)
            & ~self.outside
            & (self.threat < 0)
            & ~self.too_steep
        )


def _sample_legs(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples along every leg (ends included) and the leg index of each sample."""
    a, b = points[:-1], points[1:]
    lengths = np.linalg.norm(b - a, axis=1)
    counts = np.maximum(2, np.ceil(lengths / step).astype(int) + 1)
    leg = np.repeat(np.arange(len(a)), counts)
    starts = np.cumsum(counts) - counts
    t = (np.arange(counts.sum()) - np.repeat(starts, counts)) / np.repeat(counts - 1, counts)
    samples = a[leg] + (b - a)[leg] * t[:, None]
    return samples, leg


def check_legs(
    scenario: Scenario, points: np.ndarray, *, step: float = 0.1, check_climb: bool = True
) -> LegReport:
    """Check the straight legs between consecutive ``points`` ``(n, 3)`` (n >= 2)."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError(f"points must be an (n >= 2, 3) array, got shape {p.shape}")
    n_legs = len(p) - 1
    samples, leg = _sample_legs(p, step)
    starts = np.searchsorted(leg, np.arange(n_legs))
    ground = scenario.terrain_model().height(samples[:, 0], samples[:, 1])
    clearance = samples[:, 2] - ground
    min_clear = np.minimum.reduceat(clearance, starts)
    outside = np.logical_or.reduceat(~scenario.space.contains(samples), starts)
    threat = np.full(n_legs, -1)
    depth = np.zeros(n_legs)
    if scenario.threats:
        centers = np.asarray([t.center for t in scenario.threats])
        radii = np.asarray([t.radius for t in scenario.threats])
        dist = np.linalg.norm(samples[:, None, :] - centers[None, :, :], axis=2)
        inside = np.maximum(radii[None, :] - dist, 0.0)  # (samples, threats)
        per_leg = np.maximum.reduceat(inside, starts, axis=0)  # (legs, threats)
        worst = np.argmax(per_leg, axis=1)
        worst_depth = per_leg[np.arange(n_legs), worst]
        hit = worst_depth > 0
        threat[hit] = worst[hit]
        depth = worst_depth
    steep = np.zeros(n_legs, dtype=bool)
    max_deg = scenario.constraints.max_climb_deg
    if check_climb and max_deg < 90.0:
        d = p[1:] - p[:-1]
        horiz = np.hypot(d[:, 0], d[:, 1])
        steep = np.abs(d[:, 2]) > np.tan(np.radians(max_deg)) * horiz + 1e-9
    return LegReport(min_clear, outside, threat, depth, steep, scenario.constraints.min_clearance)


def _deviation(path: np.ndarray) -> np.ndarray:
    """Distance of each point of ``path`` from the segment between its first and last point."""
    a, b = path[0], path[-1]
    ab = b - a
    denom = float(ab @ ab)
    if denom == 0.0:
        return np.linalg.norm(path - a, axis=1)
    t = np.clip((path - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(path - (a + t[:, None] * ab), axis=1)


def _key_indices(trajectory: np.ndarray, waypoints: np.ndarray) -> np.ndarray:
    """For each waypoint, the index of its nearest trajectory point, forced non-decreasing."""
    d = np.linalg.norm(waypoints[:, None, :] - trajectory[None, :, :], axis=2)
    idx = np.argmin(d, axis=1)
    idx[0], idx[-1] = 0, len(trajectory) - 1
    return np.maximum.accumulate(idx)


def resample_route(
    scenario: Scenario,
    waypoints: np.ndarray,
    trajectory: np.ndarray | None = None,
    *,
    max_deviation: float | None = None,
    step: float = 0.1,
) -> np.ndarray:
    """The route to fly: ``waypoints`` plus trajectory points inserted where straight legs
    between waypoints would break the scenario's constraints or stray more than
    ``max_deviation`` units from ``trajectory`` (see the module docstring). Without a trajectory
    the waypoints are returned unchanged (there is nothing to insert)."""
    wp = np.asarray(waypoints, dtype=float)
    if trajectory is None or len(trajectory) < 2:
        return wp.copy()
    traj = np.asarray(trajectory, dtype=float)
    keys = _key_indices(traj, wp)
    route = [wp[0]]
    for k in range(len(wp) - 1):
        # the sub-path: this waypoint, the trajectory strictly between, the next waypoint
        inner = traj[keys[k] + 1 : keys[k + 1]] if keys[k + 1] > keys[k] + 1 else traj[:0]
        sub = np.vstack([wp[k], inner, wp[k + 1]])
        route.extend(_split(scenario, sub, 0, len(sub) - 1, max_deviation, step))
    return np.asarray(route)


def _split(
    scenario: Scenario,
    path: np.ndarray,
    i: int,
    j: int,
    max_deviation: float | None,
    step: float,
) -> list[np.ndarray]:
    """Points after ``path[i]`` up to ``path[j]`` so that each straight leg is good
    (depth-first, left interval first, so the points come out in path order)."""
    out: list[np.ndarray] = []
    stack = [(i, j)]
    while stack:
        a, b = stack.pop()
        if b > a + 1:
            dev = _deviation(path[a : b + 1])
            good = bool(check_legs(scenario, path[[a, b]], step=step).ok[0])
            if not good or (max_deviation is not None and float(dev.max()) > max_deviation):
                m = a + int(np.argmax(dev[1:-1])) + 1
                stack.append((m, b))
                stack.append((a, m))
                continue
        out.append(path[b])
    return out
