"""The optimizer contract: termination values, results, the per-run evaluator and the loop.

An :class:`Optimizer` holds only frozen, validated hyper-parameters. :meth:`Optimizer.minimize`
owns the loop (initial population, termination checks, history, callback); an algorithm writes
only :meth:`Optimizer._start` (build its per-run state from the evaluated initial population) and
:meth:`Optimizer._step` (advance that state by one iteration). Everything a run changes lives in
that state object and in the :class:`Run`, never in the optimizer, so one optimizer can serve
several runs (or threads) at once.

Conventions shared by every algorithm (see ``docs/optimizers.md``):

* The objective takes a ``(P, D)`` float array and returns ``(P,)`` costs. It is always called
  with a whole batch, never row by row, and never with an empty batch. It must not modify its
  argument. NaN costs are treated as ``+inf``.
* Every row handed to the objective lies within ``[lower, upper]`` (algorithms clip before they
  evaluate).
* ``t`` is the 0-based index of the iteration being computed; ``T`` (the *horizon*) is
  ``max_iterations`` when that is given, otherwise an estimate of the number of iterations the
  evaluation or time budget allows (see :func:`horizon`). Schedules use ``t / T`` in ``[0, 1)``.
* The best-so-far (``Run.best_x``, ``Run.best_cost``) is updated by every evaluated batch,
  whichever algorithm evaluated it.
"""

from __future__ import annotations

import enum
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np

Objective = Callable[[np.ndarray], np.ndarray]
"""Batch objective: ``(P, D)`` positions -> ``(P,)`` costs (lower is better)."""

Callback = Callable[[int, float], object]
"""Called after each completed iteration as ``callback(iterations_done, best_cost)``."""


class StopReason(enum.Enum):
    """Which termination limit ended a run (the first one reached)."""

    ITERATIONS = "iterations"
    EVALUATIONS = "evaluations"
    TIME = "time"


def _check_positive(name: str, value: float | None, *, integer: bool) -> None:
    if value is None:
        return
    if integer and (isinstance(value, bool) or not isinstance(value, int | np.integer)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if not integer and (
        isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating)
    ):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not value > 0 or not math.isfinite(value):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")


@dataclass(frozen=True)
class Termination:
    """When a run stops: any combination of limits; the first one reached stops the run.

    The limits are checked before each iteration starts, so a run never starts an iteration
    after a limit was reached, and it overshoots ``max_evaluations`` by less than one
    iteration's evaluations (at most :meth:`Optimizer.max_evaluations_per_iteration`) and
    ``max_time_s`` by less than one iteration's time. The initial population is always
    evaluated; ``max_evaluations`` must therefore be at least the population size.

    Attributes:
        max_iterations: number of iterations (initial population not counted).
        max_evaluations: number of objective rows, initial population included.
        max_time_s: wall time in seconds, measured by the run's clock from just before the
            initial population is drawn.
    """

    max_iterations: int | None = None
    max_evaluations: int | None = None
    max_time_s: float | None = None

    def __post_init__(self) -> None:
        _check_positive("max_iterations", self.max_iterations, integer=True)
        _check_positive("max_evaluations", self.max_evaluations, integer=True)
        _check_positive("max_time_s", self.max_time_s, integer=False)
        if self.max_iterations is None and self.max_evaluations is None and self.max_time_s is None:
            raise ValueError(
                "termination needs at least one of max_iterations, max_evaluations, max_time_s"
            )

    def reached(self, iterations: int, evaluations: int, elapsed_s: float) -> StopReason | None:
        """The first limit reached (checked in the order iterations, evaluations, time)."""
        if self.max_iterations is not None and iterations >= self.max_iterations:
            return StopReason.ITERATIONS
        if self.max_evaluations is not None and evaluations >= self.max_evaluations:
            return StopReason.EVALUATIONS
        if self.max_time_s is not None and elapsed_s >= self.max_time_s:
            return StopReason.TIME
        return None


def horizon(
    termination: Termination,
    iteration: int,
    evaluations: int,
    elapsed_s: float,
    *,
    evaluations_per_iteration: float,
    seconds_per_iteration: float,
) -> int:
    """The iteration horizon ``T`` used by schedules at 0-based iteration ``iteration``.

    ``T = max_iterations`` when that is the only limit. An evaluation budget gives the estimate
    ``t + ceil(remaining evaluations / evaluations_per_iteration)`` and a time budget
    ``t + ceil(remaining seconds / seconds_per_iteration)``, where the rates are the means over
    the iterations done so far (before the first one: the population size and the time of the
    initial evaluation). With several limits the smallest estimate wins. The result is at least
    ``t + 1``, so ``t / T`` stays in ``[0, 1)``. With an evaluation budget alone the horizon is
    deterministic for a given seed; with a time budget it is not.
    """
    estimate = termination.max_iterations if termination.max_iterations is not None else math.inf
    if termination.max_evaluations is not None and evaluations_per_iteration > 0:
        left = max(termination.max_evaluations - evaluations, 0)
        estimate = min(estimate, iteration + math.ceil(left / evaluations_per_iteration))
    if termination.max_time_s is not None and seconds_per_iteration > 0:
        left_s = max(termination.max_time_s - elapsed_s, 0.0)
        estimate = min(estimate, iteration + math.ceil(left_s / seconds_per_iteration))
    if estimate == math.inf:  # a time limit with a clock that did not move
        estimate = iteration + 1
    return max(int(estimate), iteration + 1)


