"""ADSB_VEHICLE and OBSTACLE_DISTANCE become tracker observations in scenario ENU units.

The scans are built by the emulator's own sensor model (:mod:`simlink.sensors`), an independent
implementation of the same message."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.dialect import mavlink
from companion.local_frame import LocalFrame
from companion.obstacle_feeds import (
    RangeScanTracks,
    adsb_observation,
    adsb_track_id,
    cluster_sectors,
    scan_points,
)
from mission.scenario import Home
from simlink.sensors import obstacle_distance_message, range_scan

FRAME = LocalFrame(Home(47.397742, 8.545594, 488.0), unit_m=5.0)
FLAGS = (
    mavlink.ADSB_FLAGS_VALID_COORDS
    | mavlink.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink.ADSB_FLAGS_VALID_HEADING
    | mavlink.ADSB_FLAGS_VALID_VELOCITY
    | mavlink.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
)


def adsb(enu, *, heading_deg, speed_m_s, climb_m_s=0.0, flags=FLAGS, tslc=0, icao=0xC0FFE0):
    lat, lon, alt = FRAME.to_geodetic(np.asarray(enu, dtype=float))
    return mavlink.MAVLink_adsb_vehicle_message(
        icao,
        round(lat * 1e7),
        round(lon * 1e7),
        mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        round(alt * 1000),
        round(heading_deg * 100),
        round(speed_m_s * 100),
        round(climb_m_s * 100),
        b"OBST0",
        mavlink.ADSB_EMITTER_TYPE_UAV,
        tslc,
        flags,
        0,
    )


def test_adsb_report_becomes_an_enu_observation() -> None:
    msg = adsb([60.0, 40.0, 13.0], heading_deg=90.0, speed_m_s=15.0, climb_m_s=-1.0, tslc=1)
    obs = adsb_observation(msg, FRAME, radius=8.0, received_s=100.0)
    assert obs.track_id == "adsb:C0FFE0" == adsb_track_id(0xC0FFE0)
    assert obs.source == "adsb" and obs.radius == 8.0
    assert obs.time_s == 99.0  # seen tslc = 1 s before it was received
    assert np.allclose(obs.position, [60.0, 40.0, 13.0], atol=2e-3)  # degE7 / mm rounding
    assert np.allclose(obs.velocity, [3.0, 0.0, -0.2], atol=1e-9)  # m/s / 5 m per unit


def test_adsb_heading_north_and_missing_flags() -> None:
    north = adsb_observation(
        adsb([10.0, 10.0, 5.0], heading_deg=0.0, speed_m_s=10.0), FRAME, radius=1.0, received_s=0
    )
    assert np.allclose(north.velocity, [0.0, 2.0, 0.0], atol=1e-9)
    no_velocity = adsb(
        [10.0, 10.0, 5.0],
        heading_deg=45.0,
        speed_m_s=10.0,
        flags=mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE,
    )
    assert np.allclose(adsb_observation(no_velocity, FRAME, radius=1.0, received_s=0).velocity, 0)
    no_altitude = adsb(
        [10.0, 10.0, 5.0], heading_deg=0, speed_m_s=0, flags=mavlink.ADSB_FLAGS_VALID_COORDS
    )
    assert adsb_observation(no_altitude, FRAME, radius=1.0, received_s=0) is None


def scan(vehicle_m, heading, centers_m, radii_m, max_range_m=60.0):
    d = range_scan(
        np.asarray(vehicle_m), heading, np.asarray(centers_m), np.asarray(radii_m), max_range_m
    )
    return obstacle_distance_message(d, 0, max_range_m)


def test_scan_points_lie_on_the_obstacle() -> None:
    vehicle = np.array([100.0, 100.0, 30.0])  # metres
    center = np.array([120.0, 110.0, 30.0])
    msg = scan(vehicle, math.radians(30.0), [center], [6.0])
    idx, _, pts = scan_points(msg, vehicle / FRAME.unit_m, math.radians(30.0), FRAME)
    assert len(idx) >= 3
    # Hit points lie on the obstacle's surface (within the 5-degree sector width).
    d_m = np.linalg.norm(pts[:, :2] * FRAME.unit_m - center[:2], axis=1)
    assert np.all(np.abs(d_m - 6.0) < 2.0)


def test_cluster_wraps_around_north() -> None:
    idx = np.array([0, 1, 2, 30, 31, 70, 71])
    dist = np.array([5.0, 5.1, 5.2, 9.0, 9.1, 5.0, 4.9])
    groups = cluster_sectors(idx, dist, 72, jump=1.0)
    assert sorted(sorted(idx[g].tolist()) for g in groups) == [[0, 1, 2, 70, 71], [30, 31]]


def test_unknown_obstacle_becomes_a_range_track_with_a_velocity() -> None:
    tracks = RangeScanTracks(sysid=3)
    vehicle = np.array([100.0, 100.0, 30.0])
    out = []
    for k in range(6):  # the obstacle moves north at 2 units/s = 10 m/s, scanned at 5 Hz
        center = np.array([125.0, 100.0 + 10.0 * 0.2 * k, 30.0])
        out.append(
            tracks.observe(
                scan(vehicle, 0.0, [center], [7.0]),
                position=vehicle / FRAME.unit_m,
                heading_rad=0.0,
                frame=FRAME,
                known_centers=np.zeros((0, 3)),
                known_radii=np.zeros(0),
                time_s=0.2 * k,
            )
        )
    assert all(len(o) == 1 for o in out)
    ids = {o[0].track_id for o in out}
    assert ids == {"range:3:1"}  # one obstacle, tracked across scans
    last = out[-1][0]
    true_center = np.array([125.0, 110.0, 30.0]) / FRAME.unit_m
    assert np.linalg.norm(last.position[:2] - true_center[:2]) < 1.0  # units
    assert last.radius == pytest.approx(7.0 / FRAME.unit_m, rel=0.6)
    assert last.velocity[1] > 1.0 and abs(last.velocity[0]) < 0.5


def test_a_known_obstacle_or_vehicle_adds_nothing() -> None:
    tracks = RangeScanTracks(sysid=1)
    vehicle = np.array([100.0, 100.0, 30.0])
    # A sphere from ADS-B, centred above the scan plane: the scan sees its cross-section.
    center = np.array([130.0, 100.0, 45.0])
    msg = scan(vehicle, 0.0, [center], [20.0])
    out = tracks.observe(
        msg,
        position=vehicle / FRAME.unit_m,
        heading_rad=0.0,
        frame=FRAME,
        known_centers=center[None] / FRAME.unit_m,
        known_radii=np.array([20.0 / FRAME.unit_m]),
        time_s=0.0,
    )
    assert out == []
    empty = scan(vehicle, 0.0, np.zeros((0, 3)), np.zeros(0))
    assert (
        tracks.observe(
            empty,
            position=vehicle / FRAME.unit_m,
            heading_rad=0.0,
            frame=FRAME,
            known_centers=np.zeros((0, 3)),
            known_radii=np.zeros(0),
            time_s=0.0,
        )
        == []
    )
