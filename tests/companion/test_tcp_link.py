"""TCP links over real sockets on 127.0.0.1: the stream's raw path for transfers, its write
queue when a peer stops reading, and clients that hang up."""

from __future__ import annotations

import asyncio
import socket
import struct

from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.connection import MavlinkConnection
from companion.framing import crc16
from companion.items import MissionItem
from companion.protocols.mission import MissionUpload
from companion.transports import MAX_TCP_WRITE_BUFFER

REL = mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
MISSION = [MissionItem(16, REL, 0, 0, 0, 0.0, 473977420, 85455940 + k, 10.0) for k in range(3)]


def run(coro, timeout_s: float = 20.0):
    async def bounded():
        async with asyncio.timeout(timeout_s):
            return await coro

    return asyncio.run(bounded())


def _frame(msgid: int, crc_extra: int, payload: bytes, seq: int = 0) -> bytes:
    """An unsigned MAVLink 2 frame from system 1, component 1, built by hand."""
    head = bytes((0xFD, len(payload), 0, 0, seq, 1, 1)) + msgid.to_bytes(3, "little")
    crc = crc16(head[1:] + payload + bytes((crc_extra,)))
    return head + payload + struct.pack("<H", crc)


def _request(seq: int) -> bytes:
    """MISSION_REQUEST_INT ``seq`` for system 245, component 191 (the connection's ids)."""
    cls = mav2.MAVLink_mission_request_int_message
    payload = struct.pack("<HBBB", seq, 245, 191, 0)
    return _frame(cls.id, cls.crc_extra, payload, seq=seq + 1)


def _request_hidden_in_a_frame() -> tuple[bytes, int]:
    """An ENCAPSULATED_DATA frame whose tail, from the returned offset on, is byte for byte a
    valid MISSION_REQUEST_INT for item 0 (header, payload and checksum): two payload bytes
    are chosen so that the outer frame's checksum equals the request's."""
    cls = mav2.MAVLink_encapsulated_data_message
    request = _request(0)
    size = 255  # seqnr (2 bytes) and 253 data bytes
    body = request[:-2]
    tail_at = 10 + size - len(body)  # where the request starts in the outer frame
    for free in range(1 << 16):
        payload = free.to_bytes(2, "little") + bytes(size - 2 - len(body)) + body
        outer = _frame(cls.id, cls.crc_extra, payload, seq=7)
        if outer[-2:] == request[-2:]:
            assert outer[tail_at:] == request
            return outer, tail_at
    raise AssertionError("no payload gives the request's checksum")


async def _read_messages(reader: asyncio.StreamReader, parser, kinds: set[str], timeout_s: float):
    """Messages of ``kinds`` read within ``timeout_s`` (stops at the first)."""
    try:
        async with asyncio.timeout(timeout_s):
            while True:
                data = await reader.read(4096)
                if not data:
                    return []
                got = [m for m in parser.parse_buffer(data) or [] if m.get_type() in kinds]
                if got:
                    return got
    except TimeoutError:
        return []


