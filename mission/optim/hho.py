"""Harris hawks optimization (Heidari et al. 2019) and HHO-PD, its periodic energy decline.

HHO follows Eq. 11-22 of the BINN-HHO paper (Heidari et al.'s Eq. 1-13), HHO-PD replaces the
escape energy by Eq. 23. Conventions fixed here (also in ``docs/optimizers.md``):

* Energy: ``E0 = 2 rand - 1`` drawn per hawk and iteration; HHO ``E = 2 E0 (1 - t/T)``
  (:func:`hho_energy`), HHO-PD ``E = 2 E0 (1 - t/T) cos((2k + 1/2) pi t/T)``
  (:func:`hho_pd_energy`); ``t`` is the 0-based iteration index and ``T`` the horizon
  (``max_iterations``, or the estimate of :func:`mission.optim.base.horizon` for evaluation or
  time budgets).
* Phase: ``|E| >= 1`` explores (Eq. 13), else exploits; exploitation is a soft siege when
  ``|E| >= 0.5`` and hard when ``|E| < 0.5``; the escape chance ``r`` (``u`` in the paper's
  text) ``>= 0.5`` means no rapid dives (Eq. 15, 18), ``r < 0.5`` rapid dives (Eq. 19, 22).
* Eq. 13 as in the authors' published code: ``q >= 0.5``: ``X_rand - r1 |X_rand - 2 r2 X|``
  with ``X_rand`` a hawk drawn uniformly (possibly itself); ``q < 0.5``:
  ``(X_prey - X_m) - r3 (lb + r4 (ub - lb))`` with ``X_m`` the population's column mean.
  ``q, r1 .. r5`` are scalars per hawk; ``J = 2 (1 - r5)``.
* Hard siege with dives (Eq. 22): ``Y = X_prey - E |J X_prey - X_m|``.
* Levy flight (Eq. 20-21, Mantegna): ``LF = 0.01 u sigma / |v|^(1/beta)`` with ``u, v``
  standard normal per dimension, ``beta = 1.5``; ``S`` uniform in ``[0, 1)`` per dimension.
  ``Z = Y + S * LF`` where ``Y`` is the clipped Y.
* Every candidate is clipped to the bounds before it is evaluated.
* Greedy dives: ``Y`` is evaluated and accepted if ``F(Y) < F(X)``; otherwise ``Z`` is
  evaluated and accepted if ``F(Z) < F(X)``; otherwise the hawk stays. The moves of Eq. 13, 15
  and 18 are accepted unconditionally (as in the paper).
* Synchronous update: every hawk's move in iteration ``t`` uses the population, its mean and the
  prey as they were at the start of the iteration. The prey is the best position evaluated so
  far, read once per iteration; it never gets worse.
* Evaluations: each iteration evaluates the P moved hawks (diving hawks' rows being their
  ``Y``) in one call, then draws and evaluates ``Z`` only for the divers whose ``Y`` failed,
  in a second call (``dives="sequential"``, the paper's semantics and fewest evaluations); or
  it draws ``Z`` for all divers and stacks them into the first call (``dives="stacked"``, one
  call per iteration, more rows). The acceptance rule is the same in both modes; the runs
  differ because they draw different random numbers and stacked mode's extra Z rows also
  count for the best-so-far.
* Random draws per iteration, in this order: a ``(9, P, 1)`` uniform array (rows E0, q, r1,
  r2, r3, r4, escape, r5, pick), then for the Z rows S (uniform) and the Levy u, v (normal).

The step has two implementations (:mod:`mission.kernels`): numpy array operations, and
numba-compiled loops over the hawks (:mod:`mission._numba_kernels`) that draw the same random
numbers and compute the same elementwise formulas in the same order, so both give the same run
(bitwise on this project's machine; at most last-bit differences of ``cbrt`` elsewhere).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from mission import kernels
from mission.optim.base import Optimizer, Run, Swarm

DIVE_MODES = ("sequential", "stacked")


def hho_energy(e0: np.ndarray | float, t: np.ndarray | float, T: float) -> np.ndarray | float:
    """Prey escape energy of HHO, Eq. 11: ``E = 2 E0 (1 - t/T)``.

    Args:
        e0: initial energy ``E0`` in ``[-1, 1]`` (Eq. 12), scalar or array.
        t: 0-based iteration index, ``0 <= t <= T`` (scalar, or an array broadcast with e0).
        T: iteration horizon, ``T > 0``.
    """
    return (2.0 * (1.0 - t / T)) * e0


def hho_pd_energy(
    e0: np.ndarray | float, t: np.ndarray | float, T: float, k: int = 6
) -> np.ndarray | float:
    """Prey escape energy with periodic decline (HHO-PD), Eq. 23.

    ``E = 2 E0 (1 - t/T) cos((2k + 1/2) pi t/T)``. The cosine factor is 1 at ``t = 0`` and 0 at
    ``t = T``; its zeros lie at ``t/T = (2m + 1) / (4k + 1)``, ``m = 0 .. 2k``, and its period in
    ``t/T`` is ``4 / (4k + 1)``. ``|E| <= 2 |E0| (1 - t/T)``.
    """
    phase = (2 * k + 0.5) * np.pi * t / T
    # math.cos for a scalar t (the optimizer's case): the same value as np.cos, without
    # numpy's scalar overhead.
    cos = math.cos(phase) if isinstance(phase, float) else np.cos(phase)
    return (2.0 * (1.0 - t / T) * cos) * e0


@functools.lru_cache(maxsize=16)
def levy_sigma(beta: float) -> float:
    """Mantegna's sigma of Eq. 21 for the Levy exponent ``beta``."""
    num = math.gamma(1 + beta) * math.sin(math.pi * beta / 2)
    den = math.gamma((1 + beta) / 2) * beta * 2 ** ((beta - 1) / 2)
    return (num / den) ** (1 / beta)


