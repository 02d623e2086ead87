"""Motion of the scenario's dynamic obstacles: where each one is at time t.

Positions in scenario units (local ENU), velocities in units/s, time in seconds from the
scenario's t = 0 (the first UAV's departure).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mission.scenario import ObstacleSpec, Space


def obstacle_states(
    obstacles: Sequence[ObstacleSpec], space: Space, t: np.ndarray | float
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities of every obstacle at the times ``t``.

    Returns ``(positions, velocities)``, each of shape ``t.shape + (len(obstacles), 3)``.
    ``"linear"`` obstacles move at constant velocity; ``"sweep"`` obstacles reflect per axis so
    that their centre stays within ``[radius, size - radius]`` (a triangle wave) on every axis
    they move along; the other axes keep their start.
    """
    t = np.asarray(t, dtype=float)
    n = len(obstacles)
    if n == 0:
        empty = np.zeros((*t.shape, 0, 3))
        return empty, empty.copy()
    start = np.array([o.start for o in obstacles], dtype=float)
    vel = np.array([o.velocity for o in obstacles], dtype=float)
    radius = np.array([o.radius for o in obstacles], dtype=float)[:, None]
    sweep = np.array([o.motion == "sweep" for o in obstacles])[:, None]

    raw = start + vel * t[..., None, None]
    lo = np.broadcast_to(radius, (n, 3))
    hi = np.asarray(space.size, dtype=float) - radius
    span = np.maximum(hi - lo, 1e-12)
    phase = np.mod(raw - lo, 2.0 * span)
    forward = phase <= span
    reflected = lo + np.where(forward, phase, 2.0 * span - phase)
    reflected_vel = np.where(forward, vel, -vel)
    # An axis it does not move along keeps its start (even outside the sweep band, e.g. a large
    # sphere whose top pokes through the ceiling), as does an axis whose band is empty.
    narrow = (hi - lo) <= 0
    use_sweep = sweep & ~narrow & (vel != 0)
    pos = np.where(use_sweep, reflected, raw)
    v = np.where(use_sweep, reflected_vel, np.broadcast_to(vel, raw.shape))
    return pos, v


def obstacle_positions(
    obstacles: Sequence[ObstacleSpec], space: Space, t: np.ndarray | float
) -> np.ndarray:
    """Positions only; see :func:`obstacle_states`."""
    return obstacle_states(obstacles, space, t)[0]
