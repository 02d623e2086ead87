"""Hand-made feasible global paths for flight tests that do not depend on the global planner.

A shortest 8-connected route on a 1-unit grid over the ground, keeping out of every threat zone's
horizontal disc (plus a margin), flown at a fixed height above the terrain: feasible by
construction, so a flight along it isolates the behaviour of the local planner.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from mission.fleet import landing_points, spawn_points
from mission.scenario import Scenario


def terrain_route(
    scenario: Scenario,
    start: np.ndarray,
    goal: np.ndarray,
    *,
    height: float | None = None,
    threat_margin: float = 1.5,
    spacing: float = 0.5,
) -> np.ndarray:
    """``(M, 3)`` points from ``start`` to ``goal``: horizontally the shortest grid route clear of
    the threats, vertically ``height`` (default min clearance + 0.5) above the ground."""
    sx, sy, _ = scenario.space.size
    nx, ny = int(sx) + 1, int(sy) + 1
    xs, ys = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float), indexing="ij")
    free = np.ones((nx, ny), dtype=bool)
    for th in scenario.threats:
        d = np.hypot(xs - th.center[0], ys - th.center[1])
        free &= d > th.radius + threat_margin
    index = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, costs = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = index[max(0, -di) : nx - max(0, di), max(0, -dj) : ny - max(0, dj)]
        b = index[max(0, di) : nx + min(0, di) or None, max(0, dj) : ny + min(0, dj) or None]
        ok = free.ravel()[a.ravel()] & free.ravel()[b.ravel()]
        rows += [a.ravel()[ok], b.ravel()[ok]]
        cols += [b.ravel()[ok], a.ravel()[ok]]
        costs += [np.full(ok.sum() * 2, np.hypot(di, dj))]
    graph = coo_matrix(
        (np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))),
        shape=(nx * ny, nx * ny),
    ).tocsr()
    s_idx = index[round(start[0]), round(start[1])]
    g_idx = index[round(goal[0]), round(goal[1])]
    _, pred = dijkstra(graph, indices=s_idx, return_predecessors=True)
    chain = [g_idx]
    while chain[-1] != s_idx:
        chain.append(pred[chain[-1]])
        if chain[-1] < 0:
            raise ValueError("no route between start and goal")
    cells = np.array([np.unravel_index(c, (nx, ny)) for c in chain[::-1]], dtype=float)
    xy = np.vstack([start[:2], cells[1:-1], goal[:2]])
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, arc[-1], int(np.ceil(arc[-1] / spacing)) + 1)
    x = np.interp(s, arc, xy[:, 0])
    y = np.interp(s, arc, xy[:, 1])
    # Smooth the staircase a little (keeps the threat margin: the route is 1.5 units clear).
    kernel = np.ones(5) / 5.0
    x[2:-2] = np.convolve(x, kernel, mode="valid")
    y[2:-2] = np.convolve(y, kernel, mode="valid")
    lift = scenario.constraints.min_clearance + 0.5 if height is None else height
    z = scenario.terrain_model().height(x, y) + lift
    z[0], z[-1] = max(z[0], start[2]), max(z[-1], goal[2])
    pts = np.column_stack([x, y, z])
    pts[0], pts[-1] = start, goal
    return pts


def fleet_routes(scenario: Scenario, stagger_s: float = 4.0) -> list[tuple[np.ndarray, float]]:
    """A route per UAV from its spawn point to its landing point, departures ``stagger_s`` apart."""
    starts, goals = spawn_points(scenario), landing_points(scenario)
    return [
        (terrain_route(scenario, s, g), i * stagger_s)
        for i, (s, g) in enumerate(zip(starts, goals, strict=True))
    ]
