"""Vehicles of the fleet that take off or land, without sockets: the others judge one that lands
on where it lands (straight to its goal, then over it) and one that takes off on its climb to
the start of its route and the route on, like a vehicle on its plan; neither gives way.
Judged at constant velocity instead, their reach (the separation plus the local margin, 3.5
units) covers the neighbouring points of the demo's start and goal rings (3 units apart), and
a neighbour there dodges around its own goal or start until the landing or take-off is over."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from companion.avoidance import AvoidanceParams, Phase
from companion.connection import MavlinkConnection
from companion.dialect import mavlink
from companion.fleet_flight import FleetFlight
from companion.fleet_setup import VehicleMission
from companion.items import GeoPoint
from companion.vehicle import Vehicle
from tests.companion.test_fleet_flight import FRAME, HOME, heartbeat
from tests.companion.test_remote_fleet import offline_bridge

GOAL_1 = np.array([50.0, 50.0, 10.0])


def _position(sysid: int, t_s: float, p: np.ndarray, v: np.ndarray) -> mavlink.MAVLink_message:
    lat, lon, alt = FRAME.to_geodetic(np.asarray(p, dtype=float))
    msg = mavlink.MAVLink_global_position_int_message(
        int(t_s * 1000), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
        round((alt - HOME.alt_m) * 1000), round(v[1] * 100), round(v[0] * 100),
        round(-v[2] * 100), 9000,
    )  # fmt: skip
    msg.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1))
    return msg


def _flight(routes: dict[int, np.ndarray]) -> FleetFlight:
    conn = MavlinkConnection("udpin://127.0.0.1:0")
    vehicles = [Vehicle(heartbeat(s), 0.0) for s in routes]
    home = GeoPoint(HOME.lat, HOME.lon, HOME.alt_m)
    px4 = mavlink.MAV_AUTOPILOT_PX4
    missions = [VehicleMission(s, s, px4, r, (), home, 10.0, r, 0.0) for s, r in routes.items()]
    return FleetFlight(
        conn, vehicles, missions, frame=FRAME,
        params=AvoidanceParams(speed=1.7, separation=2.0), world=None, obstacle_radius=4.0,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("lander", "lane_y", "lander_z", "sink", "avoids"),
    [
        (1, 53.0, 10.0, 0.0, False),  # its goal 3 units from the lander: not a threat
        (2, 53.0, 10.0, 0.0, False),  # the same with the lander of lower priority
        (2, 51.8, 10.0, 0.0, True),  # 1.8 units: a lander of lower priority does not give way
        (2, 51.8, 6.5, -0.6, False),  # ... but it is sinking, already 3.5 units below
    ],
)
def test_a_landing_vehicle_is_judged_on_where_it_lands(
    lander: int, lane_y: float, lander_z: float, sink: float, avoids: bool
) -> None:
    approacher = 3 - lander
    routes = {
        lander: np.array([[0.0, 50.0, 10.0], GOAL_1]),
        approacher: np.array([[38.0, lane_y, 10.0], [50.0, lane_y, 10.0]]),
    }

    async def main() -> None:
        flight = _flight(routes)
        for s in routes:
            flight.handle(heartbeat(s))
        east = np.array([1.7, 0.0, 0.0])
        # The lander reaches its goal (its supervisor is done) while the other still stands
        # on the ground below the start of its route; then the lander hovers or sinks over its
        # goal and the other cruises east to its goal beside the lander's.
        for k, x in enumerate(np.arange(0.0, 50.01, 1.7)):
            t = 10.0 + k
            flight.handle(_position(approacher, t, [38.0, lane_y, 0.2], np.zeros(3)))
            flight.handle(_position(lander, t, [x, 50.0, 10.0], east))
            flight.decide()
        assert flight.supervisors[lander].phase is Phase.DONE
        assert not flight.tracks[approacher].airborne
        sup = flight.supervisors[approacher]
        for k in range(15):
            t2 = t + 1.0 + 0.5 * k
            z = lander_z + sink * 0.5 * k
            flight.handle(_position(lander, t2, [50.0, 50.0, z], [0.0, 0.0, sink]))
            here = [min(38.0 + 0.85 * k, 50.0), lane_y, 10.0]
            flight.handle(_position(approacher, t2, here, east))
            flight.decide()
            assert flight.tracks[lander].airborne
            if sup.phase is not Phase.FOLLOW:
                break
        assert (sup.phase is Phase.AVOIDING) is avoids
        if avoids:
            assert sup.episodes[0].reason == f"uav {lander}"
        await flight.close()

    asyncio.run(main())


@pytest.mark.parametrize(
    ("lane_y", "avoids"),
    [
        (53.0, False),  # it climbs 3 units beside the route, then flies parallel: no threat
        (51.5, True),  # its route runs 1.5 units from ours: it does not give way
    ],
)
def test_a_vehicle_taking_off_is_judged_on_its_climb_and_route(lane_y: float, avoids) -> None:
    # Vehicle 1 cruises east along y = 50 from x = 0; vehicle 2 (lower priority) climbs at
    # 1 unit/s to the start of its route at (5, lane_y, 10) just as vehicle 1 passes. At
    # constant velocity it would rise into vehicle 1's way (3.2 units at the pass, inside the
    # 3.5-unit reach); on its climb and route it is 3 units beside it.
    routes = {
        1: np.array([[0.0, 50.0, 10.0], [50.0, 50.0, 10.0]]),
        2: np.array([[5.0, lane_y, 10.0], [50.0, lane_y, 10.0]]),
    }

    async def main() -> None:
        flight = _flight(routes)
        for s in routes:
            flight.handle(heartbeat(s))
        east, up = np.array([1.7, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
        sup = flight.supervisors[1]
        for k in range(6):
            t = 10.0 + 0.5 * k
            flight.handle(_position(1, t, [0.85 * k, 50.0, 10.0], east))
            flight.handle(_position(2, t, [5.0, lane_y, 6.0 + 0.5 * k], up))
            flight.decide()
            assert flight.supervisors[2].phase is Phase.WAITING and flight.tracks[2].airborne
            if sup.phase is not Phase.FOLLOW:
                break
        assert (sup.phase is Phase.AVOIDING) is avoids
        if avoids:
            assert sup.episodes[0].reason == "uav 2"
        await flight.close()

    asyncio.run(main())


def test_other_companions_hear_a_take_off_and_a_landing_as_tracks_without_a_rank() -> None:
    """What the MQTT bridge publishes for a vehicle taking off (its climb to the route, then
    the route) and for one landing (straight to its goal, sinking): the same tracks this
    companion judges them on, without a right-of-way rank, so the receivers give way."""
    routes = {
        1: np.array([[0.0, 50.0, 10.0], GOAL_1]),
        2: np.array([[5.0, 53.0, 10.0], [50.0, 53.0, 10.0]]),
    }

    async def main() -> None:
        flight = _flight(routes)
        bridge = offline_bridge(flight)
        for s in routes:
            flight.handle(heartbeat(s))
        east, up = np.array([1.7, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
        for k in range(4):
            t = 10.0 + 0.5 * k
            flight.handle(_position(1, t, [0.85 * k, 50.0, 10.0], east))
            flight.handle(_position(2, t, [5.0, 53.0, 6.0 + 0.5 * k], up))
            flight.decide()
        assert flight.supervisors[1].phase is Phase.FOLLOW
        assert flight.supervisors[2].phase is Phase.WAITING
        states = {s.vehicle_id: s for s in bridge.vehicle_states()}
        assert states["uav1"].priority == 1 and states["uav2"].priority is None
        climb = states["uav2"].trajectory
        np.testing.assert_allclose(climb[0, 1:], states["uav2"].position)
        assert np.all(np.diff(climb[:, 0]) > 0)
        # up to the start of its route at the cruise speed (2.5 units), then east along it
        np.testing.assert_allclose(climb[1, 1:], routes[2][0], atol=1e-6)
        assert climb[1, 0] == pytest.approx(2.5 / 1.7, abs=0.05)
        assert climb[-1, 1] > 40.0 and np.allclose(climb[1:, 2:], [53.0, 10.0])

        for k, x in enumerate(np.arange(3.4, 50.01, 1.7)):
            t = 12.0 + k
            flight.handle(_position(1, t, [x, 50.0, 10.0], east))
            flight.handle(_position(2, t, [5.0 + 0.6 * k, 53.0, 10.0], 0.6 * east))
            flight.decide()
            assert flight.supervisors[2].phase is Phase.FOLLOW
        flight.handle(_position(1, t + 1.0, [50.0, 50.0, 9.0], [0.0, 0.0, -0.5]))
        flight.decide()
        assert flight.supervisors[1].phase is Phase.DONE
        states = {s.vehicle_id: s for s in bridge.vehicle_states()}
        assert states["uav1"].priority is None and states["uav2"].priority == 2
        down = states["uav1"].trajectory
        np.testing.assert_allclose(down[-1, 1:3], GOAL_1[:2], atol=1e-6)
        assert down[-1, 3] < 9.0 - 0.5 * 0.9 * down[-1, 0]  # sinking at its reported rate
        await flight.close()

    asyncio.run(main())