def levy_flight(
    rng: np.random.Generator, shape: tuple[int, ...], *, beta: float = 1.5, scale: float = 0.01
) -> np.ndarray:
    """Levy flight steps of Eq. 20: ``scale * u sigma / |v|^(1/beta)``, u, v ~ N(0, 1)."""
    u, v = rng.standard_normal((2, *shape))
    root = np.cbrt(v * v) if beta == 1.5 else np.abs(v) ** (1.0 / beta)  # cbrt: 3x faster
    return (scale * levy_sigma(beta)) * u / root


@dataclass(frozen=True)
class HHOParams:
    """Hyper-parameters of HHO.

    Attributes:
        levy_beta: Levy exponent beta of Eq. 20-21, in (0, 2]; paper 1.5.
        levy_scale: step factor of Eq. 20; paper 0.01.
        dives: ``"sequential"`` (Z only for hawks whose Y failed, two calls per iteration) or
            ``"stacked"`` (Z for all divers in the same call as the moves).
        greedy: also accept the moves of Eq. 13, 15 and 18 only when they cost less (a variant,
            as mealpy does; the paper accepts them unconditionally); default False.
    """

    levy_beta: float = 1.5
    levy_scale: float = 0.01
    dives: Literal["sequential", "stacked"] = "sequential"
    greedy: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.greedy, bool):
            raise ValueError(f"greedy must be a bool, got {self.greedy!r}")
        if not (isinstance(self.levy_beta, int | float) and 0 < self.levy_beta <= 2):
            raise ValueError(f"levy_beta must be in (0, 2], got {self.levy_beta!r}")
        if not (
            isinstance(self.levy_scale, int | float)
            and math.isfinite(self.levy_scale)
            and self.levy_scale > 0
        ):
            raise ValueError(f"levy_scale must be positive and finite, got {self.levy_scale!r}")
        if self.dives not in DIVE_MODES:
            raise ValueError(f"dives must be one of {DIVE_MODES}, got {self.dives!r}")


@dataclass(frozen=True)
class HHOPDParams(HHOParams):
    """Hyper-parameters of HHO-PD: those of HHO plus the cycle number ``k`` of Eq. 23.

    Attributes:
        k: number of energy decline cycles, integer >= 0; paper 6 (``k = 0`` is a single
            quarter cosine on top of the linear decline).
    """

    k: int = 6

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.k, bool) or not isinstance(self.k, int) or self.k < 0:
            raise ValueError(f"k must be an integer >= 0, got {self.k!r}")


# Rows of the per-hawk uniform draw of one iteration.
_E0, _Q, _R1, _R2, _R3, _R4, _ESCAPE, _R5, _PICK = range(9)


