"""Byte transports under a MAVLink connection: UDP in/out, TCP in/out, serial.

Each transport moves raw bytes between asyncio and its :class:`Sink` (the connection), which
owns framing and parsing. A transport knows its *peers* (UDP source addresses, TCP clients,
the one serial device) so that replies go where a vehicle was heard from. No transport ever
blocks the event loop on a send: sends that cannot be queued (a TCP peer that stopped reading,
a full serial buffer) are dropped and counted. The one wait is a UDP or TCP reader's for an
answer while the sink asks for it (``Sink.answer_wait_now``: during a mission transfer, the
vehicle's next request is about 0.1 ms away): no new wait starts after
:data:`MAX_ANSWER_WAITS_S` in one read, and one wait lasts at most the larger of the sink's
wait and one kernel timer tick.

TCP clients (``tcpout``) and serial ports reconnect after a failure with exponential backoff
and jitter: the n-th consecutive failure waits ``min(backoff_max_s, backoff_min_s * 2**n)``
times a random factor in [0.5, 1) drawn from the transport's ``numpy.random.Generator``.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import os
import select
import socket
import struct
import termios
import time
import tty
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from companion.framing import MARKER_V2, OVERHEAD_V2, frame_key
from companion.urls import Endpoint, LinkUrlError

PeerKey = Hashable
MAX_TCP_WRITE_BUFFER = 1 << 20
"""Bytes queued to one TCP peer beyond which further packets to it are dropped."""
UDP_RECV_BUFFER = 65535
"""Bytes read per datagram (the largest UDP payload)."""
MAX_DATAGRAMS_PER_READ = 64
"""Datagrams read per wake-up of a UDP socket before other work gets its turn."""
MAX_ANSWER_WAITS_S = 0.005
"""Time (s) after which one read of a socket starts no new wait for an answer (see
``Sink.answer_wait_now``): the event loop is held up by a read for at most this plus one
wait."""
TCP_RECV_BUFFER = 65536
"""Bytes read from a TCP connection at a time."""
DONTWAIT: int = getattr(socket, "MSG_DONTWAIT", 0)
"""``MSG_DONTWAIT`` where the platform has it (Linux, the BSDs, macOS), else 0."""


def _timeval(seconds: float) -> bytes:
    """``seconds`` as a ``struct timeval`` for ``SO_RCVTIMEO`` (at least 1 µs: 0 is none)."""
    usec = max(1, round(seconds * 1e6))
    return struct.pack("@ll", usec // 1_000_000, usec % 1_000_000)


class LinkOpenError(OSError):
    """A link could not be opened at all (e.g. the UDP/TCP port is already in use)."""


RawTaker = Callable[["Transport", PeerKey, bytes], "bytes | None"]
"""Takes one unsigned MAVLink 2 frame undecoded (see ``Sink.raw_takers``): returns the packet
to send back to the peer it came from (``b""``: taken, nothing to send back), or ``None`` when
it did not take the frame (then the bytes go to ``Sink.on_bytes``)."""


class Sink(Protocol):
    """Where a transport delivers bytes and state changes (implemented by the connection)."""

    raw_takers: Mapping[int, RawTaker]
    """Raw takers by frame key (``system id << 24 | message id``, as
    :func:`companion.framing.frame_key` computes it). Every transport offers a datagram, or
    a chunk of a stream read in one piece, that is exactly one unsigned MAVLink 2 frame to
    the taker of its key, if there is one (a stream's chunk only while no partial frame of
    that stream is pending: :meth:`stream_pending`), and sends the taker's answer back
    itself."""

    def on_bytes(self, transport: Transport, peer: PeerKey, data: bytes, datagram: bool) -> None:
        """Bytes from ``peer`` that no raw taker took: a chunk of a stream, or a whole
        datagram (``datagram``)."""
        ...

    def stream_pending(self, transport: Transport, peer: PeerKey) -> bool:
        """True while bytes of a partial frame from stream ``peer`` wait for the rest (then
        the next chunk continues them and is no frame of its own)."""
        ...

    def on_peer_closed(self, transport: Transport, peer: PeerKey) -> None: ...

    def on_transport_state(self, transport: Transport, up: bool, detail: str) -> None: ...

    def answer_wait_now(self) -> float:
        """Seconds a UDP reader that just delivered a datagram whose handling sent a reply
        waits for the next datagram before returning to the event loop (0: not at all)."""
        ...


def offer_stream_chunk(
    takers: Mapping[int, RawTaker], transport: Transport, peer: PeerKey, data: bytes
) -> bytes | None:
    """The raw taker's answer to ``data``, a chunk read from stream ``peer`` (TCP, serial) in
    one piece, when it is exactly one unsigned MAVLink 2 frame that one of ``takers`` takes;
    ``None``: none took it (the bytes are for ``Sink.on_bytes``). Only for a chunk that
    follows no partial frame (``Sink.stream_pending``). On a request/answer link (a mission
    transfer) nearly every chunk is one frame."""
    take = takers.get(frame_key(data)) if takers else None
    return None if take is None else take(transport, peer, data)


@dataclass
class TransportStats:
    """Counters of one transport."""

    bytes_in: int = 0
    bytes_out: int = 0
    packets_out: int = 0
    send_dropped: int = 0
    send_errors: int = 0
    answer_waits: int = 0
    """Times a UDP reader waited for an answer after a reply (``Sink.answer_wait_now``)."""
    answers_in_wait: int = 0
    """Waits that ended with a datagram to read (the others timed out)."""
    reconnects: int = 0
    last_error: str = ""
    extra: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class Backoff:
    """Reconnect delays: ``min(max_s, min_s * 2**attempt) * U[0.5, 1)``."""

    min_s: float = 0.5
    max_s: float = 10.0

    def __post_init__(self) -> None:
        if self.min_s <= 0:
            raise ValueError(f"backoff min_s must be positive, got {self.min_s}")
        if self.max_s < self.min_s:
            raise ValueError(f"backoff max_s must be >= min_s, got {self.max_s} < {self.min_s}")

    def delay(self, attempt: int, rng: np.random.Generator) -> float:
        base = min(self.max_s, self.min_s * 2.0 ** min(attempt, 30))
        return base * float(rng.uniform(0.5, 1.0))


class Transport:
    """Base class: one endpoint's sockets. Subclasses implement :meth:`open` and :meth:`send`."""

    def __init__(self, endpoint: Endpoint, sink: Sink) -> None:
        self.endpoint = endpoint
        self.sink = sink
        self.stats = TransportStats()
        self.up = False
        self._closing = False

    @property
    def name(self) -> str:
        return self.endpoint.url

    @property
    def peers(self) -> list[PeerKey]:
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) of a listening transport, else ``None``."""
        return None

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        """Send ``data`` to ``peer`` (``None``: to every known peer)."""
        raise NotImplementedError

    async def close(self) -> None:
        self._closing = True

    def _set_state(self, up: bool, detail: str) -> None:
        if not up:
            self.stats.last_error = detail
        if up != self.up:
            self.up = up
            self.sink.on_transport_state(self, up, detail)


def _resolve_bind(endpoint: Endpoint) -> tuple[str, int]:
    return (endpoint.host, endpoint.port)


class _AnswerWait:
    """The answer waits of one read of a socket that is blocking at the descriptor (see
    :class:`_UdpBase`): the socket's receive timeout (``SO_RCVTIMEO``) as last set, the
    read's bound of :data:`MAX_ANSWER_WAITS_S`, and a ``poll`` for the rest of a wait that the
    kernel ended early (it counts the timeout in timer ticks)."""

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self._seconds = 0.0  # the timeout as last set; 0: none (a read blocks until data)
        self._poller = select.poll()
        self._poller.register(sock.fileno(), select.POLLIN)
        self._until = 0.0  # no new wait after this (time.monotonic); 0: none started yet
        self._end = 0.0  # when the current wait ends
        self.flags = DONTWAIT
        """The flags of the next read: ``MSG_DONTWAIT``, or 0 while a wait blocks it."""
        self.waiting = False
        """A wait is on and its answer not read yet (it may have left the blocking read for
        ``poll``)."""
        self.waits = 0
        """Waits started in this read."""
        self.answered = 0
        """Waits of this read that got their answer."""

    def new_read(self) -> None:
        self._until = 0.0
        self.waits = self.answered = 0
        self.flags = DONTWAIT
        self.waiting = False

    def arm(self, wait_s: float) -> bool:
        """A reply went out and the sink asks for a wait of ``wait_s``: True when the next
        read is to block for the answer (the timeout is set), False when the read is to end
        (no wait asked for, none possible, or the read's waits are used up)."""
        if wait_s <= 0 or not DONTWAIT:
            return False
        if wait_s != self._seconds:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(wait_s))
            self._seconds = wait_s
        now = time.monotonic()
        if not self._until:
            self._until = now + MAX_ANSWER_WAITS_S
        elif now >= self._until:
            return False
        self.waits += 1
        self._end = now + wait_s
        self.flags = 0
        self.waiting = True
        return True

    def nothing_read(self) -> bool:
        """A read found nothing: True when the read is to try again (a blocking read that the
        kernel ended at a timer tick before the wait's end, and data came while ``poll``
        waited out the rest), False when the read is over."""
        if self.flags:
            return False  # a non-blocking read: nothing pending
        self.flags = DONTWAIT
        left = self._end - time.monotonic()
        return left > 0 and bool(self._poller.poll(left * 1e3))

    def got_data(self) -> None:
        """A read returned data: the wait, if one was on, got its answer."""
        if self.waiting:
            self.answered += 1
            self.waiting = False
            self.flags = DONTWAIT

    def stop(self) -> None:
        """End the wait that is on without an answer (a read error)."""
        self.waiting = False
        self.flags = DONTWAIT


