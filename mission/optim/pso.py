"""Global-best particle swarm optimization with a linearly decreasing inertia weight.

The standard inertia-weight PSO (Shi & Eberhart 1998, 1999), per particle i and dimension j:

    v <- w v + c1 r1 (p_i - x) + c2 r2 (g - x),    r1, r2 ~ U[0, 1) per particle and dimension
    v <- clip(v, -vmax, vmax),                      vmax = velocity_clamp * (ub - lb)
    x <- clip(x + v, lb, ub);  v_j <- 0 where x_j was clipped (the particle stops at the wall)

with ``w = w_start - (w_start - w_end) t/T`` (``t`` 0-based, ``T`` the horizon), ``p_i`` the
particle's best position and ``g`` the swarm's best-so-far. Initial velocities are uniform in
``[-vmax, vmax]``. Each iteration evaluates the P particles in one call.

The step has two implementations (:mod:`mission.kernels`): numpy array operations, and numba-
compiled loops (:mod:`mission._numba_kernels`) that take the same random draws and compute the
same elementwise formulas in the same order, so both give the same run to the bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mission import kernels
from mission.optim.base import Optimizer, Run


@dataclass(frozen=True)
class PSOParams:
    """Hyper-parameters of PSO.

    Attributes:
        w_start: inertia weight at t = 0; default 0.9.
        w_end: inertia weight approached at t = T; default 0.4.
        c1: cognitive acceleration (towards the particle's best); default 2.0.
        c2: social acceleration (towards the swarm's best); default 2.0.
        velocity_clamp: vmax as a fraction of each dimension's range, in (0, 1]; default 0.2.
    """

    w_start: float = 0.9
    w_end: float = 0.4
    c1: float = 2.0
    c2: float = 2.0
    velocity_clamp: float = 0.2

    def __post_init__(self) -> None:
        for name in ("w_start", "w_end", "c1", "c2", "velocity_clamp"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if self.w_start > 1 or self.w_end > 1:
            raise ValueError("w_start and w_end must be <= 1")
        if not 0 < self.velocity_clamp <= 1:
            raise ValueError(f"velocity_clamp must be in (0, 1], got {self.velocity_clamp!r}")


@dataclass
class _Particles:
    positions: np.ndarray
    velocities: np.ndarray
    best_positions: np.ndarray
    best_costs: np.ndarray
    vmax: np.ndarray
    nb: Any = None  # the compiled kernels (mission._numba_kernels), or None for numpy


class PSO(Optimizer):
    """Inertia-weight global-best PSO (see the module docstring)."""

    name: ClassVar[str] = "pso"
    Params: ClassVar[type] = PSOParams

    def _start(self, run: Run, positions: np.ndarray, costs: np.ndarray) -> _Particles:
        vmax = self._params.velocity_clamp * run.span
        velocities = (2.0 * run.rng.random(positions.shape) - 1.0) * vmax
        nb = kernels.numba_kernels()
        if nb is not None:
            positions = np.ascontiguousarray(positions, dtype=float)
            costs = np.ascontiguousarray(costs, dtype=float)
        return _Particles(positions, velocities, positions.copy(), costs.copy(), vmax, nb)

    def _step(self, state: _Particles, run: Run) -> None:
        p = self._params
        x, v = state.positions, state.velocities
        w = p.w_start - (p.w_start - p.w_end) * run.t / run.T
        r = run.rng.random((2, *x.shape))
        if state.nb is not None:  # the same arithmetic, compiled
            c1, c2 = float(p.c1), float(p.c2)
            state.nb.pso_move(
                x, v, state.best_positions, run.best_x, r, w, c1, c2, state.vmax, run.lower,
                run.upper,
            )  # fmt: skip
            costs = run.evaluate(x)
            state.nb.pso_accept(x, costs, state.best_positions, state.best_costs)
            return
        v *= w
        v += p.c1 * r[0] * (state.best_positions - x)
        v += p.c2 * r[1] * (run.best_x - x)
        np.clip(v, -state.vmax, state.vmax, out=v)
        x += v
        outside = (x < run.lower) | (x > run.upper)
        run.clip(x)
        v[outside] = 0.0
        costs = run.evaluate(x)
        better = costs < state.best_costs
        state.best_positions[better] = x[better]
        state.best_costs[better] = costs[better]
