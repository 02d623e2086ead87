"""Geodesy round trip and the fleet's spawn/landing spread."""

from __future__ import annotations

import itertools

import numpy as np

from mission.fleet import SPREAD_FACTOR, landing_points, spawn_points
from mission.geo import enu_to_geodetic, geodetic_to_enu
from mission.scenario import load_scenario


def test_enu_geodetic_round_trip_and_scale() -> None:
    s = load_scenario("paper:static-1")
    pts = np.array([[0.0, 0.0, 0.0], [10.0, 50.0, 5.57], [150.0, 100.0, 20.0]])
    lla = enu_to_geodetic(pts, s.home, unit_m=1.0)
    assert np.allclose(lla[0], [s.home.lat, s.home.lon, s.home.alt_m])
    # 100 m north is about 0.0009 degrees of latitude.
    assert abs((lla[2, 0] - s.home.lat) * 111_200 - 100.0) < 1.0
    assert np.allclose(geodetic_to_enu(lla, s.home, unit_m=1.0), pts, atol=1e-6)


def test_spawn_points_spread_and_valid() -> None:
    s = load_scenario("paper:static-1").with_uav_count(6)
    for pts in (spawn_points(s), landing_points(s)):
        assert pts.shape == (6, 3)
        for a, b in itertools.combinations(pts, 2):
            assert np.linalg.norm(a - b) >= SPREAD_FACTOR * s.uavs.separation - 1e-9
        assert np.all(s.space.contains(pts))
        ground = s.terrain_model().height(pts[:, 0], pts[:, 1])
        assert np.all(pts[:, 2] - ground >= s.constraints.min_clearance)
    single = load_scenario("paper:static-1")
    assert np.allclose(spawn_points(single), [single.uavs.start[0]])
