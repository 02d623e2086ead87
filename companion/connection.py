"""The MAVLink connection: an async context manager over one or more links.

::

    async with MavlinkConnection(["udpin://0.0.0.0:14540", "tcpout://127.0.0.1:5760"]) as conn:
        vehicle = await conn.wait_vehicle(timeout_s=10)
        items = await conn.run(MissionDownload(conn.addressing(vehicle)), vehicle)

While open, the connection sends a HEARTBEAT every ``heartbeat_period_s`` (1 s) as a companion
computer (``MAV_TYPE_ONBOARD_CONTROLLER``, ``MAV_AUTOPILOT_INVALID``, component
``MAV_COMP_ID_ONBOARD_COMPUTER``), discovers vehicles by their autopilot HEARTBEATs (several
systems per link, several links), routes messages for a vehicle to the link and peer it was last
heard on, and declares a vehicle lost after ``link_timeout_s`` (3 s) without a HEARTBEAT (and
regained at the next one); both are events on :meth:`MavlinkConnection.events` and visible as
``Vehicle.connected``.

Every received byte goes through a pymavlink codec per peer; garbage, bad CRCs, truncated and
unknown frames are counted in :attr:`MavlinkConnection.stats` and never raise. Message streams
(:meth:`MavlinkConnection.messages`) are bounded and drop their oldest message when a consumer
falls behind (see :mod:`companion.streams`).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar

import numpy as np

from companion.dialect import Message, mavlink, new_codec, reset_parser
from companion.framing import (
    HEADER_LEN_V2,
    FramePacker,
    Packed,
    crc16,
    decode_frame,
    parse_frames,
)
from companion.protocols.base import Addressing, Machine
from companion.streams import MessageStream, StreamClosed
from companion.tlog import TlogWriter
from companion.transports import (
    MAX_ANSWER_WAITS_S,
    Backoff,
    PeerKey,
    RawTaker,
    Transport,
    make_transport,
)
from companion.urls import Endpoint, parse_url
from companion.vehicle import Vehicle

T = TypeVar("T")

DEFAULT_SOURCE_SYSTEM = 245
"""Our MAVLink system id by default: MAVSDK's ground-station id, unused by autopilots."""


class NoVehicleError(TimeoutError):
    """No (matching) vehicle was heard within the wait."""


@dataclass
class LinkStats:
    """Receive-side counters of a connection."""

    packets_in: int = 0
    bad_packets: int = 0
    """Frames with a bad CRC, bad header or garbage runs (pymavlink ``BAD_DATA``)."""
    unknown_messages: int = 0
    """Well-formed frames of message ids our dialect does not know."""
    truncated_frames: int = 0
    """Partial frames left at the end of a UDP datagram (dropped)."""
    parse_errors: int = 0
    """Exceptions from the codec (the peer's parser state is reset)."""
    raw_fed: int = 0
    """Frames a protocol machine took as raw payloads, undecoded (``Machine.frame_ids``: the
    fast path of a transfer's round trips); counted in ``packets_in`` too."""
    packets_out: int = 0
    own_echoes: int = 0
    """Our own packets received back (e.g. through a broadcast loop), ignored."""


@dataclass(frozen=True)
class LinkEvent:
    """Something that happened to a vehicle or a link.

    ``kind``: ``"discovered"``, ``"lost"``, ``"regained"`` (with ``sysid``), ``"link_up"``,
    ``"link_down"`` (with ``url``). ``time_s`` is on the connection's clock.
    """

    kind: str
    time_s: float
    sysid: int | None = None
    url: str = ""
    detail: str = ""


@dataclass
class _Subscription:
    stream: MessageStream[Message]
    types: frozenset[str] | None
    sysid: int | None

    def matches(self, msg: Message, kind: str) -> bool:
        return self.wants(kind, msg.get_srcSystem())

    def wants(self, kind: str, sysid: int) -> bool:
        if self.sysid is not None and sysid != self.sysid:
            return False
        return self.types is None or kind in self.types


