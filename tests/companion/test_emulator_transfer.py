"""Mission transfer with the companion's clients against the emulator over real loopback
sockets: through a link losing 20 % of the packets each way (both personalities), and uploads
the vehicle refuses, which must leave a typed error and the old mission in place."""

from __future__ import annotations

import dataclasses

import pytest

from companion.connection import MavlinkConnection
from companion.dialect import mavlink
from companion.items import MissionItem, from_wire, stores_home_as_item0, to_wire
from companion.protocols.mission import (
    MavMissionResult,
    MissionDownload,
    MissionTransferError,
    VerifiedUpload,
)
from companion.vehicle import Vehicle
from tests.companion.emulator import emulated_vehicle, run, survey_mission

LOSS = 0.2


async def _answer_to_repeated_last_item(
    conn: MavlinkConnection, vehicle: Vehicle, wire: list[MissionItem], attempts: int = 10
) -> int:
    """Send the last uploaded item again (as a client does whose final ack was lost) until a
    MISSION_ACK comes back through the lossy link; its result."""
    seq = len(wire) - 1
    msg = wire[-1].to_message(seq, target_system=vehicle.sysid, target_component=1)
    with conn.messages("MISSION_ACK", sysid=vehicle.sysid) as acks:
        for _ in range(attempts):
            conn.send(msg, vehicle)
            ack = await acks.get_or_none(0.5)
            if ack is not None:
                return int(ack.type)
    raise AssertionError(f"no MISSION_ACK to {attempts} repeated last items")


@pytest.mark.parametrize(("autopilot", "waypoints"), [("px4", 25), ("ardupilot", 8)])
def test_upload_and_download_through_a_link_losing_20_percent_each_way(autopilot, waypoints):
    async def main():
        async with emulated_vehicle(autopilot, loss=LOSS, seed=11) as rig:
            emu, conn, vehicle, home = rig.emu, rig.conn, rig.vehicle, rig.home
            addr = conn.addressing(vehicle)
            ardupilot = stores_home_as_item0(vehicle.autopilot)
            mission = survey_mission(home, waypoints)
            wire = to_wire(mission, vehicle.autopilot, home)
            up = VerifiedUpload(wire, addr, skip_first=ardupilot)
            assert await conn.run(up, vehicle) == len(wire)
            # requests took the connection's raw path (PX4: MISSION_REQUEST_INT over UDP;
            # ArduPilot: the legacy MISSION_REQUEST over TCP)
            assert conn.stats.raw_fed > 0
            if not ardupilot:
                # PX4 re-acks a repeated last item, so it never needs the checking download
                assert up.download is None
            items = await conn.run(MissionDownload(addr), vehicle)
            assert from_wire(items, vehicle.autopilot, home).items == mission.items
            answer = await _answer_to_repeated_last_item(conn, vehicle, wire)
            return emu.dropped_packets, answer

    dropped, answer = run(main())
    assert dropped > 0  # the link really lost packets
    expected = MavMissionResult.ERROR if autopilot == "ardupilot" else MavMissionResult.ACCEPTED
    assert answer == expected


def test_px4_refuses_a_terrain_frame_mid_upload_and_keeps_the_old_mission():
    async def main():
        async with emulated_vehicle("px4") as rig:
            conn, vehicle, home = rig.conn, rig.vehicle, rig.home
            addr = conn.addressing(vehicle)
            old = survey_mission(home, 3).items
            assert await conn.run(VerifiedUpload(old, addr), vehicle) == len(old)
            new = list(survey_mission(home, 6, altitude_m=9.0).items)
            new[4] = dataclasses.replace(new[4], frame=mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
            up = VerifiedUpload(new, addr)
            with pytest.raises(MissionTransferError) as err:
                await conn.run(up, vehicle)
            stored = await conn.run(MissionDownload(addr), vehicle)
            return err.value, up, old, stored

    error, up, old, stored = run(main())
    assert error.result == MavMissionResult.UNSUPPORTED_FRAME and not error.unconfirmed
    assert "refused by the vehicle: MAV_MISSION_UNSUPPORTED_FRAME" in str(error)
    assert up.upload.requested == {0, 1, 2, 3, 4}  # refused at the terrain item, not before
    assert list(stored) == list(old)


def test_ardupilot_refuses_an_upload_while_another_is_in_progress_and_too_many_items():
    async def main():
        async with emulated_vehicle("ardupilot") as rig:
            conn, vehicle, home = rig.conn, rig.vehicle, rig.home
            addr = conn.addressing(vehicle)
            old = to_wire(survey_mission(home, 3), vehicle.autopilot, home)
            assert await conn.run(VerifiedUpload(old, addr, skip_first=True), vehicle) == len(old)
            # A second ground station (sysid 246) starts an upload and stalls in the middle.
            async with MavlinkConnection([rig.url], source_system=246) as other:
                theirs = await other.wait_vehicle(1, timeout_s=15.0)
                with other.messages("MISSION_REQUEST", sysid=1) as requests:
                    other.send(mavlink.MAVLink_mission_count_message(1, 1, 5, 0), theirs)
                    assert (await requests.get(5.0)).seq == 0
                new = to_wire(survey_mission(home, 5), vehicle.autopilot, home)
                with pytest.raises(MissionTransferError) as busy:
                    await conn.run(VerifiedUpload(new, addr, skip_first=True), vehicle)
                other.send(
                    mavlink.MAVLink_mission_ack_message(
                        1, 1, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0
                    ),
                    theirs,
                )  # the other station gives up its upload
                await other.wait_message("HEARTBEAT", sysid=1, timeout_s=5.0)
            too_many = [new[1]] * 1001
            with pytest.raises(MissionTransferError) as full:
                await conn.run(VerifiedUpload(too_many, addr, skip_first=True), vehicle)
            stored = await conn.run(MissionDownload(addr), vehicle)
            return busy.value, full.value, old, stored

    busy, full, old, stored = run(main())
    assert busy.result == MavMissionResult.DENIED and full.result == MavMissionResult.NO_SPACE
    assert not busy.unconfirmed and not full.unconfirmed
    assert stored[1:] == old[1:]  # item 0 is the vehicle's own home
