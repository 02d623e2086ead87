"""Other companions' vehicles in a flight, without sockets: right of way on the planned UAV
numbers, vehicles off their plans avoided at constant velocity, and the MQTT bridge's
translation both ways (:mod:`companion.fleet_mqtt`)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from companion.avoidance import Phase
from companion.fleet_flight import FleetFlight
from companion.fleet_mqtt import MQTT_SOURCE, FleetMqtt
from companion.mqtt import LossReason, ObstacleTrack, TrackLost, TrackOrigin, parse_broker_url
from companion.remote_fleet import RemoteVehicle
from companion.tracker import Observation
from mission.scenario import load_scenario
from tests.companion.test_fleet_flight import ROUTE, _position, make_flight


def _flight(uav_id: int = 2) -> FleetFlight:
    flight, heartbeat = make_flight(uav_id)
    flight.handle(heartbeat)
    for k in range(10):  # 1 s of telemetry flying east along the route
        flight.handle(_position(20.0 + 0.1 * k, 1.7 * 0.1 * k))
    flight.decide()
    assert flight.supervisors[1].phase is Phase.FOLLOW
    return flight


def offline_bridge(flight: FleetFlight) -> FleetMqtt:
    """An MQTT bridge attached to ``flight`` as companion ``c1``, never connected: what it
    would publish and how it hands feed events over, without a broker."""
    bridge = FleetMqtt.for_scenario(
        parse_broker_url("mqtt://127.0.0.1:1/test"),
        companion_id="c1",
        scenario=load_scenario("paper:dynamic-1"),
        unit_m=1.0,
        clock=flight.clock,
    )
    bridge.attach(flight)
    return bridge


def _crossing(flight: FleetFlight, *, priority: int | None, on_plan: bool) -> RemoteVehicle:
    """A vehicle 12 units ahead flying west along our route: on a collision course."""
    now = flight.clock.now()
    start = np.array([14.0, 50.0, 10.0])
    velocity = np.array([-1.7, 0.0, 0.0])
    trajectory = np.zeros((0, 4))
    if on_plan:
        trajectory = np.array([[now + t, *(start + velocity * t)] for t in (0.0, 5.0, 10.0)])
    return RemoteVehicle(
        "fleet:c2:uav7", "c2", now, start, velocity, 2.0, trajectory, priority=priority
    )


@pytest.mark.parametrize(
    ("priority", "on_plan", "avoids"),
    [
        (1, True, True),  # it goes first (1 < our 2): we give way, judged on its plan
        (3, True, False),  # it gives way to us: no episode of ours
        (3, False, True),  # off its plan (avoiding): everybody's obstacle
        (None, True, True),  # no rank: judged on its plan
    ],
)
def test_right_of_way_with_another_companions_vehicle(priority, on_plan, avoids) -> None:
    async def main() -> None:
        flight = _flight(uav_id=2)
        flight.set_remote_vehicle(_crossing(flight, priority=priority, on_plan=on_plan))
        sup = flight.supervisors[1]
        assert (sup.phase is Phase.AVOIDING) is avoids
        if avoids:
            assert sup.episodes[0].reason == "fleet:c2:uav7"
            assert flight.links[1].setpoints_sent == 1
        assert flight.obstacle_sources["fleet:c2:uav7"] == {"fleet"}
        assert flight.remove_remote_vehicle("fleet:c2:uav7")
        assert not flight.remote
        await flight.close()

    asyncio.run(main())


@pytest.mark.parametrize(
    ("crossing_x", "crossing_s", "avoids"),
    [
        (15.13, 8.0, True),  # it crosses our route where we will be 8 s from now
        (21.9, 20.0, False),  # where our 12-s threat horizon ends, but 8 s after it
    ],
)
def test_a_published_trajectory_is_judged_over_the_threat_horizon_only(
    crossing_x: float, crossing_s: float, avoids: bool
) -> None:
    """Another companion publishes 60 s ahead; our planned track covers the 12-s threat
    horizon and holds where it ends. A crossing there after the horizon is no threat."""

    async def main() -> None:
        flight = _flight(uav_id=2)  # at x = 1.53 flying east at 1.7 units/s
        now = flight.clock.now()
        south = np.array([0.0, -1.0, 0.0])
        start = np.array([crossing_x, 50.0 + crossing_s, 10.0])
        rows = np.array([[now + t, *(start + south * t)] for t in np.arange(0.0, 60.1, 5.0)])
        remote = RemoteVehicle("fleet:c2:uav1", "c2", now, start, south, 2.0, rows, priority=1)
        flight.set_remote_vehicle(remote)
        assert (flight.supervisors[1].phase is Phase.AVOIDING) is avoids
        await flight.close()

    asyncio.run(main())


def test_a_lost_feed_track_leaves_the_tracker_only_if_the_feed_gave_its_newest_report() -> None:
    async def main() -> None:
        flight = _flight()
        now = flight.clock.now()
        far = np.array([0.0, 0.0, 10.0])
        flight.add_observation(Observation("adsb:ABCDEF", "adsb", now, far, np.zeros(3), 4.0))
        assert not flight.drop_observation("adsb:ABCDEF", MQTT_SOURCE)  # ADS-B still has it
        flight.add_observation(Observation("adsb:ABCDEF", "mqtt", now + 0.1, far, np.zeros(3), 4.0))
        assert flight.tracker.get("adsb:ABCDEF").sources == {"adsb", "mqtt"}  # one obstacle
        assert flight.drop_observation("adsb:ABCDEF", MQTT_SOURCE)
        assert flight.tracker.get("adsb:ABCDEF") is None
        await flight.close()

    asyncio.run(main())


def test_the_bridge_translates_feed_events_and_publishes_our_vehicles() -> None:
    async def main() -> None:
        flight = _flight(uav_id=2)
        bridge = offline_bridge(flight)
        now = flight.clock.now()
        track = ObstacleTrack(
            "fleet:c2:uav7", "c2", TrackOrigin.FLEET, now, (60.0, 80.0, 10.0), (0.0, 1.0, 0.0),
            3.0, 2.0, np.array([[now, 60.0, 80.0, 10.0], [now + 5.0, 60.0, 85.0, 10.0]]),
            priority=7,
        )  # fmt: skip
        bridge.on_event(track)
        remote = flight.remote["fleet:c2:uav7"]
        assert remote.priority == 7 and remote.on_plan and remote.companion == "c2"
        obstacle = ObstacleTrack(
            "radar:9", "radar-1", TrackOrigin.OBSTACLE, now, (90.0, 90.0, 10.0), (0.0, 0.0, 0.0),
            4.0, 2.0,
        )  # fmt: skip
        bridge.on_event(obstacle)
        assert flight.tracker.get("radar:9").source == MQTT_SOURCE
        bridge.on_event(TrackLost("radar:9", LossReason.STALE, now + 1.0))
        bridge.on_event(TrackLost("fleet:c2:uav7", LossReason.OFFLINE, now + 1.0))
        assert flight.tracker.get("radar:9") is None and not flight.remote
        assert bridge.counts["lost_stale"] == 1 and bridge.counts["lost_offline"] == 1
        (state,) = bridge.vehicle_states()
        assert state.vehicle_id == "uav2" and state.priority == 2
        assert state.radius == flight.params.separation
        plan = state.trajectory
        assert plan[0, 0] == 0.0 and np.all(np.diff(plan[:, 0]) > 0)
        np.testing.assert_allclose(plan[-1, 1:], ROUTE[-1])  # the rest of the route
        np.testing.assert_allclose(plan[0, 1:], state.position)
        await flight.close()

    asyncio.run(main())


def test_deferred_observations_cost_one_decision_per_burst() -> None:
    async def main() -> None:
        flight = _flight()
        decisions = []
        original = flight.decide
        flight.decide = lambda: (decisions.append(1), original())[1]  # type: ignore[method-assign]
        now = flight.clock.now()
        for k in range(50):  # a burst the broker connection hands over without yielding
            far = np.array([0.0, 200.0 + k, 10.0])
            flight.add_observation(
                Observation(f"r{k}", "mqtt", now, far, np.zeros(3), 1.0), defer=True
            )
        ahead = Observation(
            "r99", "mqtt", now, np.array([20.0, 50.0, 10.0]), np.array([-3.0, 0, 0]), 4.0
        )
        flight.add_observation(ahead, defer=True)
        assert decisions == [] and flight.supervisors[1].phase is Phase.FOLLOW
        await asyncio.sleep(0)  # the connection's reader yields: one decision for all of them
        assert decisions == [1] and flight.supervisors[1].phase is Phase.AVOIDING
        assert flight.links[1].setpoints_sent == 1
        await flight.close()

    asyncio.run(main())


def test_another_companions_avoiding_vehicle_is_avoided_where_it_heads_and_where_it_flies() -> None:
    """Its companion sends both velocities while it avoids (``flown_velocity``), and its
    transponder's address: its ADS-B, where it flies, is no obstacle."""

    async def main() -> None:
        flight = _flight(uav_id=2)
        now = flight.clock.now()
        heading = np.array([0.0, -1.7, 0.0])  # its setpoints turn it south
        flying = np.array([-1.7, 0.0, 0.0])  # while it still flies west
        start = np.array([30.0, 60.0, 10.0])
        flight.set_remote_vehicle(
            RemoteVehicle(
                "fleet:c2:uav7", "c2", now, start, heading, 2.0,
                flown_velocity=flying, icao=0xF1EE07,
            )
        )  # fmt: skip
        found, labels, futures = flight._obstacle_source(1)(now)
        twins = [i for i, label in enumerate(labels) if label == "fleet:c2:uav7"]
        assert len(twins) == 2 and not any(i in futures for i in twins)
        np.testing.assert_allclose(found.velocities[twins[0]], heading)
        np.testing.assert_allclose(found.velocities[twins[1]], flying)
        # Its transponder, heard where it flies: no obstacle. Another address there: one.
        for address, obstacle in ((0xF1EE07, False), (0xABCDEF, True)):
            flight.add_observation(
                Observation(f"adsb:{address:06X}", "adsb", now, start + np.array([0.5, 0.0, 0.0]),
                            flying, 8.0)
            )  # fmt: skip
            assert (f"adsb:{address:06X}" in flight.tracker) is obstacle
        assert flight.transponders.report()["addresses"] == {"fleet:c2:uav7": "adsb:F1EE07"}
        flight.remove_remote_vehicle("fleet:c2:uav7")
        assert flight.transponders.addresses == {}
        await flight.close()

    asyncio.run(main())


def test_the_bridge_publishes_both_velocities_of_an_avoiding_vehicle_and_its_address() -> None:
    async def main() -> None:
        flight = _flight(uav_id=2)
        bridge = offline_bridge(flight)
        flight.transponders.set_address(1, 0xF1EE01)
        (state,) = bridge.vehicle_states()
        assert state.flown_velocity is None and state.icao == 0xF1EE01  # on its plan
        now = flight.clock.now()
        ahead = Observation(
            "adsb:ABCDEF", "adsb", now, ROUTE[0] + np.array([6.0, 0.0, 0.0]),
            np.array([-3.0, 0.0, 0.0]), 4.0,
        )  # fmt: skip
        flight.add_observation(ahead)
        assert flight.supervisors[1].phase is Phase.AVOIDING
        (state,) = bridge.vehicle_states()
        np.testing.assert_allclose(state.flown_velocity, flight.tracks[1].velocity)
        np.testing.assert_allclose(state.velocity, flight.supervisors[1].setpoint_velocity(now))
        assert len(state.trajectory) == 0  # off its plan
        await flight.close()

    asyncio.run(main())
