"""The offline flight simulation and its report, on hand-made feasible global paths (no planner)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission.binn import BinnParams
from mission.flight import Avoidance, GlobalPath, fly_scenario, obstacle_tracks
from mission.flight_report import flight_report, load_report, save_report
from mission.obstacles import obstacle_states
from mission.scenario import load_scenario
from tests.mission.recompute import assert_report_consistent
from tests.mission.routes import fleet_routes

PARAMS = BinnParams()


def _fleet(name: str, count: int, stagger_s: float = 4.0) -> tuple:
    scenario = load_scenario(f"paper:{name}").with_uav_count(count)
    routes = fleet_routes(scenario, stagger_s)
    return scenario, [GlobalPath(i + 1, r, d) for i, (r, d) in enumerate(routes)]


def test_without_threats_the_track_is_the_global_path() -> None:
    scenario, paths = _fleet("static-1", 3, stagger_s=100.0)  # they never meet
    flight = fly_scenario(scenario, paths, avoidance=Avoidance.BINN)
    for uav, path in zip(flight.uavs, paths, strict=True):
        assert uav.reached_goal and uav.episodes == ()
        assert np.allclose(uav.track[0, 1:], path.points[0]) and np.allclose(
            uav.track[-1, 1:], path.points[-1]
        )
        # Every flown point lies on the plan, at the plan's time.
        arc = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(path.points, axis=0), axis=1))]
        )
        flown_s = (uav.track[:, 0] - path.departure_s) * scenario.uavs.speed
        on_plan = np.stack([np.interp(flown_s, arc, path.points[:, c]) for c in range(3)], -1)
        assert np.allclose(uav.track[:, 1:], on_plan, atol=1e-9)
        assert uav.track[0, 0] == path.departure_s


def test_simulation_is_deterministic() -> None:
    scenario, paths = _fleet("dynamic-1", 3)
    a = fly_scenario(scenario, paths)
    b = fly_scenario(scenario, paths)
    for ua, ub in zip(a.uavs, b.uavs, strict=True):
        assert np.array_equal(ua.track, ub.track) and ua.episodes == ub.episodes


@pytest.mark.parametrize("name", ["dynamic-1", "dynamic-2"])
def test_hand_made_fleet_collides_blind_and_avoids_with_binn(name: str) -> None:
    scenario, paths = _fleet(name, 6)
    blind = flight_report(fly_scenario(scenario, paths, avoidance="none"), scenario, separation=2.0)
    assert any(c["kind"] == "obstacle" for u in blind["uavs"] for c in u["collisions"])
    flight = fly_scenario(scenario, paths, avoidance="binn")
    report = flight_report(flight, scenario, separation=scenario.uavs.separation)
    for u, uav in zip(report["uavs"], flight.uavs, strict=True):
        assert u["collisions"] == [], (u["id"], u["collisions"])
        assert u["reached_goal"]
        assert u["min_terrain_clearance"] > 0 and u["min_threat_margin"] > 0
        assert all(e["rejoined"] for e in u["avoidance_episodes"])
        _assert_back_on_path(uav, scenario.uavs.speed * PARAMS.period_s)
    assert sum(len(u["avoidance_episodes"]) for u in report["uavs"]) >= 1


def _assert_back_on_path(uav, step: float) -> None:
    """After every episode the UAV is within one step of its global path, and between episodes
    (and after the last one) it flies on the path."""
    path = uav.path
    seg_a, seg_b = path[:-1], path[1:]

    def off_path(p: np.ndarray) -> float:
        ab = seg_b - seg_a
        u = np.clip(np.einsum("ij,ij->i", p - seg_a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
        return float(np.min(np.linalg.norm(seg_a + ab * u[:, None] - p, axis=1)))

    t = uav.track[:, 0]
    inside = np.zeros(len(t), dtype=bool)
    for e in uav.episodes:
        end_row = int(np.searchsorted(t, e.end_t))
        assert off_path(uav.track[end_row, 1:]) <= step + 1e-9
        inside |= (t > e.start_t) & (t <= e.end_t + 1.0 + 1e-9)
    for row in uav.track[~inside]:
        assert off_path(row[1:]) < 1e-6


def test_obstacle_tracks_interpolate_exactly_including_the_turns() -> None:
    scenario = load_scenario("paper:dynamic-1")
    tracks = obstacle_tracks(scenario.obstacles, scenario.space, 200.0, 1.0)
    fine = np.linspace(0.0, 200.0, 20001)
    exact, _ = obstacle_states(scenario.obstacles, scenario.space, fine)
    for k, tr in enumerate(tracks):
        approx = np.stack([np.interp(fine, tr.track[:, 0], tr.track[:, c]) for c in (1, 2, 3)], -1)
        assert np.max(np.abs(approx - exact[:, k])) < 1e-9


def test_report_file_round_trip_and_distances_recompute(tmp_path: Path) -> None:
    scenario, paths = _fleet("dynamic-2", 6)
    flight = fly_scenario(scenario, paths)
    report = flight_report(flight, scenario, separation=scenario.uavs.separation)
    out = tmp_path / "flight.json"
    save_report(report, out)
    again = load_report(out)
    assert again == json.loads(json.dumps(report))
    assert_report_consistent(again, scenario)


def test_bad_report_file_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "flight.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="cannot read flight report"):
        load_report(bad)
    bad.write_text("[]")
    with pytest.raises(ValueError, match="not a flight report"):
        load_report(bad)


def test_global_path_validation() -> None:
    with pytest.raises(ValueError, match="at least two distinct points"):
        GlobalPath(1, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="departure_s"):
        GlobalPath(1, np.array([[0.0, 0, 0], [1, 0, 0]]), -1.0)
