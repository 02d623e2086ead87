"""Byte transports under a MAVLink connection: UDP in/out, TCP in/out, serial.

Each transport moves raw bytes between asyncio and its :class:`Sink` (the connection), which
owns framing and parsing. A transport knows its *peers* (UDP source addresses, TCP clients,
the one serial device) so that replies go where a vehicle was heard from. No transport ever
blocks the event loop on a send: sends that cannot be queued (a TCP peer that stopped reading,
a full serial buffer) are dropped and counted. The one wait is a UDP reader's for an answer
while the sink asks for it (``Sink.answer_wait_now``: during a mission transfer, the vehicle's
next request is about 0.1 ms away): no new wait starts after :data:`MAX_ANSWER_WAITS_S` in one
read, and one wait lasts at most the larger of the sink's wait and one kernel timer tick.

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

from companion.framing import MARKER_V2, OVERHEAD_V2
from companion.urls import Endpoint, LinkUrlError

PeerKey = Hashable
MAX_TCP_WRITE_BUFFER = 1 << 20
"""Bytes queued to one TCP peer beyond which further packets to it are dropped."""
UDP_RECV_BUFFER = 65535
"""Bytes read per datagram (the largest UDP payload)."""
MAX_DATAGRAMS_PER_READ = 64
"""Datagrams read per wake-up of a UDP socket before other work gets its turn."""
MAX_ANSWER_WAITS_S = 0.005
"""Time (s) after which one read of a UDP socket starts no new wait for an answer (see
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
    :func:`companion.framing.frame_key` computes it). A UDP reader offers every datagram that
    is exactly one unsigned MAVLink 2 frame to the taker of its key, if there is one, and
    sends the taker's answer back itself; stream transports leave that to ``on_bytes``."""

    def on_bytes(self, transport: Transport, peer: PeerKey, data: bytes, datagram: bool) -> None:
        """Bytes from ``peer``: a chunk of a stream, or a whole datagram (``datagram``) that
        no raw taker took."""
        ...

    def on_peer_closed(self, transport: Transport, peer: PeerKey) -> None: ...

    def on_transport_state(self, transport: Transport, up: bool, detail: str) -> None: ...

    def answer_wait_now(self) -> float:
        """Seconds a UDP reader that just delivered a datagram whose handling sent a reply
        waits for the next datagram before returning to the event loop (0: not at all)."""
        ...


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
        self._timeout_s = 0.0
        """The socket's receive timeout (``SO_RCVTIMEO``) as last set; 0: none (blocks)."""
        self._poller = select.poll()
        self._poller.register(sock.fileno(), select.POLLIN)
        self._buffer = bytearray(UDP_RECV_BUFFER)
        self._view = memoryview(self._buffer)
        loop.add_reader(sock.fileno(), self._read_ready)

    def _read_ready(self) -> None:
        sock = self._sock
        if sock is None:
            return
        stats, sink, buf, view = self.stats, self.sink, self._buffer, self._view
        takers = sink.raw_takers
        fixed, heard = self._fixed_peer, self._heard
        until = wait_end = 0.0
        waiting = False  # a wait for an answer is on (for ``answers_in_wait``)
        block = False  # the next read blocks, for at most SO_RCVTIMEO
        bytes_in = waits = answered = 0  # added to ``stats`` on the way out
        try:
            for _ in range(MAX_DATAGRAMS_PER_READ):
                try:
                    n, addr = sock.recvfrom_into(buf, 0, 0 if block else DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    if not block:
                        return  # nothing pending
                    # The kernel counts the receive timeout in timer ticks, so it may have
                    # ended before wait_end: wait out the rest in poll (rare: an answer takes
                    # about 0.1 ms).
                    block = False
                    left = wait_end - time.monotonic()
                    if left <= 0 or not self._poller.poll(left * 1e3):
                        return
                    continue
                except OSError as exc:
                    # ICMP port unreachable and the like: the peer is not there (yet).
                    stats.send_errors += 1
                    stats.last_error = str(exc)
                    waiting = block = False
                    continue
                if waiting:
                    answered += 1
                    waiting = block = False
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
                wait_s = sink.answer_wait_now()
                if wait_s <= 0 or not DONTWAIT or self._sock is None:
                    return
                if wait_s != self._timeout_s:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, _timeval(wait_s))
                    self._timeout_s = wait_s
                now = time.monotonic()
                if not until:
                    until = now + MAX_ANSWER_WAITS_S
                elif now >= until:
                    return
                waits += 1
                waiting = block = True
                wait_end = now + wait_s
        finally:
            stats.bytes_in += bytes_in
            stats.answer_waits += waits
            stats.answers_in_wait += answered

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