class HHO(Optimizer):
    """Harris hawks optimization, Heidari et al. 2019 (see the module docstring)."""

    name: ClassVar[str] = "hho"
    Params: ClassVar[type] = HHOParams

    def energy(self, e0: np.ndarray, t: int, T: int) -> np.ndarray:
        """Escape energy of every hawk at iteration ``t`` of ``T`` (Eq. 11)."""
        return hho_energy(e0, t, T)

    def max_evaluations_per_iteration(self, population: int) -> int:
        """P moves plus at most P dives (a dive's Z) per iteration."""
        return 2 * population

    def _start(self, run: Run, positions: np.ndarray, costs: np.ndarray) -> Swarm:
        nb = kernels.numba_kernels()
        if nb is None:
            return Swarm(positions, costs)
        p = self._params
        n, dim = positions.shape
        return _CompiledSwarm(
            np.ascontiguousarray(positions, dtype=float),
            costs,
            nb,
            buffers=(np.empty((2 * n, dim)), np.empty((2 * n, dim))),
            divers=np.empty(n, dtype=np.intp),
            hawks=np.empty(n, dtype=np.intp),
            levy=p.levy_scale * levy_sigma(p.levy_beta),
            beta=float(p.levy_beta),
            scheduled=type(self).energy in (HHO.energy, HHOPD.energy),
            no_energies=np.empty((0, 1)),
        )

    def _step(self, state: Swarm, run: Run) -> None:
        if isinstance(state, _CompiledSwarm):
            self._step_compiled(state, run)
            return
        p = self._params
        x, fx = state.positions, state.costs
        n = x.shape[0]
        prey = run.best_x
        r = run.rng.random((9, n, 1))  # per-hawk scalars as (n, 1) columns
        energy = self.energy(2.0 * r[_E0] - 1.0, run.t, run.T)
        abs_e = np.abs(energy)
        explore = abs_e >= 1.0
        n_explore = np.count_nonzero(explore)
        mean = x.sum(axis=0) * (1.0 / n)
        if n_explore == n:
            moved = self._explore(x, r, mean, prey, run)
            div_idx = np.empty(0, dtype=np.intp)
        else:
            dive = r[_ESCAPE] < 0.5
            moved = self._siege(x, r, energy, abs_e, dive, mean, prey)
            if n_explore:
                moved = np.where(explore, self._explore(x, r, mean, prey, run), moved)
                dive &= ~explore
            div_idx = np.flatnonzero(dive)
        run.clip(moved)
        if div_idx.size == 0:
            f_moved = run.evaluate(moved)
        else:
            # A diving hawk whose Y did not beat its cost tries Z; if Z fails too, it stays.
            if p.dives == "stacked":
                z = self._rapid_dive(moved[div_idx], run)
                both = run.evaluate(np.concatenate([moved, z]))
                f_moved, f_z = both[:n], both[n:]
                y_failed = f_moved[div_idx] >= fx[div_idx]
                failed, z, f_z = div_idx[y_failed], z[y_failed], f_z[y_failed]
            else:
                f_moved = run.evaluate(moved)
                failed = div_idx[f_moved[div_idx] >= fx[div_idx]]
                if failed.size:
                    z = self._rapid_dive(moved[failed], run)
                    f_z = run.evaluate(z)
            if failed.size:
                z_better = f_z < fx[failed]
                moved[failed] = np.where(z_better[:, None], z, x[failed])
                f_moved[failed] = np.where(z_better, f_z, fx[failed])
        if p.greedy:
            worse = f_moved >= fx
            worse[div_idx] = False  # the dives were greedy already
            moved[worse] = x[worse]
            f_moved[worse] = fx[worse]
        state.positions, state.costs = moved, f_moved

    def _step_compiled(self, state: _CompiledSwarm, run: Run) -> None:
        """:meth:`_step` by the compiled kernels: the same draws, moves and acceptance."""
        p = self._params
        nb = state.nb
        x, fx = state.positions, state.costs
        n, dim = x.shape
        r = run.rng.random((9, n, 1))
        if state.scheduled:
            # E = scale * E0 (Eq. 11, 23: a schedule times E0), E0 = 2 r - 1 in the kernel.
            scale, energies = float(self.energy(1.0, run.t, run.T)), state.no_energies
        else:  # an energy hook of a subclass: every hawk's E as it gives them
            energies = self.energy(2.0 * r[_E0] - 1.0, run.t, run.T)
            energies = np.ascontiguousarray(np.broadcast_to(energies, (n, 1)), dtype=float)
            scale = 0.0
        # Two buffers take turns: this iteration's moves go into the one not holding ``x``.
        both = state.buffers[state.turn]
        state.turn ^= 1
        divers = state.divers
        count = nb.hho_moves(
            x, r, scale, energies, run.best_x, run.lower, run.upper, run.span, both, divers
        )
        levy, beta = state.levy, state.beta
        if count and p.dives == "stacked":
            z = both[n : n + count]
            uniform = run.rng.random((count, dim))
            normal = run.rng.standard_normal((2, count, dim))
            nb.hho_dives(both, divers[:count], uniform, normal, levy, beta, run.lower, run.upper, z)
            f_both = run.evaluate(both[: n + count])
            f_moved, f_z = f_both[:n], f_both[n:]
            hawks, k, check_y = divers, count, True
        else:
            f_moved = run.evaluate(both[:n])
            hawks = state.hawks
            k = nb.hho_failed(divers, count, f_moved, fx, hawks) if count else 0
            z = both[n : n + k]
            f_z = f_moved[:0]
            if k:
                uniform = run.rng.random((k, dim))
                normal = run.rng.standard_normal((2, k, dim))
                nb.hho_dives(both, hawks[:k], uniform, normal, levy, beta, run.lower, run.upper, z)
                f_z = run.evaluate(z)
            check_y = False
        nb.hho_settle(x, fx, both, f_moved, hawks, k, z, f_z, check_y, divers, count, p.greedy)
        state.positions, state.costs = both[:n], f_moved

    def _rapid_dive(self, y: np.ndarray, run: Run) -> np.ndarray:
        """Z = Y + S * LF(D) of Eq. 19 and 22 for the rows ``y``, clipped to the bounds."""
        p = self._params
        z = run.rng.random(y.shape)
        z *= levy_flight(run.rng, y.shape, beta=p.levy_beta, scale=p.levy_scale)
        z += y
        return run.clip(z)

    @staticmethod
    def _siege(
        x: np.ndarray,
        r: np.ndarray,
        energy: np.ndarray,
        abs_e: np.ndarray,
        dive: np.ndarray,
        mean: np.ndarray,
        prey: np.ndarray,
    ) -> np.ndarray:
        """Eq. 15, 18, 19 (Y) and 22 (Y) for every hawk (the caller keeps the exploiting rows).

        All four share the form ``base - E |jump X_prey - ref|``: soft siege ``base = X_prey - X``,
        else ``base = X_prey``; hard siege ``jump = 1``, else ``J``; hard dive ``ref = X_m``,
        else ``ref = X``. ``r`` holds the per-hawk draws as ``(9, n, 1)``; ``energy``, ``abs_e``
        and ``dive`` (the escape chance ``< 0.5``: rapid dives) are ``(n, 1)``.
        """
        soft = abs_e >= 0.5
        jump = 2.0 - 2.0 * r[_R5]
        jump[~(soft | dive)] = 1.0
        hard_dive = dive & ~soft
        ref = np.where(hard_dive, mean, x) if np.count_nonzero(hard_dive) else x
        pull = jump * prey
        pull -= ref
        np.abs(pull, out=pull)
        pull *= energy
        base = np.where(soft & ~dive, prey - x, prey)
        base -= pull
        return base

    @staticmethod
    def _explore(
        x: np.ndarray, r: np.ndarray, mean: np.ndarray, prey: np.ndarray, run: Run
    ) -> np.ndarray:
        """Eq. 13 for every hawk (the caller keeps the exploring rows); ``r`` is ``(9, n, 1)``."""
        n = x.shape[0]
        x_rand = x[np.minimum((r[_PICK, :, 0] * n).astype(np.intp), n - 1)]
        perch_rand = x_rand - r[_R1] * np.abs(x_rand - 2.0 * r[_R2] * x)
        perch_family = (prey - mean) - r[_R3] * (run.lower + r[_R4] * run.span)
        return np.where(r[_Q] >= 0.5, perch_rand, perch_family)


