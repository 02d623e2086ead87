"""Sparrow search algorithm (Xue & Shen 2020), vectorized.

Each iteration sorts the sparrows by cost (rank ``i = 1`` is the best) and splits them into
producers (the best ``round(PD n)``, at least 1), scroungers (the rest) and, drawn uniformly at
random from all of them, ``round(SD n)`` scouters that are aware of danger. Following the
published formulas (Xue & Shen 2020, Eq. 3-5):

* producers (Eq. 3), with one alarm value ``R2 ~ U[0, 1)`` per iteration:
  ``X exp(-i / (alpha T))`` if ``R2 < ST`` (``alpha ~ U(0, 1]`` per sparrow), else
  ``X + Q L`` (``Q ~ N(0, 1)`` per sparrow, ``L`` a row of ones);
* scroungers (Eq. 4): ``Q exp((X_worst - X) / i^2)`` if ``i > n/2``, else
  ``X_P + |X - X_P| A+ L`` where ``A`` is a row of random +-1, ``A+ = A^T (A A^T)^-1``, so that
  every dimension moves by the same ``sum_j A_j |X_j - X_P_j| / D``; ``X_P`` is the best position
  the producers reached in this iteration;
* scouters (Eq. 5): ``X_best + beta |X - X_best|`` (``beta ~ N(0, 1)`` per dimension) if the
  sparrow is not the best, else ``X + K |X - X_worst| / ((f - f_worst) + eps)``
  (``K ~ U[-1, 1]``, ``eps = 1e-50``).

Conventions fixed here:

* As in the authors' published code, every sparrow moves from its own best position and a new
  position replaces it only when it costs less (greedy); ``X`` above is that best position and
  ``X_worst`` / ``X_best`` are the worst / best of them (``X_worst`` taken after the producers'
  update, as in the code). ``T`` is the horizon, ``t`` is not used.
* A scouter makes only its scouter move in that iteration (the code moves it twice, first as a
  producer or scrounger); so every iteration evaluates exactly n rows: the producers in one
  call, then the scroungers and scouters in a second call.
* Every position is clipped to the bounds before it is evaluated.
* The producer move ``X exp(-i/(alpha T))`` and the far scrounger move ``Q exp(...)`` pull
  towards the origin of the coordinates, a known bias of SSA that favours test functions whose
  optimum is at 0; the contract tests use shifted functions.

The step has two implementations (:mod:`mission.kernels`): numpy array operations, and
numba-compiled loops over the sparrows (:mod:`mission._numba_kernels`) that take the same random
draws in the same order and compute the same formulas in the same order, so both give the same
run to the bit: the stable sort by cost, the scouts (the ``round(SD n)`` smallest keys, the set
``argpartition`` selects; when two keys tie at the edge of that set, ``argpartition`` itself
chooses), numpy's pairwise sum for the near scroungers' ``sum_j A_j |X_j - X_P_j|`` and libm's
``exp`` (which numpy's float64 ``exp`` calls on machines without AVX-512; with it, numpy uses its
own SIMD ``exp`` and the last bit may differ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mission import kernels
from mission.optim.base import Optimizer, Run, Swarm

_EPS = 1e-50
# Rows of the per-sparrow uniform draw of one iteration.
_ALPHA, _K, _SCOUT_KEY = range(3)


@dataclass(frozen=True)
class SSAParams:
    """Hyper-parameters of SSA.

    Attributes:
        producer_fraction: PD, share of producers in (0, 1); default 0.2.
        scout_fraction: SD, share of scouters in [0, 1); default 0.1.
        safety_threshold: ST in [0.5, 1]; default 0.8.
    """

    producer_fraction: float = 0.2
    scout_fraction: float = 0.1
    safety_threshold: float = 0.8

    def __post_init__(self) -> None:
        for name in ("producer_fraction", "scout_fraction", "safety_threshold"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value!r}")
        if not 0 < self.producer_fraction < 1:
            raise ValueError(f"producer_fraction must be in (0, 1), got {self.producer_fraction}")
        if not 0 <= self.scout_fraction < 1:
            raise ValueError(f"scout_fraction must be in [0, 1), got {self.scout_fraction}")
        if not 0.5 <= self.safety_threshold <= 1:
            raise ValueError(f"safety_threshold must be in [0.5, 1], got {self.safety_threshold}")


class SSA(Optimizer):
    """Sparrow search algorithm, Xue & Shen 2020 (see the module docstring)."""

    name: ClassVar[str] = "ssa"
    Params: ClassVar[type] = SSAParams

    def _start(self, run: Run, positions: np.ndarray, costs: np.ndarray) -> Swarm:
        nb = kernels.numba_kernels()
        if nb is None:
            return Swarm(positions, costs)
        p = self._params
        n, d = positions.shape
        return _CompiledSparrows(
            np.ascontiguousarray(positions, dtype=float),
            np.array(costs, dtype=float),  # a copy: the iterations write into it
            nb=nb,
            n_prod=max(1, round(p.producer_fraction * n)),
            n_scout=round(p.scout_fraction * n),
            spare_x=np.empty((n, d)),
            spare_f=np.empty(n),
            scout=np.zeros(n, dtype=bool),
            moved_p=np.empty((n, d)),
            moved=np.empty((n, d)),
            to_move=np.empty(n, dtype=np.intp),
            no_draws=np.empty((0, d)),
            no_costs=np.empty(0),
        )

    def _step(self, state: Swarm, run: Run) -> None:
        if isinstance(state, _CompiledSparrows):
            self._step_compiled(state, run)
            return
        p = self._params
        rng = run.rng
        n, d = state.positions.shape
        order = np.argsort(state.costs, kind="stable")
        x = state.positions[order]  # rank order: row i has rank i + 1
        f = state.costs[order]
        u = rng.random((3, n))
        q = rng.standard_normal(n)
        n_prod = max(1, round(p.producer_fraction * n))
        n_scout = round(p.scout_fraction * n)
        scout = np.zeros(n, dtype=bool)
        if n_scout:
            scout[np.argpartition(u[_SCOUT_KEY], n_scout - 1)[:n_scout]] = True

        prod = np.flatnonzero(~scout[:n_prod])
        if prod.size:
            if rng.random() < p.safety_threshold:
                alpha = 1.0 - u[_ALPHA, prod]  # in (0, 1]
                moved = x[prod] * np.exp(-(prod + 1.0) / (alpha * run.T))[:, None]
            else:
                moved = x[prod] + q[prod, None]
            run.clip(moved)
            f_moved = run.evaluate(moved)
            x_p = moved[int(f_moved.argmin())].copy()
            self._accept(x, f, prod, moved, f_moved)
        else:
            x_p = run.best_x
        worst = int(f.argmax())
        x_worst, f_worst = x[worst].copy(), f[worst]

        rest = np.flatnonzero(~scout)[prod.size :]  # scroungers, in rank order
        far = rest[rest + 1 > n / 2]
        near = rest[rest + 1 <= n / 2]
        to_move = np.concatenate([far, near, np.flatnonzero(scout)])
        moved = np.empty((to_move.size, d))
        moved[: far.size] = q[far, None] * np.exp((x_worst - x[far]) / ((far + 1.0) ** 2)[:, None])
        if near.size:
            gap = np.abs(x[near] - x_p)
            gap[rng.random(gap.shape) < 0.5] *= -1.0  # A: random +-1 per dimension
            moved[far.size : far.size + near.size] = x_p + gap.sum(axis=1, keepdims=True) / d
        if n_scout:
            moved[far.size + near.size :] = self._scout(
                x[scout], f[scout], x_worst, f_worst, run, u[_K, scout]
            )
        run.clip(moved)
        self._accept(x, f, to_move, moved, run.evaluate(moved))
        state.positions, state.costs = x, f

    def _step_compiled(self, state: _CompiledSparrows, run: Run) -> None:
        """:meth:`_step` by the compiled kernels: the same draws, in the same order, the same
        moves and acceptance (the rank order, the scouts and the moved rows computed in
        :mod:`mission._numba_kernels`)."""
        nb, rng = state.nb, run.rng
        n = state.costs.shape[0]
        x, f, scout = state.spare_x, state.spare_f, state.scout
        u = rng.random((3, n))
        q = rng.standard_normal(n)
        key = u[_SCOUT_KEY]
        args = (state.positions, state.costs, key)
        producers, near = nb.ssa_rank(*args, state.n_scout, state.n_prod, x, f, scout)
        if producers < 0:  # two keys tie at the edge of the scouts: argpartition's choice
            scout[:] = False
            scout[np.argpartition(key, state.n_scout - 1)[: state.n_scout]] = True
            producers, near = nb.ssa_rank(*args, -1, state.n_prod, x, f, scout)
        f_moved_p = state.no_costs
        if producers:
            exploit = rng.random() < self._params.safety_threshold
            nb.ssa_produce(
                x, scout, state.n_prod, u, q, exploit, float(run.T), run.lower, run.upper,
                state.moved_p,
            )  # fmt: skip
            f_moved_p = run.evaluate(state.moved_p[:producers])
        d = x.shape[1]
        signs = rng.random((near, d)) if near else state.no_draws
        normal = rng.standard_normal((state.n_scout, d)) if state.n_scout else state.no_draws
        count = nb.ssa_follow(
            x, f, scout, state.n_prod, producers, state.moved_p, f_moved_p, u, q, signs, normal,
            run.best_x, run.best_cost, run.lower, run.upper, state.moved, state.to_move,
        )  # fmt: skip
        f_moved = run.evaluate(state.moved[:count])
        nb.greedy_accept(x, f, state.to_move, count, state.moved, f_moved)
        state.spare_x, state.spare_f = state.positions, state.costs
        state.positions, state.costs = x, f

    @staticmethod
    def _scout(
        xs: np.ndarray,
        fs: np.ndarray,
        x_worst: np.ndarray,
        f_worst: float,
        run: Run,
        k_draw: np.ndarray,
    ) -> np.ndarray:
        """Eq. 5 for the scouters ``xs`` (costs ``fs``); ``k_draw`` ~ U[0, 1) gives K."""
        best = run.best_x
        moved = best + run.rng.standard_normal(xs.shape) * np.abs(xs - best)
        at_best = fs <= run.best_cost
        if at_best.any() and np.isfinite(f_worst):
            k = 2.0 * k_draw[at_best] - 1.0
            den = fs[at_best] - f_worst + _EPS
            moved[at_best] = xs[at_best] + (k / den)[:, None] * np.abs(xs[at_best] - x_worst)
        elif at_best.any():
            moved[at_best] = xs[at_best]  # no finite worst cost to scale the step by
        return moved

    @staticmethod
    def _accept(
        x: np.ndarray, f: np.ndarray, idx: np.ndarray, moved: np.ndarray, f_moved: np.ndarray
    ) -> None:
        """Greedy: rows ``idx`` of ``x``/``f`` take the moves that cost less."""
        better = f_moved < f[idx]
        x[idx[better]] = moved[better]
        f[idx[better]] = f_moved[better]


@dataclass
class _CompiledSparrows(Swarm):
    """The swarm of a run stepped by the compiled kernels ``nb`` (:mod:`mission._numba_kernels`):
    the positions and costs, and the buffers each iteration fills (``spare_x``/``spare_f``
    take the rank-ordered swarm, then swap with ``positions``/``costs``)."""

    nb: Any = None
    n_prod: int = 1
    n_scout: int = 0
    spare_x: np.ndarray | None = None
    spare_f: np.ndarray | None = None
    scout: np.ndarray | None = None
    moved_p: np.ndarray | None = None
    moved: np.ndarray | None = None
    to_move: np.ndarray | None = None
    no_draws: np.ndarray | None = None
    no_costs: np.ndarray | None = None