class _StreamProtocol(asyncio.BufferedProtocol):
    """One TCP connection; ``key`` identifies it as a peer. Reads into one preallocated buffer
    (asyncio's plain protocols get a fresh 256 KiB buffer for every read).

    Like a UDP reader, it waits for the peer's answer after bytes whose handling sent a reply
    while ``sink.answer_wait_now()`` is positive: ``poll`` on a duplicate of the socket's
    descriptor for at most that long, then a non-blocking read of what arrived, handed on at
    once (no turn of the event loop per round trip of a transfer); no new wait starts after
    :data:`MAX_ANSWER_WAITS_S`. Reads of the duplicate take from the same stream, in order,
    and asyncio's own reads go on where these stop; an end of stream or a read error ends
    the wait and is left for asyncio's next read to report."""

    def __init__(self, owner: _TcpOwner, key: PeerKey | None = None) -> None:
        self.owner = owner
        self.transport: asyncio.Transport | None = None
        self.closed = asyncio.Event()
        self.key: PeerKey = key if key is not None else id(self)
        self._fixed_key = key is not None
        self._buffer = bytearray(TCP_RECV_BUFFER)
        self._view = memoryview(self._buffer)
        self._reader: socket.socket | None = None
        """A duplicate of the connection's socket for the answer wait (None: no waits)."""
        self._poller = select.poll()

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        sock = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if DONTWAIT:
                with contextlib.suppress(OSError):
                    self._reader = sock.dup()
                    self._poller.register(self._reader.fileno(), select.POLLIN)
        peername = transport.get_extra_info("peername")
        if peername and not self._fixed_key:
            self.key = ("tcp", peername[0], peername[1])
        self.owner._peer_up(self)

    def get_buffer(self, sizehint: int) -> memoryview:
        return self._view

    def buffer_updated(self, nbytes: int) -> None:
        stats = self.owner.stats
        sent = stats.packets_out
        self.data_received(bytes(self._view[:nbytes]))
        if stats.packets_out != sent and self._reader is not None:
            self._wait_for_answers()

    def _wait_for_answers(self) -> None:
        """Read the peer's answers to the replies just sent while they come within the sink's
        answer wait (see the class docstring)."""
        owner = self.owner
        sink, stats = owner.sink, owner.stats
        until = time.monotonic() + MAX_ANSWER_WAITS_S
        while True:
            reader, transport = self._reader, self.transport
            if reader is None or transport is None or transport.is_closing():
                return
            wait_s = sink.answer_wait_now()
            if wait_s <= 0:
                return
            stats.answer_waits += 1
            if not self._poller.poll(wait_s * 1e3):
                return
            try:
                n = reader.recv_into(self._buffer, TCP_RECV_BUFFER, DONTWAIT)
            except OSError:
                return  # nothing after all, or an error: asyncio's next read reports it
            if n == 0:
                return  # the end of the stream, for asyncio's next read to see
            stats.answers_in_wait += 1
            sent = stats.packets_out
            self.data_received(bytes(self._view[:n]))
            if stats.packets_out == sent or time.monotonic() >= until:
                return

    def data_received(self, data: bytes) -> None:
        self.owner.stats.bytes_in += len(data)
        self.owner.sink.on_bytes(self.owner, self.key, data, False)  # type: ignore[arg-type]

    def connection_lost(self, exc: Exception | None) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()
        self.closed.set()
        self.owner._peer_down(self, exc)

    def write(self, data: bytes, stats: TransportStats) -> None:
        t = self.transport
        if t is None or t.is_closing() or t.get_write_buffer_size() > MAX_TCP_WRITE_BUFFER:
            stats.send_dropped += 1
            return
        t.write(data)
        stats.bytes_out += len(data)
        stats.packets_out += 1


class _TcpOwner(Transport):
    def _peer_up(self, proto: _StreamProtocol) -> None:
        raise NotImplementedError

    def _peer_down(self, proto: _StreamProtocol, exc: Exception | None) -> None:
        raise NotImplementedError


class TcpInTransport(_TcpOwner):
    """Listens on ``host:port``; every accepted client is a peer."""

    def __init__(self, endpoint: Endpoint, sink: Sink) -> None:
        super().__init__(endpoint, sink)
        self._server: asyncio.Server | None = None
        self._clients: dict[PeerKey, _StreamProtocol] = {}

    @property
    def peers(self) -> list[PeerKey]:
        return list(self._clients)

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._server is None or not self._server.sockets:
            return None
        host, port = self._server.sockets[0].getsockname()[:2]
        return (host, port)

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._server = await loop.create_server(
                lambda: _StreamProtocol(self), self.endpoint.host, self.endpoint.port
            )
        except OSError as exc:
            raise LinkOpenError(f"{self.name}: cannot listen: {exc.strerror or exc}") from None
        self._set_state(True, "listening")

    def _peer_up(self, proto: _StreamProtocol) -> None:
        self._clients[proto.key] = proto

    def _peer_down(self, proto: _StreamProtocol, exc: Exception | None) -> None:
        self._clients.pop(proto.key, None)
        self.sink.on_peer_closed(self, proto.key)

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        targets = list(self._clients.values()) if peer is None else [self._clients.get(peer)]
        for proto in targets:
            if proto is None:
                self.stats.send_dropped += 1
            else:
                proto.write(data, self.stats)

    async def close(self) -> None:
        await super().close()
        for proto in list(self._clients.values()):
            if proto.transport is not None:
                proto.transport.close()
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                async with asyncio.timeout(1.0):
                    await self._server.wait_closed()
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
    """Connects to ``host:port`` and reconnects whenever the connection drops."""

    def __init__(self, endpoint: Endpoint, sink: Sink, **kw) -> None:
        super().__init__(endpoint, sink, **kw)
        self._proto: _StreamProtocol | None = None

    async def _connect_once(self) -> asyncio.Event:
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(5.0):
            _, proto = await loop.create_connection(
                lambda: _StreamProtocol(self, self.PEER), self.endpoint.host, self.endpoint.port
            )
        self._proto = proto
        return proto.closed

    def _peer_up(self, proto: _StreamProtocol) -> None:
        pass

    def _peer_down(self, proto: _StreamProtocol, exc: Exception | None) -> None:
        if exc is not None:
            self.stats.last_error = str(exc)

    def send(self, data: bytes, peer: PeerKey | None) -> None:
        if self._proto is None or not self.up:
            self.stats.send_dropped += 1
            return
        self._proto.write(data, self.stats)

    async def close(self) -> None:
        if self._proto is not None and self._proto.transport is not None:
            self._proto.transport.close()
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
        self.sink.on_bytes(self, self.PEER, data, False)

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