def test_a_request_inside_another_frame_is_not_taken_for_one():
    """The stream's raw path takes a chunk that is exactly one frame only when no partial frame
    is pending: the tail of a frame, read as a chunk of its own, that looks exactly like a
    mission request (checksum included) is the rest of that frame, not a request. A real
    request after it is answered on the raw path."""
    outer, split = _request_hidden_in_a_frame()

    async def main():
        async with MavlinkConnection("tcpin://127.0.0.1:0", heartbeat_period_s=0.2) as conn:
            reader, writer = await asyncio.open_connection("127.0.0.1", conn.local_address()[1])
            writer.transport.get_extra_info("socket").setsockopt(
                socket.IPPROTO_TCP, socket.TCP_NODELAY, 1
            )
            hb = mav2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
            writer.write(bytes(hb.pack(mav2.MAVLink(None, 1, 1))))
            v = await conn.wait_vehicle(1, timeout_s=5)
            encapsulated = conn.messages(["ENCAPSULATED_DATA"], sysid=1)
            upload = asyncio.ensure_future(conn.run(MissionUpload(MISSION, conn.addressing(v)), v))
            parser = mav2.MAVLink(None)
            assert await _read_messages(reader, parser, {"MISSION_COUNT"}, 2.0)

            writer.write(outer[:split])
            await writer.drain()
            await asyncio.sleep(0.1)  # read as a chunk of its own
            writer.write(outer[split:])
            assert not await _read_messages(reader, parser, {"MISSION_ITEM_INT"}, 0.3)
            got = await asyncio.wait_for(encapsulated.__anext__(), 2.0)
            assert got.seqnr == int.from_bytes(outer[10:12], "little")
            assert conn.stats.raw_fed == 0

            writer.write(_request(0))
            (item,) = await _read_messages(reader, parser, {"MISSION_ITEM_INT"}, 2.0)
            assert item.seq == 0 and conn.stats.raw_fed == 1
            upload.cancel()
            writer.close()

    run(main())


def test_a_peer_that_stops_reading_gets_its_packets_in_order_then_drops():
    """Sends to a TCP peer that does not read never block: what the socket does not take is
    queued, beyond MAX_TCP_WRITE_BUFFER queued bytes whole packets are dropped and counted,
    and once the peer reads it gets every packet that was not dropped, in order."""
    packet_size, count = 1000, 6000  # 6 MB: more than the socket buffers and the queue

    async def main():
        accepted: asyncio.Future[socket.socket] = asyncio.get_running_loop().create_future()
        server = socket.create_server(("127.0.0.1", 0))
        server.setblocking(False)
        loop = asyncio.get_running_loop()
        port = server.getsockname()[1]
        with server:
            async with MavlinkConnection(
                f"tcpout://127.0.0.1:{port}", heartbeat_period_s=3600
            ) as conn:
                peer, _ = await asyncio.wait_for(loop.sock_accept(server), 5)
                accepted.set_result(peer)
                link = conn.transports[0]
                async with asyncio.timeout(5):
                    while not link.up:
                        await asyncio.sleep(0.01)
                stats = link.stats
                out0, dropped0 = stats.packets_out, stats.send_dropped
                for k in range(count):
                    link.send(k.to_bytes(8, "big") + bytes(packet_size - 8), None)
                taken = stats.packets_out - out0
                assert stats.send_dropped - dropped0 == count - taken > 0
                # at most the queue's limit plus one packet beyond what the kernel took
                assert taken * packet_size < MAX_TCP_WRITE_BUFFER + (8 << 20)

                received = bytearray()
                with peer:
                    peer.setblocking(False)
                    async with asyncio.timeout(10):
                        while len(received) < taken * packet_size:
                            received += await loop.sock_recv(peer, 1 << 16)
                assert len(received) == taken * packet_size
                numbers = [
                    int.from_bytes(received[i : i + 8], "big")
                    for i in range(0, len(received), packet_size)
                ]
                assert numbers == list(range(taken))

    run(main())


def test_a_client_that_hangs_up_is_forgotten():
    async def main():
        async with MavlinkConnection("tcpin://127.0.0.1:0", heartbeat_period_s=0.1) as conn:
            link = conn.transports[0]
            _, writer = await asyncio.open_connection("127.0.0.1", conn.local_address()[1])
            hb = mav2.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
            writer.write(bytes(hb.pack(mav2.MAVLink(None, 1, 1))))
            await conn.wait_vehicle(1, timeout_s=5)
            assert len(link.peers) == 1
            writer.close()
            async with asyncio.timeout(5):
                while link.peers:
                    await asyncio.sleep(0.01)
            dropped = link.stats.send_dropped
            link.send(b"\xfd", ("tcp", "127.0.0.1", 1))  # to no peer: counted, not sent
            assert link.stats.send_dropped == dropped + 1

    run(main())
