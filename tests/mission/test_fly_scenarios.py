"""The paper's dynamic cases planned with HHO-PD and flown: blind they collide, with BINN they don't.

Plans use the scenario's own planner settings and seed 2 (with the default seed 1 the single UAV
of dynamic case I happens to pass 5 units clear of both sweeps, see docs/binn.md).
"""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from mission.binn import BinnParams
from mission.flight import Avoidance, Flight, fly_scenario, paths_from_plan
from mission.flight_report import flight_report, load_report
from mission.planning import Plan, plan, save_plan
from mission.scenario import Scenario, load_scenario
from tests.mission.recompute import assert_report_consistent

SEED = 2
CASES = [(name, count) for name in ("dynamic-1", "dynamic-2") for count in (1, 6)]


@cache
def _planned(name: str, count: int) -> tuple[Scenario, Plan]:
    scenario = load_scenario(f"paper:{name}").with_uav_count(count)
    return scenario, plan(scenario, seed=SEED)


@cache
def _flown(name: str, count: int, avoidance: Avoidance) -> tuple[Flight, dict]:
    scenario, p = _planned(name, count)
    flight = fly_scenario(scenario, paths_from_plan(p), avoidance=avoidance)
    return flight, flight_report(flight, scenario, separation=scenario.uavs.separation)


@pytest.mark.parametrize("name", ["dynamic-1", "dynamic-2"])
def test_without_avoidance_a_uav_collides_with_an_obstacle(name: str) -> None:
    for count in (1, 6):
        _, report = _flown(name, count, Avoidance.NONE)
        hits = [c for u in report["uavs"] for c in u["collisions"] if c["kind"] == "obstacle"]
        assert hits, (name, count)
        assert all(u["avoidance_episodes"] == [] for u in report["uavs"])


@pytest.mark.parametrize(("name", "count"), CASES)
def test_with_binn_every_uav_arrives_without_any_collision(name: str, count: int) -> None:
    scenario, p = _planned(name, count)
    assert p.feasible
    flight, report = _flown(name, count, Avoidance.BINN)
    step = scenario.uavs.speed * BinnParams().period_s
    for u, uav in zip(report["uavs"], flight.uavs, strict=True):
        assert u["collisions"] == [], (u["id"], u["collisions"])
        assert u["reached_goal"], u["id"]
        assert u["min_obstacle_distance"] > 0
        assert u["min_terrain_clearance"] > 0
        assert u["min_threat_margin"] > 0
        if count > 1:
            assert u["min_separation"] > scenario.uavs.separation
        assert all(e["rejoined"] for e in u["avoidance_episodes"])
        _assert_returned_to_path(uav, step)
    assert sum(len(u["avoidance_episodes"]) for u in report["uavs"]) >= 1
    # The obstacles were really in the way: flown blind, the same plan collides.
    _, blind = _flown(name, count, Avoidance.NONE)
    assert any(c["kind"] == "obstacle" for u in blind["uavs"] for c in u["collisions"])


def _assert_returned_to_path(uav, step: float) -> None:
    """Every episode ends within one step of the global path, and outside the episodes (plus the
    one period of flying back onto the path) every flown point lies on the global path."""
    a, b = uav.path[:-1], uav.path[1:]
    ab = b - a
    ab2 = np.einsum("ij,ij->i", ab, ab)

    def off(p: np.ndarray) -> float:
        u = np.clip(np.einsum("ij,ij->i", p - a, ab) / ab2, 0.0, 1.0)
        return float(np.min(np.linalg.norm(a + ab * u[:, None] - p, axis=1)))

    t = uav.track[:, 0]
    local = np.zeros(len(t), dtype=bool)
    for e in uav.episodes:
        assert off(uav.track[np.searchsorted(t, e.end_t), 1:]) <= step + 1e-9
        local |= (t > e.start_t) & (t <= e.end_t + 1.0 + 1e-9)
    assert all(off(row[1:]) < 1e-6 for row in uav.track[~local])
    assert np.allclose(uav.track[-1, 1:], uav.path[-1])


def test_fly_command_writes_a_report_whose_distances_recompute(tmp_path: Path) -> None:
    scenario, p = _planned("dynamic-2", 6)
    plan_file = tmp_path / "plan.json"
    save_plan(p, plan_file)
    out, png = tmp_path / "flight.json", tmp_path / "flight.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mission",
            "fly",
            "--scenario",
            "paper:dynamic-2",
            "--plan",
            str(plan_file),
            "--out",
            str(out),
            "--plot",
            str(png),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert "6/6 reached their goal, 0 collisions" in proc.stdout
    report = load_report(out)
    assert set(report["uavs"][0]) >= {
        "id",
        "track",
        "reached_goal",
        "length",
        "min_obstacle_distance",
        "min_terrain_clearance",
        "min_threat_margin",
        "min_separation",
        "collisions",
        "avoidance_episodes",
    }
    episodes = [e for u in report["uavs"] for e in u["avoidance_episodes"]]
    assert episodes and all(set(e) >= {"start_t", "end_t", "steps"} for e in episodes)
    assert [o["id"] for o in report["obstacles"]] == [1, 2]
    assert all(o["radius"] == 8.0 and len(o["track"]) > 10 for o in report["obstacles"])
    assert_report_consistent(report, scenario)
    assert png.stat().st_size > 20_000
    # The same flight in process gives the same report.
    _, again = _flown("dynamic-2", 6, Avoidance.BINN)
    assert json.loads(json.dumps(again))["uavs"] == report["uavs"]


def test_fly_command_plans_itself_and_shows_blind_collisions(tmp_path: Path) -> None:
    out = tmp_path / "blind.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "mission",
            "fly",
            "--scenario",
            "paper:dynamic-1",
            "--seed",
            str(SEED),
            "--no-avoidance",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    report = load_report(out)
    assert report["avoidance"] == "none" and report["seed"] == SEED
    hits = [c for u in report["uavs"] for c in u["collisions"] if c["kind"] == "obstacle"]
    assert hits and f"{len(hits)} collisions" in proc.stdout
    _, in_process = _flown("dynamic-1", 1, Avoidance.NONE)
    assert report["uavs"] == json.loads(json.dumps(in_process["uavs"]))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "paper:nowhere"], "unknown built-in scenario"),
        (["--scenario", "paper:dynamic-1", "--uavs", "0"], "uav count must be at least 1"),
        (["--scenario", "paper:dynamic-1", "--plan", "{tmp}/absent.json"], "no such plan file"),
    ],
)
def test_fly_command_bad_input_is_one_clear_line(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "flight.json"
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    proc = subprocess.run(
        [sys.executable, "-m", "mission", "fly", *args, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and message in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not out.exists()
