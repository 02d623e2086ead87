"""The compiled objective's fast path: ``PathCost.__call__`` decodes and evaluates a batch in
one compiled call (``mission._numba_kernels.axis_costs``) and evaluates a row that repeats an
earlier row of the batch once. Whatever the batch looks like (one row or many, converged
swarms, repeated rows, rows in a corner of the box, rows outside the bounds, other memory
layouts and dtypes), every cost must equal the numpy kernel's to the bit, and the full
evaluation's."""

from __future__ import annotations

import numpy as np
import pytest

from mission import kernels
from mission.cost import PathCost
from mission.fleet import landing_points, spawn_points
from mission.optim import Termination, make_optimizer
from mission.planning import plan
from mission.scenario import builtin_names, load_scenario
from mission.tracks import TimedTrack

SIZES = (1, 2, 3, 5, 17, 30, 44, 61)


def _pair(s, start, goal, **kwargs) -> tuple[PathCost, PathCost]:
    fast = PathCost(s, start, goal, kernel="numba", **kwargs)
    plain = PathCost(s, start, goal, kernel="numpy", **kwargs)
    assert fast.kernel == "numba" and plain.kernel == "numpy"
    return fast, plain


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.int64)


def _assert_bitwise(pair: tuple[PathCost, PathCost], x: np.ndarray) -> np.ndarray:
    fast, plain = pair
    before = np.array(x, copy=True)
    got = fast(x)
    assert got.dtype == np.float64 and got.shape == (len(x),)
    np.testing.assert_array_equal(_bits(got), _bits(plain(x)))
    np.testing.assert_array_equal(_bits(got), _bits(fast.evaluate(x).cost))
    np.testing.assert_array_equal(x, before)  # the objective does not modify its argument
    return got


