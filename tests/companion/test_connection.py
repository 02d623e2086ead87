"""The MAVLink connection over real sockets on 127.0.0.1 against independent peers (a pymavlink
peer thread with plain sockets, raw asyncio sockets with pymavlink-packed frames, a pty)."""

from __future__ import annotations

import asyncio
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.connection import MavlinkConnection, NoVehicleError
from companion.items import MissionItem
from companion.protocols.base import WaitFor
from companion.protocols.command import Command, CommandSender
from companion.protocols.mission import (
    MavMissionResult,
    MissionDownload,
    MissionTransferError,
    MissionUpload,
)
from companion.transports import Backoff, LinkOpenError
from companion.urls import LinkUrlError
from tests.companion.peer import VehiclePeer

LOCAL = "udpin://127.0.0.1:0"


def run(coro, timeout_s: float = 20.0):
    async def bounded():
        async with asyncio.timeout(timeout_s):
            return await coro

    return asyncio.run(bounded())


async def next_event(events, kind: str, timeout_s: float = 5.0):
    async with asyncio.timeout(timeout_s):
        async for ev in events:
            if ev.kind == kind:
                return ev
    raise AssertionError(f"no {kind} event")


def test_discovers_a_vehicle_and_sends_companion_heartbeats():
    async def main():
        async with MavlinkConnection(LOCAL, heartbeat_period_s=0.1) as conn:
            with VehiclePeer(conn.local_address()[1]) as peer:
                v = await conn.wait_vehicle(timeout_s=5)
                assert (v.sysid, v.compid, v.autopilot) == (1, 1, mav2.MAV_AUTOPILOT_PX4)
                assert v.connected and v.autopilot_name == "PX4"
                await asyncio.to_thread(peer.wait_for, "HEARTBEAT", 3)
                hb = peer.received_of("HEARTBEAT")[-1]
                assert (hb.type, hb.autopilot) == (
                    mav2.MAV_TYPE_ONBOARD_CONTROLLER,
                    mav2.MAV_AUTOPILOT_INVALID,
                )
                assert (hb.get_srcSystem(), hb.get_srcComponent()) == (
                    245,
                    mav2.MAV_COMP_ID_ONBOARD_COMPUTER,
                )
                assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2

    run(main())


def test_several_systems_on_one_link_are_separate_vehicles():
    async def main():
        async with MavlinkConnection(LOCAL) as conn:
            events = conn.events()
            with VehiclePeer(conn.local_address()[1], sysids=(1, 2, 3)):
                vehicles = await conn.wait_vehicles([1, 2, 3], timeout_s=5)
                assert [v.sysid for v in vehicles] == [1, 2, 3]
                found = {(await next_event(events, "discovered")).sysid for _ in range(3)}
                assert found == {1, 2, 3}
                for v in vehicles[1:]:
                    ack = await conn.run(
                        CommandSender(
                            Command.long(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 1), conn.addressing(v)
                        ),
                        v,
                    )
                    assert ack.sends == 1

    run(main())


def test_several_links_at_once_route_to_the_right_peer():
    async def main():
        async with MavlinkConnection([LOCAL, LOCAL]) as conn:
            with (
                VehiclePeer(conn.local_address(0)[1], sysids=(1,)) as p1,
                VehiclePeer(conn.local_address(1)[1], sysids=(2,)) as p2,
            ):
                v1, v2 = await conn.wait_vehicles([1, 2], timeout_s=5)
                assert v1.route[0] is conn.transports[0] and v2.route[0] is conn.transports[1]
                await conn.run(
                    CommandSender(Command.long(mav2.MAV_CMD_NAV_LAND), conn.addressing(v2)), v2
                )
                cmds1 = p1.received_of("COMMAND_LONG")
                cmds2 = p2.received_of("COMMAND_LONG")
                assert cmds1 == [] and [c.target_system for c in cmds2] == [2]

    run(main())


