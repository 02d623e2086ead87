"""How the fleet forecasts a vehicle that avoids, without sockets: the others avoid it both where
its setpoints take it (its intention for the next second) and where it is flying now (its
reported velocity). In the demo a vehicle avoiding obstacle 0 turned its setpoints by up to a
right angle every second while it lagged them by a second or more; judged on the setpoints
alone it looked as if it would pass, while it flew straight at a neighbour for four seconds."""

from __future__ import annotations

import asyncio

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.avoidance import Phase
from companion.protocols.modes import custom_mode_for
from companion.tracker import Observation
from tests.companion.test_fleet_flight import heartbeat
from tests.companion.test_fleet_landing import _flight, _position

EAST = np.array([1.7, 0.0, 0.0])
PX4 = mavlink.MAV_AUTOPILOT_PX4


def cruising_east():
    """A fleet flight of two vehicles after 1 s of both cruising east along their routes, 10
    units apart (vehicle 2 to the north)."""
    routes = {
        1: np.array([[0.0, 50.0, 10.0], [100.0, 50.0, 10.0]]),
        2: np.array([[0.0, 60.0, 10.0], [100.0, 60.0, 10.0]]),
    }
    flight = _flight(routes)
    for s in routes:
        flight.handle(heartbeat(s))
    for k in range(10):
        t = 20.0 + 0.1 * k
        for s, route in routes.items():
            flight.handle(_position(s, t, route[0] + EAST * (0.1 * k), EAST))
    flight.decide()
    return flight


def test_a_vehicle_that_avoids_is_avoided_where_it_heads_and_where_it_flies() -> None:
    async def main() -> None:
        flight = cruising_east()
        now = flight.clock.now()
        source = flight._obstacle_source(1)
        _, labels, _ = source(now)
        assert labels == ["uav 2"]  # following its plan: once
        ahead = Observation(
            "adsb:ABCDEF", "mqtt", now, np.array([8.0, 60.0, 10.0]), np.array([-3.0, 0, 0]), 4.0
        )
        flight.add_observation(ahead)
        sup = flight.supervisors[2]
        assert sup.phase is Phase.AVOIDING
        found, labels, futures = source(now)  # the same time: nothing cached from before
        fleet = [i for i, label in enumerate(labels) if label == "uav 2"]
        assert len(fleet) == 2 and all(i not in futures for i in fleet)
        track = flight.tracks[2]
        np.testing.assert_allclose(found.positions[fleet[0]], found.positions[fleet[1]])
        np.testing.assert_allclose(found.velocities[fleet[0]], sup.setpoint_velocity(now))
        np.testing.assert_allclose(found.velocities[fleet[1]], track.velocity)
        assert not np.allclose(found.velocities[fleet[0]], found.velocities[fleet[1]])
        # Vehicle 2 is not its own obstacle, in either form.
        _, own, _ = flight._obstacle_source(2)(now)
        assert "uav 2" not in own and own.count("uav 1") == 1
        await flight.close()

    asyncio.run(main())


def mode_heartbeat(sysid: int, mode: str):
    """A PX4 HEARTBEAT of vehicle ``sysid`` showing ``mode``."""
    hb = heartbeat(sysid)
    hb.custom_mode = custom_mode_for(PX4, mode)
    return hb


def test_a_vehicle_a_pilot_took_is_avoided_at_constant_velocity_and_gives_way_to_nobody() -> None:
    async def main() -> None:
        flight = cruising_east()
        source = flight._obstacle_source(1)
        now = flight.clock.now()
        _, labels, futures = source(now)
        (k,) = [i for i, label in enumerate(labels) if label == "uav 2"]
        assert futures[k] is None  # on its plan, vehicle 2 gives way to vehicle 1
        ahead = Observation(
            "adsb:ABCDEF", "mqtt", now, np.array([8.0, 60.0, 10.0]), np.array([-3.0, 0, 0]), 4.0
        )
        flight.add_observation(ahead)
        assert flight.supervisors[2].phase is Phase.AVOIDING
        flight.handle(mode_heartbeat(2, "OFFBOARD"))
        flight.handle(mode_heartbeat(2, "POSCTL"))  # the pilot's sticks
        assert flight.links[2].released and flight.supervisors[2].phase is Phase.FOLLOW
        found, labels, futures = source(now)
        (k,) = [i for i, label in enumerate(labels) if label == "uav 2"]
        assert k not in futures  # nobody knows where the pilot flies it: constant velocity
        np.testing.assert_allclose(found.velocities[k], flight.tracks[2].velocity)
        assert flight.known_track(2, now, 10.0) is None and flight.gives_way_to_nobody(2)
        flight.handle(mode_heartbeat(2, "MISSION"))  # back in its mission
        assert not flight.links[2].released
        _, labels, futures = source(now)
        (k,) = [i for i, label in enumerate(labels) if label == "uav 2"]
        assert futures[k] is None and not flight.gives_way_to_nobody(2)
        await flight.close()

    asyncio.run(main())
