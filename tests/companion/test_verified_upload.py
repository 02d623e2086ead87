"""An upload whose final ack is lost, against a vehicle that answers the repeated last item with
MAV_MISSION_ERROR (ArduPilot does, for any item outside a transfer): MissionUpload reports it
as an *unconfirmed* error, VerifiedUpload settles it with a download. Fake clock, no sockets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.items import MissionItem
from companion.protocols.mission import (
    MavMissionResult,
    MissionDownload,
    MissionTransferError,
    MissionUpload,
    VerifiedUpload,
    stored_as_sent,
)
from tests.companion.mission_server import MissionServer
from tests.companion.test_mission_protocol import ADDR, REL, items, simulate
from tests.companion.wire import OWN, from_vehicle, mission_ack, request_int, through_wire


def _answer_count_and_items(machine, n: int, t: float = 0.0) -> float:
    """Request every item of an upload in order; returns the time after the last."""
    for seq in range(n):
        t += 0.01
        machine.handle(request_int(seq), t)
    return t


def test_lost_final_ack_then_error_is_unconfirmed_and_a_download_settles_it():
    mission = items(3)
    plain = MissionUpload(mission, ADDR)
    plain.start(0.0)
    t = _answer_count_and_items(plain, 3)
    (resent,) = plain.poll(t + 1.5)  # the ACCEPTED was lost
    assert resent.seq == 2 and plain.last_item_resent
    plain.handle(mission_ack(mav2.MAV_MISSION_ERROR), t + 1.6)
    with pytest.raises(MissionTransferError) as err:
        plain.outcome()
    assert err.value.result == MavMissionResult.ERROR and err.value.unconfirmed

    verified = VerifiedUpload(mission, ADDR)
    verified.start(0.0)
    t = _answer_count_and_items(verified, 3)
    verified.poll(t + 1.5)
    (request_list,) = verified.handle(mission_ack(mav2.MAV_MISSION_ERROR), t + 1.6)
    assert request_list.get_type() == "MISSION_REQUEST_LIST"
    out = verified.handle(from_vehicle(mav2.MAVLink_mission_count_message(*OWN, 3, 0)), t + 1.7)
    for seq, item in enumerate(mission):
        assert out[0].get_type() == "MISSION_REQUEST_INT" and out[0].seq == seq
        out = verified.handle(
            from_vehicle(item.to_message(seq, target_system=OWN[0], target_component=OWN[1])),
            t + 1.8,
        )
    assert out[0].get_type() == "MISSION_ACK"  # the download's own final ack
    assert verified.outcome() == 3 and verified.verified_by_download


def test_a_refusal_during_the_transfer_is_final_and_downloads_nothing():
    up = VerifiedUpload(items(4), ADDR)
    up.start(0.0)
    up.handle(request_int(0), 0.1)
    assert up.handle(mission_ack(mav2.MAV_MISSION_UNSUPPORTED_FRAME), 0.2) == []
    with pytest.raises(MissionTransferError) as err:
        up.outcome()
    assert err.value.result == MavMissionResult.UNSUPPORTED_FRAME and not err.value.unconfirmed
    assert up.download is None


def _pipe(machine, server: MissionServer, msgs: list, t: float) -> None:
    """Deliver ``msgs`` to ``server`` and its answers back, without loss, until quiet."""
    while msgs:
        replies = [r for m in msgs for r in server.on(through_wire(m), t)]
        msgs = [out for r in replies if machine.wants(r) for out in machine.handle(r, t)]


def test_unconfirmed_upload_fails_when_the_vehicle_kept_its_old_mission():
    old = items(2)
    server = MissionServer(reack_last_item=False)
    simulate(MissionUpload(old, ADDR), server, np.random.default_rng(0), loss=0.0)
    # The vehicle refused the last item for real but that ack was lost; the repeated item meets
    # an idle vehicle (MAV_MISSION_ERROR). The download shows the old mission: the upload failed.
    up = VerifiedUpload(items(3), ADDR)
    up.start(0.0)
    t = _answer_count_and_items(up, 3)
    up.poll(t + 1.5)
    _pipe(up, server, up.handle(mission_ack(mav2.MAV_MISSION_ERROR), t + 1.6), t + 1.7)
    with pytest.raises(MissionTransferError) as err:
        up.outcome()
    assert err.value.unconfirmed and up.download is not None and up.download.outcome() == old


def ardupilot_like() -> MissionServer:
    return MissionServer(reack_last_item=False, nack_out_of_order=True, retry_s=1.0)


def test_through_20_percent_loss_an_ardupilot_like_vehicle_ends_with_the_mission_sent():
    mission = items(30)
    plain_failures = verified_by_download = 0
    for seed in range(20):
        server = ardupilot_like()
        plain = MissionUpload(mission, ADDR)
        simulate(plain, server, np.random.default_rng(seed), loss=0.2)
        if plain.failed:
            plain_failures += 1
        server = ardupilot_like()
        up = VerifiedUpload(mission, ADDR)
        simulate(up, server, np.random.default_rng(seed), loss=0.2)
        assert up.outcome() == 30, f"seed {seed}"
        verified_by_download += up.verified_by_download
        dl = MissionDownload(ADDR)
        simulate(dl, server, np.random.default_rng(1000 + seed), loss=0.2)
        assert dl.outcome() == mission, f"seed {seed}"
    # the ambiguous ending really happens at this loss, and only the download resolves it
    assert plain_failures > 0 and verified_by_download > 0


def test_stored_as_sent_compares_what_autopilots_store():
    sent = items(3)
    as_ardupilot_reports = [
        MissionItem(it.command, mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT, 0, 0, 0, 0, it.x, it.y, it.z)
        for it in sent
    ]  # float frame numbers, parameters dropped
    assert stored_as_sent(sent, as_ardupilot_reports)
    moved = list(sent)
    moved[1] = MissionItem(sent[1].command, REL, 0, 0, 0, math.nan, sent[1].x + 1, sent[1].y, 10)
    assert not stored_as_sent(sent, moved)
    lower = [MissionItem(it.command, REL, z=it.z - 0.02, x=it.x, y=it.y) for it in sent]
    assert not stored_as_sent(sent, lower)
    cm = [MissionItem(it.command, REL, z=round(it.z, 2), x=it.x, y=it.y) for it in sent]
    assert stored_as_sent(sent, cm)
    assert not stored_as_sent(sent, sent[:2])
    other_home = [MissionItem(mav2.MAV_CMD_NAV_WAYPOINT, 5, x=1, y=2, z=3), *sent[1:]]
    assert stored_as_sent(sent, other_home, skip_first=True)
    assert not stored_as_sent(sent, other_home)


def test_an_item_int_with_a_float_frame_number_is_read_as_its_int_frame():
    msg = from_vehicle(
        mav2.MAVLink_mission_item_int_message(
            *OWN, 0, mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0, 0,
            473977420, 85455940, 12.5, 0,
        )
    )  # fmt: skip
    item = MissionItem.from_message(msg)
    assert item.frame == REL and (item.x, item.y) == (473977420, 85455940)
    assert item.has_position and item.lat_deg == pytest.approx(47.397742)


def test_an_invalid_sequence_nack_mid_transfer_is_not_a_refusal():
    up = MissionUpload(items(3), ADDR)
    up.start(0.0)
    up.handle(request_int(0), 0.1)
    (resent,) = up.poll(1.7)  # the request for item 1 was lost: item 0 goes out again
    assert resent.seq == 0
    assert up.handle(mission_ack(mav2.MAV_MISSION_INVALID_SEQUENCE), 1.8) == []
    assert not up.done and up.sequence_nacks == 1
    up.handle(request_int(1), 2.0)  # ArduPilot asks again on its own
    up.handle(request_int(2), 2.1)
    up.handle(mission_ack(mav2.MAV_MISSION_ACCEPTED), 2.2)
    assert up.outcome() == 3