def test_hostile_input_is_counted_and_never_breaks_the_link():
    rng = np.random.default_rng(5)

    async def main():
        async with MavlinkConnection(LOCAL) as conn:
            with VehiclePeer(conn.local_address()[1]) as peer:
                await conn.wait_vehicle(timeout_s=5)
                stream = conn.messages("SYSTEM_TIME", sysid=1)
                good = peer.packed(mav2.MAVLink_system_time_message(0, 4242))
                bad_crc = bytearray(good)
                bad_crc[-2] ^= 0xFF
                unknown = bytearray(peer.packed(mav2.MAVLink_system_time_message(0, 1)))
                unknown[7:10] = b"\x39\x30\x00"  # message id 12345: not in the dialect
                for _ in range(30):
                    peer.send_raw(
                        rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
                    )
                peer.send_raw(bytes(bad_crc))
                peer.send_raw(good[:9])  # truncated
                peer.send_raw(bytes(unknown))
                peer.send_raw(b"no markers here, just text" + good)  # garbage then a valid frame
                msg = await stream.get(5.0)
                assert msg.time_boot_ms == 4242
                await asyncio.sleep(0.2)
                s = conn.stats
                assert s.bad_packets >= 2 and s.truncated_frames >= 1 and s.unknown_messages >= 1
                # the link still works after all that
                v = conn.vehicles[1]
                await conn.run(
                    CommandSender(Command.long(mav2.MAV_CMD_NAV_LAND), conn.addressing(v)), v
                )

    run(main())


def test_link_loss_is_detected_and_recovery_surfaced():
    async def main():
        async with MavlinkConnection(LOCAL, link_timeout_s=0.5) as conn:
            events = conn.events()
            with VehiclePeer(conn.local_address()[1], heartbeat_period_s=0.1) as peer:
                v = await conn.wait_vehicle(timeout_s=5)
                peer.state.heartbeats = False
                lost = await next_event(events, "lost")
                assert lost.sysid == 1 and "no HEARTBEAT" in lost.detail and not v.connected
                with pytest.raises(NoVehicleError):
                    await conn.wait_vehicle(1, timeout_s=0.05)
                peer.state.heartbeats = True
                back = await next_event(events, "regained")
                assert back.sysid == 1 and v.connected

    run(main())


def test_message_streams_are_bounded_and_keep_the_newest():
    async def main():
        async with MavlinkConnection(LOCAL) as conn:
            with VehiclePeer(conn.local_address()[1]) as peer:
                await conn.wait_vehicle(timeout_s=5)
                stream = conn.messages(["SYSTEM_TIME"], sysid=1, maxsize=5)
                for i in range(50):
                    peer.send(mav2.MAVLink_system_time_message(0, i))
                async with asyncio.timeout(5):
                    while stream.received < 50:
                        await asyncio.sleep(0.01)
                assert len(stream) == 5 and stream.dropped == 45
                assert [stream.get_nowait().time_boot_ms for _ in range(5)] == [45, 46, 47, 48, 49]
                stream.close()
                assert stream not in [s.stream for s in conn._subs]
        assert stream.closed

    run(main())


def _hb_frame(sysid: int = 1) -> bytes:
    codec = mav2.MAVLink(None, sysid, 1)
    return bytes(
        mav2.MAVLink_heartbeat_message(2, mav2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 3, 3).pack(codec)
    )