def _populations(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, count: int):
    """Batches like the optimizers hand over: spread, converged, with repeated rows (HHO-PD's
    hawks that land on the prey), in a corner of the box (SSA's clipped sparrows), all alike."""
    d = lo.size
    wide = rng.uniform(lo, hi, (count, d))
    yield wide
    centre = rng.uniform(lo, hi, d) * 0.5
    yield np.clip(centre + rng.normal(0.0, 1e-3, (count, d)), lo, hi)
    repeated = wide[rng.integers(0, max(count // 3, 1), count)]
    yield repeated
    corners = np.where(rng.random((count, d)) < 0.5, lo, hi)
    corners[rng.random(count) < 0.5] = hi  # several rows in the same corner
    yield corners
    yield np.repeat(wide[:1], count, axis=0)


@pytest.mark.parametrize("ref", builtin_names())
def test_single_uav_batches_are_bitwise_equal(ref):
    s = load_scenario(ref)
    pair = _pair(s, s.uavs.starts()[0], s.uavs.goals()[0])
    rng = np.random.default_rng(17)
    for count in SIZES:
        for x in _populations(rng, pair[0].lower, pair[0].upper, count):
            _assert_bitwise(pair, x)


@pytest.mark.parametrize("ref", ["paper:static-1", "paper:dynamic-1"])
def test_six_uav_separation_batches_are_bitwise_equal(ref):
    """UAV i of six against UAVs 1 .. i-1, departures together and staggered."""
    s = load_scenario(ref).with_uav_count(6)
    starts, goals = spawn_points(s), landing_points(s)
    rng = np.random.default_rng(5)
    for stagger in (0.0, 2.0):
        flights: list[TimedTrack] = []
        for i in range(6):
            pair = _pair(s, starts[i], goals[i], others=list(flights), departure_s=stagger * i)
            lo, hi = pair[0].lower, pair[0].upper
            for count in (1, 2, 30, 44):
                for x in _populations(rng, lo, hi, count):
                    costs = _assert_bitwise(pair, x)
            best = x[int(np.argmin(costs))]
            flights.append(
                TimedTrack(pair[1].codec.decode(best[None])[0], s.uavs.speed, stagger * i)
            )


def test_rows_outside_the_bounds_are_bitwise_equal():
    """Decision vectors beyond [-1, 1] (not the optimizers', but a caller's): waypoints above the
    space or below the ground, clipped against its walls."""
    s = load_scenario("paper:static-2").with_uav_count(3)
    starts, goals = spawn_points(s), landing_points(s)
    flight = TimedTrack(np.linspace(starts[0], goals[0], 12), s.uavs.speed)
    pair = _pair(s, starts[1], goals[1], others=[flight])
    rng = np.random.default_rng(8)
    for count in (1, 9, 40):
        x = rng.uniform(-1.6, 1.6, (count, pair[0].lower.size))
        x[: count // 2, 2::3] = 1.4  # every waypoint above the space
        _assert_bitwise(pair, x)
        assert (pair[0].evaluate(x).margins["space"] < 0).any()


def test_repeated_rows_keep_the_batch_order_of_summation():
    """A batch of P identical rows is evaluated once, but as numpy evaluates P paths (one
    path's threat terms are added in another order than several paths'): the same bits as
    numpy for that batch. Near a feasible optimum the two orders give different costs for a
    few rows in a hundred, so the comparison is not vacuous."""
    s = load_scenario("paper:static-1")
    pair = _pair(s, s.uavs.starts()[0], s.uavs.goals()[0])
    fast = pair[0]
    rng = np.random.default_rng(1)
    best = (
        make_optimizer("hho-pd")
        .minimize(
            fast,
            fast.lower,
            fast.upper,
            population=20,
            termination=Termination(max_iterations=60),
            rng=rng,
            initial=fast.codec.initial_population(rng, 20),
        )
        .best_x
    )
    assert fast(best[None])[0] <= fast.feasible_cost_bound
    parted = 0
    for _ in range(300):
        row = np.clip(best + rng.normal(0.0, 1e-2, best.size), fast.lower, fast.upper)[None]
        one = _assert_bitwise(pair, row)
        two = _assert_bitwise(pair, np.repeat(row, 2, axis=0))
        assert two[0] == two[1]
        parted += bool(one[0] != two[0])
    assert parted > 0
    three = _assert_bitwise(pair, np.repeat(row, 3, axis=0))
    assert len(set(three.tolist())) == 1
    # -0.0 and 0.0 are different rows to the bit comparison (and cost the same).
    x = np.zeros((2, fast.lower.size))
    x[1, 0] = -0.0
    got = _assert_bitwise(pair, x)
    assert got[0] == got[1]


def test_other_layouts_and_dtypes_give_the_same_costs():
    s = load_scenario("paper:static-1")
    fast, plain = _pair(s, s.uavs.starts()[0], s.uavs.goals()[0])
    rng = np.random.default_rng(4)
    x = rng.uniform(fast.lower, fast.upper, (12, fast.lower.size))
    want = fast(x)
    read_only = x.copy()
    read_only.flags.writeable = False
    for variant in (
        np.asfortranarray(x),
        np.repeat(x, 2, axis=1)[:, ::2],  # strided columns
        np.repeat(x, 2, axis=0)[::2],  # strided rows
        read_only,
        x.tolist(),
    ):
        np.testing.assert_array_equal(_bits(fast(variant)), _bits(want))
    x32 = x.astype(np.float32)
    np.testing.assert_array_equal(_bits(fast(x32)), _bits(plain(x32.astype(float))))
    with pytest.raises(ValueError, match=r"x must have shape \(P, 30\)"):
        fast(x[:, :29])
    with pytest.raises(ValueError, match=r"x must have shape \(P, 30\)"):
        fast(x[0])
    assert fast(np.empty((0, fast.lower.size))).shape == (0,)


def test_the_compiled_cost_is_compiled_once_for_its_callers():
    """The warm-up compiles the kernels for the argument types PathCost passes (read-only floor
    tables, contiguous float64 arrays), so no plan pays a second compilation."""
    nb = kernels.numba_kernels("numba")
    plan("paper:dynamic-2", seed=2, uav_count=3, population=8, iterations=3, max_attempts=1)
    s = load_scenario("paper:static-1")
    c = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0], kernel="numba")
    read_only = np.zeros((4, 30))
    read_only.flags.writeable = False
    unaligned = np.frombuffer(bytes(4 * 30 * 8 + 1), offset=1).reshape(4, 30)
    for x in (np.asfortranarray(np.zeros((4, 30))), read_only, unaligned, np.zeros((4, 30), ">f8")):
        c(x)
    c.report(np.stack([s.uavs.starts()[0], s.uavs.goals()[0]]))
    for name in ("axis_costs", "path_costs", "decode_axis"):
        assert len(getattr(nb, name).signatures) == 1, (name, getattr(nb, name).signatures)
