"""The fleet's message handling without sockets: telemetry syncs the clock and puts the vehicle
on its route; an observation from any source (here as an MQTT feed would hand it over) starts an
episode at once, and the first setpoint goes out in the same call."""

from __future__ import annotations

import asyncio

import numpy as np

from companion.avoidance import AvoidanceParams, Phase
from companion.connection import MavlinkConnection
from companion.dialect import mavlink
from companion.fleet_flight import FleetFlight
from companion.fleet_setup import VehicleMission
from companion.items import GeoPoint
from companion.local_frame import LocalFrame
from companion.tracker import Observation
from companion.vehicle import Vehicle
from mission.scenario import Home

HOME = Home(47.397742, 8.545594, 488.0)
FRAME = LocalFrame(HOME, unit_m=1.0)
ROUTE = np.array([[0.0, 50.0, 10.0], [100.0, 50.0, 10.0], [200.0, 50.0, 10.0]])


def heartbeat(sysid: int = 1) -> mavlink.MAVLink_message:
    """An armed PX4 vehicle's HEARTBEAT in a mission (AUTO.MISSION)."""
    hb = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR,
        mavlink.MAV_AUTOPILOT_PX4,
        mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        (4 << 16) | (4 << 24),
        mavlink.MAV_STATE_ACTIVE,
        3,
    )
    hb.pack(mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1))
    return hb


def _vehicle() -> tuple[Vehicle, mavlink.MAVLink_message]:
    hb = heartbeat()
    return Vehicle(hb, 0.0), hb


def _position(t_s: float, x: float) -> mavlink.MAVLink_message:
    lat, lon, alt = FRAME.to_geodetic(np.array([x, 50.0, 10.0]))
    msg = mavlink.MAVLink_global_position_int_message(
        int(t_s * 1000), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
        round((alt - HOME.alt_m) * 1000), 0, 170, 0, 9000,
    )  # fmt: skip
    msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    return msg


def make_flight(uav_id: int = 1) -> tuple[FleetFlight, mavlink.MAVLink_message]:
    """One PX4 vehicle flying ``ROUTE`` as planned UAV ``uav_id``, on a connection that is never
    opened (nothing is sent); and its HEARTBEAT."""
    conn = MavlinkConnection("udpin://127.0.0.1:0")
    vehicle, heartbeat = _vehicle()
    mission = VehicleMission(
        sysid=1, uav_id=uav_id, autopilot=vehicle.autopilot, route=ROUTE, wire=(),
        home=GeoPoint(HOME.lat, HOME.lon, HOME.alt_m), takeoff_alt_m=10.0,
        trajectory=ROUTE, departure_s=0.0,
    )  # fmt: skip
    flight = FleetFlight(
        conn, [vehicle], [mission], frame=FRAME,
        params=AvoidanceParams(speed=1.7, separation=2.0), world=None, obstacle_radius=4.0,
    )  # fmt: skip
    return flight, heartbeat


def test_an_observation_from_any_source_starts_an_episode_at_once() -> None:
    async def main() -> FleetFlight:
        flight, heartbeat = make_flight()
        far = Observation("adsb:ABCDEF", "mqtt", 0.0, np.array([0.0, 0.0, 10.0]), np.zeros(3), 4.0)
        assert not flight.add_observation(far)  # no vehicle time yet: nothing to put on it
        flight.handle(heartbeat)
        for k in range(10):  # 1 s of telemetry flying east along the route
            flight.handle(_position(20.0 + 0.1 * k, 1.7 * 0.1 * k))
        flight.decide()
        assert flight.supervisors[1].phase is Phase.FOLLOW and flight.clock.synced
        now = flight.clock.now()
        ahead = Observation(
            "adsb:ABCDEF", "mqtt", now, np.array([20.0, 50.0, 10.0]), np.array([-3.0, 0, 0]), 4.0
        )
        assert flight.add_observation(ahead)
        assert flight.supervisors[1].phase is Phase.AVOIDING
        assert flight.links[1].setpoints_sent == 1  # the first setpoint, in the same call
        assert flight.supervisors[1].episodes[0].reason == "adsb:ABCDEF"
        assert flight.obstacle_sources["adsb:ABCDEF"] == {"mqtt"}
        await flight.close()
        return flight

    asyncio.run(main())