class _UdpBase(Transport):
    """A UDP socket read from the event loop with ``add_reader``.

    asyncio's own datagram transport receives into a fresh 256 KiB buffer for every datagram,
    which costs tens of microseconds per packet; a mission transfer is one round trip per
    item, so this reads into one preallocated buffer instead (the datagrams pending when the
    socket becomes readable, at most ``MAX_DATAGRAMS_PER_READ`` at a time so other work is not
    starved) and sends with plain ``sendto``. Every read and send but the answer wait below
    passes ``MSG_DONTWAIT``, so none of them ever blocks.

    A datagram that is exactly one unsigned MAVLink 2 frame with a raw taker for its key
    (``Sink.raw_takers``: during a transfer, the vehicle's requests) goes to that taker, and
    the reader sends its answer back itself; every other datagram goes to ``Sink.on_bytes``.
    That skips the layers between socket and protocol machine on the one path where they
    cost the most: a Python client's CPU per round trip is mostly interpreter work, and
    when it shares a CPU with the vehicle (loopback), the vehicle's work in between evicts
    ours from the caches, so every step costs two to three times what it does in a hot
    loop (measured under "Benchmark: mission upload" in docs/companion.md). Counters are
    summed up per read and added to :attr:`stats` once on the way out.

    After a datagram whose handling sent a reply, the reader either returns to the event loop
    or, while ``sink.answer_wait_now()`` is positive, reads the socket once more *blocking*,
    for at most that long (the socket's ``SO_RCVTIMEO``), and handles the peer's answer at
    once; it starts no new wait after :data:`MAX_ANSWER_WAITS_S` per read. A round trip then
    costs no turn of the event loop (about a third of a Python client's CPU per mission item)
    and one system call fewer than waiting in ``poll`` first (measured under "Benchmark:
    mission upload" in docs/companion.md). The kernel counts that timeout in timer ticks
    (4 ms at ``HZ=250``), so a blocking read may end early, and then ``poll`` waits out the
    rest: a wait lasts at least the sink's wait and at most the larger of it and one tick, and
    one read holds the event loop up for at most :data:`MAX_ANSWER_WAITS_S` plus one wait.
    Without ``MSG_DONTWAIT`` (not POSIX) the socket is non-blocking and never waits."""

    _sock: socket.socket | None = None
    _loop: asyncio.AbstractEventLoop | None = None
    _fixed_peer: PeerKey | None = None
    """The peer every datagram is from (a connected socket's remote), or ``None``: each is
    from its source address, recorded in :attr:`_heard`."""

    def __init__(self, endpoint: Endpoint, sink: Sink) -> None:
        super().__init__(endpoint, sink)
        self._heard: dict[tuple[str, int], None] = {}
        """Source addresses heard from, in the order first heard (a bound socket's peers)."""

    async def _open_socket(self, *, bind: bool) -> None:
        loop = asyncio.get_running_loop()
        host, port = _resolve_bind(self.endpoint)
        what = "bind UDP port" if bind else "open UDP socket"
        try:
            infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
            family, kind, proto, _, address = infos[0]
            sock = socket.socket(family, kind, proto)
        except OSError as exc:
            raise LinkOpenError(f"{self.name}: cannot {what}: {exc.strerror or exc}") from None
        try:
            # blocking at the descriptor, for the answer wait; everything else says DONTWAIT
            sock.setblocking(bool(DONTWAIT))
            if bind:
                sock.bind(address)
            else:
                sock.connect(address)
        except OSError as exc:
            sock.close()
            raise LinkOpenError(f"{self.name}: cannot {what}: {exc.strerror or exc}") from None
        self._sock, self._loop = sock, loop
        self._wait = _AnswerWait(sock)
        self._buffer = bytearray(UDP_RECV_BUFFER)
        self._view = memoryview(self._buffer)
        loop.add_reader(sock.fileno(), self._read_ready)

    def _read_ready(self) -> None:
        sock = self._sock
        if sock is None:
            return
        stats, sink, buf, view = self.stats, self.sink, self._buffer, self._view
        takers = sink.raw_takers
        fixed, heard, wait = self._fixed_peer, self._heard, self._wait
        wait.new_read()
        bytes_in = 0  # added to ``stats`` on the way out
        try:
            for _ in range(MAX_DATAGRAMS_PER_READ):
                try:
                    n, addr = sock.recvfrom_into(buf, 0, wait.flags)
                except (BlockingIOError, InterruptedError):
                    if wait.nothing_read():
                        continue
                    return
                except OSError as exc:
                    # ICMP port unreachable and the like: the peer is not there (yet).
                    stats.send_errors += 1
                    stats.last_error = str(exc)
                    wait.stop()
                    continue
                wait.got_data()
                bytes_in += n
                data = bytes(view[:n])
                if fixed is None:
                    peer = (addr[0], addr[1])
                    heard[peer] = None
                else:
                    peer = fixed
                # One unsigned MAVLink 2 frame (its header's length is the datagram's) whose
                # key has a raw taker: a transfer's round trip, answered undecoded.
                reply = None
                if (
                    takers
                    and n >= OVERHEAD_V2
                    and buf[0] == MARKER_V2
                    and not buf[2]
                    and buf[1] + OVERHEAD_V2 == n
                ):
                    take = takers.get(buf[5] << 24 | buf[7] | buf[8] << 8 | buf[9] << 16)
                    if take is not None:
                        reply = take(self, peer, data)
                if reply is None:
                    sent = stats.packets_out
                    sink.on_bytes(self, peer, data, True)
                    if stats.packets_out == sent:
                        continue
                elif reply:
                    self._sendto(reply, None if fixed is not None else peer)
                else:
                    continue
                # A reply went out: the peer's next datagram is most likely its answer, a
                # round trip away, so reading again now would only fail (a system call and an
                # exception per request of a transfer). Either wait for it in the next read,
                # or return: the selector is level-triggered, datagrams already waiting call
                # this again.
                if self._sock is None or not wait.arm(sink.answer_wait_now()):
                    return
        finally:
            stats.bytes_in += bytes_in
            stats.answer_waits += wait.waits
            stats.answers_in_wait += wait.answered

    def _sendto(self, data: bytes, addr: tuple[str, int] | None) -> None:
        sock = self._sock
        if sock is None or self._closing:
            self.stats.send_dropped += 1
            return
        try:
            if addr is None:
                sock.send(data, DONTWAIT)
            else:
                sock.sendto(data, DONTWAIT, addr)
        except (BlockingIOError, InterruptedError):
            self.stats.send_dropped += 1  # the socket's send buffer is full: drop, never wait
            return
        except OSError as exc:
            self.stats.send_errors += 1
            self.stats.last_error = str(exc)
            return
        self.stats.bytes_out += len(data)
        self.stats.packets_out += 1

    async def close(self) -> None:
        await super().close()
        sock, self._sock = self._sock, None
        if sock is not None:
            if self._loop is not None:
                self._loop.remove_reader(sock.fileno())
            sock.close()  # released at once: the port can be bound again right away
        self._set_state(False, "closed")


