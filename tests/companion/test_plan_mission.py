"""Plans become missions: resampling legs against the constraints, item layout and altitudes,
and validation that refuses bad missions before anything is sent."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.items import GeoPoint
from companion.plan_file import load_plan_file, plan_uav
from companion.plan_mission import (
    MissionOptions,
    MissionValidationError,
    ground_home,
    item_positions,
    planned_route,
    route_to_mission,
    validate_mission,
    validate_route,
)
from companion.route import check_legs, resample_route
from mission.geo import enu_to_geodetic

DATA = Path(__file__).parent / "data"
PLAN = load_plan_file(DATA / "golden-plan.json")
S = PLAN.scenario
UAV = plan_uav(PLAN, 1)


def test_check_legs_finds_each_kind_of_violation():
    pts = np.array(
        [
            [10.0, 10.0, 3.0],
            [90.0, 90.0, 4.0],  # straight over the hill at (50, 50): too low
            [90.0, 90.0, 25.0],  # above the space
            [45.0, 15.0, 3.0],  # into the radar at (50, 15)
        ]
    )
    r = check_legs(S, pts)
    assert not r.ok.any()
    assert r.min_clearance[0] < 0  # through the hill
    assert r.outside[1] and r.outside[2]
    assert r.threat[2] == 0 and r.threat_depth[2] > 0
    steep = check_legs(S, np.array([[10.0, 10.0, 3.0], [10.5, 10.0, 9.0]]))
    assert steep.too_steep[0]  # 85 degrees against a 60 degree limit


def test_resampling_inserts_trajectory_points_only_where_a_leg_breaks_a_constraint():
    waypoints = np.array([[10.0, 10.0, 3.0], [90.0, 90.0, 4.0]])
    t = np.linspace(0.0, 1.0, 81)[:, None]
    line = waypoints[0] + t * (waypoints[1] - waypoints[0])
    hill = S.terrain_model().height(line[:, 0], line[:, 1])
    trajectory = line.copy()
    trajectory[:, 2] = np.maximum(line[:, 2], hill + 2.5)  # climbs over the hill
    assert not check_legs(S, waypoints).ok[0]
    route = resample_route(S, waypoints, trajectory, max_deviation=None)
    assert 2 < len(route) < len(trajectory)
    np.testing.assert_array_equal(route[0], waypoints[0])
    np.testing.assert_array_equal(route[-1], waypoints[-1])
    assert check_legs(S, route).ok.all()
    # every inserted point comes from the trajectory
    d = np.linalg.norm(route[:, None, :] - trajectory[None, :, :], axis=2).min(axis=1)
    assert d.max() < 1e-9


def test_resampling_keeps_good_legs_and_limits_deviation():
    assert len(resample_route(S, UAV.waypoints, UAV.trajectory, max_deviation=None)) == 4
    route = resample_route(S, UAV.waypoints, UAV.trajectory, max_deviation=0.5)
    # (55, 45, 12) strays 4+ units from the leg (40,30,6)-(70,60,8); midpoints on the legs do not
    np.testing.assert_array_equal(
        route,
        [
            UAV.waypoints[0],
            UAV.waypoints[1],
            [55.0, 45.0, 12.0],
            UAV.waypoints[2],
            UAV.waypoints[3],
        ],
    )
    np.testing.assert_array_equal(
        planned_route(S, UAV), route
    )  # default: a quarter of the separation
    assert len(resample_route(S, UAV.waypoints, None)) == 4


def test_mission_layout_and_relative_altitudes():
    route = planned_route(S, UAV)
    home = ground_home(S, route[0], S.unit_m)
    m = route_to_mission(S, route, vehicle_home=home)
    cmds = [it.command for it in m.items]
    assert cmds == [
        mav2.MAV_CMD_NAV_TAKEOFF,
        mav2.MAV_CMD_DO_CHANGE_SPEED,
        *[mav2.MAV_CMD_NAV_WAYPOINT] * (len(route) - 1),
        mav2.MAV_CMD_NAV_LAND,
    ]
    speed = m.items[1]
    assert (speed.frame, speed.param1, speed.param2) == (
        mav2.MAV_FRAME_MISSION,
        1.0,
        5.0,
    )  # 0.5 units/s * 10 m
    lla = enu_to_geodetic(route, S.home, S.unit_m)
    takeoff, last_wp, land = m.items[0], m.items[-2], m.items[-1]
    assert takeoff.frame == mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert (takeoff.x, takeoff.y) == (round(lla[0, 0] * 1e7), round(lla[0, 1] * 1e7))
    assert takeoff.z == pytest.approx(30.0, abs=1e-3)  # 3 units above ground at 10 m/unit
    assert last_wp.z == pytest.approx(lla[-1, 2] - home.alt_m, abs=1e-3)
    assert (land.x, land.y) == (last_wp.x, last_wp.y)
    assert m.home == home
    back = item_positions(m, S, unit_m=S.unit_m, vehicle_home=home)
    positions = np.array([p.enu for p in back])
    np.testing.assert_allclose(positions[:-1], route, atol=2e-3)  # degE7 and float32 rounding


def test_unit_override_and_other_altitude_frames():
    route = planned_route(S, UAV)
    home = ground_home(S, route[0], 1.0)
    m1 = route_to_mission(S, route, vehicle_home=home, options=MissionOptions(unit_m=1.0))
    assert m1.items[0].z == pytest.approx(3.0, abs=1e-3) and m1.items[1].param2 == pytest.approx(
        0.5
    )
    amsl = route_to_mission(
        S, route, vehicle_home=None, options=MissionOptions(altitude_frame="amsl")
    )
    assert amsl.items[0].frame == mav2.MAV_FRAME_GLOBAL_INT and amsl.items[0].z == pytest.approx(
        488.0 + 30.0, abs=1e-2
    )
    ter = route_to_mission(
        S, route, vehicle_home=None, options=MissionOptions(altitude_frame="terrain")
    )
    assert ter.items[0].frame == mav2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    ground = S.terrain_model().height(route[2, 0], route[2, 1])
    assert ter.items[3].z == pytest.approx((route[2, 2] - ground) * 10.0, abs=1e-3)
    for m in (amsl, ter):
        validate_mission(m, S, unit_m=S.unit_m, vehicle_home=None)
    with pytest.raises(ValueError, match="altitude_frame"):
        MissionOptions(altitude_frame="agl")


def test_a_good_plan_validates():
    route = planned_route(S, UAV)
    validate_route(S, route)
    home = ground_home(S, route[0], S.unit_m)
    validate_mission(
        route_to_mission(S, route, vehicle_home=home), S, unit_m=S.unit_m, vehicle_home=home
    )


@pytest.mark.parametrize(
    ("waypoints", "message"),
    [
        (
            [[10, 10, 3], [50, 15, 4], [90, 90, 4]],
            "item 2 (waypoint at ENU (50.000, 15.000, 4.000)) lies inside threat 0",
        ),
        (
            [[10, 10, 3], [30, 30, 1.0], [90, 90, 4]],
            "is 0.997 units above the terrain, below the clearance 2",
        ),
        ([[10, 10, 3], [30, 120, 5], [90, 90, 4]], "lies outside the space"),
        ([[10, 10, 3], [90, 90, 4]], "leg from item 0 to item 2 comes"),
        ([[10, 10, 3], [38, 40, 9], [50, 15, 13], [90, 90, 12]], "land"),
    ],
)
def test_bad_routes_are_refused_with_the_reason(waypoints, message):
    route = np.asarray(waypoints, dtype=float)
    if message == "land":
        route[-1] = [50.0, 15.0, 9.0]  # above the radar, outside its 8-unit hemisphere
        message = "the descent at item 5 passes through threat 0"
    with pytest.raises(
        MissionValidationError, match=message.replace("(", r"\(").replace(")", r"\)")
    ) as err:
        validate_route(S, route)
    assert err.value.problems


def test_relative_altitudes_are_checked_against_the_vehicles_real_home():
    route = planned_route(S, UAV)
    true_home = ground_home(S, route[0], S.unit_m)
    m = route_to_mission(S, route, vehicle_home=true_home)
    validate_mission(m, S, unit_m=S.unit_m, vehicle_home=true_home)
    sunk = dataclasses.replace(true_home, alt_m=true_home.alt_m - 25.0)
    with pytest.raises(MissionValidationError, match="below the clearance"):
        validate_mission(m, S, unit_m=S.unit_m, vehicle_home=sunk)
    with pytest.raises(MissionValidationError, match="home altitude is unknown"):
        validate_mission(m, S, unit_m=S.unit_m, vehicle_home=None)


def test_error_message_lists_a_few_problems_and_counts_the_rest():
    route = np.array(
        [[10.0, 10.0, 3.0]] + [[20.0 + k, 20.0, 0.5] for k in range(10)] + [[90.0, 90.0, 4.0]]
    )
    with pytest.raises(MissionValidationError) as err:
        validate_route(S, route)
    assert len(err.value.problems) > 10 and "more" in str(err.value)


def test_planned_uav_without_resampling_uses_waypoints():
    np.testing.assert_array_equal(
        planned_route(S, UAV, MissionOptions(resample=False)), UAV.waypoints
    )
    assert GeoPoint(1.0, 2.0, 3.0).alt_m == 3.0
