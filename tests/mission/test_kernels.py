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
from mission.optim.base import Run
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


# -- SSA and PSO steps, and the HHO step state by state ----------------------------------------


class _CoarseGenerator(np.random.Generator):
    """A generator whose uniform draws are rounded down to quarters, so that ties are common:
    equal scout keys at the edge of SSA's selection (argpartition's own choice), equal
    alphas, signs and picks."""

    def random(self, size=None, dtype=np.float64, out=None):
        return np.floor(super().random(size) * 4.0) / 4.0


def _plateau(x: np.ndarray) -> np.ndarray:
    """A shifted sphere rounded to tenths: many equal costs (ties in the rank order)."""
    shifted = x - 1.5
    return np.round((shifted * shifted).sum(axis=1), 1)


STEP_CASES = [
    ("ssa", {}),
    ("ssa", {"producer_fraction": 0.7, "scout_fraction": 0.5, "safety_threshold": 0.5}),
    ("ssa", {"producer_fraction": 0.05, "scout_fraction": 0.0, "safety_threshold": 1.0}),
    ("pso", {}),
    ("pso", {"c1": 1, "c2": 3, "w_start": 1, "w_end": 0, "velocity_clamp": 1.0}),
    ("hho-pd", {"dives": "sequential"}),
    ("hho", {"dives": "stacked", "greedy": True}),
]


# What a step changes: the swarm (HHO, SSA) or the particles (PSO).
STATE_ARRAYS = ("positions", "costs", "velocities", "best_positions", "best_costs")


def _stepped(monkeypatch, kernel, algorithm, params, objective, rng, population, iterations):
    """The states after every step of one run: (state arrays, best_x, best_cost)."""
    monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
    opt = make_optimizer(algorithm, **params)
    lower, upper = -5.0 * np.ones(8), np.linspace(4.0, 6.0, 8)
    run = Run(objective, lower, upper, rng)
    positions = lower + rng.random((population, 8)) * (upper - lower)
    state = opt._start(run, positions, run.evaluate(positions))
    out = []
    for t in range(iterations):
        run.t, run.T = t, iterations
        opt._step(state, run)
        arrays = {name: getattr(state, name).copy() for name in STATE_ARRAYS if hasattr(state, name)}
        out.append((arrays, run.best_x.copy(), run.best_cost))
    assert run.evaluations > population
    return out


@pytest.mark.parametrize("algorithm, params", STEP_CASES)
@pytest.mark.parametrize("coarse", [False, True])
def test_compiled_steps_give_the_numpy_states(monkeypatch, algorithm, params, coarse):
    """Step by step, over many seeds and populations: the same positions, costs and best, to
    the bit. ``coarse``: quartered uniform draws and a plateau objective (ties everywhere)."""
    objective = _plateau if coarse else _rastrigin
    make_rng = _CoarseGenerator if coarse else np.random.Generator
    for seed in range(12):
        for population in (2, 3, 10, 30, 80):  # 80: SSA's sort takes its merge sort
            states = [
                _stepped(
                    monkeypatch, k, algorithm, params, objective,
                    make_rng(np.random.PCG64(seed)), population, 25,
                )
                for k in ("numba", "numpy")
            ]  # fmt: skip
            for t, (a, b) in enumerate(zip(*states, strict=True)):
                where = f"after step {t}, seed {seed}, P={population}"
                assert a[0].keys() == b[0].keys() and "positions" in a[0]
                for name in a[0]:
                    np.testing.assert_array_equal(a[0][name], b[0][name], err_msg=name + where)
                np.testing.assert_array_equal(a[1], b[1], err_msg="best_x " + where)
                assert a[2] == b[2]