class HHOPD(HHO):
    """HHO with the periodic energy decline of Eq. 23 (the "improved HHO" of BINN-HHO)."""

    name: ClassVar[str] = "hho-pd"
    Params: ClassVar[type] = HHOPDParams

    def energy(self, e0: np.ndarray, t: int, T: int) -> np.ndarray:
        """Escape energy of every hawk at iteration ``t`` of ``T`` (Eq. 23)."""
        return hho_pd_energy(e0, t, T, self._params.k)


@dataclass
class _CompiledSwarm(Swarm):
    """The swarm of a run stepped by the compiled kernels ``nb`` (:mod:`mission._numba_kernels`),
    with the buffers its iterations reuse: two ``(2P, D)`` arrays for the moves and dives that
    take turns (``positions`` is a view of the one filled last), the divers' and failed divers'
    indices, the Levy factor ``levy_scale * sigma`` and beta; ``scheduled``: the escape energy
    is this module's schedule times E0 (else a subclass's ``energy`` gives every hawk's E)."""

    nb: Any = None
    buffers: tuple[np.ndarray, np.ndarray] = ()
    turn: int = 0
    divers: np.ndarray | None = None
    hawks: np.ndarray | None = None
    levy: float = 0.0
    beta: float = 1.5
    scheduled: bool = True
    no_energies: np.ndarray | None = None