class MavlinkConnection:
    """MAVLink over one or more links (see the module docstring). Keyword-only options:

    - ``source_system`` / ``source_component``: our ids (default 245 / 191).
    - ``heartbeat_period_s`` (1.0), ``link_timeout_s`` (3.0).
    - ``queue_size``: default bound of message streams (1000).
    - ``backoff``: reconnect delays of TCP clients and serial ports; ``rng`` draws their jitter.
    - ``clock``: monotonic seconds (default ``time.monotonic``).
    - ``tlog_dir``: if set, every vehicle's traffic is logged to ``vehicle-<sysid>.tlog`` there.
    - ``answer_wait_s``: while one protocol machine runs (a mission transfer), a UDP reader
      that has just sent a reply waits this long (0.001 s; 0: not at all) for the vehicle's
      next datagram before returning to the event loop, at most
      :data:`~companion.transports.MAX_ANSWER_WAITS_S` (5 ms) per read: a transfer's round
      trips then cost no turn of the event loop each, and the loop is held up 5 ms at worst.
    """

    def __init__(
        self,
        urls: str | Sequence[str],
        *,
        source_system: int = DEFAULT_SOURCE_SYSTEM,
        source_component: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER,
        heartbeat_period_s: float = 1.0,
        link_timeout_s: float = 3.0,
        queue_size: int = 1000,
        backoff: Backoff | None = None,
        rng: np.random.Generator | None = None,
        clock: Callable[[], float] = time.monotonic,
        tlog_dir: str | Path | None = None,
        answer_wait_s: float = 0.001,
    ) -> None:
        url_list = [urls] if isinstance(urls, str) else list(urls)
        if not url_list:
            raise ValueError("urls must name at least one link")
        self.endpoints: list[Endpoint] = [parse_url(u) for u in url_list]
        if not 1 <= source_system <= 255:
            raise ValueError(f"source_system must be in 1..255, got {source_system}")
        if not 0 <= source_component <= 255:
            raise ValueError(f"source_component must be in 0..255, got {source_component}")
        if heartbeat_period_s <= 0:
            raise ValueError(f"heartbeat_period_s must be positive, got {heartbeat_period_s}")
        if link_timeout_s <= 0:
            raise ValueError(f"link_timeout_s must be positive, got {link_timeout_s}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be at least 1, got {queue_size}")
        if not 0 <= answer_wait_s <= MAX_ANSWER_WAITS_S:
            raise ValueError(
                f"answer_wait_s must be in [0, {MAX_ANSWER_WAITS_S:g}] s, got {answer_wait_s}"
            )
        self.source_system = source_system
        self.source_component = source_component
        self.heartbeat_period_s = heartbeat_period_s
        self.link_timeout_s = link_timeout_s
        self.queue_size = queue_size
        self.backoff = backoff or Backoff()
        self.rng = rng if rng is not None else np.random.default_rng()
        self.clock = clock
        self.tlog_dir = Path(tlog_dir) if tlog_dir is not None else None
        self.stats = LinkStats()
        self.vehicles: dict[int, Vehicle] = {}
        self.transports: list[Transport] = []
        self._packer = FramePacker(source_system, source_component)
        self._parsers: dict[tuple[int, PeerKey], Any] = {}
        self._subs: list[_Subscription] = []
        self._drivers: list[_MachineDriver[Any]] = []
        self.answer_wait_s = answer_wait_s
        self._answer_wait_now = 0.0
        self.raw_takers: dict[int, RawTaker] = {}
        """Raw takers (:attr:`_MachineDriver.takers`) by ``sysid << 24 | msgid``
        (:func:`~companion.framing.frame_key`): those of the only driver running for that
        vehicle, for each id in its machine's ``frame_ids`` (read by the UDP transports, see
        :class:`~companion.transports.Sink`)."""
        self._event_streams: list[MessageStream[LinkEvent]] = []
        self._tlogs: dict[int, TlogWriter] = {}
        self._tasks: list[asyncio.Task] = []
        self._vehicle_seen = asyncio.Event()
        self._open = False
        self._closed = False

    # -- lifecycle -----------------------------------------------------------------------------

    async def __aenter__(self) -> MavlinkConnection:
        try:
            for endpoint in self.endpoints:
                transport = make_transport(endpoint, self, backoff=self.backoff, rng=self.rng)
                self.transports.append(transport)
                await transport.open()
        except BaseException:
            await self._close_transports()
            raise
        self._open = True
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._heartbeat_loop(), name="mavlink heartbeat"),
            loop.create_task(self._watchdog_loop(), name="mavlink link watchdog"),
        ]
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        """Stop heartbeats, close every link, end every stream, flush tlogs."""
        self._open = False
        self._closed = True
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks = []
        await self._close_transports()
        for sub in list(self._subs):
            sub.stream.close()
        for driver in list(self._drivers):
            driver.closed()
        for stream in list(self._event_streams):
            stream.close()
        for writer in self._tlogs.values():
            writer.close()

    async def _close_transports(self) -> None:
        for transport in self.transports:
            with contextlib.suppress(Exception):
                await transport.close()

    @property
    def is_open(self) -> bool:
        return self._open

    def local_address(self, index: int = 0) -> tuple[str, int] | None:
        """Bound address of the ``index``-th link when it listens (``udpin``/``tcpin``)."""
        return self.transports[index].local_address

    # -- Sink interface (called by transports) -------------------------------------------------

    def on_bytes(self, transport: Transport, peer: PeerKey, data: bytes, datagram: bool) -> None:
        key = (id(transport), peer)
        codec = self._parsers.get(key)
        if codec is None:
            codec = self._parsers[key] = new_codec(self.source_system, self.source_component)
        try:
            msgs = parse_frames(codec, data)
        except Exception:
            self.stats.parse_errors += 1
            reset_parser(codec)
            msgs = []
        if datagram and codec.buf_len():
            reset_parser(codec)
            self.stats.truncated_frames += 1
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.stats.bad_packets += 1
            elif kind.startswith("UNKNOWN_"):
                self.stats.unknown_messages += 1
            else:
                self._dispatch(msg, kind, transport, peer)

    def stream_pending(self, transport: Transport, peer: PeerKey) -> bool:
        codec = self._parsers.get((id(transport), peer))
        return codec is not None and codec.buf_len() > 0

    def answer_wait_now(self) -> float:
        """How long a reader that just sent a reply waits for the peer's next bytes before it
        returns to the event loop (see :mod:`companion.transports`): ``answer_wait_s`` while
        exactly one protocol machine runs on the connection and has not finished (a finished
        one expects nothing: a download's final ACK is answered by no one), else 0."""
        if not self._answer_wait_now:
            return 0.0
        driver = self._drivers[0]
        return 0.0 if driver.machine.done or driver._error is not None else self._answer_wait_now

    def on_peer_closed(self, transport: Transport, peer: PeerKey) -> None:
        self._parsers.pop((id(transport), peer), None)

    def on_transport_state(self, transport: Transport, up: bool, detail: str) -> None:
        self._emit(
            LinkEvent(
                "link_up" if up else "link_down", self.clock(), url=transport.name, detail=detail
            )
        )

    # -- receive path --------------------------------------------------------------------------

    def _to_streams(self, kind: str, sysid: int, frame: bytes) -> None:
        """A decoded copy of ``frame`` (a message of type ``kind`` from ``sysid`` that took the
        raw path) for every stream that wants it."""
        wanting = [sub for sub in self._subs if sub.wants(kind, sysid)]
        if wanting:
            msg = decode_frame(bytearray(frame))
            if msg is not None:
                for sub in wanting:
                    sub.stream.put(msg)

    def _dispatch(self, msg: Message, kind: str, transport: Transport, peer: PeerKey) -> None:
        sysid = msg.get_srcSystem()
        if sysid == self.source_system and msg.get_srcComponent() == self.source_component:
            self.stats.own_echoes += 1
            return
        self.stats.packets_in += 1
        now = self.clock()
        vehicle = self.vehicles.get(sysid)
        if (
            vehicle is None
            and kind == "HEARTBEAT"
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
        ):
            vehicle = self._discover(msg, now)
        if vehicle is not None:
            vehicle.route = (transport, peer)
            writer = self._tlogs.get(sysid)
            if writer is not None:
                writer.write(msg.get_msgbuf())
        # Protocol machines first: their answer leaves before the bookkeeping below is done
        # (a mission transfer waits for one such answer per item). Nothing they run reads it.
        if self._drivers:
            for driver in list(self._drivers):
                if driver.sysid == sysid:
                    driver.feed(msg, now)
        if vehicle is not None and vehicle.update(msg, now) and not vehicle.connected:
            vehicle.connected = True
            self._emit(LinkEvent("regained", now, sysid=sysid))
        for sub in self._subs:
            if sub.matches(msg, kind):
                sub.stream.put(msg)

    def _discover(self, heartbeat: Message, now: float) -> Vehicle:
        vehicle = Vehicle(heartbeat, now)
        self.vehicles[vehicle.sysid] = vehicle
        if self.tlog_dir is not None and vehicle.sysid not in self._tlogs:
            self.open_tlog(vehicle.sysid, self.tlog_dir / f"vehicle-{vehicle.sysid}.tlog")
        self._vehicle_seen.set()
        self._emit(LinkEvent("discovered", now, sysid=vehicle.sysid, detail=vehicle.autopilot_name))
        return vehicle

    def _emit(self, event: LinkEvent) -> None:
        for stream in self._event_streams:
            stream.put(event)

    # -- background tasks ----------------------------------------------------------------------

    def heartbeat_message(self) -> Message:
        """The HEARTBEAT we send: an active onboard controller, no autopilot."""
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_ACTIVE,
            3,
        )

    async def _heartbeat_loop(self) -> None:
        while True:
            self.send(self.heartbeat_message())
            await asyncio.sleep(self.heartbeat_period_s)

    async def _watchdog_loop(self) -> None:
        period = min(0.1, self.link_timeout_s / 10.0)
        while True:
            await asyncio.sleep(period)
            self.check_links()

    def check_links(self) -> list[int]:
        """Mark vehicles without a HEARTBEAT for ``link_timeout_s`` as lost; returns their ids."""
        now = self.clock()
        lost = []
        for vehicle in self.vehicles.values():
            if vehicle.connected and now - vehicle.last_heartbeat_s > self.link_timeout_s:
                vehicle.connected = False
                lost.append(vehicle.sysid)
                self._emit(
                    LinkEvent("lost", now, sysid=vehicle.sysid,
                              detail=f"no HEARTBEAT for {now - vehicle.last_heartbeat_s:.1f} s")
                )  # fmt: skip
        return lost

    # -- send path -----------------------------------------------------------------------------

    def pack(self, msg: Message | Packed) -> bytes:
        """``msg`` as a MAVLink 2 packet from our ids (advances our sequence number)."""
        return self._packer.pack(msg)

    def send(self, msg: Message | Packed, vehicle: Vehicle | int | None = None) -> None:
        """Send ``msg`` to ``vehicle`` (a :class:`Vehicle` or sysid) over the link it was heard
        on, or to every peer of every link when ``vehicle`` is None or not routable yet."""
        data = self._packer.pack(msg)
        self.stats.packets_out += 1
        target = self.vehicles.get(vehicle) if isinstance(vehicle, int) else vehicle
        if target is not None and target.route is not None:
            transport, peer = target.route
            transport.send(data, peer)  # type: ignore[attr-defined]
            writer = self._tlogs.get(target.sysid)
            if writer is not None:
                writer.write(data)
            return
        for transport in self.transports:
            transport.send(data, None)
        for writer in self._tlogs.values():
            writer.write(data)

    def send_all(
        self, msgs: Iterable[Message | Packed], vehicle: Vehicle | int | None = None
    ) -> None:
        for msg in msgs:
            self.send(msg, vehicle)

    # -- tlogs ---------------------------------------------------------------------------------

    def open_tlog(self, sysid: int, path: str | Path) -> TlogWriter:
        """Log every packet from and to ``sysid`` (and our broadcasts) to a ``.tlog`` at ``path``."""
        old = self._tlogs.pop(sysid, None)
        if old is not None:
            old.close()
        writer = self._tlogs[sysid] = TlogWriter(path)
        return writer

    def close_tlog(self, sysid: int) -> None:
        writer = self._tlogs.pop(sysid, None)
        if writer is not None:
            writer.close()

    # -- streams and waits ---------------------------------------------------------------------

    def messages(
        self,
        types: Iterable[str] | str | None = None,
        *,
        sysid: int | None = None,
        maxsize: int | None = None,
        idle_timeout_s: float | None = None,
    ) -> MessageStream[Message]:
        """A stream of received messages of ``types`` (all when None) from ``sysid`` (any when
        None). Close it (or use ``with``) when done."""
        type_set = (
            None if types is None else frozenset([types] if isinstance(types, str) else types)
        )
        sub_ref: list[_Subscription] = []

        def unsubscribe(_stream: MessageStream[Message]) -> None:
            if sub_ref and sub_ref[0] in self._subs:
                self._subs.remove(sub_ref[0])

        stream: MessageStream[Message] = MessageStream(
            maxsize=maxsize or self.queue_size, idle_timeout_s=idle_timeout_s, on_close=unsubscribe
        )
        sub = _Subscription(stream, type_set, sysid)
        sub_ref.append(sub)
        self._subs.append(sub)
        if self._closed:
            stream.close()
        return stream

    def events(self, *, maxsize: int = 100) -> MessageStream[LinkEvent]:
        """A stream of :class:`LinkEvent` (discovery, loss, link up/down)."""

        def unsubscribe(stream: MessageStream[LinkEvent]) -> None:
            if stream in self._event_streams:
                self._event_streams.remove(stream)

        stream: MessageStream[LinkEvent] = MessageStream(maxsize=maxsize, on_close=unsubscribe)
        self._event_streams.append(stream)
        return stream

    def link_summary(self) -> str:
        """One line per link: URL, up/down and the last error (for error messages)."""
        parts = []
        for t in self.transports:
            state = "up" if t.up else "down"
            err = f" ({t.stats.last_error})" if t.stats.last_error else ""
            parts.append(f"{t.name}: {state}{err}, {t.stats.bytes_in} bytes in")
        return "; ".join(parts)

    async def wait_vehicle(self, sysid: int | None = None, *, timeout_s: float) -> Vehicle:
        """The vehicle ``sysid`` (or the first one heard) once connected; raises
        :class:`NoVehicleError` after ``timeout_s``."""
        deadline = self.clock() + timeout_s
        while True:
            for v in self.vehicles.values():
                if (sysid is None or v.sysid == sysid) and v.connected:
                    return v
            remaining = deadline - self.clock()
            if remaining <= 0:
                which = f"vehicle {sysid}" if sysid is not None else "any vehicle"
                heard = ", ".join(str(s) for s in sorted(self.vehicles)) or "none"
                raise NoVehicleError(
                    f"no HEARTBEAT from {which} within {timeout_s:g} s (vehicles heard: {heard}; "
                    f"{self.link_summary()})"
                )
            self._vehicle_seen.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(min(remaining, 0.1)):
                    await self._vehicle_seen.wait()

    async def wait_vehicles(self, sysids: Iterable[int], *, timeout_s: float) -> list[Vehicle]:
        """All vehicles in ``sysids``, each within the same overall ``timeout_s``."""
        deadline = self.clock() + timeout_s
        out = []
        for s in sysids:
            out.append(await self.wait_vehicle(s, timeout_s=max(1e-3, deadline - self.clock())))
        return out

    async def wait_message(
        self,
        types: Iterable[str] | str,
        *,
        sysid: int | None = None,
        predicate: Callable[[Message], bool] | None = None,
        timeout_s: float,
    ) -> Message:
        """The next received message of ``types`` from ``sysid`` satisfying ``predicate``;
        ``TimeoutError`` after ``timeout_s``."""
        with self.messages(types, sysid=sysid) as stream:
            async with asyncio.timeout(timeout_s):
                while True:
                    msg = await stream.get(None)
                    if predicate is None or predicate(msg):
                        return msg

    # -- protocol machines ---------------------------------------------------------------------

    def addressing(self, vehicle: Vehicle) -> Addressing:
        """Our ids and ``vehicle``'s, for protocol machines."""
        return vehicle.addressing(self.source_system, self.source_component)

    async def run(self, machine: Machine[T], vehicle: Vehicle) -> T:
        """Drive ``machine`` against ``vehicle`` on this connection's clock until it is done;
        returns its outcome or raises its typed error. Every wait is bounded by the machine's
        deadline.

        Messages from the vehicle are fed to the machine in the receive callback itself, and
        its answers are sent from there, so a reply costs no scheduling of a task (a mission
        transfer is one round trip per item). The coroutine only wakes for the machine's
        deadlines, when it is done, or when the connection closes."""
        driver = _MachineDriver(self, machine, vehicle)
        self._drivers.append(driver)
        self._drivers_changed()
        try:
            return await driver.drive()
        finally:
            self._drivers.remove(driver)
            self._drivers_changed()

    def _drivers_changed(self) -> None:
        """Rebuild :attr:`raw_takers`: a vehicle's frames go the raw path only while one machine
        runs for it (with two, each message is offered to both, decoded). Readers wait for
        answers only while one machine runs on the whole connection (with several vehicles
        in transfers at once, a wait on one link would hold up the others)."""
        self._answer_wait_now = self.answer_wait_s if len(self._drivers) == 1 else 0.0
        by_sysid: dict[int, list[_MachineDriver[Any]]] = {}
        for driver in self._drivers:
            by_sysid.setdefault(driver.sysid, []).append(driver)
        self.raw_takers = {
            sysid << 24 | msgid: take
            for sysid, drivers in by_sysid.items()
            if len(drivers) == 1
            for msgid, take in drivers[0].takers.items()
        }


