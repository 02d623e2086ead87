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
  ``Y``) in one call, then ``Z`` of the divers whose ``Y`` failed in a second call
  (``dives="sequential"``, the paper's semantics and fewest evaluations), or ``Z`` of all
  divers stacked into the first call (``dives="stacked"``, one call per iteration, more rows).
  The accepted positions are the same in both modes for a given prey; the best-so-far may
  differ because stacked mode also evaluates Z rows that sequential mode skips.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import ClassVar, Literal

import numpy as np

from mission.optim.base import Optimizer, Run, Swarm

DIVE_MODES = ("sequential", "stacked")


def hho_energy(e0: np.ndarray | float, t: float, T: float) -> np.ndarray | float:
    """Prey escape energy of HHO, Eq. 11: ``E = 2 E0 (1 - t/T)``.

    Args:
        e0: initial energy ``E0`` in ``[-1, 1]`` (Eq. 12), scalar or array.
        t: 0-based iteration index, ``0 <= t <= T``.
        T: iteration horizon, ``T > 0``.
    """
    return 2.0 * e0 * (1.0 - t / T)


def hho_pd_energy(e0: np.ndarray | float, t: float, T: float, k: int = 6) -> np.ndarray | float:
    """Prey escape energy with periodic decline (HHO-PD), Eq. 23.

    ``E = 2 E0 (1 - t/T) cos((2k + 1/2) pi t/T)``. The cosine factor is 1 at ``t = 0`` and 0 at
    ``t = T``; its zeros lie at ``t/T = (2m + 1) / (4k + 1)``, ``m = 0 .. 2k``, and its period in
    ``t/T`` is ``4 / (4k + 1)``. ``|E| <= 2 |E0| (1 - t/T)``.
    """
    return hho_energy(e0, t, T) * math.cos((2 * k + 0.5) * math.pi * t / T)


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
    return (scale * levy_sigma(beta)) * u / np.abs(v) ** (1.0 / beta)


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


# Columns of the per-hawk uniform draw of one iteration.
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
        return Swarm(positions, costs)

    def _step(self, state: Swarm, run: Run) -> None:
        x, fx = state.positions, state.costs
        n = x.shape[0]
        prey = run.best_x
        r = run.rng.random((n, 9))
        energy = self.energy(2.0 * r[:, _E0] - 1.0, run.t, run.T)
        abs_e = np.abs(energy)
        explore = abs_e >= 1.0
        exploit = ~explore
        soft = abs_e >= 0.5
        dives = exploit & (r[:, _ESCAPE] < 0.5)
        mean = x.mean(axis=0)

        p = self._params
        moved = np.empty_like(x)
        if explore.any():
            moved[explore] = self._explore(x, r, mean, prey, run)[explore]
        if exploit.any():
            # Eq. 15, 18, 19 and 22 share the form base - E |jump * prey - ref|.
            no_dive = ~dives
            soft_siege = (soft & no_dive)[:, None]
            hard_siege = (~soft & no_dive)[:, None]
            hard_dive = (~soft & dives)[:, None]
            jump = np.where(hard_siege[:, 0], 1.0, 2.0 * (1.0 - r[:, _R5]))[:, None]
            ref = np.where(hard_dive, mean, x)
            base = np.where(soft_siege, prey - x, prey)
            siege = base - energy[:, None] * np.abs(jump * prey - ref)
            moved[exploit] = siege[exploit]
        run.clip(moved)

        n_dives = int(np.count_nonzero(dives))
        if n_dives == 0:
            f_moved = run.evaluate(moved)
            if p.greedy:
                self._keep_better(moved, f_moved, x, fx, ~dives)
            state.positions, state.costs = moved, f_moved
            return
        y = moved[dives]
        z = run.clip(
            y
            + run.rng.random(y.shape)
            * levy_flight(run.rng, y.shape, beta=p.levy_beta, scale=p.levy_scale)
        )
        if p.dives == "stacked":
            both = run.evaluate(np.concatenate([moved, z]))
            f_moved, f_z_all = both[:n], both[n:]
        else:
            f_moved = run.evaluate(moved)

        f_old = fx[dives]
        y_better = f_moved[dives] < f_old
        new_x, new_f = moved, f_moved.copy()
        # A diving hawk whose Y failed tries Z; if Z fails too it keeps its position.
        failed = ~y_better
        div_idx = np.flatnonzero(dives)
        if failed.any():
            f_z = f_z_all[failed] if p.dives == "stacked" else run.evaluate(z[failed])
            z_better = f_z < f_old[failed]
            fail_idx = div_idx[failed]
            new_x[fail_idx] = np.where(z_better[:, None], z[failed], x[fail_idx])
            new_f[fail_idx] = np.where(z_better, f_z, f_old[failed])
        if p.greedy:
            self._keep_better(new_x, new_f, x, fx, ~dives)
        state.positions, state.costs = new_x, new_f

    @staticmethod
    def _keep_better(
        new_x: np.ndarray, new_f: np.ndarray, x: np.ndarray, fx: np.ndarray, rows: np.ndarray
    ) -> None:
        """Greedy variant: in ``rows``, revert the moves that did not lower the cost."""
        worse = rows & ~(new_f < fx)
        new_x[worse] = x[worse]
        new_f[worse] = fx[worse]

    @staticmethod
    def _explore(
        x: np.ndarray, r: np.ndarray, mean: np.ndarray, prey: np.ndarray, run: Run
    ) -> np.ndarray:
        """Eq. 13 for every hawk (the caller keeps the exploring rows)."""
        n = x.shape[0]
        pick = np.minimum((r[:, _PICK] * n).astype(np.intp), n - 1)
        x_rand = x[pick]
        perch_rand = x_rand - r[:, _R1, None] * np.abs(x_rand - 2.0 * r[:, _R2, None] * x)
        perch_family = (prey - mean) - r[:, _R3, None] * (run.lower + r[:, _R4, None] * run.span)
        return np.where(r[:, _Q, None] >= 0.5, perch_rand, perch_family)


class HHOPD(HHO):
    """HHO with the periodic energy decline of Eq. 23 (the "improved HHO" of BINN-HHO)."""

    name: ClassVar[str] = "hho-pd"
    Params: ClassVar[type] = HHOPDParams

    def energy(self, e0: np.ndarray, t: int, T: int) -> np.ndarray:
        """Escape energy of every hawk at iteration ``t`` of ``T`` (Eq. 23)."""
        return hho_pd_energy(e0, t, T, self._params.k)
