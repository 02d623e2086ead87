"""Mission upload, download, clear and set-current state machines with a fake clock: happy
paths, retries, timeouts, duplicates and out-of-order messages, refusals, and a lossy-link
simulation against a PX4-like server."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.framing import FramePacker, Packed, payload_of
from companion.items import MissionItem
from companion.protocols.base import Addressing
from companion.protocols.mission import (
    MavMissionResult,
    MissionClear,
    MissionDownload,
    MissionTransferError,
    MissionUpload,
    SetCurrentItem,
    VerifiedUpload,
)
from tests.companion.mission_server import MissionServer
from tests.companion.wire import (
    OWN,
    from_vehicle,
    mission_ack,
    request_int,
    request_legacy,
    through_wire,
)

ADDR = Addressing(*OWN, 1, 1)
REL = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def items(n: int) -> list[MissionItem]:
    out = [MissionItem(mav2.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 0, math.nan, 473977420, 85455940, 10.0)]
    out += [
        MissionItem(
            mav2.MAV_CMD_NAV_WAYPOINT,
            REL,
            0,
            0,
            0,
            math.nan,
            473977420 + 100 * k,
            85455940 + 50 * k,
            10.0 + 0.25 * k,
        )
        for k in range(1, n)
    ]
    return out


def item_msg(item: MissionItem, seq: int, *, current: bool = False):
    return from_vehicle(
        item.to_message(seq, target_system=OWN[0], target_component=OWN[1], current=current)
    )


def count_msg(n: int):
    return from_vehicle(mav2.MAVLink_mission_count_message(*OWN, n, 0))


# -- upload ----------------------------------------------------------------------------------


def test_upload_happy_path_marks_first_item_current():
    mission = items(3)
    up = MissionUpload(mission, ADDR)
    (count,) = up.start(0.0)
    assert count.get_type() == "MISSION_COUNT" and count.count == 3
    sent = []
    for seq in range(3):
        (msg,) = up.handle(request_int(seq), 0.01 * seq)
        sent.append(msg)
    assert [m.seq for m in sent] == [0, 1, 2]
    assert [m.current for m in sent] == [1, 0, 0]
    assert [MissionItem.from_message(m) for m in sent] == mission
    assert up.handle(mission_ack(0), 0.1) == []
    assert up.outcome() == 3


def test_upload_answers_legacy_mission_request_with_item_int():
    up = MissionUpload(items(2), ADDR)
    up.start(0.0)
    (a,) = up.handle(request_legacy(0), 0.0)
    (b,) = up.handle(request_legacy(1), 0.0)
    assert a.get_type() == b.get_type() == "MISSION_ITEM_INT"
    up.handle(mission_ack(0), 0.0)
    assert up.outcome() == 2


def test_upload_answers_duplicate_and_out_of_order_requests():
    mission = items(4)
    up = MissionUpload(mission, ADDR)
    up.start(0.0)
    seqs = [0, 0, 2, 1, 1, 2, 3, 3]
    answered = [up.handle(request_int(s), 0.01)[0].seq for s in seqs]
    assert answered == seqs
    up.handle(mission_ack(0), 0.1)
    assert up.outcome() == 4


def test_upload_resends_count_until_first_request():
    up = MissionUpload(items(2), ADDR, timeout_s=1.5, retries=3)
    up.start(0.0)
    assert up.poll(1.0) == []
    (again,) = up.poll(1.5)
    assert again.get_type() == "MISSION_COUNT"
    assert up.deadline == pytest.approx(3.0)
    up.handle(request_int(0), 3.1)
    assert up.resends == 1


def test_upload_times_out_when_the_vehicle_never_requests():
    up = MissionUpload(items(2), ADDR, timeout_s=1.5, retries=2)
    up.start(0.0)
    sends = 1
    while not up.done:
        sends += len(up.poll(up.deadline))
    assert sends == 3
    with pytest.raises(MissionTransferError) as err:
        up.outcome()
    assert err.value.timed_out and err.value.result is None
    assert "no MISSION_REQUEST after MISSION_COUNT after 3 attempts" in str(err.value)


def test_upload_resends_last_item_when_final_ack_is_lost():
    mission = items(2)
    up = MissionUpload(mission, ADDR, timeout_s=1.5)
    up.start(0.0)
    up.handle(request_int(0), 0.1)
    up.handle(request_int(1), 0.2)
    (resent,) = up.poll(1.7)  # the ACK never came
    assert resent.get_type() == "MISSION_ITEM_INT" and resent.seq == 1
    up.handle(mission_ack(0), 1.8)  # PX4 re-acks a repeated last item
    assert up.outcome() == 2


@pytest.mark.parametrize(
    "result",
    [MavMissionResult.NO_SPACE, MavMissionResult.INVALID_PARAM5_X, MavMissionResult.DENIED],
)
def test_refused_upload_is_a_typed_error_with_the_result(result):
    up = MissionUpload(items(3), ADDR)
    up.start(0.0)
    up.handle(request_int(0), 0.1)
    up.handle(mission_ack(int(result)), 0.2)
    with pytest.raises(MissionTransferError) as err:
        up.outcome()
    assert err.value.result == result and not err.value.timed_out
    assert f"MAV_MISSION_{result.name}" in str(err.value)


def test_upload_ignores_stale_accepted_ack_and_foreign_messages():
    up = MissionUpload(items(2), ADDR)
    up.start(0.0)
    up.handle(mission_ack(0), 0.05)  # before any request: stale
    up.handle(request_int(0, to=(99, 191)), 0.05)  # for another GCS
    up.handle(request_int(0, sysid=2), 0.05)  # from another vehicle
    fence = from_vehicle(
        mav2.MAVLink_mission_request_int_message(*OWN, 0, mav2.MAV_MISSION_TYPE_FENCE)
    )
    assert up.handle(fence, 0.05) == []
    assert not up.done and up.requested == set()
    up.handle(request_int(0), 0.1)
    up.handle(request_int(1), 0.1)
    up.handle(mission_ack(0), 0.2)
    assert up.outcome() == 2


def test_upload_fails_on_a_request_beyond_the_mission():
    up = MissionUpload(items(2), ADDR)
    up.start(0.0)
    up.handle(request_int(5), 0.1)
    with pytest.raises(MissionTransferError, match="requested item 5 of a 2-item mission"):
        up.outcome()


def test_upload_stalls_out_when_the_vehicle_repeats_the_same_request_forever():
    up = MissionUpload(items(3), ADDR, timeout_s=1.5, retries=2)
    up.start(0.0)
    t = 0.0
    while not up.done and t < 60:
        t += 0.25
        up.handle(request_int(1), t)
        up.poll(t)
    assert up.done and t <= up.stall_timeout_s + 0.5
    with pytest.raises(MissionTransferError, match="no request for a new item"):
        up.outcome()


def _wire_bytes(msgs) -> list[bytes]:
    """What the connection would send for ``msgs`` (Packed or pymavlink messages)."""
    packer = FramePacker(*OWN)
    return [packer.pack(m) for m in msgs]


@pytest.mark.parametrize("verified", [False, True])
def test_requests_as_raw_payloads_drive_the_upload_as_decoded_ones_do(verified):
    """The fast path (``handle_payload``, used by the connection for MISSION_REQUEST_INT and
    MISSION_REQUEST) answers with the same bytes and leaves the machine in the same state as
    ``handle``, for a hostile mix of requests: duplicates, out of order, legacy, addressed to
    another system or component, for another mission type, from another system, and finally
    one beyond the mission (which fails both)."""
    rng = np.random.default_rng(5)
    mission = [
        *items(6),
        MissionItem(mav2.MAV_CMD_DO_CHANGE_SPEED, mav2.MAV_FRAME_MISSION, 1, 2.5, -1, 0,
                    0, 0, 0, autocontinue=False),
        MissionItem(mav2.MAV_CMD_NAV_LAND, REL, math.inf, -0.0, 3.4e38, math.nan,
                    -900_000_000, 1_800_000_000, -12.5),
    ]  # fmt: skip
    kind = VerifiedUpload if verified else MissionUpload
    by_msg, by_payload = kind(mission, ADDR), kind(mission, ADDR)
    requests = {mav2.MAVLINK_MSG_ID_MISSION_REQUEST_INT, mav2.MAVLINK_MSG_ID_MISSION_REQUEST}
    assert by_payload.frame_ids == (
        requests | {mav2.MAVLINK_MSG_ID_MISSION_ITEM_INT} if verified else requests
    )
    assert _wire_bytes(by_msg.start(0.0)) == _wire_bytes(by_payload.start(0.0))
    declined = 0
    for step in range(200):
        now = 0.01 * step
        cls = mav2.MAVLink_mission_request_int_message
        if rng.random() < 0.3:
            cls = mav2.MAVLink_mission_request_message
        target = OWN
        if rng.random() < 0.1:
            target = (int(rng.choice([0, 77])), int(rng.choice([0, OWN[1], 5])))
        mission_type = 0 if rng.random() < 0.9 else 2
        sysid = 1 if rng.random() < 0.95 else 9
        seq = int(rng.integers(0, len(mission))) if step < 199 else len(mission) + 2
        msg = from_vehicle(cls(*target, seq, mission_type), sysid)
        out_msg = by_msg.handle(msg, now) if by_msg.wants(msg) else []
        out = by_payload.handle_payload(cls.id, sysid, payload_of(msg), now)
        if out is None:
            declined += 1
            out = by_payload.handle(msg, now)
            assert out == []
        assert all(type(m) is Packed for m in out)
        assert _wire_bytes(out) == _wire_bytes(out_msg), step
        for m in out:
            assert m.message().seq == seq
        inner_msg = by_msg.upload if verified else by_msg
        inner = by_payload.upload if verified else by_payload
        assert inner.requested == inner_msg.requested
        assert (inner.deadline, inner.done) == (inner_msg.deadline, inner_msg.done)
        assert (by_payload.deadline, by_payload.done) == (by_msg.deadline, by_msg.done)
    assert declined > 10
    assert by_msg.failed and by_payload.failed
    with pytest.raises(MissionTransferError, match="requested item 10 of a 8-item mission"):
        by_payload.outcome()
    late = payload_of(request_int(0))
    assert by_payload.handle_payload(51, 1, late, 3.0) is None  # a finished machine declines


def test_verified_upload_checks_by_download_on_the_raw_path_too():
    mission = items(2)
    up = VerifiedUpload(mission, ADDR)
    up.start(0.0)
    for seq in range(2):
        (item,) = up.handle_payload(51, 1, payload_of(request_int(seq)), 0.0)
        assert item.message().seq == seq
    up.poll(1.6)  # the final ack is lost: the last item goes again
    (out,) = up.handle(mission_ack(mav2.MAV_MISSION_ERROR), 1.7)
    assert out.get_type() == "MISSION_REQUEST_LIST" and up.download is not None
    assert up.handle_payload(51, 1, payload_of(request_int(0)), 1.8) is None  # upload over
    (req,) = up.handle(count_msg(2), 1.8)
    assert req.seq == 0
    (req,) = up.handle_payload(73, 1, payload_of(item_msg(mission[0], 0, current=True)), 1.9)
    assert req.message().get_type() == "MISSION_REQUEST_INT" and req.message().seq == 1
    (ack,) = up.handle_payload(73, 1, payload_of(item_msg(mission[1], 1)), 2.0)
    assert ack.get_type() == "MISSION_ACK"
    assert up.outcome() == 2 and up.verified_by_download


def test_items_as_raw_payloads_drive_the_download_as_decoded_ones_do():
    """``MissionDownload.handle_payload`` (MISSION_ITEM_INT) against ``handle``: same bytes
    out, same items, same state, for items before the count, duplicates, out of order, from
    another system, for another mission type or addressed elsewhere, legacy MISSION_ITEMs
    (decoded on both sides), and item fields of every kind."""
    rng = np.random.default_rng(8)
    mission = [
        *items(5),
        MissionItem(mav2.MAV_CMD_DO_CHANGE_SPEED, mav2.MAV_FRAME_MISSION, 1, 2.5, -1, 0,
                    0, 0, 0, autocontinue=False),
        MissionItem(mav2.MAV_CMD_NAV_LAND, mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT, math.inf, -0.0,
                    3.4e38, math.nan, -900_000_000, 1_800_000_000, -12.5),
    ]  # fmt: skip
    by_msg, by_payload = MissionDownload(ADDR), MissionDownload(ADDR)
    assert _wire_bytes(by_msg.start(0.0)) == _wire_bytes(by_payload.start(0.0))
    declined = 0
    for step in range(300):
        now = 0.01 * step
        if step == 5:
            msg = count_msg(len(mission))
        else:
            seq = min(len(by_msg.items) + int(rng.integers(-1, 2)), len(mission) - 1)
            seq = max(seq, 0)
            target = OWN if rng.random() < 0.8 else (int(rng.choice([0, 77])), 0)
            wire = mission[seq].to_message(seq, target_system=target[0],
                                           target_component=target[1], current=seq == 2,
                                           mission_type=0 if rng.random() < 0.8 else 1)  # fmt: skip
            if rng.random() < 0.15:  # legacy float item: always decoded
                wire = mav2.MAVLink_mission_item_message(
                    *target, seq, mission[seq].frame, mission[seq].command, 0, 1,
                    *mission[seq].params, mission[seq].lat_deg, mission[seq].lon_deg,
                    mission[seq].z, 0,
                )  # fmt: skip
            msg = from_vehicle(wire, 1 if rng.random() < 0.85 else 9)
        out_msg = by_msg.handle(msg, now) if by_msg.wants(msg) else []
        out = None
        if msg.get_msgId() in by_payload.frame_ids:
            out = by_payload.handle_payload(msg.get_msgId(), msg.get_srcSystem(),
                                            payload_of(msg), now)  # fmt: skip
        if out is None:
            declined += 1
            out = by_payload.handle(msg, now) if by_payload.wants(msg) else []
        assert _wire_bytes(out) == _wire_bytes(out_msg), step
        assert by_payload.items == by_msg.items
        assert (by_payload.deadline, by_payload.done, by_payload.dropped_items) == (
            by_msg.deadline, by_msg.done, by_msg.dropped_items
        )  # fmt: skip
        assert by_payload.current_seq == by_msg.current_seq
        if by_msg.done:
            break
    assert by_msg.done and by_payload.outcome() == by_msg.outcome()
    assert len(by_payload.outcome()) == len(mission) and declined > 5
    assert by_payload.dropped_items > 0


def test_empty_upload_completes_on_ack():
    up = MissionUpload([], ADDR)
    (count,) = up.start(0.0)
    assert count.count == 0
    up.handle(mission_ack(0), 0.1)
    assert up.outcome() == 0


# -- download --------------------------------------------------------------------------------


def test_download_happy_path_acks_at_the_end():
    mission = items(3)
    dl = MissionDownload(ADDR)
    (req,) = dl.start(0.0)
    assert req.get_type() == "MISSION_REQUEST_LIST"
    (r0,) = dl.handle(count_msg(3), 0.1)
    assert r0.get_type() == "MISSION_REQUEST_INT" and r0.seq == 0
    (r1,) = dl.handle(item_msg(mission[0], 0, current=True), 0.2)
    (r2,) = dl.handle(item_msg(mission[1], 1), 0.3)
    assert (r1.seq, r2.seq) == (1, 2)
    (final,) = dl.handle(item_msg(mission[2], 2), 0.4)
    assert final.get_type() == "MISSION_ACK" and final.type == 0
    assert dl.outcome() == mission and dl.current_seq == 0


def test_download_rerequests_a_lost_item_and_drops_out_of_order_ones():
    mission = items(3)
    dl = MissionDownload(ADDR, item_timeout_s=0.25)
    dl.start(0.0)
    dl.handle(count_msg(3), 0.0)
    dl.handle(item_msg(mission[0], 0), 0.01)
    assert dl.handle(item_msg(mission[2], 2), 0.02) == []  # out of order: dropped
    assert dl.handle(item_msg(mission[0], 0), 0.03) == []  # duplicate: dropped
    assert dl.dropped_items == 2
    (again,) = dl.poll(0.26)
    assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 1
    dl.handle(item_msg(mission[1], 1), 0.3)
    dl.handle(item_msg(mission[2], 2), 0.31)
    assert dl.outcome() == mission


def test_download_resends_request_list_and_ignores_duplicate_counts():
    dl = MissionDownload(ADDR, timeout_s=1.5)
    dl.start(0.0)
    (again,) = dl.poll(1.5)
    assert again.get_type() == "MISSION_REQUEST_LIST"
    dl.handle(count_msg(1), 1.6)
    assert dl.handle(count_msg(1), 1.6) == []  # answer to the resend
    (ack,) = dl.handle(item_msg(items(1)[0], 0), 1.7)
    assert ack.get_type() == "MISSION_ACK"


def test_download_accepts_legacy_float_mission_item():
    dl = MissionDownload(ADDR)
    dl.start(0.0)
    dl.handle(count_msg(1), 0.0)
    legacy = from_vehicle(
        mav2.MAVLink_mission_item_message(
            *OWN,
            0,
            mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            16,
            0,
            1,
            0,
            0,
            0,
            0,
            47.397742,
            8.545594,
            20.0,
            0,
        )
    )
    dl.handle(legacy, 0.1)
    (item,) = dl.outcome()
    assert item.frame == REL and item.z == 20.0
    # float32 degrees resolve about 4e-6 deg at this latitude: why MISSION_ITEM is deprecated
    assert abs(item.x - 473977420) <= 40 and abs(item.y - 85455940) <= 40


def test_download_of_an_empty_mission():
    dl = MissionDownload(ADDR)
    dl.start(0.0)
    (ack,) = dl.handle(count_msg(0), 0.1)
    assert ack.get_type() == "MISSION_ACK" and dl.outcome() == []


def test_download_times_out_after_retries_on_one_item():
    dl = MissionDownload(ADDR, item_timeout_s=0.25, retries=4)
    dl.start(0.0)
    dl.handle(count_msg(2), 0.0)
    requests = 1
    while not dl.done:
        requests += len(dl.poll(dl.deadline))
    assert requests == 5
    with pytest.raises(MissionTransferError, match="no MISSION_ITEM_INT 0 after 5 attempts") as err:
        dl.outcome()
    assert err.value.timed_out


def test_download_error_ack_is_a_typed_error():
    dl = MissionDownload(ADDR)
    dl.start(0.0)
    dl.handle(count_msg(2), 0.0)
    dl.handle(mission_ack(int(MavMissionResult.INVALID_SEQUENCE)), 0.1)
    with pytest.raises(MissionTransferError) as err:
        dl.outcome()
    assert err.value.result == MavMissionResult.INVALID_SEQUENCE


# -- clear and set current -------------------------------------------------------------------


def test_clear_retries_then_succeeds_or_reports_refusal():
    cl = MissionClear(ADDR, timeout_s=1.5)
    (m,) = cl.start(0.0)
    assert m.get_type() == "MISSION_CLEAR_ALL"
    (again,) = cl.poll(1.5)
    assert again.get_type() == "MISSION_CLEAR_ALL"
    cl.handle(mission_ack(0), 1.6)
    assert cl.done and not cl.failed

    refused = MissionClear(ADDR)
    refused.start(0.0)
    refused.handle(mission_ack(int(MavMissionResult.DENIED)), 0.1)
    with pytest.raises(MissionTransferError) as err:
        refused.outcome()
    assert err.value.result == MavMissionResult.DENIED and err.value.operation == "clear"


def test_set_current_item_waits_for_mission_current():
    sc = SetCurrentItem(4, ADDR, timeout_s=1.0)
    (m,) = sc.start(0.0)
    assert m.get_type() == "MISSION_SET_CURRENT" and m.seq == 4
    sc.handle(from_vehicle(mav2.MAVLink_mission_current_message(2)), 0.1)  # still the old item
    assert not sc.done
    (again,) = sc.poll(1.0)
    assert again.seq == 4
    sc.handle(from_vehicle(mav2.MAVLink_mission_current_message(4)), 1.1)
    assert sc.outcome() == 4


# -- lossy link simulation -------------------------------------------------------------------


def simulate(
    machine,
    server: MissionServer,
    rng: np.random.Generator,
    *,
    loss: float,
    latency_s: float = 0.005,
    limit_s: float = 300.0,
):
    """Run ``machine`` against ``server`` with independent random loss each way (fake time)."""
    events: list = []
    order = 0

    def transmit(msgs, to: str, t: float) -> None:
        nonlocal order
        for m in msgs:
            if rng.random() >= loss:
                wire = through_wire(m) if to == "server" else m
                heapq.heappush(events, (t + latency_s, order, to, wire))
                order += 1

    transmit(machine.start(0.0), "server", 0.0)
    now = 0.0
    while not machine.done:
        candidates = [t for t in (machine.deadline, server.deadline) if t is not None]
        if events:
            candidates.append(events[0][0])
        now = min(candidates)
        assert now < limit_s, "simulation did not finish"
        while events and events[0][0] <= now:
            _, _, to, msg = heapq.heappop(events)
            if to == "server":
                transmit(server.on(msg, now), "client", now)
            elif not machine.done and machine.wants(msg):
                transmit(machine.handle(msg, now), "server", now)
        if machine.deadline is not None and now >= machine.deadline:
            transmit(machine.poll(now), "server", now)
        if server.deadline is not None and now >= server.deadline:
            transmit(server.poll(now), "client", now)
    return now


def test_upload_then_download_through_20_percent_loss_both_ways():
    mission = items(30)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        server = MissionServer()
        up = MissionUpload(mission, ADDR)
        simulate(up, server, rng, loss=0.2)
        assert up.outcome() == 30, f"seed {seed}"
        dl = MissionDownload(ADDR)
        simulate(dl, server, rng, loss=0.2)
        assert dl.outcome() == mission, f"seed {seed}"


def test_refused_upload_keeps_the_old_mission_in_the_simulation():
    old = items(3)
    server = MissionServer()
    simulate(MissionUpload(old, ADDR), server, np.random.default_rng(1), loss=0.0)
    server.refuse = mav2.MAV_MISSION_NO_SPACE
    up = MissionUpload(items(8), ADDR)
    simulate(up, server, np.random.default_rng(2), loss=0.0)
    with pytest.raises(MissionTransferError) as err:
        up.outcome()
    assert err.value.result == MavMissionResult.NO_SPACE
    dl = MissionDownload(ADDR)
    simulate(dl, server, np.random.default_rng(3), loss=0.0)
    assert dl.outcome() == old


def test_items_from_wire_fields_are_the_items_from_decoded_messages():
    """``MissionItem.from_wire`` (the download's raw path) makes exactly the item that
    ``from_message`` makes of the decoded MISSION_ITEM_INT, field by field with the same
    types and float bits, for random payload bytes (NaNs, infinities, subnormals, legacy
    frame numbers, every command); a global item whose coordinates are out of range is
    refused with the constructor's error."""
    rng = np.random.default_rng(21)
    codec = mav2.MAVLink(None, 1, 1)
    frames = [0, 2, 3, 5, 6, 10, 11, 2, 255]
    for k in range(2000):
        cls = mav2.MAVLink_mission_item_int_message
        payload = bytearray(rng.integers(0, 256, cls.unpacker.size, dtype=np.uint8).tobytes())
        payload[34] = frames[k % len(frames)]  # frame
        fields = cls.unpacker.unpack(bytes(payload))
        p1, p2, p3, p4, x, y, z, seq, command, ts, tc, frame, current, autocontinue, mt = fields
        msg = cls(ts, tc, seq, frame, command, current, autocontinue, p1, p2, p3, p4, x, y, z, mt)
        decoded = codec.decode(bytearray(msg.pack(codec)))
        try:
            expected = MissionItem.from_message(decoded)
        except ValueError as exc:
            with pytest.raises(ValueError, match=str(exc).split(":")[0]):
                MissionItem.from_wire(command, frame, p1, p2, p3, p4, x, y, z, autocontinue)
            continue
        got = MissionItem.from_wire(command, frame, p1, p2, p3, p4, x, y, z, autocontinue)
        for name in ("command", "frame", "x", "y", "autocontinue"):
            a, b = getattr(got, name), getattr(expected, name)
            assert type(a) is type(b) and a == b, (k, name)
        for name in ("param1", "param2", "param3", "param4", "z"):
            a, b = getattr(got, name), getattr(expected, name)
            assert type(a) is float and (a == b or (math.isnan(a) and math.isnan(b))), (k, name)
            assert math.copysign(1, a) == math.copysign(1, b) or math.isnan(a), (k, name)
