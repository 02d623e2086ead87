"""The certified altitude floor: the lowest altitude a path sample may have, as a lookup table.

A path is flown as straight legs and checked at samples spaced at most ``spacing`` units along
each leg (vertices included). Between two samples the terrain may rise above its chord and the
lookup table interpolates; both errors are bounded and added to the table, so that

    every sample satisfies ``z >= floor(x, y)``  ==>  every point of the flown polyline keeps
    its required clearance above the true terrain (``min_clearance`` outside the take-off and
    landing zones, 0 inside them).

The table holds, at nodes spaced ``cell`` units apart, the value

    floor_node = g(node) + margin_node + required_node

and is read by bilinear interpolation (:meth:`AltitudeFloor.lookup`). Proof sketch (details and
constants in ``docs/planning.md``):

* Peaks terrain (smooth). ``kappa_node`` bounds the second directional derivative of the
  terrain over the disk of radius ``rho = spacing + cell * sqrt(2)`` about the node (for a
  Gaussian peak ``h exp(-q)``, ``|g''| <= 2 |h| / s_min^2 * exp(-q) max(2q, 1)``, evaluated at
  the smallest ``q`` in the disk). With ``margin_node = kappa_node (spacing^2 / 8 + cell^2 / 4)``
  the interpolated table at a sample ``p`` is at least ``g(p) + kappa(p) spacing^2 / 8``
  (bilinear interpolation error <= ``kappa cell^2 / 4``; the interpolated margin is at least the
  smallest node margin of the cell). Along a straight segment of length <= ``spacing`` the
  altitude is linear, so the clearance ``z - g`` falls below its chord by at most
  ``kappa spacing^2 / 8``: the two sample checks cover the whole segment.
* Heightmap terrain (piecewise bilinear, nodes of the table = nodes of the map, so the table
  reproduces the terrain exactly): ``margin = G * spacing / 2`` with ``G`` the largest slope of
  the map (a Lipschitz bound: a function with slope <= G rises at most ``G spacing / 2`` above
  its chord on a segment of length ``spacing``).
* Required clearance: ``required_node = min_clearance`` unless the node lies within
  ``exempt_radius - spacing - cell * sqrt(2)`` (horizontally) of an exempt centre (the UAV's
  take-off and landing points), where it is 0. A point outside the exempt disks is at least
  ``exempt_radius - spacing`` from both samples of its segment, so all nodes of both samples'
  cells carry the full requirement.

All coordinates in scenario units, local ENU.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mission.scenario import Scenario
from mission.terrain import Peak

DEFAULT_CELL = 0.5
"""Node spacing of the floor table for analytic terrain (units)."""

ROOT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class FloorParams:
    """How the floor table is built.

    Attributes:
        spacing: the largest distance (units, along the path) between two consecutive samples
            that the table certifies; the sampler must not exceed it.
        cell: node spacing (units) for analytic terrain; heightmaps use their own cell.
        min_clearance: clearance h_min (units) required outside the exempt disks (Eq. 9).
        exempt_radius: horizontal radius (units) of the take-off and landing disks in which the
            path may fly lower than ``min_clearance`` (but never below the terrain).
    """

    spacing: float
    cell: float
    min_clearance: float
    exempt_radius: float

    def __post_init__(self) -> None:
        for name in ("spacing", "cell"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        for name in ("min_clearance", "exempt_radius"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be non-negative and finite, got {v!r}")


def curvature_bound(
    peaks: Sequence[Peak], x: np.ndarray, y: np.ndarray, radius: float
) -> np.ndarray:
    """Upper bound of ``|d^2 g / ds^2|`` (1/units) along any horizontal direction, over the disk
    of ``radius`` units about each point ``(x, y)``, for a peaks terrain (the base adds nothing).

    For one peak ``h exp(-q)``, ``q = ((x-x0)/sx)^2 + ((y-y0)/sy)^2``, the second directional
    derivative is ``h exp(-q) ((q')^2 - q'')`` with ``(q')^2 <= 4 q / s_min^2`` and
    ``0 <= q'' <= 2 / s_min^2``; hence ``|g''| <= 2 |h| / s_min^2 * phi(q)`` with
    ``phi(q) = exp(-q) max(2 q, 1)``. Over the disk we use the non-increasing envelope
    ``sup_{q' >= q_min} phi(q')`` at the smallest ``q`` of the disk's bounding box.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    total = np.zeros(np.broadcast_shapes(x.shape, y.shape))
    for p in peaks:
        gap_x = np.maximum(np.abs(x - p.x) - radius, 0.0) / p.sx
        gap_y = np.maximum(np.abs(y - p.y) - radius, 0.0) / p.sy
        q = gap_x * gap_x + gap_y * gap_y
        total = total + 2.0 * abs(p.height) / min(p.sx, p.sy) ** 2 * _phi_envelope(q)
    return total


def _phi_envelope(q: np.ndarray) -> np.ndarray:
    """``sup_{q' >= q} exp(-q') max(2 q', 1)``: ``exp(-q)`` while that exceeds the hump's peak
    ``2/e`` (at q = 1), then ``2/e`` up to q = 1, then ``2 q exp(-q)``."""
    hump = 2.0 / math.e
    return np.where(q >= 1.0, 2.0 * q * np.exp(-q), np.maximum(np.exp(-q), hump))


class AltitudeFloor:
    """Bilinear lookup of the certified altitude floor over the scenario's space.

    Build with :meth:`for_scenario`. :meth:`lookup` takes arrays of x and y inside the space
    (units) and returns the floor altitude (units) at each.
    """

    def __init__(self, nodes: np.ndarray, cell: float, params: FloorParams) -> None:
        """``nodes[j, i]`` is the floor at (x, y) = (i * cell, j * cell)."""
        self.nodes = nodes
        self.cell = float(cell)
        self.params = params
        self.inv_cell = 1.0 / self.cell
        """Cells per unit."""
        # One spare row and column (edge copies) so that x = X or y = Y needs no clamping.
        padded = np.pad(nodes, ((0, 1), (0, 1)), mode="edge")
        v00 = padded[:-1, :-1]
        v10 = padded[:-1, 1:]
        v01 = padded[1:, :-1]
        v11 = padded[1:, 1:]
        coef = np.stack([v00, v10 - v00, v01 - v00, v11 - v10 - v01 + v00], axis=-1)
        self.padded_nodes = padded
        """``(ny + 1, nx + 1)``: ``nodes`` with the spare row and column (the compiled cost
        kernel computes the four coefficients of a cell from them, in the same order, reading
        a quarter of the memory)."""
        self._row = float(coef.shape[1])
        self._coef = np.ascontiguousarray(coef.reshape(-1, 4))

    @classmethod
    def for_scenario(
        cls,
        scenario: Scenario,
        exempt_centers: np.ndarray,
        *,
        spacing: float,
        exempt_radius: float,
        cell: float = DEFAULT_CELL,
    ) -> AltitudeFloor:
        """The floor for one UAV whose take-off and landing points are ``exempt_centers``
        (``(k, 3)``, only x and y are used).

        Floors are cached (read-only, shared) by scenario, centres and parameters: every run of
        an experiment plans the same UAVs from the same points, and building a table takes a
        few ms."""
        centers = tuple(map(float, np.asarray(exempt_centers, dtype=float).reshape(-1, 3).ravel()))
        return _floor_for(cls, scenario, centers, float(spacing), float(exempt_radius), float(cell))

    def lookup(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Floor altitude (units) at the points ``(x, y)`` (units); 1-D arrays within the
        space."""
        return self.lookup_cells(x * self.inv_cell, y * self.inv_cell)

    def lookup_cells(self, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
        """Like :meth:`lookup` with ``x`` and ``y`` given in table cells (``x / cell``); the
        arguments are overwritten."""
        ix = np.floor(gx)
        iy = np.floor(gy)
        fx = np.subtract(gx, ix, out=gx)  # position within the cell, in [0, 1)
        fy = np.subtract(gy, iy, out=gy)
        iy *= self._row
        iy += ix
        c = np.take(self._coef, iy.astype(np.int32), axis=0).T
        out = c[3] * fx
        out += c[2]
        out *= fy
        fx *= c[1]
        out += fx
        out += c[0]
        return out


@functools.lru_cache(maxsize=32)
def _floor_for(
    cls: type[AltitudeFloor],
    scenario: Scenario,
    centers: tuple[float, ...],
    spacing: float,
    exempt_radius: float,
    cell: float,
) -> AltitudeFloor:
    """:meth:`AltitudeFloor.for_scenario`, cached; ``centers`` flattened ``(k, 3)``."""
    params = FloorParams(
        spacing=spacing,
        cell=cell,
        min_clearance=scenario.constraints.min_clearance,
        exempt_radius=exempt_radius,
    )
    cell, gx, gy, ground, margin = _terrain_table(scenario, spacing, cell)
    required = np.full_like(ground, params.min_clearance)
    free_radius = exempt_radius - spacing - cell * ROOT2
    if free_radius > 0:
        for c in np.asarray(centers, dtype=float).reshape(-1, 3):
            inside = (gx - c[0]) ** 2 + (gy - c[1]) ** 2 < free_radius**2
            required[inside] = 0.0
    floor = cls(ground + margin + required, cell, params)
    for a in (floor.nodes, floor.padded_nodes, floor._coef):
        a.flags.writeable = False
    return floor


@functools.lru_cache(maxsize=8)
def _terrain_table(
    scenario: Scenario, spacing: float, cell: float
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(cell, gx, gy, ground, margin)`` on the table's nodes: node coordinates, terrain
    height and the sampling + interpolation margin (cached: every UAV of a plan shares it)."""
    terrain = scenario.terrain_model()
    if scenario.terrain.kind == "heightmap":
        assert scenario.terrain.cell is not None
        cell = float(scenario.terrain.cell)
    size_x, size_y, _ = scenario.space.size
    xs = np.arange(math.ceil(size_x / cell - 1e-9) + 1) * cell
    ys = np.arange(math.ceil(size_y / cell - 1e-9) + 1) * cell
    gx, gy = np.meshgrid(xs, ys)
    ground = terrain.height(gx, gy)
    if scenario.terrain.kind == "heightmap":
        margin = np.full_like(ground, max_slope(ground, cell) * spacing / 2.0)
    else:
        kappa = curvature_bound(scenario.terrain.peaks, gx, gy, spacing + cell * ROOT2)
        margin = kappa * (spacing**2 / 8.0 + cell**2 / 4.0)
    for a in (gx, gy, ground, margin):
        a.flags.writeable = False
    return cell, gx, gy, ground, margin


def max_slope(heights: np.ndarray, cell: float) -> float:
    """Largest gradient norm (units/unit) of the piecewise-bilinear surface through
    ``heights`` sampled every ``cell`` units: within a cell the x-slope lies between the two
    edge differences in x (likewise in y)."""
    sx = np.abs(np.diff(heights, axis=1)).max(initial=0.0) / cell
    sy = np.abs(np.diff(heights, axis=0)).max(initial=0.0) / cell
    return float(math.hypot(sx, sy))
