"""Predicting obstacles that sweep inside the operating area: their reflections at its walls.

Tracked obstacles are predicted at constant velocity (:mod:`mission.binn`). A scenario may
declare its obstacles as *sweeping* (``motion = "sweep"``, :mod:`mission.obstacles`): each axis
reflects when the sphere touches a wall of the space, so the centre turns back on the planes
``radius`` in from each wall. Right after such a turn a constant-velocity prediction is exactly
wrong -- the obstacle comes back -- and a vehicle that passed behind it is caught.

:func:`with_reflections` adds, for every obstacle that will reach a turning plane within the
horizon, its mirror image in that plane (a *reflection*: mirrored position, mirrored velocity
component). Before the turn the reflection lies beyond the plane, between it and the wall; after
the turn it is exactly where the obstacle goes. Local planning and threat checks then avoid both,
which is conservative before the turn and right after it. A track extrapolated past its turning
plane (reported before the turn, predicted to now at constant velocity) gets its reflection too:
that is where the obstacle is. Units: scenario units and seconds.
"""

from __future__ import annotations

import numpy as np

from mission.binn import Obstacles
from mission.scenario import Space


def with_reflections(
    obstacles: Obstacles, space: Space, horizon_s: float
) -> tuple[Obstacles, np.ndarray]:
    """``obstacles`` followed by the reflections of those that turn within ``horizon_s``, and
    for every row of the result the index of the obstacle it stands for."""
    n = len(obstacles)
    if n == 0:
        return obstacles, np.zeros(0, dtype=int)
    p, v, r = obstacles.positions, obstacles.velocities, obstacles.radii
    size = np.asarray(space.size, dtype=float)
    lo = r[:, None] * np.ones(3)
    hi = size[None, :] - r[:, None]
    plane = np.where(v > 0, hi, lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_turn = np.where(v != 0, (plane - p) / v, np.inf)
    # Where the obstacle comes from must lie inside: above ``lo`` when it heads for ``hi`` and
    # below ``hi`` when it heads for ``lo``. It may be *past* the plane it heads for: a track
    # last reported before the turn and extrapolated to now (t_turn < 0). It has turned then,
    # and its reflection is where it really is; up to ``horizon_s`` past the turn is accepted.
    behind = np.where(v > 0, p >= lo - 1e-9, p <= hi + 1e-9)
    turns = behind & (hi > lo) & (np.abs(t_turn) <= horizon_s)
    rows, axes = np.nonzero(turns)
    if len(rows) == 0:
        return obstacles, np.arange(n)
    gp = p[rows].copy()
    gv = v[rows].copy()
    gp[np.arange(len(rows)), axes] = 2.0 * plane[rows, axes] - p[rows, axes]
    gv[np.arange(len(rows)), axes] = -v[rows, axes]
    ghosts = Obstacles(gp, gv, r[rows])
    return obstacles.concat(ghosts), np.concatenate([np.arange(n), rows])
