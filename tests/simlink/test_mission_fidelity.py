"""Mission-transfer edges where PX4 and ArduPilot differ, as their sources do: the answer to a
repeated last item after an upload, frame 3 (GLOBAL_RELATIVE_ALT) inside MISSION_ITEM_INT, and
the frame numbering of downloaded items."""

from __future__ import annotations

import pytest

from simlink.mavlink_codec import mavlink
from simlink.mission_protocol import TransferPolicy
from tests.simlink.test_core import _from, _item, _protocol

REL_FLOAT, REL_INT = (
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)


def _upload_two(policy: TransferPolicy, frame: int):
    p = _protocol(policy)
    p.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), "gcs", 0.0)
    p.handle(_from(_item(0, frame)), "gcs", 0.1)
    (done,) = p.handle(_from(_item(1, frame)), "gcs", 0.2)
    assert done[0].type == mavlink.MAV_MISSION_ACCEPTED
    return p


@pytest.mark.parametrize(
    ("policy", "answer"),
    [
        (TransferPolicy.px4(), mavlink.MAV_MISSION_ACCEPTED),  # mavlink_mission.cpp re-acks
        (TransferPolicy.ardupilot(), mavlink.MAV_MISSION_ERROR),  # "not receiving"
    ],
)
def test_a_repeated_last_item_after_the_upload(policy: TransferPolicy, answer: int) -> None:
    p = _upload_two(policy, REL_INT)
    (again,) = p.handle(_from(_item(1)), "gcs", 0.5)
    assert again[0].get_type() == "MISSION_ACK" and again[0].type == answer
    (other,) = p.handle(_from(_item(0)), "gcs", 0.6)  # not the last item: an error for both
    assert other[0].type == mavlink.MAV_MISSION_ERROR
    assert len(p.store.items) == 2 and p.store.version == 1  # nothing changed


@pytest.mark.parametrize("policy", [TransferPolicy.px4(), TransferPolicy.ardupilot()])
def test_frame_3_in_mission_item_int_is_read_in_deg_e7(policy: TransferPolicy) -> None:
    p = _upload_two(policy, REL_FLOAT)
    first = p.store.items[0]
    assert first.frame == REL_FLOAT and first.x == pytest.approx(47.3977) and first.z == 10.0


def _download(p, request) -> list:
    out = []
    for seq in range(len(p.store.items)):
        ((msg, _),) = p.handle(_from(request(1, 1, seq, 0)), "gcs", 1.0 + seq)
        out.append(msg)
    return out


def test_download_frame_numbering_follows_each_autopilot() -> None:
    px4 = _upload_two(TransferPolicy.px4(), REL_FLOAT)
    as_int = _download(px4, mavlink.MAVLink_mission_request_int_message)
    assert [m.frame for m in as_int] == [REL_INT, REL_INT]
    assert as_int[0].x == 473_977_000  # degE7 in MISSION_ITEM_INT
    as_float = _download(px4, mavlink.MAVLink_mission_request_message)
    assert [m.frame for m in as_float] == [REL_FLOAT, REL_FLOAT]
    assert as_float[0].x == pytest.approx(47.3977)

    ardupilot = _upload_two(TransferPolicy.ardupilot(), REL_INT)
    items = _download(ardupilot, mavlink.MAVLink_mission_request_int_message)
    # item 0 is home (GLOBAL); the rest in the float numbering, coordinates still degE7
    assert [m.frame for m in items] == [mavlink.MAV_FRAME_GLOBAL, REL_FLOAT]
    assert items[1].x == 473_977_001