class UdpInTransport(_UdpBase):
    """Binds ``host:port`` and replies to every address it has heard from."""

    @property
    def peers(self) -> list[PeerKey]:
        return list(self._heard)

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._sock is None:
            return None
        host, port = self._sock.getsockname()[:2]
        return (host, port)

    async def open(self) -> None:
        await self._open_socket(bind=True)
        self._set_state(True, "bound")

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        if peer is not None:
            self._sendto(data, peer)  # type: ignore[arg-type]
            return
        for addr in list(self._heard):
            self._sendto(data, addr)


class UdpOutTransport(_UdpBase):
    """Sends to ``host:port`` from an ephemeral port and reads the replies."""

    @property
    def peers(self) -> list[PeerKey]:
        return [(self.endpoint.host, self.endpoint.port)]

    async def open(self) -> None:
        # A connected UDP socket only receives from its remote; key every datagram to it.
        self._fixed_peer = (self.endpoint.host, self.endpoint.port)
        await self._open_socket(bind=False)
        self._set_state(True, "open")

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        self._sendto(data, None)


class _TcpConnection:
    """One TCP connection; ``key`` identifies it as a peer. Like :class:`_UdpBase` it owns its
    socket and is read and written from the event loop's selector (``add_reader``,
    ``add_writer``), not through an asyncio transport: the socket stays blocking at the
    descriptor, so that the answer wait is one blocking read with a timeout, exactly as for
    UDP (an asyncio transport needs a non-blocking descriptor, and a wait on that costs a
    ``poll`` and then a read: 1-2 µs more CPU per round trip, measured under "Benchmark:
    mission upload" in docs/companion.md), and asyncio's write path (about as much Python as
    the rest of a transfer's round trip) is skipped. Every other read and write passes
    ``MSG_DONTWAIT``. Reads go into one preallocated buffer; a chunk that is exactly one
    frame is offered to the raw takers (:func:`offer_stream_chunk`), anything else goes to
    ``Sink.on_bytes``. What the socket does not take at once is queued and written as it
    drains; while more than :data:`MAX_TCP_WRITE_BUFFER` bytes are queued, further packets
    are dropped (and counted), so a peer that stopped reading never blocks us. An end of
    stream or a read or write error closes the connection (:attr:`closed`)."""

    def __init__(
        self,
        owner: _TcpOwner,
        sock: socket.socket,
        key: PeerKey,
        loop: asyncio.AbstractEventLoop,
    ) -> None:
        self.owner = owner
        self.key = key
        self.closed = asyncio.Event()
        """Set once the connection is closed, by either side."""
        self._sock: socket.socket | None = sock
        self._fd = sock.fileno()
        self._loop = loop
        self._queued = bytearray()
        """Bytes written that the socket has not taken yet, in order."""
        self._partial = False
        """The sink holds a partial frame of this stream (as it said after the last chunk it
        got: only ``Sink.on_bytes`` changes that)."""
        self._buffer = bytearray(TCP_RECV_BUFFER)
        self._view = memoryview(self._buffer)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        # blocking at the descriptor, for the answer wait; everything else says DONTWAIT
        sock.setblocking(bool(DONTWAIT))
        self._wait = _AnswerWait(sock)
        loop.add_reader(self._fd, self._read_ready)

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def _read_ready(self) -> None:
        sock = self._sock
        if sock is None:
            return
        stats, sink, wait = self.owner.stats, self.owner.sink, self._wait
        wait.new_read()
        try:
            while True:
                try:
                    n = sock.recv_into(self._buffer, TCP_RECV_BUFFER, wait.flags)
                except (BlockingIOError, InterruptedError):
                    if wait.nothing_read():
                        continue
                    return
                except OSError as exc:
                    self.close(exc)
                    return
                if n == 0:
                    self.close(None)  # the peer closed the connection
                    return
                wait.got_data()
                if not self._deliver(n):
                    return
                # A reply went out: wait for the answer in the next read (see _UdpBase).
                if self._sock is None or not wait.arm(sink.answer_wait_now()):
                    return
        finally:
            stats.answer_waits += wait.waits
            stats.answers_in_wait += wait.answered

    def _deliver(self, nbytes: int) -> bool:
        """Hand the ``nbytes`` just read into the buffer on: to a raw taker, whose answer goes
        out at once, or else to the sink. True when that sent anything to the peer."""
        owner = self.owner
        stats, sink, key = owner.stats, owner.sink, self.key
        data = bytes(self._view[:nbytes])
        stats.bytes_in += nbytes
        sent = stats.packets_out
        reply = None if self._partial else offer_stream_chunk(sink.raw_takers, owner, key, data)
        if reply is None:
            sink.on_bytes(owner, key, data, False)
            self._partial = sink.stream_pending(owner, key)
        elif reply:
            self.write(reply, stats)
        return stats.packets_out != sent

    def write(self, data: bytes, stats: TransportStats) -> None:
        """Send one packet, or queue what the socket does not take (see the class
        docstring); ``stats``: the owner's counters."""
        sock = self._sock
        if sock is None or len(self._queued) > MAX_TCP_WRITE_BUFFER:
            stats.send_dropped += 1
            return
        if self._queued:
            self._queued += data
        else:
            try:
                n = sock.send(data, DONTWAIT)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError as exc:
                stats.send_errors += 1
                stats.last_error = str(exc)
                # closed from the loop, not from inside whatever called write
                self._loop.call_soon(self.close, exc)
                return
            if n < len(data):
                self._queued += memoryview(data)[n:]
                self._loop.add_writer(self._fd, self._flush)
        stats.bytes_out += len(data)
        stats.packets_out += 1

    def _flush(self) -> None:
        sock = self._sock
        if sock is None:
            return
        try:
            n = sock.send(self._queued, DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self.close(exc)
            return
        del self._queued[:n]
        if not self._queued:
            self._loop.remove_writer(self._fd)

    def close(self, exc: Exception | None = None) -> None:
        """Close the connection (``exc``: the error that ended it, if any); what is still
        queued gets one last non-blocking send. Does nothing once closed."""
        sock, self._sock = self._sock, None
        if sock is None:
            return
        self._loop.remove_reader(self._fd)
        if self._queued:
            self._loop.remove_writer(self._fd)
            with contextlib.suppress(OSError):
                sock.send(self._queued, DONTWAIT)
            self._queued.clear()
        sock.close()
        self.closed.set()
        self.owner._peer_down(self, exc)


class _TcpOwner(Transport):
    def _peer_down(self, conn: _TcpConnection, exc: Exception | None) -> None:
        """``conn`` closed (``exc``: the error that ended it, if any)."""
        raise NotImplementedError


class TcpInTransport(_TcpOwner):
    """Listens on ``host:port`` (the first address it resolves to); every accepted client is
    a peer."""

    MAX_ACCEPTS_PER_READ = 16

    def __init__(self, endpoint: Endpoint, sink: Sink) -> None:
        super().__init__(endpoint, sink)
        self._listener: socket.socket | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clients: dict[PeerKey, _TcpConnection] = {}

    @property
    def peers(self) -> list[PeerKey]:
        return list(self._clients)

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._listener is None:
            return None
        host, port = self._listener.getsockname()[:2]
        return (host, port)

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            infos = await loop.getaddrinfo(
                self.endpoint.host, self.endpoint.port,
                type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE,
            )  # fmt: skip
            family, kind, proto, _, address = infos[0]
            sock = socket.socket(family, kind, proto)
        except OSError as exc:
            raise LinkOpenError(f"{self.name}: cannot listen: {exc.strerror or exc}") from None
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind(address)
            sock.listen()
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise LinkOpenError(f"{self.name}: cannot listen: {exc.strerror or exc}") from None
        self._listener, self._loop = sock, loop
        loop.add_reader(sock.fileno(), self._accept)
        self._set_state(True, "listening")

    def _accept(self) -> None:
        listener, loop = self._listener, self._loop
        if listener is None or loop is None:
            return
        for _ in range(self.MAX_ACCEPTS_PER_READ):
            try:
                sock, addr = listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. out of descriptors: the client waits in the backlog
                self.stats.last_error = str(exc)
                return
            conn = _TcpConnection(self, sock, ("tcp", addr[0], addr[1]), loop)
            self._clients[conn.key] = conn

    def _peer_down(self, conn: _TcpConnection, exc: Exception | None) -> None:
        self._clients.pop(conn.key, None)
        self.sink.on_peer_closed(self, conn.key)

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        targets = list(self._clients.values()) if peer is None else [self._clients.get(peer)]
        for conn in targets:
            if conn is None:
                self.stats.send_dropped += 1
            else:
                conn.write(data, self.stats)

    async def close(self) -> None:
        await super().close()
        for conn in list(self._clients.values()):
            conn.close()
        listener, self._listener = self._listener, None
        if listener is not None:
            if self._loop is not None:
                self._loop.remove_reader(listener.fileno())
            listener.close()
        self._set_state(False, "closed")


class _Reconnecting(Transport):
    """A single-peer transport that reconnects with backoff + jitter after failures."""

    PEER: PeerKey = "remote"

    def __init__(
        self, endpoint: Endpoint, sink: Sink, *, backoff: Backoff, rng: np.random.Generator
    ) -> None:
        super().__init__(endpoint, sink)
        self.backoff = backoff
        self.rng = rng
        self._task: asyncio.Task | None = None
        self._connected = asyncio.Event()

    @property
    def peers(self) -> list[PeerKey]:
        return [self.PEER] if self.up else []

    async def open(self) -> None:
        self._task = asyncio.get_running_loop().create_task(
            self._run(), name=f"reconnect {self.name}"
        )

    async def wait_connected(self, timeout_s: float) -> bool:
        """True once connected, False after ``timeout_s`` seconds."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._connected.wait()
        except TimeoutError:
            return False
        return True

    async def _connect_once(self) -> asyncio.Event:
        """Connect; return an event set when the connection is lost."""
        raise NotImplementedError

    async def _run(self) -> None:
        attempt = 0
        while not self._closing:
            try:
                lost = await self._connect_once()
            except (OSError, LinkUrlError) as exc:
                self._set_state(False, f"connect failed: {getattr(exc, 'strerror', None) or exc}")
            else:
                attempt = 0
                self._connected.set()
                self._set_state(True, "connected")
                await lost.wait()
                self._connected.clear()
                self.sink.on_peer_closed(self, self.PEER)
                self._set_state(False, "connection lost")
                if self._closing:
                    return
            self.stats.reconnects += 1
            await asyncio.sleep(self.backoff.delay(attempt, self.rng))
            attempt += 1

    async def close(self) -> None:
        await super().close()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        self._set_state(False, "closed")


class TcpOutTransport(_Reconnecting, _TcpOwner):
    """Connects to ``host:port`` (each address it resolves to in turn, 5 s each) and
    reconnects whenever the connection drops."""

    CONNECT_TIMEOUT_S = 5.0

    def __init__(self, endpoint: Endpoint, sink: Sink, **kw) -> None:
        super().__init__(endpoint, sink, **kw)
        self._conn: _TcpConnection | None = None

    async def _connect_once(self) -> asyncio.Event:
        loop = asyncio.get_running_loop()
        infos = await loop.getaddrinfo(
            self.endpoint.host, self.endpoint.port, type=socket.SOCK_STREAM
        )
        error: OSError = OSError(f"{self.endpoint.host} resolves to no address")
        for family, kind, proto, _, address in infos:
            sock = socket.socket(family, kind, proto)
            try:
                sock.setblocking(False)
                async with asyncio.timeout(self.CONNECT_TIMEOUT_S):
                    await loop.sock_connect(sock, address)
            except OSError as exc:  # TimeoutError included
                sock.close()
                error = exc
                continue
            except BaseException:
                sock.close()
                raise
            self._conn = _TcpConnection(self, sock, self.PEER, loop)
            return self._conn.closed
        raise error

    def _peer_down(self, conn: _TcpConnection, exc: Exception | None) -> None:
        if exc is not None:
            self.stats.last_error = str(exc)

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        if self._conn is None or not self.up:
            self.stats.send_dropped += 1
            return
        self._conn.write(data, self.stats)

    async def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
        await super().close()


def baud_constant(baud: int) -> int:
    """The termios speed constant for ``baud`` (raises :class:`LinkUrlError` if unsupported)."""
    const = getattr(termios, f"B{baud}", None)
    if const is None:
        raise LinkUrlError(f"unsupported serial baud rate {baud}")
    return const


class SerialTransport(_Reconnecting):
    """A serial device in raw mode at the URL's baud rate, read with the event loop's
    ``add_reader`` (stdlib ``termios``; no pyserial needed on POSIX). Reopens the device with
    backoff when it disappears (USB unplugged, pty closed)."""

    READ_SIZE = 4096
    MAX_PENDING = 1 << 16

    def __init__(self, endpoint: Endpoint, sink: Sink, **kw) -> None:
        super().__init__(endpoint, sink, **kw)
        self._fd: int | None = None
        self._pending = bytearray()
        self._partial = False
        """The sink holds a partial frame from the device (see :class:`_TcpConnection`)."""
        self._lost: asyncio.Event | None = None
        self._speed = baud_constant(endpoint.baud)

    async def _connect_once(self) -> asyncio.Event:
        fd = os.open(self.endpoint.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[2] |= termios.CLOCAL | termios.CREAD
            attrs[4] = attrs[5] = self._speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (termios.error, OSError) as exc:
            os.close(fd)
            raise OSError(
                errno.ENOTTY, f"{self.endpoint.path} is not a usable tty: {exc}"
            ) from None
        self._fd = fd
        self._pending.clear()
        self._partial = False  # the sink forgot the last connection's bytes (on_peer_closed)
        self._lost = asyncio.Event()
        asyncio.get_running_loop().add_reader(fd, self._readable)
        return self._lost

    def _drop_fd(self, detail: str) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        loop = asyncio.get_running_loop()
        loop.remove_reader(fd)
        loop.remove_writer(fd)
        with contextlib.suppress(OSError):
            os.close(fd)
        self.stats.last_error = detail
        if self._lost is not None:
            self._lost.set()

    def _readable(self) -> None:
        if self._fd is None:
            return
        try:
            data = os.read(self._fd, self.READ_SIZE)
        except BlockingIOError:
            return
        except OSError as exc:
            self._drop_fd(f"read failed: {exc}")
            return
        if not data:
            self._drop_fd("device closed")
            return
        self.stats.bytes_in += len(data)
        sink, peer = self.sink, self.PEER
        reply = None if self._partial else offer_stream_chunk(sink.raw_takers, self, peer, data)
        if reply is None:
            sink.on_bytes(self, peer, data, False)
            self._partial = sink.stream_pending(self, peer)
        elif reply:
            self.send(reply, peer)

    def _flush(self) -> None:
        if self._fd is None:
            return
        try:
            n = os.write(self._fd, self._pending)
        except BlockingIOError:
            n = 0
        except OSError as exc:
            self._drop_fd(f"write failed: {exc}")
            return
        del self._pending[:n]
        loop = asyncio.get_running_loop()
        if self._pending:
            loop.add_writer(self._fd, self._flush)
        else:
            loop.remove_writer(self._fd)

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        if self._fd is None:
            self.stats.send_dropped += 1
            return
        if len(self._pending) + len(data) > self.MAX_PENDING:
            self.stats.send_dropped += 1
            return
        self._pending += data
        self.stats.bytes_out += len(data)
        self.stats.packets_out += 1
        self._flush()

    async def close(self) -> None:
        self._closing = True
        if self._fd is not None:
            self._drop_fd("closed")
        await super().close()


def make_transport(
    endpoint: Endpoint, sink: Sink, *, backoff: Backoff, rng: np.random.Generator
) -> Transport:
    """The transport for ``endpoint``'s kind."""
    if endpoint.kind == "udpin":
        return UdpInTransport(endpoint, sink)
    if endpoint.kind == "udpout":
        return UdpOutTransport(endpoint, sink)
    if endpoint.kind == "tcpin":
        return TcpInTransport(endpoint, sink)
    if endpoint.kind == "tcpout":
        return TcpOutTransport(endpoint, sink, backoff=backoff, rng=rng)
    return SerialTransport(endpoint, sink, backoff=backoff, rng=rng)
