"""The optimizer interface: factory, termination values and input validation."""

from __future__ import annotations

import numpy as np
import pytest

from mission.optim import (
    ALGORITHMS,
    HHOPDParams,
    StopReason,
    Termination,
    horizon,
    make_optimizer,
)


def sphere(x):
    return (x * x).sum(axis=1)


def test_algorithm_names_and_factory():
    assert ALGORITHMS == ("hho-pd", "hho", "pso", "ssa")
    for name in ALGORITHMS:
        opt = make_optimizer(name)
        assert opt.name == name
    assert make_optimizer("hho-pd", k=3).params == HHOPDParams(k=3)
    assert make_optimizer("pso", c1=1.5, c2=1.5).params.c1 == 1.5
    assert make_optimizer("ssa", producer_fraction=0.3).params.producer_fraction == 0.3


def test_factory_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown algorithm 'gwo'; choose one of hho-pd"):
        make_optimizer("gwo")
    with pytest.raises(ValueError, match=r"unknown hyper-parameter.*kk.*accepted: .*k"):
        make_optimizer("hho-pd", kk=6)
    with pytest.raises(ValueError, match="unknown hyper-parameter"):
        make_optimizer("pso", k=6)


@pytest.mark.parametrize(
    ("name", "field", "value"),
    [
        ("hho-pd", "k", -1),
        ("hho-pd", "levy_beta", 0.0),
        ("pso", "w_start", 1.5),
        ("pso", "c1", -1.0),
        ("pso", "velocity_clamp", 0.0),
        ("pso", "c2", float("nan")),
        ("ssa", "producer_fraction", 1.0),
        ("ssa", "scout_fraction", -0.1),
        ("ssa", "safety_threshold", 0.3),
        ("ssa", "safety_threshold", "high"),
    ],
)
def test_invalid_hyper_parameters_name_the_field(name, field, value):
    with pytest.raises(ValueError, match=field):
        make_optimizer(name, **{field: value})


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({}, "at least one"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"max_evaluations": -3}, "max_evaluations"),
        ({"max_time_s": 0.0}, "max_time_s"),
        ({"max_time_s": float("inf")}, "max_time_s"),
        ({"max_iterations": True}, "max_iterations"),
    ],
)
def test_termination_validates(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Termination(**kwargs)


def test_termination_reports_the_first_limit_in_order():
    t = Termination(max_iterations=10, max_evaluations=100, max_time_s=1.0)
    assert t.reached(3, 50, 0.5) is None
    assert t.reached(10, 50, 0.5) is StopReason.ITERATIONS
    assert t.reached(3, 100, 0.5) is StopReason.EVALUATIONS
    assert t.reached(3, 50, 1.0) is StopReason.TIME


def test_horizon_is_max_iterations_or_the_budget_estimate():
    rates = {"evaluations_per_iteration": 30.0, "seconds_per_iteration": 0.01}
    assert horizon(Termination(max_iterations=200), 17, 600, 3.0, **rates) == 200
    # 3000 evaluations, 30 used by the initial population, 30 per iteration: 99 iterations.
    assert horizon(Termination(max_evaluations=3000), 0, 30, 0.0, **rates) == 99
    assert horizon(Termination(max_evaluations=3000), 50, 1530, 0.0, **rates) == 99
    assert horizon(Termination(max_time_s=2.0), 100, 0, 1.0, **rates) == 200
    both = Termination(max_iterations=500, max_evaluations=3000)
    assert horizon(both, 0, 30, 0.0, **rates) == 99
    # Never at or below the current iteration, so t / T < 1.
    assert horizon(Termination(max_evaluations=100), 40, 5000, 0.0, **rates) == 41


def test_evaluation_budget_sets_the_hho_pd_horizon():
    """With only an evaluation budget HHO-PD's energy reaches ~0 near the end of the budget."""
    seen = []

    class Probe(type(make_optimizer("hho-pd"))):
        def energy(self, e0, t, T):
            seen.append((t, T))
            return super().energy(e0, t, T)

    res = Probe().minimize(
        sphere, -np.ones(4), np.ones(4), population=20,
        termination=Termination(max_evaluations=4000), rng=np.random.default_rng(0),
    )  # fmt: skip
    assert res.stop_reason is StopReason.EVALUATIONS
    last_t, last_T = seen[-1]
    assert last_t == res.iterations - 1
    assert last_t / last_T > 0.9  # the schedule was (nearly) completed within the budget
    assert all(t < big_t for t, big_t in seen)


def minimize(**kwargs):
    args = {
        "objective": sphere,
        "lower": -np.ones(3),
        "upper": np.ones(3),
        "population": 10,
        "termination": Termination(max_iterations=2),
        "rng": np.random.default_rng(0),
    }
    args.update(kwargs)
    opt = make_optimizer("hho-pd")
    return opt.minimize(args.pop("objective"), args.pop("lower"), args.pop("upper"), **args)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lower": [0, 0, 0], "upper": [1, 0, 1]}, "dimension 1"),
        ({"lower": [0, 0], "upper": [1, 1, 1]}, "same length"),
        ({"lower": [0, np.nan, 0]}, "finite"),
        ({"population": 1}, "population"),
        ({"population": 10.0}, "population"),
        ({"termination": Termination(max_evaluations=5)}, "max_evaluations"),
        ({"termination": 200}, "termination"),
        ({"rng": 42}, "rng"),
        ({"initial": np.zeros((11, 3))}, "initial"),
        ({"initial": np.zeros((2, 4))}, "initial"),
        ({"initial": np.full((2, 3), 2.0)}, "within"),
        ({"objective": lambda x: x.sum()}, "shape"),
        ({"objective": lambda x: x}, "shape"),
    ],
)
def test_bad_input_raises_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        minimize(**kwargs)


def test_nan_costs_count_as_infinite():
    def objective(x):
        out = (x * x).sum(axis=1)
        out[x[:, 0] < 0] = np.nan  # half the box is "undefined"
        return out

    res = minimize(objective=objective, termination=Termination(max_iterations=30))
    assert np.isfinite(res.best_cost) and res.best_x[0] >= 0
    assert np.all(np.isfinite(res.history))


def test_default_termination_is_200_iterations():
    res = make_optimizer("pso").minimize(sphere, -np.ones(2), np.ones(2), population=5)
    assert res.iterations == 200 and res.stop_reason is StopReason.ITERATIONS


def test_best_x_is_an_evaluated_row_even_when_every_cost_is_infinite():
    rows = []

    def hopeless(x):
        rows.append(x.copy())
        return np.full(x.shape[0], np.inf)

    res = minimize(objective=hopeless)
    assert res.best_cost == np.inf
    assert any((batch == res.best_x).all(axis=1).any() for batch in rows)
