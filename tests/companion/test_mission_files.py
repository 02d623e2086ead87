"""Mission files: hand-written golden .plan, .waypoints and plan.json files, round trips, content
detection and one clear error per malformed file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.items import GeoPoint, Mission, MissionItem, from_wire, to_wire
from companion.mission_files import (
    parse_mission_text,
    qgc_plan_dict,
    read_mission_file,
    waypoints_text,
    write_mission_file,
)
from companion.plan_file import MissionFileError, plan_uav
from mission.planning import Plan

DATA = Path(__file__).parent / "data"
REL = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = math.nan

EXPECTED = Mission(
    (
        MissionItem(22, REL, 0, 0, 0, NAN, 473977420, 85455940, 15.0),
        MissionItem(178, mav2.MAV_FRAME_MISSION, 1, 5, -1, 0, 0, 0, 0.0),
        MissionItem(16, REL, 0, 0, 0, NAN, 473987420, 85465940, 20.5),
        MissionItem(
            16,
            mav2.MAV_FRAME_GLOBAL_INT,
            2.5,
            1,
            0,
            90,
            473992011,
            -85470001,
            530.25,
            autocontinue=False,
        ),
        MissionItem(21, REL, 0, 0, 0, NAN, 473987420, 85465940, 0.0),
    ),
    GeoPoint(47.397742, 8.545594, 488.0),
)


def test_golden_plan_reads_as_expected():
    m = read_mission_file(DATA / "golden.plan")
    assert m == EXPECTED


def test_golden_waypoints_reads_as_expected():
    m = read_mission_file(DATA / "golden.waypoints")
    assert m == EXPECTED


def test_item_equality_treats_nan_as_equal_and_rounds_to_float32():
    a = MissionItem(16, REL, 0.1, 0, 0, NAN, 1, 2, 3.3)
    b = MissionItem(16, REL, float(np.float32(0.1)), 0, 0, NAN, 1, 2, 3.3)
    assert a == b and a.param1 == float(np.float32(0.1))
    assert a != MissionItem(16, REL, 0.1, 0, 0, 0.0, 1, 2, 3.3)


@pytest.mark.parametrize("suffix", [".plan", ".waypoints", ".txt"])
def test_write_then_read_round_trips(tmp_path, suffix):
    out = tmp_path / f"m{suffix}"
    fmt = write_mission_file(out, EXPECTED)
    assert fmt == ("plan" if suffix == ".plan" else "waypoints")
    assert read_mission_file(out) == EXPECTED


def test_written_plan_follows_the_qgc_format():
    data = qgc_plan_dict(EXPECTED, autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert data["fileType"] == "Plan" and data["version"] == 1
    assert data["mission"]["version"] == 2 and data["mission"]["firmwareType"] == 3
    assert data["geoFence"]["version"] == 2 and data["rallyPoints"]["version"] == 2
    first = data["mission"]["items"][0]
    assert first == {
        "autoContinue": True,
        "command": 22,
        "doJumpId": 1,
        "frame": 3,  # QGroundControl writes the float frame; the wire uses its _INT twin
        "params": [0.0, 0.0, 0.0, None, 47.397742, 8.545594, 15.0],
        "type": "SimpleItem",
    }
    assert data["mission"]["plannedHomePosition"] == [47.397742, 8.545594, 488.0]
    json.dumps(data, allow_nan=False)  # strict JSON: NaN became null


def test_written_waypoints_follow_qgc_wpl_110():
    lines = waypoints_text(EXPECTED).splitlines()
    assert lines[0] == "QGC WPL 110"
    home = lines[1].split("\t")
    assert home[:4] == ["0", "1", "0", "16"] and home[8:10] == ["47.3977420", "8.5455940"]
    row = lines[2].split("\t")
    assert len(row) == 12 and row[:4] == ["1", "0", "3", "22"] and row[7] == "nan"
    assert len(lines) == 1 + 1 + len(EXPECTED.items)


def test_format_is_detected_by_content_not_name(tmp_path):
    disguised = tmp_path / "mission.txt"
    disguised.write_text((DATA / "golden.plan").read_text())
    assert read_mission_file(disguised) == EXPECTED
    plan = tmp_path / "fleet.plan"
    plan.write_text((DATA / "golden-plan.json").read_text())
    assert isinstance(read_mission_file(plan), Plan)


def test_golden_plan_json():
    plan = read_mission_file(DATA / "golden-plan.json")
    assert isinstance(plan, Plan)
    assert plan.scenario.name == "Small test world" and plan.scenario.unit_m == 10.0
    assert plan.algorithm == "hho-pd" and plan.seed == 7
    (uav,) = plan.uavs
    assert uav.id == 1 and uav.waypoints.shape == (4, 3) and uav.trajectory.shape == (7, 3)
    np.testing.assert_array_equal(uav.waypoints[-1], [90.0, 90.0, 4.0])
    with pytest.raises(MissionFileError, match="no UAV 3"):
        plan_uav(plan, 3)


def _edited(name: str, **changes) -> str:
    """The golden file ``name`` with ``a__b__0__c=value`` set (``None`` deletes the key)."""
    data = json.loads((DATA / name).read_text())
    for dotted, value in changes.items():
        target = data
        keys = dotted.split("__")
        for k in keys[:-1]:
            target = target[int(k)] if isinstance(target, list) else target[k]
        last = int(keys[-1]) if isinstance(target, list) else keys[-1]
        if value is None:
            del target[last]
        else:
            target[last] = value
    return json.dumps(data)


def _plan_json(**changes) -> str:
    return _edited("golden-plan.json", **changes)


def _plan_file(**changes) -> str:
    return _edited("golden.plan", **changes)


WPL = (DATA / "golden.waypoints").read_text()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "the file is empty"),
        ("hello", "not a mission file"),
        ("{", "not valid JSON"),
        ('{"a": 1}', "neither a QGroundControl plan"),
        (_plan_file(version=2), "version: only QGroundControl plan version 1"),
        (_plan_file(mission__version=1), "mission.version: only version 2"),
        (
            _plan_file(mission__items__1__type="ComplexItem"),
            r"mission.items\[1\]: type 'ComplexItem' is not supported",
        ),
        (
            _plan_file(mission__items__2__params=[0, 0, 0]),
            r"mission.items\[2\].params: must be a list of 7",
        ),
        (_plan_file(mission__items__0__frame="3"), r"mission.items\[0\].frame: must be an integer"),
        (
            _plan_file(mission__items__0__params=[0, 0, 0, 0, 95.0, 8.5, 10]),
            r"mission.items\[0\]: x: latitude 95 deg outside",
        ),
        (_plan_file(mission__plannedHomePosition=[1, 2]), "plannedHomePosition: must be"),
        (WPL.replace("QGC WPL 110", "QGC WPL 100"), "expected the header 'QGC WPL 110'"),
        (WPL.replace("\t1\n2\t", "\n2\t", 1), "expected 12 tab-separated fields, got 11"),
        (WPL.replace("\n3\t", "\n7\t"), "index 7 out of sequence"),
        (WPL.replace("20.5", "high"), "fields must be numbers"),
        (_plan_json(uavs=[]), "uavs: the plan has no UAVs"),
        (_plan_json(uavs={}), "uavs: expected a list of UAV plans"),
        (_plan_json(uavs__0__times=None), r"uavs\[0\].times: missing required field"),
        (_plan_json(uavs__0__id="one"), r"uavs\[0\].id: malformed: invalid literal"),
        (_plan_json(uavs__0__margins={}), r"uavs\[0\].margins: malformed: missing key 'terrain'"),
        (_plan_json(seed="x"), "seed: malformed"),
        (_plan_json(uavs__0__id=0), r"uavs\[0\].id: must be a positive integer"),
        (
            _plan_json(uavs__0__waypoints=[[1, 2, 3]]),
            r"uavs\[0\].waypoints: needs at least 2 points",
        ),
        (
            _plan_json(uavs__0__waypoints=[[1, 2], [3, 4]]),
            r"uavs\[0\].waypoints: malformed: expected a list of \[x, y, z\] points",
        ),
        (
            _plan_json(uavs=json.loads(_plan_json())["uavs"] * 2),
            r"uavs\[1\].id: UAV 1 appears twice",
        ),
        (_plan_json(scenario__unit_m=-1), r"scenario: unit_m: must be positive"),
        (_plan_json(scenario=None), "scenario: missing required field"),
    ],
)
def test_malformed_files_fail_with_one_clear_error(text, message):
    with pytest.raises(MissionFileError, match=message):
        parse_mission_text(text, origin="bad.file")


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(MissionFileError, match="no such file"):
        read_mission_file(tmp_path / "nope.plan")
    with pytest.raises(MissionFileError, match="is a directory"):
        read_mission_file(tmp_path)


def test_writing_needs_a_known_extension_and_never_half_replaces(tmp_path):
    with pytest.raises(MissionFileError, match="cannot tell the format"):
        write_mission_file(tmp_path / "m.json", EXPECTED)
    with pytest.raises(MissionFileError, match="cannot write"):
        write_mission_file(tmp_path / "missing-dir" / "m.plan", EXPECTED)
    existing = tmp_path / "keep.plan"
    write_mission_file(existing, EXPECTED)
    before = existing.read_text()
    assert list(tmp_path.glob(".*.tmp")) == []
    write_mission_file(existing, Mission(EXPECTED.items[:2], EXPECTED.home))
    assert (
        existing.read_text() != before and read_mission_file(existing).items == EXPECTED.items[:2]
    )


def test_ardupilot_stores_home_as_item_zero():
    ap = mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
    vehicle_home = GeoPoint(47.0, 8.0, 400.0)
    wire = to_wire(EXPECTED, ap, vehicle_home)
    assert len(wire) == len(EXPECTED.items) + 1
    assert (wire[0].command, wire[0].x, wire[0].y, wire[0].z) == (16, 470000000, 80000000, 400.0)
    back = from_wire(wire, ap)
    assert back.items == EXPECTED.items and back.home == vehicle_home
    px4 = mav2.MAV_AUTOPILOT_PX4
    assert to_wire(EXPECTED, px4) == list(EXPECTED.items)
    assert from_wire(list(EXPECTED.items), px4, vehicle_home) == Mission(
        EXPECTED.items, vehicle_home
    )
