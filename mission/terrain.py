"""Ground models: analytic Gaussian peaks or a sampled heightmap.

All coordinates and heights are in scenario units, local ENU (x east, y north, z up).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import RegularGridInterpolator


@dataclass(frozen=True)
class Peak:
    """One Gaussian hill: height * exp(-((x - x0)/sx)^2 - ((y - y0)/sy)^2), all in units."""

    x: float
    y: float
    height: float
    sx: float
    sy: float


class Terrain:
    """Ground height z(x, y) in scenario units, evaluated for arrays of any shape.

    Build with :meth:`peaks` or :meth:`from_file` / :meth:`from_array`. Outside a heightmap's
    extent the nearest edge value is used.
    """

    def __init__(
        self,
        *,
        base: float,
        peaks: tuple[Peak, ...] = (),
        grid: RegularGridInterpolator | None = None,
    ) -> None:
        self.base = float(base)
        self._peaks = peaks
        self._grid = grid
        if peaks:
            arr = np.array([[p.x, p.y, p.height, p.sx, p.sy] for p in peaks], dtype=float)
            self._px, self._py, self._ph = arr[:, 0], arr[:, 1], arr[:, 2]
            self._inv_sx, self._inv_sy = 1.0 / arr[:, 3], 1.0 / arr[:, 4]

    @classmethod
    def peaks(cls, base: float, peaks: tuple[Peak, ...] | list[Peak]) -> Terrain:
        """z = base + sum of Gaussian peaks (the DESIGN.md "peaks" terrain)."""
        return cls(base=base, peaks=tuple(peaks))

    @classmethod
    def from_array(cls, heights: np.ndarray, *, cell: float, base: float = 0.0) -> Terrain:
        """Bilinear heightmap: ``heights[j, i]`` is the height at (x, y) = (i * cell, j * cell),
        plus ``base``."""
        h = np.asarray(heights, dtype=float)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"heightmap must be a 2D array of at least 2 x 2, got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("heightmap contains NaN or infinite heights")
        if cell <= 0:
            raise ValueError(f"cell must be positive, got {cell}")
        ys = np.arange(h.shape[0]) * cell
        xs = np.arange(h.shape[1]) * cell
        grid = RegularGridInterpolator(
            (ys, xs), h + base, method="linear", bounds_error=False, fill_value=None
        )
        terrain = cls(base=base, grid=grid)
        terrain._extent = (xs[-1], ys[-1])
        return terrain

    @classmethod
    def from_file(cls, path: str | Path, *, cell: float, base: float = 0.0) -> Terrain:
        """Load a ``.npy`` heightmap (see :meth:`from_array` for the layout)."""
        p = Path(path)
        if not p.exists():
            raise ValueError(f"heightmap file {p} does not exist")
        try:
            heights = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise ValueError(f"cannot read heightmap {p}: {exc}") from None
        return cls.from_array(heights, cell=cell, base=base)

    def height(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Ground height at (x, y); the result has the broadcast shape of ``x`` and ``y``."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        if self._grid is not None:
            xe, ye = self._extent
            xc = np.clip(x, 0.0, xe)
            yc = np.clip(y, 0.0, ye)
            xc, yc = np.broadcast_arrays(xc, yc)
            pts = np.stack([yc.ravel(), xc.ravel()], axis=-1)
            return self._grid(pts).reshape(xc.shape)
        z = np.full(np.broadcast_shapes(x.shape, y.shape), self.base)
        if self._peaks:
            dx = (x[..., None] - self._px) * self._inv_sx
            dy = (y[..., None] - self._py) * self._inv_sy
            z = z + np.sum(self._ph * np.exp(-(dx * dx) - dy * dy), axis=-1)
        return z

    def peak_table(self) -> tuple[float, np.ndarray] | None:
        """``(base, table)`` of a peaks terrain, ``table`` (Q, 5) rows ``x, y, height, 1/sx,
        1/sy`` (the factors :meth:`height` uses); None for a heightmap."""
        if self._grid is not None:
            return None
        if not self._peaks:
            return self.base, np.zeros((0, 5))
        return self.base, np.column_stack(
            [self._px, self._py, self._ph, self._inv_sx, self._inv_sy]
        )

    def sample_grid(
        self, size_x: float, size_y: float, cell: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Heights on a regular grid over [0, size_x] x [0, size_y]: returns ``(xs, ys, Z)`` with
        ``Z[j, i] = height(xs[i], ys[j])``; for plots and fast lookup tables."""
        xs = np.linspace(0.0, size_x, round(size_x / cell) + 1)
        ys = np.linspace(0.0, size_y, round(size_y / cell) + 1)
        return xs, ys, self.height(xs[None, :], ys[:, None])
