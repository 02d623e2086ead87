"""Where each UAV of a fleet takes off and lands when the scenario gives one shared point.

The planner, the emulator and the companion all use these functions, so that the vehicles
spawn exactly where their plans begin.
"""

from __future__ import annotations

import numpy as np

from mission.scenario import Scenario

SPREAD_FACTOR = 1.5
"""Neighbouring spawn points are at least ``SPREAD_FACTOR * separation`` apart."""


def ring_points(center: np.ndarray, count: int, separation: float) -> np.ndarray:
    """``count`` points on a horizontal ring about ``center``, neighbours at least
    ``SPREAD_FACTOR * separation`` apart (units); one UAV sits on the centre itself."""
    c = np.asarray(center, dtype=float)
    if count == 1:
        return c[None, :].copy()
    chord = SPREAD_FACTOR * separation
    radius = max(chord / (2.0 * np.sin(np.pi / count)), chord)
    angles = 2.0 * np.pi * np.arange(count) / count
    offsets = np.stack([np.cos(angles), np.sin(angles), np.zeros(count)], axis=-1) * radius
    return c + offsets


def spawn_points(scenario: Scenario) -> np.ndarray:
    """``(count, 3)`` take-off points (units, ENU) at the start altitude of each UAV."""
    u = scenario.uavs
    if len(u.start) == 1:
        return ring_points(np.asarray(u.start[0]), u.count, u.separation)
    return u.starts()


def landing_points(scenario: Scenario) -> np.ndarray:
    """``(count, 3)`` goal points (units, ENU), spread like :func:`spawn_points`."""
    u = scenario.uavs
    if len(u.goal) == 1:
        return ring_points(np.asarray(u.goal[0]), u.count, u.separation)
    return u.goals()
