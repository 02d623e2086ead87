"""A 3D shortest-path search on a voxel grid of a scenario: the independent starting point of
the reference (best-known) cost.

The grid has nodes every ``cell`` units horizontally and ``cell_z`` units vertically over the
space box. A node is free when it keeps the scenario's ground clearance (``min_clearance``
above the terrain, relaxed to the terrain itself within ``exempt_radius`` of the start and
goal, as the planner does) plus ``margin``, and lies more than ``margin`` outside every threat
hemisphere. Nodes connect to their 26 neighbours when both ends and the edge's midpoint are
free. Dijkstra's algorithm (``scipy.sparse.csgraph``) finds the cheapest path with the additive
edge cost

    ds * (w1 + height_scale * w2 * z / Z + threat_scale * w3 * sum_j min(R_j / D_j, 1)^4)

which is ``L0`` times the planner's cost ``w1 L / L0 + w2 mean(z) / Z + w3 mean(threat)``
when the path length ``L`` equals the straight distance ``L0`` (a fair approximation of paths
that are at most a few percent longer); the scales let the caller try a few trade-offs, since
the local refinement that follows works on the exact cost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import product

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from mission.scenario import Scenario


@dataclass(frozen=True)
class GridOptions:
    """Grid resolution and safety margins, all in scenario units."""

    cell: float = 2.0
    cell_z: float = 1.0
    margin: float = 0.5
    exempt_radius: float = 5.0

    def __post_init__(self) -> None:
        for name in ("cell", "cell_z"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: must be positive, got {v!r}")
        for name in ("margin", "exempt_radius"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: must be non-negative, got {v!r}")


class VoxelGrid:
    """The free nodes and the weighted 26-neighbour graph of one scenario, for one pair of
    take-off and landing points (their exempt disks shape the free space)."""

    def __init__(
        self, scenario: Scenario, start: np.ndarray, goal: np.ndarray, options: GridOptions
    ) -> None:
        self.scenario = scenario
        self.options = options
        sx, sy, sz = scenario.space.size
        self.xs = np.arange(0.0, sx + 1e-9, options.cell)
        self.ys = np.arange(0.0, sy + 1e-9, options.cell)
        self.zs = np.arange(0.0, sz + 1e-9, options.cell_z)
        self.shape = (len(self.zs), len(self.ys), len(self.xs))
        self.exempt = np.stack([np.asarray(start, float), np.asarray(goal, float)])
        z, y, x = np.meshgrid(self.zs, self.ys, self.xs, indexing="ij")
        self.points = np.stack([x, y, z], axis=-1)  # (nz, ny, nx, 3)
        self.free = self._is_free(self.points)

    def _is_free(self, p: np.ndarray) -> np.ndarray:
        s, o = self.scenario, self.options
        ground = s.terrain_model().height(p[..., 0], p[..., 1])
        dxy = p[..., None, :2] - self.exempt[:, :2]
        near = np.min(np.sum(dxy * dxy, axis=-1), axis=-1) <= o.exempt_radius**2
        need = ground + np.where(near, 0.0, s.constraints.min_clearance) + o.margin
        ok = p[..., 2] >= need
        for th in s.threats:
            d = np.linalg.norm(p - np.asarray(th.center), axis=-1)
            ok &= d > th.radius + o.margin
        return ok

    def threat_index(self, p: np.ndarray) -> np.ndarray:
        """``sum_j min(R_j / D_j, 1)^4`` at points ``p`` (..., 3): the planner's threat index."""
        total = np.zeros(p.shape[:-1])
        for th in self.scenario.threats:
            d2 = np.sum((p - np.asarray(th.center)) ** 2, axis=-1)
            total += np.minimum(th.radius**2 / np.maximum(d2, 1e-300), 1.0) ** 2
        return total

    def graph(self, height_scale: float, threat_scale: float) -> coo_matrix:
        """The undirected edge list of free node pairs with the additive cost of the module
        docstring, as a sparse matrix over flat node indices."""
        nz, ny, nx = self.shape
        w1, w2, w3 = self.scenario.cost.weights
        z_top = self.scenario.space.size[2]
        idx = np.arange(nz * ny * nx).reshape(self.shape)
        rows, cols, weights = [], [], []
        # 13 of the 26 offsets: each undirected edge once.
        offsets = [o for o in product((-1, 0, 1), repeat=3) if o > (0, 0, 0)]
        for dz, dy, dx in offsets:
            a = _window(self.shape, dz, dy, dx, first=True)
            b = _window(self.shape, dz, dy, dx, first=False)
            pa, pb = self.points[a], self.points[b]
            mid = 0.5 * (pa + pb)
            ok = self.free[a] & self.free[b] & self._is_free(mid)
            ds = np.linalg.norm(pb - pa, axis=-1)
            w = ds * (
                w1
                + height_scale * w2 * mid[..., 2] / z_top
                + threat_scale * w3 * self.threat_index(mid)
            )
            rows.append(idx[a][ok])
            cols.append(idx[b][ok])
            weights.append(w[ok])
        n = nz * ny * nx
        return coo_matrix(
            (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        )

    def nearest_free(self, p: np.ndarray) -> int:
        """Flat index of the free node closest to ``p``."""
        free_idx = np.flatnonzero(self.free.ravel())
        if free_idx.size == 0:
            raise ValueError("the grid has no free node; lower the margin or refine the cell")
        pts = self.points.reshape(-1, 3)[free_idx]
        return int(free_idx[np.argmin(np.sum((pts - p) ** 2, axis=-1))])

    def shortest_path(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        height_scale: float = 1.0,
        threat_scale: float = 1.0,
    ) -> np.ndarray:
        """``(V, 3)`` polyline start -> free nodes -> goal of least grid cost.

        Raises ``ValueError`` when no path connects the two.
        """
        g = self.graph(height_scale, threat_scale).tocsr()
        src, dst = self.nearest_free(start), self.nearest_free(goal)
        dist, pred = dijkstra(g, directed=False, indices=src, return_predecessors=True)
        if not math.isfinite(dist[dst]):
            raise ValueError("no grid path connects start and goal")
        nodes = [dst]
        while nodes[-1] != src:
            nodes.append(int(pred[nodes[-1]]))
        pts = self.points.reshape(-1, 3)[nodes[::-1]]
        return np.concatenate([np.asarray(start, float)[None], pts, np.asarray(goal, float)[None]])


def _window(shape: tuple[int, int, int], dz: int, dy: int, dx: int, *, first: bool) -> tuple:
    """Slices selecting the nodes ``a`` (``first``) and their neighbours ``a + offset``."""
    out = []
    for n, d in zip(shape, (dz, dy, dx), strict=True):
        if d == 0:
            out.append(slice(0, n))
        elif (d > 0) == first:
            out.append(slice(0, n - abs(d)))
        else:
            out.append(slice(abs(d), n))
    return tuple(out)


def resample(polyline: np.ndarray, count: int) -> np.ndarray:
    """``count`` points at equal arc-length steps strictly inside ``polyline`` (``(V, 3)``):
    the waypoints of a decision vector of ``count`` waypoints that follows it."""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=-1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = cum[-1] * np.arange(1, count + 1) / (count + 1)
    return np.stack([np.interp(s, cum, polyline[:, k]) for k in range(3)], axis=-1)
