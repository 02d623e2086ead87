"""Planning one and six UAVs: feasibility checked independently of the cost function, the
plan's conventions, reproducibility and the plan.json round trip."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from mission.fleet import landing_points, spawn_points
from mission.optim import Termination
from mission.planning import Plan, load_plan, plan, save_plan
from mission.scenario import ScenarioError, builtin_names, load_scenario
from mission.tracks import (
    TimedTrack,
    fleet_min_separation,
    min_separation,
    pairwise_min_separation,
)

EXEMPT_RADIUS = 5.0
FINE = 0.05  # units between the points at which the plans are checked
FINE_DT = 0.01  # seconds between the instants at which separations are checked


@pytest.fixture(scope="module", params=builtin_names())
def paper_plans(request) -> tuple[Plan, Plan]:
    """HHO-PD with the paper's protocol (N = 30, T = 200), 1 and 6 UAVs."""
    ref = request.param
    return plan(ref, algorithm="hho-pd", seed=1), plan(ref, algorithm="hho-pd", seed=1, uav_count=6)


def fine_points(waypoints: np.ndarray, step: float = FINE) -> np.ndarray:
    """The straight legs between waypoints, sampled every ``step`` or closer (own code, not
    the planner's)."""
    out = [waypoints[:1]]
    for a, b in itertools.pairwise(waypoints):
        n = max(1, math.ceil(np.linalg.norm(b - a) / step))
        t = np.arange(1, n + 1)[:, None] / n
        out.append(a + t * (b - a))
    return np.concatenate(out)