@dataclass(frozen=True)
class OptimizeResult:
    """What a run found and what it cost.

    Attributes:
        best_x: ``(D,)`` best position evaluated during the run.
        best_cost: its cost.
        history: ``(iterations,)`` best cost after each completed iteration (non-increasing).
        evaluations: objective rows evaluated in total, initial population included.
        iterations: completed iterations.
        wall_time_s: seconds from the start of the run to its end (run's clock).
        stop_reason: the limit that ended the run.
        algorithm: the optimizer's name (one of ``ALGORITHMS``).
    """

    best_x: np.ndarray
    best_cost: float
    history: np.ndarray
    evaluations: int
    iterations: int
    wall_time_s: float
    stop_reason: StopReason
    algorithm: str


class Run:
    """One optimization run: bounds, generator, schedule position and the counting evaluator.

    Created by :meth:`Optimizer.minimize`; algorithms read ``lower``, ``upper``, ``span``,
    ``rng``, ``t``, ``T``, ``best_x``, ``best_cost`` and call :meth:`evaluate` and :meth:`clip`.
    """

    def __init__(
        self,
        objective: Objective,
        lower: np.ndarray,
        upper: np.ndarray,
        rng: np.random.Generator,
    ) -> None:
        self._objective = objective
        self.lower = lower
        self.upper = upper
        self.span = upper - lower
        self.dimension = lower.shape[0]
        self.rng = rng
        self.evaluations = 0
        self.best_x = lower.copy()
        self.best_cost = math.inf
        self.t = 0
        self.T = 1

    def clip(self, positions: np.ndarray) -> np.ndarray:
        """Clip ``positions`` (any leading shape, last axis D) to the bounds, in place."""
        np.maximum(positions, self.lower, out=positions)
        np.minimum(positions, self.upper, out=positions)
        return positions

    def evaluate(self, positions: np.ndarray) -> np.ndarray:
        """Costs ``(n,)`` of ``positions`` ``(n, D)``: one objective call, counted, best tracked.

        An empty batch returns an empty array without calling the objective.
        """
        n = positions.shape[0]
        if n == 0:
            return np.empty(0)
        costs = np.asarray(self._objective(positions), dtype=float)
        if costs.shape != (n,):
            raise ValueError(
                f"objective returned an array of shape {costs.shape} for a batch of {n} rows; "
                f"expected shape ({n},)"
            )
        i = int(costs.argmin())  # argmin stops at the first NaN
        if costs[i] != costs[i]:
            costs = np.where(np.isnan(costs), np.inf, costs)
            i = int(costs.argmin())
        self.evaluations += n
        if costs[i] < self.best_cost or self.evaluations == n:  # the first batch always counts
            self.best_cost = float(costs[i])
            self.best_x = positions[i].copy()
        return costs


def _as_bounds(lower: Any, upper: Any) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array(lower, dtype=float, ndmin=1)
    hi = np.array(upper, dtype=float, ndmin=1)
    if lo.ndim != 1 or hi.ndim != 1 or lo.shape != hi.shape or lo.size == 0:
        raise ValueError(
            f"lower and upper must be 1-D arrays of the same length D >= 1, "
            f"got shapes {lo.shape} and {hi.shape}"
        )
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("lower and upper must be finite")
    if not np.all(hi > lo):
        bad = int(np.flatnonzero(~(hi > lo))[0])
        raise ValueError(f"upper must exceed lower in every dimension (dimension {bad} does not)")
    return lo, hi