def test_tcp_client_reconnects_with_backoff():
    async def main():
        accepted = []

        async def vehicle(reader, writer):
            accepted.append(writer)
            writer.write(_hb_frame())
            await writer.drain()
            if len(accepted) == 1:
                await asyncio.sleep(0.1)
                writer.close()  # drop the first connection
                return
            while not reader.at_eof():
                data = await reader.read(4096)
                if not data:
                    break

        server = await asyncio.start_server(vehicle, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        async with (
            server,
            MavlinkConnection(
                f"tcpout://127.0.0.1:{port}",
                backoff=Backoff(0.05, 0.2),
                rng=np.random.default_rng(0),
            ) as conn,
        ):
            events = conn.events()
            v = await conn.wait_vehicle(timeout_s=5)
            assert v.autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA and v.mode == "GUIDED"
            await next_event(events, "link_down")
            await next_event(events, "link_up")
            assert conn.transports[0].stats.reconnects >= 1
            # our side is up once the kernel accepted; the server's callback runs later
            async with asyncio.timeout(2.0):
                while len(accepted) < 2:
                    await asyncio.sleep(0.01)

    run(main())


def test_backoff_grows_with_jitter_and_is_capped():
    b = Backoff(0.5, 4.0)
    rng = np.random.default_rng(1)
    delays = [b.delay(n, rng) for n in range(8)]
    caps = [min(4.0, 0.5 * 2**n) for n in range(8)]
    assert all(0.5 * c <= d < c for d, c in zip(delays, caps, strict=True))
    assert len(set(delays)) == 8
    with pytest.raises(ValueError, match="max_s"):
        Backoff(2.0, 1.0)


def test_tcp_server_accepts_a_vehicle_and_answers_it():
    async def main():
        async with MavlinkConnection("tcpin://127.0.0.1:0", heartbeat_period_s=0.1) as conn:
            reader, writer = await asyncio.open_connection("127.0.0.1", conn.local_address()[1])
            writer.write(_hb_frame(7))
            v = await conn.wait_vehicle(7, timeout_s=5)
            assert v.sysid == 7
            parser = mav2.MAVLink(None)
            got = []
            async with asyncio.timeout(5):
                while not any(m.get_type() == "HEARTBEAT" for m in got):
                    got += parser.parse_buffer(await reader.read(1024)) or []
            writer.close()

    run(main())


def test_udpout_reaches_a_listening_vehicle():
    import socket

    async def main():
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        loop = asyncio.get_running_loop()
        async with MavlinkConnection(
            f"udpout://127.0.0.1:{sock.getsockname()[1]}", heartbeat_period_s=0.1
        ) as conn:
            data, addr = await asyncio.wait_for(loop.sock_recvfrom(sock, 2048), 5)
            assert mav2.MAVLink(None).parse_buffer(data)[0].get_type() == "HEARTBEAT"
            await loop.sock_sendto(sock, _hb_frame(3), addr)
            assert (await conn.wait_vehicle(3, timeout_s=5)).sysid == 3
        sock.close()

    run(main())


def test_serial_link_over_a_pty():
    async def main():
        master, slave = os.openpty()
        path = os.ttyname(slave)
        try:
            async with MavlinkConnection(
                f"serial://{path}:57600", heartbeat_period_s=0.1, backoff=Backoff(0.05, 0.1)
            ) as conn:
                events = conn.events()
                await next_event(events, "link_up")
                os.write(master, _hb_frame(4))
                v = await conn.wait_vehicle(4, timeout_s=5)
                assert v.sysid == 4
                loop = asyncio.get_running_loop()
                data = await asyncio.wait_for(loop.run_in_executor(None, os.read, master, 1024), 5)
                assert mav2.MAVLink(None).parse_buffer(data)[0].get_type() == "HEARTBEAT"
                os.close(master)
                master = -1
                await next_event(events, "link_down")
        finally:
            os.close(slave)
            if master >= 0:
                os.close(master)

    run(main())


def test_tlog_is_readable_by_mavlogdump(tmp_path):
    async def main():
        async with MavlinkConnection(LOCAL, heartbeat_period_s=0.1, tlog_dir=tmp_path) as conn:
            with VehiclePeer(conn.local_address()[1]) as peer:
                await conn.wait_vehicle(timeout_s=5)
                peer.send(mav2.MAVLink_system_time_message(0, 777))
                await conn.wait_message("SYSTEM_TIME", sysid=1, timeout_s=5)
                await asyncio.sleep(0.3)

    run(main())
    tlog = tmp_path / "vehicle-1.tlog"
    assert tlog.stat().st_size > 0
    tool = Path(sys.executable).parent / "mavlogdump.py"
    out = subprocess.run(
        [sys.executable, str(tool), "--types", "HEARTBEAT,SYSTEM_TIME", str(tlog)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "SYSTEM_TIME {time_unix_usec : 0, time_boot_ms : 777}" in out.stdout  # received
    assert "HEARTBEAT {type : 18, autopilot : 8," in out.stdout  # ours, sent
    assert "HEARTBEAT {type : 2, autopilot : 12," in out.stdout  # the vehicle's


def test_mission_round_trip_and_refusal_over_udp():
    rel = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    mission = [
        MissionItem(16, rel, 0, 0, 0, float("nan"), 473977420 + 10 * k, 85455940, 10.0 + k)
        for k in range(12)
    ]

    async def main():
        async with MavlinkConnection(LOCAL) as conn:
            with VehiclePeer(conn.local_address()[1]) as peer:
                v = await conn.wait_vehicle(timeout_s=5)
                addr = conn.addressing(v)
                assert await conn.run(MissionUpload(mission, addr), v) == 12
                assert await conn.run(MissionDownload(addr), v) == mission
                peer.state.refuse_upload = mav2.MAV_MISSION_NO_SPACE
                with pytest.raises(MissionTransferError) as err:
                    await conn.run(MissionUpload(mission[:3], addr), v)
                assert err.value.result == MavMissionResult.NO_SPACE
                peer.state.refuse_upload = None
                assert await conn.run(MissionDownload(addr), v) == mission  # the old mission stays

    run(main())


def test_datagrams_queued_behind_an_answered_request_are_all_delivered():
    """The UDP reader stops its batch after a datagram whose handling sent a reply (the next
    one is usually a round trip away); datagrams already queued behind it still arrive."""
    rel = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    mission = [MissionItem(16, rel, 0, 0, 0, 0.0, 473977420, 85455940 + k, 10.0) for k in range(2)]
    codec = mav2.MAVLink(None, 1, 1)

    def frame(msg) -> bytes:
        data = bytes(msg.pack(codec))
        codec.seq = (codec.seq + 1) % 256
        return data

    async def main():
        async with MavlinkConnection(LOCAL) as conn:
            port = conn.local_address()[1]
            vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            vehicle.bind(("127.0.0.1", 0))
            vehicle.settimeout(2.0)
            with vehicle:
                vehicle.sendto(
                    frame(mav2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)), ("127.0.0.1", port)
                )
                v = await conn.wait_vehicle(1, timeout_s=5)
                stream = conn.messages("SYSTEM_TIME", sysid=1)
                upload = asyncio.ensure_future(
                    conn.run(MissionUpload(mission, conn.addressing(v)), v)
                )
                await asyncio.sleep(0.05)  # the MISSION_COUNT is out
                burst = [frame(mav2.MAVLink_mission_request_int_message(245, 191, 0, 0))]
                burst += [frame(mav2.MAVLink_system_time_message(0, k)) for k in range(30)]
                for data in burst:  # all queued before the event loop runs again
                    vehicle.sendto(data, ("127.0.0.1", port))
                got = [(await stream.get(2.0)).time_boot_ms for _ in range(30)]
                assert got == list(range(30))
                parser = mav2.MAVLink(None)
                answers = []
                while not any(m.get_type() == "MISSION_ITEM_INT" for m in answers):
                    answers += parser.parse_buffer(vehicle.recv(1024)) or []
                item = next(m for m in answers if m.get_type() == "MISSION_ITEM_INT")
                assert item.seq == 0
                upload.cancel()

    run(main())


def test_transfer_requests_take_the_raw_path_and_odd_frames_the_normal_one(tmp_path):
    """A mission upload's requests reach the machine undecoded (``LinkStats.raw_fed``) when
    a datagram is exactly one well-formed request; a corrupt one is a bad packet and not
    answered, one for another mission type is ignored, one sharing its datagram with another
    frame is answered through the normal path; streams and the tlog still see every valid
    request, and the items sent are the bytes pymavlink would pack."""
    rel = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    mission = [
        MissionItem(16, rel, 0, 0, 0, float("nan"), 473977420, 85455940 + k, 10.0 + k)
        for k in range(3)
    ]
    codec = mav2.MAVLink(None, 1, 1)

    def frame(msg) -> bytes:
        data = bytes(msg.pack(codec))
        codec.seq = (codec.seq + 1) % 256
        return data

    def request(seq: int, mission_type: int = 0, cls=mav2.MAVLink_mission_request_int_message):
        return frame(cls(245, 191, seq, mission_type))

    async def main(tlog_dir: Path):
        async with MavlinkConnection(LOCAL, tlog_dir=tlog_dir) as conn:
            loop = asyncio.get_running_loop()
            port = conn.local_address()[1]
            vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            vehicle.bind(("127.0.0.1", 0))
            vehicle.setblocking(False)
            parser = mav2.MAVLink(None)

            sent = [0]  # bytes the vehicle sent

            def send(data: bytes) -> None:
                sent[0] += vehicle.sendto(data, ("127.0.0.1", port))

            async def answer(*datagrams: bytes, expect: bool = True):
                for data in datagrams:
                    send(data)
                try:
                    async with asyncio.timeout(1.0 if expect else 0.2):
                        while True:
                            for m in parser.parse_buffer(await loop.sock_recv(vehicle, 2048)) or []:
                                if m.get_type() in ("MISSION_COUNT", "MISSION_ITEM_INT"):
                                    return m
                except TimeoutError:
                    return None

            with vehicle:
                send(frame(mav2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)))
                v = await conn.wait_vehicle(1, timeout_s=5)
                stream = conn.messages(["MISSION_REQUEST_INT", "MISSION_REQUEST"], sysid=1)
                upload = asyncio.ensure_future(
                    conn.run(MissionUpload(mission, conn.addressing(v)), v)
                )
                assert (await answer()).get_type() == "MISSION_COUNT"
                corrupt = bytearray(request(0))
                corrupt[-1] ^= 0x5A
                assert await answer(bytes(corrupt), expect=False) is None
                assert conn.stats.bad_packets == 1
                assert await answer(request(0, mission_type=2), expect=False) is None
                items = [await answer(request(0))]
                legacy = mav2.MAVLink_mission_request_message
                items.append(await answer(request(1, cls=legacy)))
                both = request(2) + frame(mav2.MAVLink_system_time_message(0, 5))
                items.append(await answer(both))
                assert [m.seq for m in items] == [0, 1, 2]
                assert [MissionItem.from_message(m) for m in items] == mission
                assert [m.current for m in items] == [1, 0, 0]
                reference = mav2.MAVLink(None, 245, 191)
                for m in items:  # byte for byte what pymavlink packs (but for the sequence)
                    reference.seq = m.get_seq()
                    ref = mission[m.seq].to_message(m.seq, target_system=1, target_component=1,
                                                    current=m.seq == 0)  # fmt: skip
                    assert bytes(m.get_msgbuf()) == bytes(ref.pack(reference))
                send(frame(mav2.MAVLink_mission_ack_message(245, 191, 0, 0)))
                assert await asyncio.wait_for(upload, 2.0) == 3
                assert conn.stats.raw_fed == 2  # items 0 and 1
                # every datagram counted once, taken raw or not (the reader sums up per read)
                assert conn.transports[0].stats.bytes_in == sent[0]
                assert conn.transports[0].peers == [vehicle.getsockname()]
                got = []
                while (m := stream.get_nowait()) is not None:
                    got.append((m.get_type(), m.seq, m.mission_type))
                assert got == [
                    ("MISSION_REQUEST_INT", 0, 2),
                    ("MISSION_REQUEST_INT", 0, 0),
                    ("MISSION_REQUEST", 1, 0),
                    ("MISSION_REQUEST_INT", 2, 0),
                ]
                assert v.latest["SYSTEM_TIME"].time_boot_ms == 5

    run(main(tmp_path))
    # pymavlink's tlog reader takes the 8-byte timestamp before each frame as such (a
    # robust parse of the raw bytes can lose a frame to a timestamp byte that looks like a
    # frame start).
    log = mavutil.mavlink_connection(str(tmp_path / "vehicle-1.tlog"))
    requests = []
    while (m := log.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST"])) is not None:
        requests.append(m.seq)
    log.close()
    assert requests == [0, 0, 1, 2]  # what the vehicle sent that was well formed


@pytest.mark.parametrize("wait_s", [0.001, 0.0])
def test_udp_reader_waits_for_answers_only_while_one_machine_runs(wait_s):
    """With ``answer_wait_s`` the UDP reader waits for the vehicle's next request after each
    item (no event-loop turn per round trip), but only while the upload is the only machine
    on the connection: with a second one running (or ``answer_wait_s=0``) it never waits, and
    with two machines for the vehicle its requests are decoded (no raw path)."""
    rel = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    mission = [MissionItem(16, rel, 0, 0, 0, 0.0, 473977420, 85455940 + k, 9.0) for k in range(30)]

    async def main():
        async with MavlinkConnection(LOCAL, answer_wait_s=wait_s) as conn:
            with VehiclePeer(conn.local_address()[1]):
                v = await conn.wait_vehicle(timeout_s=5)
                addr = conn.addressing(v)
                stats = conn.transports[0].stats
                assert await conn.run(MissionUpload(mission, addr), v) == 30
                alone = (stats.answer_waits, stats.answers_in_wait, conn.stats.raw_fed)
                never = WaitFor(["SYSTEM_TIME"], lambda m: False, timeout_s=30, what="nothing")
                other = asyncio.ensure_future(conn.run(never, v))
                await asyncio.sleep(0)
                assert await conn.run(MissionUpload(mission, addr), v) == 30
                other.cancel()
                together = (stats.answer_waits, stats.answers_in_wait, conn.stats.raw_fed)
                return alone, together

    alone, together = run(main())
    if wait_s:
        assert alone[0] >= alone[1] > 0  # waited, and answers came within the wait
    else:
        assert alone[:2] == (0, 0)
    assert alone[2] == 30  # every request took the raw path
    assert together == alone  # no waits, no raw path while two machines ran


class _SilentVehicle(threading.Thread):
    """A PX4-like vehicle on its own socket that answers an upload's items at once, but
    ignores the first copy of item ``silent_at`` (the companion resends it after its
    timeout), so the companion's answer wait after that item gets nothing. Over UDP, or with
    ``tcp`` listening for the companion's TCP connection."""

    def __init__(
        self, companion: tuple[str, int] | None, silent_at: int, tcp: bool = False
    ) -> None:
        super().__init__(daemon=True)
        self.tcp = tcp
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        if tcp:
            self.sock.listen(1)
        self.sock.settimeout(0.05)
        self.stream: socket.socket | None = None  # the accepted TCP connection
        self.companion = companion  # None: learnt from the first datagram (udpout)
        self.silent_at = silent_at
        self.ignored = 0
        self.stop = threading.Event()
        self.codec = mav2.MAVLink(None, 1, 1)

    def send(self, msg) -> None:
        if self.stream is not None:
            self.stream.sendall(msg.pack(self.codec))
        elif self.companion is not None and not self.tcp:
            self.sock.sendto(msg.pack(self.codec), self.companion)

    def receive(self) -> bytes | None:
        """The next bytes from the companion, or None after 0.05 s without any."""
        try:
            if not self.tcp:
                data, addr = self.sock.recvfrom(4096)
                if self.companion is None:
                    self.companion = addr
                return data
            if self.stream is None:
                self.stream, _ = self.sock.accept()
                self.stream.settimeout(0.05)
                self.stream.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return self.stream.recv(4096)
        except TimeoutError:
            return None

    def run(self) -> None:
        parser = mav2.MAVLink(None)
        count = 0
        beat = 0.0
        while not self.stop.is_set():
            if time.monotonic() - beat > 1.0:  # rarely: a heartbeat is an answer to a wait too
                self.send(mav2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3))
                beat = time.monotonic()
            first = self.companion is None and self.stream is None
            data = self.receive()
            if data is None:
                continue
            if first:
                beat = 0.0
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "MISSION_COUNT":
                    count = m.count
                    self.send(mav2.MAVLink_mission_request_int_message(245, 191, 0, 0))
                elif m.get_type() == "MISSION_ITEM_INT":
                    if m.seq == self.silent_at and not self.ignored:
                        self.ignored += 1
                        continue
                    if m.seq + 1 < count:
                        self.send(mav2.MAVLink_mission_request_int_message(245, 191, m.seq + 1, 0))
                    else:
                        self.send(mav2.MAVLink_mission_ack_message(245, 191, 0, 0))

    def close(self) -> None:
        if self.stream is not None:
            self.stream.close()
        self.sock.close()


def test_no_answer_wait_once_the_machine_has_finished():
    """A reader waits for answers only while the one running machine still expects some: once
    it is done (a download that just sent its final ACK, which nobody answers) the wait is 0
    even before its driver returns, so the reader does not hold the event loop for a wait
    that can only time out (up to a kernel tick, 4 ms, per transfer)."""

    async def main():
        async with MavlinkConnection(LOCAL, answer_wait_s=0.002) as conn:
            with VehiclePeer(conn.local_address()[1]):
                v = await conn.wait_vehicle(timeout_s=5)
                assert conn.answer_wait_now() == 0.0  # no machine
                never = WaitFor(["SYSTEM_TIME"], lambda m: False, timeout_s=30, what="nothing")
                task = asyncio.ensure_future(conn.run(never, v))
                await asyncio.sleep(0)
                assert conn.answer_wait_now() == 0.002
                never._finish()  # what a machine's last step does, before the driver returns
                assert conn.answer_wait_now() == 0.0
                task.cancel()
                with pytest.raises(asyncio.CancelledError):
                    await task
                assert conn.answer_wait_now() == 0.0

    run(main())


@pytest.mark.parametrize("kind", ["udpin", "udpout", "tcpout"])
def test_answer_waits_end_when_the_vehicle_is_silent_and_never_stall_the_loop(kind):
    """The reader's answer wait (UDP: a blocking read with a receive timeout, every other read
    and send does not block; TCP: poll on a duplicate of the socket, then a non-blocking read)
    gets its answer when the vehicle answers at once, and ends when it does not: while the
    vehicle ignores an item for 0.3 s, other tasks keep running (a ticker's longest gap stays
    far below that; the design bound is 5 ms plus one wait), the upload resends the item
    after its timeout and completes."""
    rel = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    mission = [MissionItem(16, rel, 0, 0, 0, 0.0, 473977420, 85455940 + k, 9.0) for k in range(8)]

    async def main():
        vehicle = _SilentVehicle(None, silent_at=4, tcp=kind == "tcpout")
        port = vehicle.sock.getsockname()[1]
        url = LOCAL if kind == "udpin" else f"{kind}://127.0.0.1:{port}"
        async with MavlinkConnection(url, heartbeat_period_s=0.05) as conn:
            if kind == "udpin":
                vehicle.companion = ("127.0.0.1", conn.local_address()[1])
            vehicle.start()
            try:
                v = await conn.wait_vehicle(timeout_s=5)
                dropped = conn.transports[0].stats.send_dropped  # TCP: heartbeats before connect
                gaps: list[float] = []
                loop = asyncio.get_running_loop()

                async def ticker() -> None:
                    while True:
                        t = loop.time()
                        await asyncio.sleep(0.002)
                        gaps.append(loop.time() - t)

                tick = asyncio.ensure_future(ticker())
                up = MissionUpload(mission, conn.addressing(v), timeout_s=0.3)
                assert await conn.run(up, v) == 8
                tick.cancel()
                stats = conn.transports[0].stats
                return up.resends, stats, max(gaps), vehicle.ignored, stats.send_dropped - dropped
            finally:
                vehicle.stop.set()
                vehicle.join(2.0)
                vehicle.close()

    resends, stats, longest_gap_s, ignored, dropped = run(main())
    assert ignored == 1 and resends == 1  # the silence happened, and the item went again
    assert stats.answers_in_wait > 0  # answers came within waits
    assert stats.answer_waits > stats.answers_in_wait  # and the wait after item 4 ended empty
    assert longest_gap_s < 0.1  # the loop ran on through the 0.3 s of silence
    assert dropped == stats.send_errors == 0


def test_bad_urls_and_busy_ports_fail_clearly():
    with pytest.raises(LinkUrlError, match="unknown scheme 'ftp'"):
        MavlinkConnection("ftp://x:1")
    with pytest.raises(ValueError, match="answer_wait_s must be in"):
        MavlinkConnection(LOCAL, answer_wait_s=0.5)
    with pytest.raises(ValueError, match="link_timeout_s"):
        MavlinkConnection(LOCAL, link_timeout_s=0)

    async def main():
        async with MavlinkConnection("tcpin://127.0.0.1:0") as first:
            port = first.local_address()[1]
            with pytest.raises(LinkOpenError, match="cannot listen"):
                async with MavlinkConnection(f"tcpin://127.0.0.1:{port}"):
                    pass

    run(main())
