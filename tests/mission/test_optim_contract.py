"""The contract every optimizer in ALGORITHMS honours (one test module, run against each)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mission.optim import (
    ALGORITHMS,
    OptimizeResult,
    StopReason,
    Termination,
    make_optimizer,
)

# Every optimizer, plus the stacked-dive mode of HHO-PD, which evaluates differently.
VARIANTS = [(name, {}) for name in ALGORITHMS] + [("hho-pd", {"dives": "stacked"})]
IDS = [name + "".join(f"-{k}={v}" for k, v in params.items()) for name, params in VARIANTS]


def sphere(x: np.ndarray, centre: np.ndarray | float = 0.0) -> np.ndarray:
    z = x - centre
    return np.einsum("ij,ij->i", z, z)


def rastrigin(x: np.ndarray, centre: np.ndarray | float = 0.0) -> np.ndarray:
    z = x - centre
    return 10.0 * x.shape[1] + (z * z - 10.0 * np.cos(2.0 * np.pi * z)).sum(axis=1)


class Recorder:
    """Wraps a batch objective; keeps every batch it was called with (copies)."""

    def __init__(self, objective=sphere) -> None:
        self.objective = objective
        self.batches: list[np.ndarray] = []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        assert x.ndim == 2 and x.shape[0] >= 1 and x.dtype == np.float64
        self.batches.append(x.copy())
        return self.objective(x)

    @property
    def rows(self) -> int:
        return sum(b.shape[0] for b in self.batches)


def run(name, params, objective, lower, upper, *, seed=0, population=20, **kwargs):
    return make_optimizer(name, **params).minimize(
        objective,
        np.asarray(lower, dtype=float),
        np.asarray(upper, dtype=float),
        population=population,
        rng=np.random.default_rng(seed),
        **kwargs,
    )


@pytest.fixture(params=VARIANTS, ids=IDS)
def variant(request):
    return request.param


def test_every_evaluated_row_is_within_bounds(variant):
    name, params = variant
    lower = np.array([-5.0, 0.0, 10.0, -1.0, 2.0, -100.0])
    upper = np.array([5.0, 1.0, 20.0, 1.0, 3.0, -90.0])
    # The optimum lies outside the box in every dimension, so the swarm presses on the walls.
    outside = np.array([9.0, -3.0, 25.0, 2.0, 0.0, 0.0])
    rec = Recorder(lambda x: sphere(x, outside))
    res = run(name, params, rec, lower, upper, termination=Termination(max_iterations=60))
    rows = np.concatenate(rec.batches)
    assert rows.shape[1] == 6
    assert np.all(rows >= lower) and np.all(rows <= upper)
    assert np.all(res.best_x >= lower) and np.all(res.best_x <= upper)
    assert rec.rows == res.evaluations
    # Moves beyond the walls were clipped onto them (every wall the optimum lies behind).
    behind_upper, behind_lower = outside > upper, outside < lower
    assert np.all(np.any(rows == upper, axis=0)[behind_upper])
    assert np.all(np.any(rows == lower, axis=0)[behind_lower])


def test_result_fields_and_history(variant):
    name, params = variant
    rec = Recorder()
    seen = []
    res = run(
        name,
        params,
        rec,
        -np.ones(4),
        np.ones(4),
        termination=Termination(max_iterations=25),
        callback=lambda it, best: seen.append((it, best)),
    )
    assert isinstance(res, OptimizeResult)
    assert res.algorithm == name
    assert res.stop_reason is StopReason.ITERATIONS
    assert res.iterations == 25 and res.history.shape == (25,)
    assert res.best_x.shape == (4,) and isinstance(res.best_cost, float)
    assert res.best_cost == pytest.approx(float(sphere(res.best_x[None])[0]))
    assert res.history[-1] == res.best_cost
    assert np.all(np.diff(res.history) <= 0), "best cost never gets worse"
    assert res.evaluations == rec.rows
    assert res.evaluations >= 20 * 26  # the initial population and P rows per iteration
    assert res.wall_time_s > 0
    assert seen == [(i + 1, c) for i, c in enumerate(res.history)]
    # The best evaluated row really is the reported best.
    rows = np.concatenate(rec.batches)
    assert sphere(rows).min() == res.best_cost


def test_same_seed_same_result_different_seed_differs(variant):
    name, params = variant
    term = Termination(max_iterations=30)
    a = run(name, params, rastrigin, -5 * np.ones(5), 5 * np.ones(5), seed=7, termination=term)
    b = run(name, params, rastrigin, -5 * np.ones(5), 5 * np.ones(5), seed=7, termination=term)
    c = run(name, params, rastrigin, -5 * np.ones(5), 5 * np.ones(5), seed=8, termination=term)
    assert np.array_equal(a.best_x, b.best_x)
    assert np.array_equal(a.history, b.history)
    assert a.evaluations == b.evaluations
    assert not np.array_equal(a.best_x, c.best_x)


def test_optimizer_keeps_no_run_state(variant):
    name, params = variant
    opt = make_optimizer(name, **params)
    before = dict(vars(opt))
    first = opt.minimize(
        sphere, -np.ones(3), np.ones(3), population=10,
        termination=Termination(max_iterations=10), rng=np.random.default_rng(1),
    )  # fmt: skip
    assert vars(opt) == before
    again = opt.minimize(
        sphere, -np.ones(3), np.ones(3), population=10,
        termination=Termination(max_iterations=10), rng=np.random.default_rng(1),
    )  # fmt: skip
    assert np.array_equal(first.history, again.history)
    with pytest.raises(dataclasses.FrozenInstanceError):
        opt.params.__setattr__(dataclasses.fields(opt.params)[0].name, 0.5)


@pytest.mark.parametrize("budget", [20, 437, 1000])
def test_evaluation_budget_is_honoured(variant, budget):
    name, params = variant
    opt = make_optimizer(name, **params)
    rec = Recorder()
    rows_at_iteration_end = []
    res = opt.minimize(
        rec,
        -np.ones(5),
        np.ones(5),
        population=20,
        termination=Termination(max_evaluations=budget),
        rng=np.random.default_rng(3),
        callback=lambda it, best: rows_at_iteration_end.append(rec.rows),
    )
    assert res.stop_reason is StopReason.EVALUATIONS
    assert res.evaluations == rec.rows
    assert res.evaluations >= budget
    # Overshoot: less than one iteration's evaluations (the bound each optimizer states).
    assert res.evaluations - budget < opt.max_evaluations_per_iteration(20)
    # The last iteration started while the budget was not yet used up.
    started_with = ([20, *rows_at_iteration_end])[-2] if rows_at_iteration_end else None
    assert started_with is None or started_with < budget
    if budget == 20:
        assert res.iterations == 0 and res.history.shape == (0,)


def test_time_budget_with_an_injected_clock(variant):
    name, params = variant
    now = [0.0]

    def slow_sphere(x):  # every objective call "takes" 10 ms on the fake clock
        now[0] += 0.01
        return sphere(x)

    opt = make_optimizer(name, **params)
    res = opt.minimize(
        slow_sphere,
        -np.ones(3),
        np.ones(3),
        population=10,
        termination=Termination(max_time_s=0.5),
        rng=np.random.default_rng(0),
        clock=lambda: now[0],
    )
    assert res.stop_reason is StopReason.TIME
    assert res.wall_time_s >= 0.5
    calls_per_iteration = 2  # at most two objective calls per iteration (HHO's dives, SSA)
    assert res.wall_time_s < 0.5 + calls_per_iteration * 0.01 + 1e-9
    assert res.iterations >= 0.5 / 0.01 / calls_per_iteration - 1


def test_time_budget_with_the_real_clock(variant):
    name, params = variant
    res = run(
        name, params, sphere, -np.ones(3), np.ones(3), termination=Termination(max_time_s=0.05)
    )
    assert res.stop_reason is StopReason.TIME
    assert res.wall_time_s >= 0.05
    assert res.iterations >= 1 and res.history.shape == (res.iterations,)


def test_first_limit_reached_stops_the_run(variant):
    name, params = variant
    both = Termination(max_iterations=5, max_evaluations=10**6, max_time_s=600.0)
    assert run(name, params, sphere, [-1, -1], [1, 1], termination=both).stop_reason is (
        StopReason.ITERATIONS
    )
    few = Termination(max_iterations=10**6, max_evaluations=200, max_time_s=600.0)
    res = run(name, params, sphere, [-1, -1], [1, 1], termination=few)
    assert res.stop_reason is StopReason.EVALUATIONS and res.iterations < 10


def test_initial_positions_are_used(variant):
    name, params = variant
    given = np.array([[0.5, -0.5, 0.25], [0.1, 0.2, 0.3]])
    rec = Recorder()
    res = run(
        name, params, rec, -np.ones(3), np.ones(3), population=8,
        termination=Termination(max_iterations=3), initial=given,
    )  # fmt: skip
    first = rec.batches[0]
    assert first.shape == (8, 3)
    assert np.array_equal(first[:2], given)
    assert res.best_cost <= sphere(given).min()
    # A full initial population draws nothing at random for the initial positions.
    full = np.random.default_rng(5).uniform(-1, 1, (8, 3))
    rec = Recorder()
    run(name, params, rec, -np.ones(3), np.ones(3), population=8,
        termination=Termination(max_iterations=1), initial=full)  # fmt: skip
    assert np.array_equal(rec.batches[0], full)


# Budget: N = 30, T = 200, D = 10; the median over 5 seeds must reach the tolerance.
# Shifted functions have their optimum away from the origin, which HHO's and SSA's moves are
# biased towards (see docs/optimizers.md); HHO as published converges slowly there.
CONVERGENCE = {
    #          sphere  shifted sphere  rastrigin  shifted rastrigin
    "hho-pd": (1e-6, 5.0, 1e-6, 30.0),
    "hho": (1e-6, 8.0, 1e-6, 30.0),
    "pso": (1e-2, 1e-2, 25.0, 25.0),
    "ssa": (1e-6, 0.05, 1e-6, 30.0),
}
D = 10
SPHERE_CENTRE = np.random.default_rng(123).uniform(-2.0, 2.0, D)  # box [-10, 10]
RASTRIGIN_CENTRE = np.random.default_rng(321).uniform(-1.0, 1.0, D)  # box [-5.12, 5.12]
PROBLEMS = [
    ("sphere", lambda x: sphere(x), 10.0),
    ("shifted-sphere", lambda x: sphere(x, SPHERE_CENTRE), 10.0),
    ("rastrigin", lambda x: rastrigin(x), 5.12),
    ("shifted-rastrigin", lambda x: rastrigin(x, RASTRIGIN_CENTRE), 5.12),
]


@pytest.mark.parametrize("name", ALGORITHMS)
@pytest.mark.parametrize("problem", range(len(PROBLEMS)), ids=[p[0] for p in PROBLEMS])
def test_converges_within_the_stated_budget(name, problem):
    label, objective, half = PROBLEMS[problem]
    tolerance = CONVERGENCE[name][problem]
    finals = [
        run(name, {}, objective, -half * np.ones(D), half * np.ones(D), seed=seed,
            population=30, termination=Termination(max_iterations=200)).best_cost
        for seed in range(5)
    ]  # fmt: skip
    assert np.median(finals) <= tolerance, f"{name} on {label}: {finals}"