def _initial_population(
    initial: Any, population: int, lower: np.ndarray, upper: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    d = lower.shape[0]
    if initial is None:
        given = np.empty((0, d))
    else:
        given = np.array(initial, dtype=float, ndmin=2)
        if given.ndim != 2 or given.shape[1] != d or given.shape[0] > population:
            raise ValueError(
                f"initial must have shape (P0, {d}) with P0 <= population ({population}), "
                f"got {given.shape}"
            )
        if not np.all(np.isfinite(given)) or np.any(given < lower) or np.any(given > upper):
            raise ValueError("initial positions must be finite and within [lower, upper]")
    if given.shape[0] == population:
        return given.copy()
    fresh = lower + rng.random((population - given.shape[0], d)) * (upper - lower)
    return np.concatenate([given, fresh]) if given.shape[0] else fresh


class Optimizer(ABC):
    """Base of every algorithm: validated frozen hyper-parameters plus the shared loop.

    Subclasses set ``name`` and ``Params`` (a frozen dataclass that validates itself) and
    implement :meth:`_start` and :meth:`_step`.
    """

    name: ClassVar[str]
    Params: ClassVar[type]

    def __init__(self, params: Any = None, /, **kwargs: Any) -> None:
        if params is not None and kwargs:
            raise ValueError("give either a parameter object or keyword hyper-parameters, not both")
        if params is None:
            known = {f.name for f in fields(self.Params)}
            unknown = sorted(set(kwargs) - known)
            if unknown:
                raise ValueError(
                    f"unknown hyper-parameter(s) for {self.name}: {', '.join(unknown)}; "
                    f"accepted: {', '.join(sorted(known)) or 'none'}"
                )
            params = self.Params(**kwargs)
        elif not isinstance(params, self.Params):
            raise ValueError(
                f"params must be a {self.Params.__name__}, got {type(params).__name__}"
            )
        self._params = params

    @property
    def params(self) -> Any:
        """The frozen hyper-parameters."""
        return self._params

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._params!r})"

    def max_evaluations_per_iteration(self, population: int) -> int:
        """Upper bound of objective rows one iteration evaluates (the budget overshoot bound)."""
        return population

    def minimize(
        self,
        objective: Objective,
        lower: Any,
        upper: Any,
        *,
        population: int = 30,
        termination: Termination | None = None,
        rng: np.random.Generator | None = None,
        initial: Any = None,
        callback: Callback | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> OptimizeResult:
        """Minimize ``objective`` over the box ``[lower, upper]``.

        Args:
            objective: batch objective ``(P, D) -> (P,)``; called with whole batches only.
            lower, upper: ``(D,)`` bounds (array-like), ``upper > lower`` everywhere.
            population: number of agents P (hawks, particles, sparrows), at least 2.
            termination: limits; default ``Termination(max_iterations=200)``.
            rng: the run's generator; default ``np.random.default_rng()`` (not reproducible).
            initial: optional ``(P0, D)`` starting positions (``P0 <= population``) within the
                bounds; the other ``population - P0`` agents are drawn uniformly in the box.
            callback: ``callback(iterations_done, best_cost)`` after every iteration, e.g. to
                drive a progress bar.
            clock: monotonic clock in seconds used for ``max_time_s`` and ``wall_time_s``.

        Raises:
            ValueError: invalid bounds, population, initial positions or budget, or an
                objective that returns the wrong shape.
        """
        if isinstance(population, bool) or not isinstance(population, int | np.integer):
            raise ValueError(f"population must be an integer, got {population!r}")
        if population < 2:
            raise ValueError(f"population must be at least 2, got {population}")
        termination = Termination(max_iterations=200) if termination is None else termination
        if not isinstance(termination, Termination):
            raise ValueError(f"termination must be a Termination, got {termination!r}")
        if termination.max_evaluations is not None and termination.max_evaluations < population:
            raise ValueError(
                f"termination.max_evaluations ({termination.max_evaluations}) is smaller than "
                f"the initial population ({population})"
            )
        lo, hi = _as_bounds(lower, upper)
        rng = np.random.default_rng() if rng is None else rng
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")

        start = clock()
        run = Run(objective, lo, hi, rng)
        positions = _initial_population(initial, population, lo, hi, rng)
        state = self._start(run, positions, run.evaluate(positions))
        first_iteration_time = max(clock() - start, 0.0)

        history: list[float] = []
        evaluations_before_loop = run.evaluations
        while True:
            elapsed = clock() - start
            reason = termination.reached(run.t, run.evaluations, elapsed)
            if reason is not None:
                break
            done = run.t
            loop_time = elapsed - first_iteration_time
            run.T = horizon(
                termination,
                done,
                run.evaluations,
                elapsed,
                evaluations_per_iteration=(
                    (run.evaluations - evaluations_before_loop) / done if done else population
                ),
                seconds_per_iteration=loop_time / done if done else first_iteration_time,
            )
            self._step(state, run)
            run.t += 1
            history.append(run.best_cost)
            if callback is not None:
                callback(run.t, run.best_cost)

        return OptimizeResult(
            best_x=run.best_x,
            best_cost=run.best_cost,
            history=np.array(history, dtype=float),
            evaluations=run.evaluations,
            iterations=run.t,
            wall_time_s=clock() - start,
            stop_reason=reason,
            algorithm=self.name,
        )

    @abstractmethod
    def _start(self, run: Run, positions: np.ndarray, costs: np.ndarray) -> Any:
        """Build the per-run state from the evaluated initial population ``(P, D)``, ``(P,)``."""

    @abstractmethod
    def _step(self, state: Any, run: Run) -> None:
        """Advance ``state`` by iteration ``run.t`` of horizon ``run.T``; evaluate via ``run``."""


@dataclass
class Swarm:
    """Per-run population state shared by the algorithms: positions and their costs."""

    positions: np.ndarray
    costs: np.ndarray
