"""The two kernels of the hot paths (:mod:`mission.kernels`): numba-compiled loops and numpy.

They must give the same numbers: the path cost to the bit (the compiled loops add in numpy's
order and call the same libm functions), hence the same optimizer runs and the same plans for
the same seed; HHO's compiled step draws the same random numbers and computes the same
elementwise formulas. Without numba the choice falls back to numpy (``auto``) or fails clearly
(``numba``). The agreement with a plain per-path reference is in ``test_cost_reference.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mission import kernels
from mission.cost import PathCost
from mission.fleet import landing_points, spawn_points
from mission.optim import Termination, make_optimizer
from mission.planning import plan
from mission.scenario import load_scenario
from mission.tracks import TimedTrack

ROOT = Path(__file__).resolve().parents[2]


def test_the_choice_comes_from_the_argument_or_the_environment(monkeypatch):
    monkeypatch.delenv(kernels.KERNEL_ENV, raising=False)
    assert kernels.requested() == "auto"
    monkeypatch.setenv(kernels.KERNEL_ENV, " NumPy ")
    assert kernels.requested() == "numpy"
    assert kernels.active() == "numpy"
    assert kernels.requested("numba") == "numba"
    monkeypatch.setenv(kernels.KERNEL_ENV, "fortran")
    with pytest.raises(ValueError, match="MISSION_KERNEL must be one of"):
        kernels.requested()
    s = load_scenario("paper:static-1")
    with pytest.raises(ValueError, match="kernel must be one of"):
        PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0], kernel="fortran")
    c = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0], kernel="numba")
    assert c.kernel == "numba"


def test_without_numba_auto_uses_numpy_and_numba_is_refused():
    """numba made unimportable in a fresh interpreter (as when it is not installed)."""
    script = "\n".join(
        [
            "import sys",
            "sys.modules['numba'] = None",
            "from mission import kernels",
            "from mission.planning import plan",
            "assert kernels.active() == 'numpy', kernels.active()",
            "p = plan('paper:static-1', seed=1, population=10, iterations=5)",
            "assert p.uavs[0].cost > 0",
            "try:",
            "    kernels.numba_kernels('numba')",
            "except RuntimeError as exc:",
            "    print(exc)",
        ]
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop(kernels.KERNEL_ENV, None)
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert "numba is not installed" in out.stdout
    assert "binn-hho-planner[fast]" in out.stdout


def _both(s, start, goal, **kwargs) -> tuple[PathCost, PathCost]:
    return tuple(PathCost(s, start, goal, kernel=k, **kwargs) for k in ("numba", "numpy"))


def _assert_same(pair: tuple[PathCost, PathCost], x: np.ndarray) -> None:
    fast, plain = pair
    assert fast.kernel == "numba" and plain.kernel == "numpy"
    np.testing.assert_array_equal(fast(x), plain(x))
    a, b = fast.evaluate(x), plain.evaluate(x)
    np.testing.assert_array_equal(a.cost, b.cost)
    np.testing.assert_array_equal(a.feasible, b.feasible)
    np.testing.assert_array_equal(a.length, b.length)
    np.testing.assert_array_equal(a.violation, b.violation)
    for name in b.terms:
        np.testing.assert_array_equal(a.terms[name], b.terms[name], err_msg=name)
    for name in b.margins:
        np.testing.assert_array_equal(a.margins[name], b.margins[name], err_msg=name)


@pytest.mark.parametrize("ref", ["paper:static-1", "paper:static-2"])
def test_one_uav_costs_are_bitwise_equal(ref):
    s = load_scenario(ref)
    pair = _both(s, s.uavs.starts()[0], s.uavs.goals()[0])
    rng = np.random.default_rng(3)
    lo, hi = pair[0].lower, pair[0].upper
    for count in (1, 2, 3, 30, 61):
        wide = rng.uniform(lo, hi, (count, lo.size))
        near = np.clip(rng.normal(0.0, 0.1, (count, lo.size)) + np.tile([0, 0, -0.4], 10), lo, hi)
        _assert_same(pair, wide)
        _assert_same(pair, near)
    # Reports of paths with other vertex counts (evaluate_vertices, one path at a time).
    start, goal = s.uavs.starts()[0], s.uavs.goals()[0]
    for count in (0, 1, 7, 40):
        v = np.vstack([start, rng.uniform([5, 5, 4], [145, 95, 19], (count, 3)), goal])
        a, b = pair[0].report(v), pair[1].report(v)
        assert (a.cost, a.cost_terms, a.margins) == (b.cost, b.cost_terms, b.margins)


def test_paths_leaving_the_space_are_handled_alike():
    """Vertices a little outside the space (the floor lookup wraps, as numpy's ``take``) give
    the same numbers; far outside, both kernels refuse with IndexError instead of reading
    outside the table."""
    s = load_scenario("paper:static-1")
    start, goal = s.uavs.starts()[0], s.uavs.goals()[0]
    pair = _both(s, start, goal)
    size = np.asarray(s.space.size)
    rng = np.random.default_rng(2)
    verts = np.stack(
        [np.vstack([start, rng.uniform(-0.4, 1.0, (4, 3)) * size, goal]) for _ in range(20)]
    )
    a, b = pair[0].evaluate_vertices(verts), pair[1].evaluate_vertices(verts)
    np.testing.assert_array_equal(a.cost, b.cost)
    for name in b.margins:
        np.testing.assert_array_equal(a.margins[name], b.margins[name], err_msg=name)
    assert (a.margins["space"] < 0).any()
    far = np.vstack([start, [20.0, 5.0 * size[1], 10.0], goal])[None]
    for c in pair:
        with pytest.raises(IndexError):
            c.evaluate_vertices(far)


def test_separation_costs_are_bitwise_equal():
    """UAV i of six against the flights of UAVs 1 .. i-1, departures 2 s apart."""
    s = load_scenario("paper:static-1").with_uav_count(6)
    starts, goals = spawn_points(s), landing_points(s)
    rng = np.random.default_rng(9)
    flights: list[TimedTrack] = []
    for i in range(6):
        pair = _both(s, starts[i], goals[i], others=list(flights), departure_s=2.0 * i)
        lo, hi = pair[0].lower, pair[0].upper
        near = np.clip(rng.normal(0.0, 0.08, (40, lo.size)) + np.tile([0, 0, -0.4], 10), lo, hi)
        _assert_same(pair, near)
        _assert_same(pair, near[:1])
        best = near[int(np.argmin(pair[1](near)))]
        flights.append(TimedTrack(pair[1].codec.decode(best[None])[0], s.uavs.speed, 2.0 * i))


def _plans(monkeypatch, **kwargs):
    out = []
    for k in ("numba", "numpy"):
        monkeypatch.setenv(kernels.KERNEL_ENV, k)
        out.append(plan("paper:static-1", **kwargs))
    return out


@pytest.mark.parametrize("dives", ["stacked", "sequential"])
def test_same_seed_same_single_plan_with_either_kernel(monkeypatch, dives):
    for seed in (0, 1, 2):
        fast, plain = _plans(monkeypatch, seed=seed, optimizer_options={"dives": dives})
        np.testing.assert_array_equal(fast.convergence, plain.convergence)
        np.testing.assert_array_equal(fast.uavs[0].waypoints, plain.uavs[0].waypoints)
        assert fast.uavs[0].cost == plain.uavs[0].cost
        assert fast.evaluations == plain.evaluations


def test_same_seed_same_six_uav_plan_with_either_kernel(monkeypatch):
    fast, plain = _plans(monkeypatch, seed=4, uav_count=6, iterations=60)
    np.testing.assert_array_equal(fast.convergence, plain.convergence)
    for a, b in zip(fast.uavs, plain.uavs, strict=True):
        np.testing.assert_array_equal(a.waypoints, b.waypoints)
        assert a.cost == b.cost
    assert fast.min_separation == plain.min_separation


def _rastrigin(x: np.ndarray) -> np.ndarray:
    shifted = x - 1.5
    return 10.0 * x.shape[1] + (shifted * shifted - 10.0 * np.cos(2 * np.pi * shifted)).sum(axis=1)


@pytest.mark.parametrize(
    "algorithm, params",
    [
        ("hho-pd", {"dives": "stacked"}),
        ("hho-pd", {"dives": "sequential"}),
        ("hho-pd", {"dives": "sequential", "greedy": True, "k": 2}),
        ("hho", {"dives": "stacked", "greedy": True}),
        ("hho", {"dives": "sequential", "levy_beta": 1.2, "levy_scale": 0.05}),
    ],
)
def test_compiled_hho_step_equals_the_numpy_step(monkeypatch, algorithm, params):
    runs = []
    for k in ("numba", "numpy"):
        monkeypatch.setenv(kernels.KERNEL_ENV, k)
        runs.append(
            make_optimizer(algorithm, **params).minimize(
                _rastrigin,
                -5.0 * np.ones(10),
                np.linspace(4.0, 6.0, 10),
                population=20,
                termination=Termination(max_iterations=60),
                rng=np.random.default_rng(11),
            )
        )
    fast, plain = runs
    np.testing.assert_array_equal(fast.history, plain.history)
    np.testing.assert_array_equal(fast.best_x, plain.best_x)
    assert fast.evaluations == plain.evaluations
    assert plain.history[-1] < plain.history[0]  # the runs moved: the comparison is not vacuous