class _MachineDriver(Generic[T]):
    """Runs one protocol machine for :meth:`MavlinkConnection.run`."""

    def __init__(self, conn: MavlinkConnection, machine: Machine[T], vehicle: Vehicle) -> None:
        self.conn = conn
        self.machine = machine
        self.vehicle = vehicle
        self.sysid = vehicle.sysid
        self._wake = asyncio.Event()
        self._sleeping_until = math.inf
        self._error: BaseException | None = None
        self.takers = {msgid: self._raw_taker(msgid) for msgid in machine.frame_ids}
        """Per id of ``machine.frame_ids``: the raw path's taker (see :meth:`_raw_taker`)."""

    def feed(self, msg: Message, now: float) -> None:
        """A message from the vehicle received at ``now`` (connection clock), in the receive
        callback."""
        machine = self.machine
        if machine.done or self._error is not None or not machine.wants(msg):
            return
        try:
            out = machine.handle(msg, now)
            if not machine.done and machine.deadline is not None and now >= machine.deadline:
                out += machine.poll(now)
            self.conn.send_all(out, self.vehicle)
        except Exception as exc:  # a broken machine must fail its run, not the receive path
            self._error = exc
        self._woken()

    def _raw_taker(self, msgid: int) -> RawTaker:
        """The raw path for message ``msgid`` (in ``machine.frame_ids``): a closure over
        everything a round trip reads, so that it touches as few objects as it can (a
        transfer runs it once per item, and between two items the vehicle's own work has
        mostly evicted ours from the caches: the same steps cost 3-4 times as much live as in
        a hot loop)."""
        conn, machine, vehicle, sysid = self.conn, self.machine, self.vehicle, self.sysid
        own_system, own_component = conn.source_system, conn.source_component
        stats, tlogs, frame, pack = conn.stats, conn._tlogs, conn._packer.frame, conn.pack
        handle, clock = machine.handle_payload, conn.clock
        cls = mavlink.mavlink_map[msgid]
        crc_extra, size, kind = bytes((cls.crc_extra,)), cls.unpacker.size, cls.msgname
        full_end = HEADER_LEN_V2 + size  # where a full-length payload ends in a frame
        pads = [bytes(k) for k in range(size + 1)]  # MAVLink 2 drops trailing zero bytes

        def take_raw(transport: Transport, peer: PeerKey, data: bytes) -> bytes | None:
            """``data``, exactly one unsigned MAVLink 2 frame of ``msgid`` from the vehicle,
            for the machine's :meth:`~Machine.handle_payload`, in the receive callback. When
            the checksum is right and the machine takes it, the frame is accounted for like
            any other (statistics, route, tlog, a decoded copy for every stream that wants
            it; only ``Vehicle.latest`` does not get it) and the machine's answer is returned
            for the caller to send back where the frame came from (all but its last message
            are sent from here; ``b""``: nothing to send). ``None``: nothing was done, and
            the bytes take the normal path."""
            if data[6] == own_component and data[5] == own_system:
                return None  # our own echo
            if machine.done or self._error is not None:
                return None
            end = len(data) - 2
            if crc16(data[1:end] + crc_extra) != data[end] | data[end + 1] << 8:
                return None
            payload = data[HEADER_LEN_V2:end]  # at full length, as pymavlink's decode pads it
            if end != full_end:
                short = full_end - end
                payload = payload + pads[short] if short > 0 else payload[:size]
            now = clock()
            try:
                out = handle(msgid, sysid, payload, now)
                if out is None:
                    return None
                deadline = machine.deadline
                if deadline is not None and now >= deadline and not machine.done:
                    out += machine.poll(now)
            except Exception as exc:  # a broken machine must fail its run, not the receive path
                self._error = exc
                out = []
            if vehicle.route != (transport, peer):
                vehicle.route = (transport, peer)
            stats.packets_in += 1
            stats.raw_fed += 1
            writer = tlogs.get(sysid) if tlogs else None
            if writer is not None:
                writer.write(data)
            if len(out) == 1 and type(out[0]) is Packed and writer is None:
                reply = frame(*out[0])
                stats.packets_out += 1
            else:
                reply = b""
                for msg in out:
                    if reply:
                        transport.send(reply, peer)
                    reply = frame(*msg) if type(msg) is Packed else pack(msg)
                    stats.packets_out += 1
                    if writer is not None:
                        writer.write(reply)
            if conn._subs:
                conn._to_streams(kind, sysid, data)
            deadline = machine.deadline  # self._woken(), without a call
            if (
                machine.done
                or self._error is not None
                or (deadline is not None and deadline < self._sleeping_until)
            ):
                self._wake.set()
            return reply

        return take_raw

    def _woken(self) -> None:
        """Wake :meth:`drive` when the machine finished, failed or moved its deadline earlier."""
        machine = self.machine
        deadline = machine.deadline
        if (
            machine.done
            or self._error is not None
            or (deadline is not None and deadline < self._sleeping_until)
        ):
            self._wake.set()

    def closed(self) -> None:
        """The connection closed under the machine."""
        if self._error is None:
            self._error = StreamClosed("the connection closed while a protocol machine ran")
        self._wake.set()

    async def drive(self) -> T:
        machine, conn = self.machine, self.conn
        conn.send_all(machine.start(conn.clock()), self.vehicle)
        while not machine.done and self._error is None:
            deadline = machine.deadline
            if deadline is None:
                raise RuntimeError(f"{type(machine).__name__} is running without a deadline")
            wait_s = deadline - conn.clock()
            if wait_s > 0:
                self._wake.clear()
                self._sleeping_until = deadline
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(wait_s):
                        await self._wake.wait()
                self._sleeping_until = math.inf
                continue
            conn.send_all(machine.poll(conn.clock()), self.vehicle)
        if self._error is not None:
            raise self._error
        return machine.outcome()