def position_at(waypoints: np.ndarray, speed: float, departure: float, t: np.ndarray):
    """Where a UAV is at times ``t``: waits at its first waypoint, flies the legs at
    ``speed``, holds at the last one."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1))])
    s = np.clip((t - departure) * speed, 0.0, arc[-1])
    return np.stack([np.interp(s, arc, waypoints[:, k]) for k in range(3)], axis=-1)


def check_independently(p: Plan) -> None:
    s = p.scenario
    terrain = s.terrain_model()
    size = np.asarray(s.space.size)
    c = s.constraints
    for u in p.uavs:
        pts = fine_points(u.waypoints)
        clearance = pts[:, 2] - terrain.height(pts[:, 0], pts[:, 1])
        near_end = np.zeros(len(pts), dtype=bool)
        for end in (u.waypoints[0], u.waypoints[-1]):
            near_end |= np.hypot(pts[:, 0] - end[0], pts[:, 1] - end[1]) < EXEMPT_RADIUS
        assert clearance.min() >= 0.0, (u.id, "below the terrain")
        assert clearance[~near_end].min() >= c.min_clearance, (u.id, clearance[~near_end].min())
        for th in s.threats:
            d = np.linalg.norm(pts - np.asarray(th.center), axis=1)
            assert d.min() > th.radius, (u.id, th, d.min())
        assert np.all(pts >= 0.0) and np.all(pts <= size), (u.id, "outside the space")
        legs = np.diff(u.waypoints, axis=0)
        length = np.linalg.norm(legs, axis=1).sum()
        assert length <= c.max_length
        assert length == pytest.approx(u.length, rel=1e-9)
        climb = np.degrees(np.arctan2(np.abs(legs[:, 2]), np.hypot(legs[:, 0], legs[:, 1])))
        assert climb.max() <= c.max_climb_deg
    if len(p.uavs) > 1:
        end = max(
            u.departure_s
            + np.linalg.norm(np.diff(u.waypoints, axis=0), axis=1).sum() / s.uavs.speed
            for u in p.uavs
        )
        t = np.arange(0.0, end + 1.0, FINE_DT)
        where = [position_at(u.waypoints, s.uavs.speed, u.departure_s, t) for u in p.uavs]
        closest = min(
            np.linalg.norm(a - b, axis=1).min() for a, b in itertools.combinations(where, 2)
        )
        assert closest > s.uavs.separation, closest
        assert p.min_separation <= closest + 1e-9
        assert p.min_separation > s.uavs.separation


def test_every_paper_scenario_gives_feasible_plans_for_one_and_six_uavs(paper_plans):
    for p in paper_plans:
        assert p.feasible, [(u.id, u.margins) for u in p.uavs if not u.feasible]
        assert p.iterations == 200 and p.population == 30
        check_independently(p)


def test_plan_conventions(paper_plans):
    single, fleet = paper_plans
    s = fleet.scenario
    assert [u.id for u in fleet.uavs] == [1, 2, 3, 4, 5, 6]
    np.testing.assert_allclose([u.waypoints[0] for u in fleet.uavs], spawn_points(s))
    np.testing.assert_allclose([u.waypoints[-1] for u in fleet.uavs], landing_points(s))
    np.testing.assert_allclose(single.uavs[0].waypoints[0], s.uavs.start[0])
    for p in paper_plans:
        for u in p.uavs:
            assert len(u.waypoints) == 12  # start, ten waypoints (D = 30), goal
            gaps = np.linalg.norm(np.diff(u.trajectory, axis=0), axis=1)
            assert gaps.max() <= 1.0 + 1e-12
            # Every waypoint lies on the trajectory, which ends where the waypoints do.
            for w in u.waypoints:
                assert np.min(np.linalg.norm(u.trajectory - w, axis=1)) < 1e-9
            assert u.times[0] == 0.0
            assert u.times[-1] == pytest.approx(u.length / s.uavs.speed)
            assert np.all(np.diff(u.times) >= 0)
            assert u.departure_s == 0.0
            assert set(u.cost_terms) == {"length", "height", "threat"}
            assert all(v >= 0 for v in u.margins.values())
        assert len(p.convergence) == p.iterations
        assert np.all(np.diff(p.convergence) <= 1e-12)
    # For several UAVs the convergence curve is the sum of their costs at the end.
    assert fleet.convergence[-1] == pytest.approx(sum(u.cost for u in fleet.uavs))
    assert single.min_separation == math.inf
    assert single.uavs[0].margins["separation"] == math.inf


def test_separations_are_each_pair_once_and_bitwise_symmetric(paper_plans):
    """The plan computes every pair's closest approach once (``pairwise_min_separation``) and
    reuses it for both UAVs: the same numbers, to the bit, as one call per ordered pair."""
    fleet = paper_plans[1]
    s = fleet.scenario
    tracks = [TimedTrack(u.waypoints, s.uavs.speed, u.departure_s) for u in fleet.uavs]
    table = pairwise_min_separation(tracks)
    for i, a in enumerate(tracks):
        row = [min_separation(a, b)[0] for j, b in enumerate(tracks) if j != i]
        assert [min_separation(b, a)[0] for j, b in enumerate(tracks) if j != i] == row
        assert fleet.uavs[i].margins["separation"] == min(row) - s.uavs.separation
        assert table[i, i] == math.inf and [v for j, v in enumerate(table[i]) if j != i] == row
    assert fleet.min_separation == min(
        min_separation(a, b)[0] for a, b in itertools.combinations(tracks, 2)
    )
    assert fleet_min_separation(tracks) == fleet.min_separation
    assert fleet_min_separation(tracks[:1]) == math.inf


def test_same_seed_same_plan_other_seed_other_plan():
    a = plan("paper:static-2", seed=4, iterations=20)
    b = plan("paper:static-2", seed=4, iterations=20)
    c = plan("paper:static-2", seed=5, iterations=20)
    np.testing.assert_array_equal(a.uavs[0].waypoints, b.uavs[0].waypoints)
    np.testing.assert_array_equal(a.convergence, b.convergence)
    assert not np.array_equal(a.uavs[0].waypoints, c.uavs[0].waypoints)


def test_staggered_departures_keep_separation_over_time():
    p = plan("paper:static-1", seed=2, uav_count=3, iterations=60, stagger_s=4.0)
    assert [u.departure_s for u in p.uavs] == [0.0, 4.0, 8.0]
    check_independently(p)


def test_every_algorithm_and_encoding_runs():
    for algorithm in ("hho", "pso", "ssa"):
        p = plan("paper:static-1", algorithm=algorithm, seed=1, iterations=15, population=12)
        assert p.algorithm == algorithm and p.iterations == 15
    for encoding in ("free", "sorted"):
        p = plan("paper:static-1", encoding=encoding, seed=1, iterations=15, population=12)
        assert p.encoding == encoding
    p = plan("paper:static-1", seed=1, termination=Termination(max_evaluations=400))
    assert p.evaluations <= 400 + 2 * 30


def test_progress_callback_counts_every_iteration_of_every_uav():
    seen = []
    plan(
        "paper:static-1",
        seed=1,
        uav_count=2,
        iterations=7,
        population=8,
        max_attempts=1,
        progress=lambda done, total: seen.append((done, total)),
    )
    assert seen[-1] == (14, 14)
    assert [d for d, _ in seen] == list(range(1, 15))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"algorithm": "gwo"}, "algorithm"),
        ({"seed": -1}, "seed"),
        ({"uav_count": 0}, "uav_count"),
        ({"population": 1}, "population"),
        ({"iterations": 0}, "iterations"),
        ({"encoding": "spline"}, "encoding"),
        ({"stagger_s": -1.0}, "stagger_s"),
        ({"iterations": 5, "termination": Termination(max_iterations=5)}, "termination"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        plan("paper:static-1", **kwargs)


def test_unknown_scenario_is_a_scenario_error(tmp_path: Path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        plan(tmp_path / "missing.toml")


def test_plan_json_round_trip(tmp_path: Path, paper_plans):
    for p in paper_plans:
        path = tmp_path / "sub" / "plan.json"
        save_plan(p, path)
        q = load_plan(path)
        assert q.scenario == p.scenario
        for name in (
            "scenario_ref",
            "algorithm",
            "seed",
            "iterations",
            "evaluations",
            "wall_time_s",
            "min_separation",
            "population",
            "encoding",
        ):
            assert getattr(q, name) == getattr(p, name), name
        np.testing.assert_array_equal(q.convergence, p.convergence)
        assert len(q.uavs) == len(p.uavs)
        for a, b in zip(p.uavs, q.uavs, strict=True):
            for name in (
                "id",
                "length",
                "cost",
                "cost_terms",
                "feasible",
                "margins",
                "departure_s",
            ):
                assert getattr(a, name) == getattr(b, name), name
            for name in ("waypoints", "trajectory", "times"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert not list(path.parent.glob(".*tmp"))


def test_malformed_plan_files_fail_with_one_clear_message(tmp_path: Path):
    path = tmp_path / "plan.json"
    with pytest.raises(ScenarioError, match="no such plan file"):
        load_plan(path)
    path.write_text("{not json")
    with pytest.raises(ScenarioError, match="cannot read plan file"):
        load_plan(path)
    path.write_text('{"scenario": {}}')
    with pytest.raises(ScenarioError, match="scenario: name: missing required field"):
        load_plan(path)
    good = plan("paper:static-1", seed=1, iterations=3, population=5)
    save_plan(good, path)
    text = path.read_text().replace('"waypoints"', '"wp"', 1)
    path.write_text(text)
    with pytest.raises(ScenarioError, match=r"uavs\[0\]\.waypoints: missing required field"):
        load_plan(path)


def test_loading_a_plan_keeps_the_scenario_it_was_planned_in():
    s = load_scenario("paper:dynamic-1")
    p = plan(s, seed=1, uav_count=2, iterations=3, population=5)
    assert p.scenario.uavs.count == 2 and p.scenario.obstacles == s.obstacles
    assert p.scenario_ref == s.name


def test_planning_over_a_heightmap(tmp_path: Path):
    from tests.mission.test_cost import heightmap_scenario

    p = plan(heightmap_scenario(tmp_path), seed=3, iterations=120)
    assert p.feasible
    check_independently(p)


def test_an_infeasible_run_is_retried_and_the_best_run_kept():
    once = plan("paper:static-1", seed=0, iterations=2, population=4, max_attempts=1)
    assert not once.feasible  # two iterations of four hawks: hopeless on purpose
    again = plan("paper:static-1", seed=0, iterations=2, population=4, max_attempts=3)
    assert again.evaluations > once.evaluations  # the retries are counted
    assert again.uavs[0].cost <= once.uavs[0].cost
    first_attempt_only = plan("paper:static-1", seed=0, iterations=2, population=4, max_attempts=1)
    np.testing.assert_array_equal(first_attempt_only.uavs[0].waypoints, once.uavs[0].waypoints)
