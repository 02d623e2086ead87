"""The fleet's own ADS-B transponders are no obstacles; other aircraft are, even under one of
the fleet's addresses when they are not where that vehicle is (no sockets)."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from companion.dialect import mavlink
from companion.fleet_transponders import FleetTransponders
from companion.obstacle_feeds import adsb_track_id
from companion.tracker import Observation
from tests.companion.test_fleet_flight import FRAME, heartbeat
from tests.companion.test_fleet_forecast import EAST, cruising_east

UAV2 = 0xF1EE02
PX4_DEFAULT = 0x123ABC


def report(address: int, position, velocity, t_s: float = 10.0) -> Observation:
    return Observation(
        adsb_track_id(address), "adsb", t_s, np.asarray(position, float),
        np.asarray(velocity, float), 8.0,
    )  # fmt: skip


def test_a_report_under_a_vehicles_address_is_its_own_only_where_it_flies() -> None:
    ours = FleetTransponders(unit_m=5.0)  # gates 30 m = 6 units, 5 m/s = 1 unit/s
    ours.set_address(2, UAV2)
    fleet = {1: (np.zeros(3), EAST), 2: (np.array([10.0, 0.0, 0.0]), EAST)}
    assert ours.owner(report(UAV2, [14.0, 3.0, 4.0], EAST + np.array([0.0, 0.8, 0.0])), fleet) == 2
    assert ours.owner(report(UAV2, [17.0, 0.0, 0.0], EAST), fleet) is None  # 35 m off
    assert ours.owner(report(UAV2, [10.0, 0.0, 0.0], EAST + np.array([1.2, 0, 0])), fleet) is None
    assert ours.owner(report(UAV2, [10.0, 0.0, 7.0], EAST), fleet) is None  # 35 m above
    assert ours.owner(report(0xABCDEF, [10.0, 0.0, 0.0], EAST), fleet) is None  # not ours
    # Before vehicle 2's first position: taken for its own.
    assert ours.owner(report(UAV2, [90.0, 0.0, 0.0], EAST), {1: fleet[1]}) == 2
    assert ours.report() == {
        "addresses": {"2": "adsb:F1EE02"}, "dropped": 1, "far": 3, "unplaced": 1,
    }  # fmt: skip


def test_vehicles_sharing_an_address_each_keep_theirs() -> None:
    """PX4 ships every vehicle with ADSB_ICAO_ID 0x123ABC: two unconfigured ones share it."""
    ours = FleetTransponders(unit_m=1.0)
    ours.set_address(1, PX4_DEFAULT)
    ours.set_address(2, PX4_DEFAULT)
    fleet = {1: (np.zeros(3), EAST), 2: (np.array([100.0, 0.0, 0.0]), EAST)}
    assert ours.owner(report(PX4_DEFAULT, [1.0, 0.0, 0.0], EAST), fleet) == 1
    assert ours.owner(report(PX4_DEFAULT, [99.0, 0.0, 0.0], EAST), fleet) == 2
    assert ours.owner(report(PX4_DEFAULT, [50.0, 0.0, 0.0], EAST), fleet) is None
    ours.set_address(2, UAV2)  # configured after all
    assert ours.owner(report(PX4_DEFAULT, [99.0, 0.0, 0.0], EAST), fleet) is None
    assert ours.owner(report(UAV2, [99.0, 0.0, 0.0], EAST), fleet) == 2


@pytest.mark.parametrize("address", [0, -1, 0x1000000])
def test_an_address_out_of_range_is_refused(address: int) -> None:
    with pytest.raises(ValueError, match="24 bits"):
        FleetTransponders(unit_m=1.0).set_address(1, address)


def adsb(address: int, position, velocity) -> mavlink.MAVLink_message:
    """An ADSB_VEHICLE (from vehicle 1's receiver) of ``address`` at ``position`` (units, ENU)
    moving at ``velocity`` (horizontal, units/s) -- FRAME is 1 m per unit."""
    lat, lon, alt = FRAME.to_geodetic(np.asarray(position, dtype=float))
    ve, vn = velocity[0], velocity[1]
    flags = (
        mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE
        | mavlink.ADSB_FLAGS_VALID_HEADING | mavlink.ADSB_FLAGS_VALID_VELOCITY
    )  # fmt: skip
    msg = mavlink.MAVLink_adsb_vehicle_message(
        address, round(lat * 1e7), round(lon * 1e7), mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC,
        round(alt * 1000), round(math.degrees(math.atan2(ve, vn)) % 360 * 100),
        round(math.hypot(ve, vn) * 100), 0, b"UAV2", mavlink.ADSB_EMITTER_TYPE_UAV, 0, flags, 0,
    )  # fmt: skip
    msg.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1))
    return msg


def test_the_flight_takes_no_obstacle_from_a_fleet_transponder() -> None:
    async def main() -> None:
        flight = cruising_east()  # vehicle 2 is 10 units north of vehicle 1, both at 1.7 east
        flight.transponders.set_address(2, UAV2)
        now = flight.clock.now()
        uav2 = flight.tracks[2].position_at(now)
        flight.handle(adsb(UAV2, uav2 + np.array([2.0, -1.0, 0.0]), EAST))
        assert adsb_track_id(UAV2) not in flight.tracker
        _, labels, _ = flight._obstacle_source(1)(now)
        assert labels == ["uav 2"]  # the vehicle itself, once
        # Another aircraft right there, and one under vehicle 2's address far from it: obstacles.
        flight.handle(adsb(0xABCDEF, uav2 + np.array([2.0, -1.0, 0.0]), EAST))
        flight.handle(adsb(UAV2, uav2 + np.array([60.0, 0.0, 0.0]), -EAST))
        assert adsb_track_id(0xABCDEF) in flight.tracker and adsb_track_id(UAV2) in flight.tracker
        # Back where vehicle 2 is: the track under its address goes.
        flight.handle(adsb(UAV2, uav2, EAST))
        assert adsb_track_id(UAV2) not in flight.tracker
        assert flight.transponders.stats.dropped == 2 and flight.transponders.stats.far == 1
        flight.handle(heartbeat(2))
        await flight.close()

    asyncio.run(main())