def test_ssa_scouts_tie_falls_back_to_argpartition():
    """The compiled selection of the scouts refuses a tie at its edge (argpartition's choice
    is then taken), and selects exactly argpartition's set otherwise."""
    nb = kernels.numba_kernels("numba")
    n, d = 12, 3
    rng = np.random.default_rng(5)
    positions, costs = rng.random((n, d)), rng.random(n)
    x, f, scout = np.empty((n, d)), np.empty(n), np.zeros(n, dtype=bool)
    key = np.array([0.5, 0.1, 0.3, 0.3, 0.9, 0.2, 0.3, 0.8, 0.7, 0.6, 0.4, 0.35])
    for n_scout in (3, 4):  # three keys of 0.3 share ranks 3 to 5
        scout[:] = [True, False] * 6
        assert nb.ssa_rank(positions, costs, key, n_scout, 3, x, f, scout) == (-1, -1)
        np.testing.assert_array_equal(scout, [True, False] * 6)  # left as it was
    for n_scout in (0, 1, 2, 5, 7, 11):
        got = nb.ssa_rank(positions, costs, key, n_scout, 3, x, f, scout)
        expected = np.zeros(n, dtype=bool)
        expected[np.argpartition(key, max(n_scout - 1, 0))[:n_scout]] = True
        np.testing.assert_array_equal(scout, expected)
        assert got[0] == 3 - np.count_nonzero(expected[:3])
    np.testing.assert_array_equal(f, np.sort(costs, kind="stable"))
    np.testing.assert_array_equal(x, positions[np.argsort(costs, kind="stable")])
    # Many equal costs, short (insertion sort) and long (merge sort), with inf and NaN.
    for n in (12, 33, 200):
        costs = rng.integers(0, 4, n).astype(float)
        costs[::7] = np.inf
        positions = np.arange(n, dtype=float)[:, None] * np.ones(d)
        for nan in (False, True):
            costs[5] = np.nan if nan else costs[5]
            x, f, scout = np.empty((n, d)), np.empty(n), np.zeros(n, dtype=bool)
            nb.ssa_rank(positions, costs, rng.random(n), 2, 3, x, f, scout)
            np.testing.assert_array_equal(x[:, 0], np.argsort(costs, kind="stable"))


def test_compiled_exp_is_numpys():
    """The producers' factor ``exp(-i / (alpha T))`` of the compiled SSA step against numpy's
    ``exp`` on 200 000 rows of random ranks, alphas and horizons (and so the libm ``exp`` the
    far scroungers' move uses too)."""
    nb = kernels.numba_kernels("numba")
    rng = np.random.default_rng(8)
    n = 200_000
    x = np.ones((n, 1))
    u = rng.random((3, n))
    u[0, :1000] = rng.random(1000) * 1e-3 + (1.0 - 1e-3)  # alpha near 0: large exponents
    scout = np.zeros(n, dtype=bool)
    lo, hi = np.zeros(1), np.ones(1)
    for horizon in (1.0, 7.0, 200.0, 1.0e6):
        moved = np.empty((n, 1))
        nb.ssa_produce(x, scout, n, u, u[1], True, horizon, lo, hi, moved)
        ranks = np.arange(n)
        expected = np.exp(-(ranks + 1.0) / ((1.0 - u[0]) * horizon))
        np.testing.assert_array_equal(moved[:, 0], np.minimum(np.maximum(expected, 0.0), 1.0))


@pytest.mark.parametrize("algorithm", ["ssa", "pso"])
def test_same_seed_same_plans_with_either_kernel_ssa_pso(monkeypatch, algorithm):
    for seed in (0, 1):
        fast, plain = _plans(monkeypatch, seed=seed, algorithm=algorithm)
        np.testing.assert_array_equal(fast.convergence, plain.convergence)
        np.testing.assert_array_equal(fast.uavs[0].waypoints, plain.uavs[0].waypoints)
        assert fast.uavs[0].cost == plain.uavs[0].cost
    fast, plain = _plans(monkeypatch, seed=3, algorithm=algorithm, uav_count=6, iterations=40)
    np.testing.assert_array_equal(fast.convergence, plain.convergence)
    for a, b in zip(fast.uavs, plain.uavs, strict=True):
        np.testing.assert_array_equal(a.waypoints, b.waypoints)
        assert a.cost == b.cost
