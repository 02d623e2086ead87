"""Scenario files: built-ins, round trip through TOML, and clear errors for malformed files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mission.scenario import ScenarioError, builtin_names, load_scenario, loads_scenario

STATIC_1 = load_scenario("paper:static-1").to_toml()


def test_builtins_listed_and_load() -> None:
    assert builtin_names() == [
        "paper:static-1",
        "paper:static-2",
        "paper:dynamic-1",
        "paper:dynamic-2",
    ]
    for ref in builtin_names():
        s = load_scenario(ref)
        assert s.space.size == (150.0, 100.0, 20.0)
        assert s.uavs.start == ((10.0, 50.0, 5.57),)
        assert s.uavs.goal == ((130.0, 10.0, 6.38),)
        assert s.constraints.min_clearance == 5.0
        assert s.cost.weights == (0.5, 0.3, 0.2)
        assert (s.planner.population, s.planner.iterations, s.planner.dimension) == (30, 200, 30)


def test_paper_tables_2_and_3() -> None:
    s1 = load_scenario("paper:static-1")
    assert [(t.center, t.radius) for t in s1.threats] == [
        ((60.0, 75.0, 0.0), 13.0),
        ((70.0, 40.0, 0.0), 13.0),
        ((40.0, 60.0, 0.0), 10.0),
    ]
    s2 = load_scenario("paper:static-2")
    assert [(t.center, t.radius) for t in s2.threats] == [
        ((60.0, 40.0, 0.0), 10.0),
        ((60.0, 70.0, 0.0), 10.0),
        ((80.0, 50.0, 0.0), 10.0),
    ]
    d1 = load_scenario("paper:dynamic-1")
    assert d1.threats == s1.threats and d1.terrain == s1.terrain
    assert [o.start for o in d1.obstacles] == [(50.0, 55.0, 13.0), (90.0, 30.0, 13.0)]
    d2 = load_scenario("paper:dynamic-2")
    assert [o.start for o in d2.obstacles] == [(60.0, 50.0, 13.0), (80.0, 40.0, 13.0)]
    for o in (*d1.obstacles, *d2.obstacles):
        assert np.isclose(np.linalg.norm(o.velocity), 3.0)
        assert np.count_nonzero(o.velocity) == 1


def test_start_and_goal_consistent_with_clearance() -> None:
    for ref in builtin_names():
        s = load_scenario(ref)
        ground = s.terrain_model()
        for p in (*s.uavs.start, *s.uavs.goal):
            clearance = p[2] - float(ground.height(p[0], p[1]))
            assert clearance >= s.constraints.min_clearance, (ref, p, clearance)


@pytest.mark.parametrize("ref", builtin_names())
def test_toml_round_trip(ref: str) -> None:
    s = load_scenario(ref)
    again = loads_scenario(s.to_toml())
    assert again == s


def test_show_command_loads_back(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "mission", "scenario", "show", "paper:dynamic-1"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    path = tmp_path / "d1.toml"
    path.write_text(out)
    assert load_scenario(path) == load_scenario("paper:dynamic-1")


def _broken(old: str, new: str) -> str:
    assert old in STATIC_1, old
    return STATIC_1.replace(old, new, 1)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (_broken("unit_m = 1000.0\n", ""), "unit_m: missing required field"),
        (_broken("unit_m = 1000.0", 'unit_m = "km"'), "unit_m: must be a number, got a string"),
        (_broken("radius = 13.0", "radius = -13.0"), "[[threats]][0].radius: must be positive"),
        (_broken("count = 1", "count = 1.5"), "[uavs].count: must be an integer"),
        (
            _broken("start = [\n    10.0,", "start = [\n    70.0,"),
            "[uavs].start: [70.0, 50.0, 5.57] lies inside threat 1",
        ),
        (
            _broken(
                "start = [\n    10.0,\n    50.0,\n    5.57,",
                "start = [\n    10.0,\n    50.0,\n    0.2,",
            ),
            "[uavs].start: [10.0, 50.0, 0.2] lies below the terrain",
        ),
        (
            _broken("goal = [\n    130.0,", "goal = [\n    160.0,"),
            "[uavs].goal: [160.0, 10.0, 6.38] lies outside the space",
        ),
        (_broken('kind = "peaks"', 'kind = "fractal"'), "[terrain].kind: must be one of"),
        (
            _broken("dimension = 30", "dimension = 31"),
            "[planner].dimension: must be a multiple of 3",
        ),
        ("name = ", "not valid TOML"),
    ],
)
def test_malformed_names_the_field(text: str, expected: str) -> None:
    with pytest.raises(ScenarioError) as info:
        loads_scenario(text, origin="bad.toml")
    message = str(info.value)
    assert message.startswith("bad.toml: ")
    assert expected in message


def test_cli_reports_bad_file_without_traceback(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(_broken("radius = 13.0", "radius = -1.0"))
    proc = subprocess.run(
        [sys.executable, "-m", "mission", "scenario", "show", str(path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "[[threats]][0].radius: must be positive" in proc.stderr


def test_heightmap_terrain(tmp_path: Path) -> None:
    s = load_scenario("paper:static-1")
    _xs, _ys, z = s.terrain_model().sample_grid(150.0, 100.0, 1.0)
    np.save(tmp_path / "ground.npy", z - 0.5)
    text = STATIC_1.replace(
        STATIC_1[STATIC_1.index("[terrain]") : STATIC_1.index("[[threats]]")],
        '[terrain]\nkind = "heightmap"\nfile = "ground.npy"\ncell = 1.0\nbase = 0.5\n\n',
    )
    (tmp_path / "hm.toml").write_text(text)
    hm = load_scenario(tmp_path / "hm.toml")
    pts = np.random.default_rng(0).uniform([0, 0], [150, 100], size=(500, 2))
    exact = s.terrain_model().height(pts[:, 0], pts[:, 1])
    approx = hm.terrain_model().height(pts[:, 0], pts[:, 1])
    assert np.max(np.abs(exact - approx)) < 0.1
    assert loads_scenario(hm.to_toml(), source_dir=tmp_path) == hm


def test_heightmap_missing_file_names_field(tmp_path: Path) -> None:
    text = STATIC_1.replace(
        STATIC_1[STATIC_1.index("[terrain]") : STATIC_1.index("[[threats]]")],
        '[terrain]\nkind = "heightmap"\nfile = "absent.npy"\ncell = 1.0\n\n',
    )
    with pytest.raises(
        ScenarioError, match=r"\[terrain\].file: heightmap file .*absent.npy does not exist"
    ):
        loads_scenario(text, origin="hm.toml", source_dir=tmp_path)
