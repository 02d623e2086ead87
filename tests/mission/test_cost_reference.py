"""The vectorized path cost against a straightforward per-path evaluation.

``reference`` below evaluates one path at a time with plain loops over its legs, the sampling
rule and the formulas of ``mission/cost.py``'s docstring, and the exact pairwise separation of
``mission.tracks.min_separation``. The fast path (``PathCost.__call__`` on a population, which
may skip work that cannot change the cost, and ``PathCost.evaluate``, which reports every
margin) must agree with it to floating-point tolerance on random populations: wide random
paths (mostly infeasible), paths near the straight line at several heights (feasible ones and
ones that graze the terrain, the threats or the other UAVs), one and several UAVs. Every test
runs once per kernel (:mod:`mission.kernels`: the numba-compiled loops and the numpy code).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from mission.cost import PathCost, inverse_fourth_integral
from mission.fleet import landing_points, spawn_points
from mission.scenario import load_scenario
from mission.tracks import TimedTrack, min_separation
from tests.mission.test_cost import flat_scenario

REL = 1e-9


@pytest.fixture(autouse=True, params=["numba", "numpy"])
def kernel(request, monkeypatch):
    """Every test of this module once with each kernel (``$MISSION_KERNEL``)."""
    monkeypatch.setenv("MISSION_KERNEL", request.param)
    return request.param


def reference(c: PathCost, v: np.ndarray) -> dict:
    """Cost, feasibility and margins of one path ``v`` ``(V, 3)`` (units), leg by leg."""
    s = c.scenario
    w1, w2, w3 = s.cost.weights
    legs = [(v[j], v[j + 1]) for j in range(len(v) - 1)]
    lengths = [float(np.linalg.norm(b - a)) for a, b in legs]
    total = sum(lengths)

    # Terrain: each leg sampled at n equal steps (start vertex included), n = ceil(l / h), h
    # the spacing, stretched by L / L_max for paths longer than L_max; the goal checked too.
    per_unit = (c.max_length / c.params.spacing) / max(total, c.max_length)
    terrain = math.inf
    for (a, b), ell in zip(legs, lengths, strict=True):
        n = max(1, math.ceil(ell * per_unit))
        for k in range(n):
            p = a + (k / n) * (b - a)
            terrain = min(terrain, p[2] - c.floor.lookup(p[:1], p[1:2])[0])
    g = v[-1]
    terrain = min(terrain, g[2] - c.floor.lookup(g[:1], g[1:2])[0])

    # Threats: distance to each centre along each leg, and the index integral (capped at l).
    threat_margin, threat_integral = math.inf, 0.0
    for t in s.threats:
        centre = np.asarray(t.center, dtype=float)
        for (a, b), ell in zip(legs, lengths, strict=True):
            d0 = float(np.sum((centre - a) ** 2))
            d1 = float(np.sum((centre - b) ** 2))
            foot = float(np.dot(centre - a, b - a)) / ell if ell > 0 else 0.0
            h2 = max(d0 - foot * foot, 0.0)
            nearest = math.sqrt(h2) if 0.0 < foot < ell else math.sqrt(min(d0, d1))
            threat_margin = min(threat_margin, nearest - t.radius)
            arr = [np.array([q]) for q in (foot, ell, h2, d0, d1)]
            value = float(inverse_fourth_integral(*arr)[0]) * t.radius**4
            threat_integral += min(value, ell)

    if c.others:
        mine = TimedTrack(v, c.speed, c.departure_s)
        nearest = min(min_separation(mine, o)[0] for o in c.others)
        separation = nearest - c.separation
    else:
        separation = math.inf
    climbs = [
        math.degrees(math.atan2(abs(b[2] - a[2]), math.hypot(*(b[:2] - a[:2])))) for a, b in legs
    ]
    spare_rise = [
        math.tan(math.radians(c.max_climb_deg)) * math.hypot(*(b[:2] - a[:2])) - abs(b[2] - a[2])
        for a, b in legs
    ]
    size = np.asarray(s.space.size, dtype=float)
    margins = {
        "terrain": terrain,
        "threat": threat_margin,
        "separation": separation,
        "length": c.max_length - total,
        "climb_deg": c.max_climb_deg - max(climbs),
        "space": float(np.min(np.minimum(v, size - v))),
    }
    in_units = dict(margins, climb_deg=min(spare_rise) if c.max_climb_deg < 90 else math.inf)
    feasible = all(m >= 0 for m in in_units.values()) and threat_margin > 0 and separation > 0
    zint = max(sum(ell * (a[2] + b[2]) / 2 for (a, b), ell in zip(legs, lengths, strict=True)), 0)
    f = w1 * total / c.straight + (w2 * zint / size[2] + w3 * threat_integral) / max(total, 1e-12)
    violation = -sum(min(m, 0.0) for m in in_units.values())
    cost = f if feasible else f + c.feasible_cost_bound + 1.0 + c.params.penalty * violation
    return {"cost": cost, "feasible": feasible, "margins": margins}


def populations(c: PathCost, rng: np.random.Generator, count: int) -> np.ndarray:
    """Wide random paths, and paths near the straight line at heights across the space."""
    d = c.lower.size
    wide = rng.uniform(c.lower, c.upper, (count, d))
    near = rng.normal(0.0, 0.08, (count, d))
    near[:, 2::3] += rng.uniform(-0.9, 0.6, (count, 1))  # the common height of each path
    return np.clip(np.vstack([wide, near]), c.lower, c.upper)


def assert_matches(c: PathCost, x: np.ndarray) -> int:
    """Fast path == reference on every row of ``x``; returns the number of feasible rows."""
    assert c.kernel == os.environ["MISSION_KERNEL"]
    costs = c(x)
    e = c.evaluate(x)
    np.testing.assert_array_equal(costs, e.cost)  # skipping work never changes the cost
    for i, v in enumerate(c.codec.decode(x)):
        r = reference(c, v)
        assert e.feasible[i] == r["feasible"], (i, r)
        assert costs[i] == pytest.approx(r["cost"], rel=REL, abs=REL), i
        for k, m in r["margins"].items():
            got = e.margins[k][i]
            if math.isinf(m):
                assert got == m, (i, k)
            else:
                assert got == pytest.approx(m, rel=REL, abs=REL), (i, k)
    return int(e.feasible.sum())


def test_one_uav_matches_the_reference():
    rng = np.random.default_rng(21)
    feasible = 0
    for ref in ("paper:static-1", "paper:static-2"):
        s = load_scenario(ref)
        c = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0])
        feasible += assert_matches(c, populations(c, rng, 30))
    assert feasible >= 5  # the population holds feasible paths too


def test_climb_limit_matches_the_reference():
    s = flat_scenario(max_climb_deg=20.0)
    c = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0])
    assert_matches(c, populations(c, np.random.default_rng(5), 25))


@pytest.mark.parametrize("stagger_s", [0.0, 3.0])
def test_several_uavs_match_the_reference(stagger_s):
    """UAV i of six against the timed flights of UAVs 1 .. i-1 (random paths between their
    spread take-off and landing points), departures ``stagger_s`` apart."""
    s = load_scenario("paper:static-1").with_uav_count(6)
    starts, goals = spawn_points(s), landing_points(s)
    rng = np.random.default_rng(8)
    flights: list[TimedTrack] = []
    violated = 0
    for i in range(6):
        c = PathCost(s, starts[i], goals[i], others=list(flights), departure_s=i * stagger_s)
        x = populations(c, rng, 12)
        if i:
            assert_matches(c, x)
            violated += int((c.evaluate(x).margins["separation"] <= 0).sum())
        best = x[12 + int(np.argmin(c(x[12:])))]  # the next UAV flies a near-straight path
        flights.append(TimedTrack(c.codec.decode(best[None])[0], s.uavs.speed, i * stagger_s))
    assert violated >= 5  # some candidates come too close to an earlier flight


def test_a_uav_departing_before_the_others_matches_the_reference():
    s = load_scenario("paper:static-1").with_uav_count(3)
    starts, goals = spawn_points(s), landing_points(s)
    rng = np.random.default_rng(4)
    verts = [
        np.vstack([starts[j], rng.uniform([20, 10, 5], [120, 80, 15], (4, 3)), goals[j]])
        for j in (1, 2)
    ]
    others = [TimedTrack(verts[0], s.uavs.speed, 5.0), TimedTrack(verts[1], s.uavs.speed, 9.0)]
    c = PathCost(s, starts[0], goals[0], others=others, departure_s=2.0)
    assert_matches(c, populations(c, rng, 12))


def test_flights_of_different_lengths_and_reports_of_any_path_match_the_reference():
    """Earlier flights with 3, 6 and 9 vertices (padded tables), one departing after the
    candidate arrives, and reports of paths with other vertex counts than the encoding's."""
    s = load_scenario("paper:static-1").with_uav_count(4)
    starts, goals = spawn_points(s), landing_points(s)
    rng = np.random.default_rng(12)
    others = []
    for j, (count, departure) in enumerate([(1, 0.0), (4, 1.0), (7, 400.0)], start=1):
        inner = rng.uniform([20, 10, 5], [120, 80, 15], (count, 3))
        others.append(TimedTrack(np.vstack([starts[j], inner, goals[j]]), s.uavs.speed, departure))
    c = PathCost(s, starts[0], goals[0], others=others, departure_s=0.5)
    assert_matches(c, populations(c, rng, 10))
    for count in (0, 1, 3, 17):
        v = np.vstack([starts[0], rng.uniform([5, 5, 4], [145, 95, 19], (count, 3)), goals[0]])
        got, want = c.report(v), reference(c, v)
        assert got.feasible == want["feasible"]
        assert got.cost == pytest.approx(want["cost"], rel=REL, abs=REL)
        for k, m in want["margins"].items():
            assert got.margins[k] == pytest.approx(m, rel=REL, abs=REL), (count, k)
