"""Obstacle tracks and other companions' vehicles from the broker, validated, as typed records.

::

    feed = TrackFeed(conn, frame=Frame.of(scenario), companion_id="c1", on_event=tracker.update)
    async with conn, feed:
        async for event in feed.events():     # ObstacleTrack | TrackLost
            ...
        feed.tracks()                          # the live tracks right now (never stale ones)

Every message goes through, in order: size (``oversize``), the global rate budget
(``rate_limited``), the topic (``bad_topic``), the track's own rate budget (``rate_limited``),
JSON and schema validation (see :mod:`companion.mqtt.schema`), arrival age (``stale``), and the
table size (``too_many_tracks``). A rejected message is counted per kind in
``feed.stats.rejected`` (the first of each kind is logged as a warning), and never reaches the
consumer. Fleet states of this companion's own vehicles are ignored (``stats.own_ignored``).

Tracks expire ``ttl_s`` real seconds after their last update, also while the broker is down: the
feed's own task emits :class:`~companion.mqtt.tracks.TrackLost` when they do.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field

from companion.mqtt.connection import BrokerConnection, stop_task
from companion.mqtt.schema import (
    DEFAULT_LIMITS,
    Limits,
    PayloadRejected,
    RejectKind,
    TopicLayout,
    TrackReport,
    check_fresh,
    check_name,
    check_track_id,
    decode_fleet,
    decode_obstacle,
    decode_status,
    fleet_track_id,
)
from companion.mqtt.tracks import (
    Frame,
    LossReason,
    ObstacleTrack,
    RejectCounter,
    TokenBucket,
    TrackEvent,
    TrackLost,
    TrackOrigin,
    TrackTable,
    track_from_report,
)

log = logging.getLogger("companion.mqtt")
Clock = Callable[[], float]


@dataclass(frozen=True)
class FeedOptions:
    """How the feed judges messages. Times in real seconds, rates in messages per second."""

    default_ttl_s: float = 2.0
    """Time-to-live of a track whose message carries no ``ttl_s``."""
    max_payload_bytes: int = 16_384
    rate_limit_hz: float = 2000.0
    """All messages together (obstacles, fleet, status)."""
    rate_burst: int = 1000
    per_track_rate_hz: float = 50.0
    per_track_burst: int = 20
    max_tracks: int = 1000
    obstacles: bool = True
    """Subscribe to ``P/obstacles/+``."""
    fleet: bool = True
    """Subscribe to ``P/fleet/+/+`` and ``P/status/+`` (other companions' vehicles)."""
    limits: Limits = DEFAULT_LIMITS

    def __post_init__(self) -> None:
        if not (
            math.isfinite(self.default_ttl_s) and 0 < self.default_ttl_s <= self.limits.max_ttl_s
        ):
            raise ValueError(
                f"FeedOptions.default_ttl_s must be in (0, {self.limits.max_ttl_s}], got {self.default_ttl_s!r}"
            )
        for name in ("max_payload_bytes", "rate_burst", "per_track_burst", "max_tracks"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"FeedOptions.{name} must be a positive int, got {value!r}")
        for name in ("rate_limit_hz", "per_track_rate_hz"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"FeedOptions.{name} must be positive, got {value!r}")


@dataclass
class FeedStats:
    """Counters of one :class:`TrackFeed`. ``received == accepted + sum(rejected) + own_ignored
    + status`` at any moment."""

    received: int = 0
    accepted: int = 0
    own_ignored: int = 0
    status: int = 0
    lost_stale: int = 0
    lost_offline: int = 0
    events_dropped: int = 0
    """Events an :meth:`TrackFeed.events` consumer missed because it fell behind."""
    companion_id_clashes: int = 0
    rejected: dict[RejectKind, int] = field(default_factory=dict)


class TrackStream:
    """An async iterator over a feed's events with a bounded queue that drops its oldest event
    when the consumer falls behind. Closes when the feed closes; ``aclose()`` detaches it."""

    def __init__(self, feed: TrackFeed, maxsize: int) -> None:
        self._feed = feed
        self._queue: deque[TrackEvent | None] = deque()
        self._maxsize = maxsize
        self._wake = asyncio.Event()
        self._closed = False

    def _put(self, event: TrackEvent | None) -> None:
        if len(self._queue) >= self._maxsize:
            self._queue.popleft()
            self._feed.stats.events_dropped += 1
        self._queue.append(event)
        self._wake.set()

    def __aiter__(self) -> AsyncIterator[TrackEvent]:
        return self

    async def __anext__(self) -> TrackEvent:
        while not self._queue:
            if self._closed:
                raise StopAsyncIteration
            self._wake.clear()
            await self._wake.wait()
        event = self._queue.popleft()
        if event is None:
            self._closed = True
            raise StopAsyncIteration
        return event

    async def next(self, timeout_s: float) -> TrackEvent | None:
        """The next event, or ``None`` after ``timeout_s`` without one (or when closed)."""
        try:
            async with asyncio.timeout(timeout_s):
                return await self.__anext__()
        except (TimeoutError, StopAsyncIteration):
            return None

    async def aclose(self) -> None:
        self._closed = True
        self._feed._streams.discard(self)
        self._wake.set()


class TrackFeed:
    """Subscribes on ``connection`` (at construction) and turns messages into tracks (see the module docstring).

    ``frame``: the planning frame. ``companion_id``: this companion's name (its own fleet
    messages are ignored; ``None`` takes every fleet vehicle). ``clock``: the consumer's clock,
    for :attr:`ObstacleTrack.time_s`. ``on_event``: called synchronously with every event, in
    the connection's reader task (keep it quick). ``wall_clock`` (Unix seconds) judges message
    ages, ``monotonic`` drives time-to-live and rate budgets.
    """

    def __init__(
        self,
        connection: BrokerConnection,
        *,
        frame: Frame,
        companion_id: str | None = None,
        session: str | None = None,
        options: FeedOptions | None = None,
        clock: Clock = time.monotonic,
        on_event: Callable[[TrackEvent], None] | None = None,
        wall_clock: Clock = time.time,
        monotonic: Clock = time.monotonic,
    ) -> None:
        self.connection = connection
        self.frame = frame
        self.companion_id = companion_id
        self.session = session
        self.options = options or FeedOptions()
        self.layout = TopicLayout(connection.settings.prefix)
        self.stats = FeedStats()
        self._clock = clock
        self._wall = wall_clock
        self._mono = monotonic
        self._on_event = on_event
        self._table = TrackTable(
            max_tracks=self.options.max_tracks,
            per_track_rate_hz=self.options.per_track_rate_hz,
            per_track_burst=self.options.per_track_burst,
        )
        self._bucket = TokenBucket(self.options.rate_limit_hz, self.options.rate_burst)
        self._reject = RejectCounter(log, "MQTT feed")
        self.stats.rejected = self._reject.counts
        self._streams: set[TrackStream] = set()
        self._wake = asyncio.Event()
        self._stack: contextlib.AsyncExitStack | None = None
        self._closing = False
        self._callback_failed = False
        if self.options.obstacles:
            connection.subscribe(self.layout.obstacle_filter, self._on_obstacle)
        if self.options.fleet:
            connection.subscribe(self.layout.fleet_filter, self._on_fleet)
            connection.subscribe(self.layout.status_filter, self._on_status)

    # --- consumer API --------------------------------------------------------------------

    def tracks(self) -> dict[str, ObstacleTrack]:
        """The live tracks by id; expired ones are dropped (and announced) first."""
        self._expire()
        return self._table.tracks()

    def events(self, maxsize: int = 1000) -> TrackStream:
        """A new event stream (every event from now on); see :class:`TrackStream`."""
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        stream = TrackStream(self, maxsize)
        self._streams.add(stream)
        return stream

    # --- lifecycle -----------------------------------------------------------------------

    async def __aenter__(self) -> TrackFeed:
        if self._stack is not None:
            raise RuntimeError("TrackFeed is not reentrant")
        self._closing = False
        stack = contextlib.AsyncExitStack()
        group = await stack.enter_async_context(asyncio.TaskGroup())
        self._expiry_task = group.create_task(self._expiry_loop(), name="mqtt track expiry")
        self._stack = stack
        return self

    async def __aexit__(self, *exc_info: object) -> bool | None:
        stack, self._stack = self._stack, None
        for stream in list(self._streams):
            stream._put(None)
        self._streams.clear()
        if stack is None:
            return None
        self._closing = True
        await stop_task(self._expiry_task)
        # The owner's exception is not handed to our TaskGroup (its tasks are stopped
        # already): a TaskGroup would wrap it in an ExceptionGroup.
        await stack.__aexit__(None, None, None)
        return None

    async def _expiry_loop(self) -> None:
        while not self._closing:
            self._expire()
            delay = self._table.next_expiry() - self._mono()
            self._wake.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(min(max(delay, 0.0), 1.0) + 1e-3):
                    await self._wake.wait()

    # --- message handlers (run in the connection's reader task) ----------------------------

    def _admit(self, topic: str, payload: bytes, now: float) -> bool:
        self.stats.received += 1
        if len(payload) > self.options.max_payload_bytes:
            self._reject(
                RejectKind.OVERSIZE,
                f"{len(payload)} bytes > {self.options.max_payload_bytes}",
                topic,
            )
            return False
        if not self._bucket.allow(now):
            self._reject(
                RejectKind.RATE_LIMITED, f"over {self.options.rate_limit_hz:g} messages/s", topic
            )
            return False
        return True

    def _on_obstacle(self, topic: str, payload: bytes) -> None:
        now = self._mono()
        if not self._admit(topic, payload, now):
            return
        try:
            (track_id,) = self.layout.levels_after(topic, "obstacles", 1)
            check_track_id(track_id)
            self._accept(
                topic,
                TrackOrigin.OBSTACLE,
                track_id,
                now,
                lambda wall: decode_obstacle(track_id, payload, wall, self.options.limits),
            )
        except PayloadRejected as exc:
            self._reject(exc.kind, exc.detail, topic)

    def _on_fleet(self, topic: str, payload: bytes) -> None:
        now = self._mono()
        if not self._admit(topic, payload, now):
            return
        try:
            companion, vehicle = self.layout.levels_after(topic, "fleet", 2)
            check_name(companion, "companion")
            check_name(vehicle, "vehicle")
            if companion == self.companion_id:
                self.stats.own_ignored += 1
                return
            track_id = fleet_track_id(companion, vehicle)
            self._accept(
                topic,
                TrackOrigin.FLEET,
                track_id,
                now,
                lambda wall: decode_fleet(companion, vehicle, payload, wall, self.options.limits),
            )
        except PayloadRejected as exc:
            self._reject(exc.kind, exc.detail, topic)

    def _accept(
        self,
        topic: str,
        origin: TrackOrigin,
        track_id: str,
        now: float,
        decode: Callable[[float], TrackReport],
    ) -> None:
        if not self._table.allow(track_id, now):
            raise PayloadRejected(
                RejectKind.RATE_LIMITED,
                f"{track_id}: over {self.options.per_track_rate_hz:g} messages/s",
            )
        wall = self._wall()
        report = decode(wall)
        ttl_s = report.ttl_s if report.ttl_s is not None else self.options.default_ttl_s
        check_fresh(report, wall, ttl_s)
        if not self._table.has_room_for(track_id):
            raise PayloadRejected(
                RejectKind.TOO_MANY_TRACKS, f"already {self._table.max_tracks} live tracks"
            )
        age_s = max(0.0, wall - report.time_unix)
        track = track_from_report(
            report, self.frame, origin=origin, time_s=self._clock() - age_s, ttl_s=ttl_s
        )
        self._table.put(track, now)
        self.stats.accepted += 1
        self._wake.set()
        self._emit(track)

    def _on_status(self, topic: str, payload: bytes) -> None:
        now = self._mono()
        if not self._admit(topic, payload, now):
            return
        try:
            (companion,) = self.layout.levels_after(topic, "status", 1)
            check_name(companion, "companion")
            status = decode_status(companion, payload)
        except PayloadRejected as exc:
            self._reject(exc.kind, exc.detail, topic)
            return
        self.stats.status += 1
        if companion == self.companion_id:
            if status.online and self.session is not None and status.session != self.session:
                self.stats.companion_id_clashes += 1
                if self.stats.companion_id_clashes == 1:
                    log.error(
                        "MQTT: another companion also calls itself %r (session %s, ours %s); "
                        "each ignores the other's vehicles: give every companion its own id",
                        companion,
                        status.session,
                        self.session,
                    )
            return
        if not status.online:
            t = self._clock()
            for track_id in self._table.remove_where(lambda tr: tr.companion == companion):
                self.stats.lost_offline += 1
                self._emit(TrackLost(track_id, LossReason.OFFLINE, t))

    # --- events --------------------------------------------------------------------------

    def _expire(self) -> None:
        gone = self._table.expire(self._mono())
        if gone:
            t = self._clock()
            for track_id in gone:
                self.stats.lost_stale += 1
                self._emit(TrackLost(track_id, LossReason.STALE, t))

    def _emit(self, event: TrackEvent) -> None:
        if self._on_event is not None:
            try:
                self._on_event(event)
            except Exception:
                if not self._callback_failed:
                    self._callback_failed = True
                    log.exception("MQTT feed: the on_event callback failed on %r", event)
        for stream in self._streams:
            stream._put(event)
