"""One MQTT broker connection (aiomqtt, MQTT v5) that outlives the broker going away.

::

    conn = BrokerConnection(settings, client_id="c1-3fa2")
    conn.subscribe("binn-hho/obstacles/+", handler)      # handler(topic: str, payload: bytes)
    async with conn:                                     # first attempt bounded by connect_timeout_s
        await conn.publish("binn-hho/obstacles/r1", b"{...}")

The connection is an async context manager that owns its background task in a TaskGroup. It
reconnects forever with exponential backoff and jitter (the MAVLink link's
:class:`companion.transports.Backoff`), re-subscribes and runs
its connect hooks after each reconnect. Handlers run synchronously in the reader task, one
message at a time, and must be quick; an exception in a handler is counted and logged once.

The incoming queue is bounded (``queue_size``); under a flood the *oldest* queued message is
dropped and counted (``stats.queue_overflow``), so the freshest data survives.

Errors: a broker that refuses the login or a failed TLS handshake on the *first* attempt raise
:class:`BrokerRefusedError` / :class:`BrokerTlsError` from ``__aenter__`` with one clear line; an
unreachable broker does not (the connection keeps trying in the background) unless
``require_connection=True`` (:class:`BrokerUnavailableError`). Later failures are logged and
retried; they never raise into the owner.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import aiomqtt
import numpy as np
from aiomqtt.exceptions import MqttConnectError
from paho.mqtt.reasoncodes import ReasonCode

from companion.mqtt.settings import BrokerSettings
from companion.transports import Backoff

log = logging.getLogger("companion.mqtt")
_paho_log = logging.getLogger("companion.mqtt.paho")
_paho_log.setLevel(logging.WARNING)

Handler = Callable[[str, bytes], None]
ConnectHook = Callable[[], Awaitable[None]]

# CONNACK reason codes that no retry can fix (MQTT 5 and their MQTT 3.1.1 equivalents).
_REFUSED_FOR_GOOD = {
    1: "unacceptable protocol version",
    2: "identifier rejected",
    4: "bad user name or password",
    5: "not authorized",
    0x84: "unsupported protocol version",
    0x85: "client identifier not valid",
    0x86: "bad user name or password",
    0x87: "not authorized",
    0x8A: "banned",
    0x8C: "bad authentication method",
}
_AUTH_CODES = {4, 5, 0x86, 0x87}


class BrokerError(Exception):
    """A broker connection could not be used; the message is one line for the user."""


class BrokerRefusedError(BrokerError):
    """The broker refused the login (bad user name or password, not authorized, banned)."""

    def __init__(self, message: str, reason_code: int) -> None:
        super().__init__(message)
        self.reason_code = reason_code


class BrokerTlsError(BrokerError):
    """The TLS handshake failed (untrusted certificate, host-name mismatch, client cert needed)."""


class BrokerUnavailableError(BrokerError):
    """The broker could not be reached in time (only with ``require_connection=True``)."""


@dataclass(frozen=True)
class WillMessage:
    """The broker publishes this when the connection dies without a clean disconnect."""

    topic: str
    payload: bytes
    qos: int = 1
    retain: bool = True


@dataclass
class ConnectionStats:
    """Counters of one :class:`BrokerConnection` (since it was created)."""

    connects: int = 0
    """Successful connections (the first one and every reconnect)."""
    disconnects: int = 0
    failed_attempts: int = 0
    received: int = 0
    queue_overflow: int = 0
    """Incoming messages dropped because the consumer fell behind (oldest first)."""
    published: int = 0
    publish_dropped: int = 0
    """Publishes not sent because the broker was not connected (or the send failed)."""
    handler_errors: int = 0
    last_error: str = ""
    retry_delays_s: deque[float] = field(default_factory=lambda: deque(maxlen=64))
    """The most recent backoff delays, oldest first."""


class DropOldestQueue(asyncio.Queue):  # type: ignore[type-arg]
    """aiomqtt's incoming queue: when full, drop the oldest message instead of the newest."""

    def __init__(self, maxsize: int, on_drop: Callable[[], None]) -> None:
        super().__init__(maxsize)
        self._on_drop = on_drop

    def put_nowait(self, item: Any) -> None:
        if self.full():
            self.get_nowait()
            self._on_drop()
        super().put_nowait(item)


class _LastError(logging.Handler):
    """Keeps paho's last error line: a TLS alert after the handshake (e.g. "certificate
    required") is only logged by paho, and the connection attempt then merely times out."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.text = ""

    def emit(self, record: logging.LogRecord) -> None:
        self.text = record.getMessage()


async def stop_task(task: asyncio.Task[Any], *, timeout_s: float = 10.0) -> None:
    """Cancel ``task`` and wait until it is done, cancelling again every 50 ms: on Python 3.11
    ``asyncio.wait_for`` (used inside aiomqtt) can swallow a cancellation that races with the
    awaited result, which would leave a background loop running and its TaskGroup waiting."""
    deadline = time.monotonic() + timeout_s
    while not task.done():
        if time.monotonic() > deadline:
            log.error("MQTT: task %s did not stop within %g s", task.get_name(), timeout_s)
            return
        task.cancel()
        await asyncio.wait({task}, timeout=0.05)


def _topic_levels(topic_filter: str) -> tuple[str, ...]:
    return tuple(topic_filter.split("/"))


def _matches(topic: tuple[str, ...], pattern: tuple[str, ...]) -> bool:
    for i, p in enumerate(pattern):
        if p == "#":
            return True
        if i >= len(topic) or (p != "+" and p != topic[i]):
            return False
    return len(topic) == len(pattern)


def _reason_value(rc: Any) -> int | None:
    if isinstance(rc, ReasonCode):
        return int(rc.value)
    if isinstance(rc, int):
        return rc
    return None


class BrokerConnection:
    """See the module docstring. Keyword-only options:

    ``client_id``: MQTT client identifier; must be unique per live connection (a broker drops
    the older of two clients with the same id). ``will``: last-will message. ``backoff``:
    reconnect policy. ``connect_timeout_s``: bound on one connection attempt (TCP + TLS +
    CONNACK + subscriptions). ``keepalive_s``: MQTT keep-alive, which bounds how long a silently
    dead broker goes unnoticed (about 1.5 x). ``queue_size``: bound of the incoming queue.
    ``publish_timeout_s``: bound on one publish. ``rng``: jitter source.
    """

    def __init__(
        self,
        settings: BrokerSettings,
        *,
        client_id: str,
        will: WillMessage | None = None,
        backoff: Backoff | None = None,
        connect_timeout_s: float = 5.0,
        keepalive_s: int = 10,
        queue_size: int = 5000,
        publish_timeout_s: float = 2.0,
        require_connection: bool = False,
        rng: np.random.Generator | None = None,
    ) -> None:
        if not client_id or len(client_id) > 64:
            raise ValueError(f"client_id must be 1-64 characters, got {client_id!r}")
        if not (connect_timeout_s > 0 and publish_timeout_s > 0):
            raise ValueError("connect_timeout_s and publish_timeout_s must be positive")
        if not (isinstance(keepalive_s, int) and keepalive_s >= 1):
            raise ValueError(f"keepalive_s must be a positive int, got {keepalive_s!r}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size}")
        self.settings = settings
        self.client_id = client_id
        self.will = will
        self.backoff = backoff or Backoff()
        self.connect_timeout_s = float(connect_timeout_s)
        self.keepalive_s = keepalive_s
        self.queue_size = queue_size
        self.publish_timeout_s = float(publish_timeout_s)
        self.require_connection = require_connection
        self.stats = ConnectionStats()
        self._rng = rng if rng is not None else np.random.default_rng()
        self._ssl = settings.ssl_context()  # fails early, naming a bad TLS file
        self._paho_errors = _LastError()
        self._paho_log = logging.Logger("companion.mqtt.paho", logging.WARNING)
        self._paho_log.parent = _paho_log
        self._paho_log.addHandler(self._paho_errors)
        self._handlers: list[tuple[str, tuple[str, ...], Handler]] = []
        self._hooks: list[ConnectHook] = []
        self._client: aiomqtt.Client | None = None
        self._connected = asyncio.Event()
        self._first_attempt = asyncio.Event()
        self._fatal: BrokerError | None = None
        self._reported_fatal: set[str] = set()
        self._handler_failed = False
        self._outage_since: float | None = None
        self._closing = False
        self._stack: contextlib.AsyncExitStack | None = None
        self._task: asyncio.Task[None] | None = None

    # --- registration --------------------------------------------------------------------

    def subscribe(self, topic_filter: str, handler: Handler) -> None:
        """Route messages matching ``topic_filter`` (``+``/``#`` wildcards) to ``handler``;
        applies from the next (re)connection, or immediately when connected."""
        self._handlers.append((topic_filter, _topic_levels(topic_filter), handler))
        client = self._client
        if client is not None and self.connected and self._task is not None:
            self._task.get_loop().create_task(self._late_subscribe(client, topic_filter))

    async def _late_subscribe(self, client: aiomqtt.Client, topic_filter: str) -> None:
        with contextlib.suppress(aiomqtt.MqttError):
            await client.subscribe(topic_filter, qos=0, timeout=self.connect_timeout_s)

    def add_connect_hook(self, hook: ConnectHook) -> None:
        """``await hook()`` after every (re)connection, once subscriptions are in place."""
        self._hooks.append(hook)

    # --- state ---------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    async def wait_connected(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` for a live connection; returns whether there is one."""
        try:
            async with asyncio.timeout(timeout_s):
                await self._connected.wait()
        except TimeoutError:
            return False
        return True

    # --- publishing ----------------------------------------------------------------------

    async def publish(
        self, topic: str, payload: bytes, *, qos: int = 0, retain: bool = False
    ) -> bool:
        """Send one message; ``False`` (counted in ``stats.publish_dropped``) when not connected
        or when the send fails or takes longer than ``publish_timeout_s``. Never raises
        :class:`aiomqtt.MqttError`."""
        client = self._client
        if client is None or not self.connected:
            self.stats.publish_dropped += 1
            return False
        try:
            await client.publish(
                topic, payload, qos=qos, retain=retain, timeout=self.publish_timeout_s
            )
        except aiomqtt.MqttError:
            self.stats.publish_dropped += 1
            return False
        self.stats.published += 1
        return True

    # --- lifecycle -----------------------------------------------------------------------

    async def __aenter__(self) -> BrokerConnection:
        if self._task is not None:
            raise RuntimeError("a BrokerConnection can be entered once; make a new one")
        stack = contextlib.AsyncExitStack()
        group = await stack.enter_async_context(asyncio.TaskGroup())
        self._stack = stack
        self._task = group.create_task(self._run(), name=f"mqtt {self.settings.display_url}")
        try:
            async with asyncio.timeout(2.0 * self.connect_timeout_s + 1.0):
                await self._first_attempt.wait()
            error: BrokerError | None = self._fatal
            if error is None and self.require_connection and not self.connected:
                error = BrokerUnavailableError(
                    f"cannot reach the MQTT broker {self.settings.display_url}: {self.stats.last_error}"
                )
        except TimeoutError:
            error = (
                BrokerUnavailableError(
                    f"no answer from the MQTT broker {self.settings.display_url} within "
                    f"{2.0 * self.connect_timeout_s + 1.0:g} s"
                )
                if self.require_connection
                else None
            )
        except BaseException:
            await self._close(None, None, None)
            raise
        if error is not None:
            await self._close(None, None, None)
            raise error
        return self

    async def __aexit__(self, *exc_info: Any) -> bool | None:
        return await self._close(*exc_info)

    async def _close(self, *exc_info: Any) -> bool | None:
        stack, self._stack = self._stack, None
        self._closing = True
        if stack is None:
            return None
        if self._task is not None:
            await stop_task(self._task)
        # The owner's exception is not handed to our TaskGroup (its tasks are stopped
        # already): a TaskGroup would wrap it in an ExceptionGroup.
        await stack.__aexit__(None, None, None)
        return None

    # --- the background task -------------------------------------------------------------

    async def _run(self) -> None:
        attempt = 0
        first = True
        while True:
            started = time.monotonic()
            try:
                await self._session()
                error_text = "the broker closed the connection"
            except (aiomqtt.MqttError, OSError, TimeoutError) as exc:
                task = asyncio.current_task()
                if self._closing or (task is not None and task.cancelling()):
                    # aiomqtt's exit can turn our cancellation into an MqttError: stop anyway
                    raise asyncio.CancelledError from exc
                error_text = self._describe(exc)
                fatal = self._fatal_error(exc)
                if fatal is not None and first:
                    self._fatal = fatal
                    self._first_attempt.set()
                    return
                if fatal is not None and str(fatal) not in self._reported_fatal:
                    self._reported_fatal.add(str(fatal))
                    log.error("MQTT: %s; still retrying", fatal)
            first = False
            initial = not self._first_attempt.is_set()
            self._first_attempt.set()
            self.stats.last_error = error_text
            if self._connected.is_set():
                self._connected.clear()
                self.stats.disconnects += 1
                self._outage_since = time.monotonic()
                if time.monotonic() - started >= self.backoff.max_s:
                    attempt = 0  # a connection that held for a while starts a fresh backoff
                log.warning(
                    "MQTT: lost the broker %s (%s); reconnecting with backoff",
                    self.settings.display_url,
                    error_text,
                )
                quiet = True
            else:
                self.stats.failed_attempts += 1
                # an owner that requires the connection reports the first failure itself
                quiet = self._outage_since is not None or (initial and self.require_connection)
                if self._outage_since is None:
                    self._outage_since = time.monotonic()
            self._client = None
            delay = self.backoff.delay(attempt, self._rng)
            attempt += 1
            self.stats.retry_delays_s.append(delay)
            (log.debug if quiet else log.warning)(
                "MQTT: cannot reach the broker %s (%s); retrying in %.2f s",
                self.settings.display_url,
                error_text,
                delay,
            )
            await asyncio.sleep(delay)

    async def _session(self) -> None:
        """One connection: connect, subscribe, run hooks, read until it drops."""
        s = self.settings
        will = None
        if self.will is not None:
            w = self.will
            will = aiomqtt.Will(w.topic, w.payload, w.qos, w.retain)
        client = aiomqtt.Client(
            s.host,
            s.port,
            username=s.username,
            password=s.password,
            identifier=self.client_id,
            protocol=aiomqtt.ProtocolVersion.V5,
            will=will,
            timeout=self.connect_timeout_s,
            keepalive=self.keepalive_s,
            tls_context=self._ssl,
            queue_type=self._make_queue,  # type: ignore[arg-type]
            max_queued_incoming_messages=self.queue_size,
            logger=self._paho_log,
        )
        self._paho_errors.text = ""
        async with contextlib.AsyncExitStack() as stack:
            async with asyncio.timeout(2.0 * self.connect_timeout_s):
                await stack.enter_async_context(client)
                for topic_filter, _, _ in list(self._handlers):
                    await client.subscribe(topic_filter, qos=0)
            self._client = client
            self._connected.set()
            self.stats.connects += 1
            if self._outage_since is None:
                log.info("MQTT: connected to %s", s.display_url)
            else:
                log.warning(
                    "MQTT: connected to %s after %.1f s without it",
                    s.display_url,
                    time.monotonic() - self._outage_since,
                )
                self._outage_since = None
            if not self._first_attempt.is_set():
                self._first_attempt.set()
            for hook in list(self._hooks):
                await hook()
            async for message in client.messages:
                self._dispatch(message.topic.value, message.payload)

    def _make_queue(self, maxsize: int) -> DropOldestQueue:
        return DropOldestQueue(maxsize, self._count_overflow)

    def _count_overflow(self) -> None:
        self.stats.queue_overflow += 1

    def _dispatch(self, topic: str, payload: Any) -> None:
        self.stats.received += 1
        if not isinstance(payload, bytes):
            payload = bytes(payload) if isinstance(payload, bytearray) else str(payload).encode()
        levels = tuple(topic.split("/"))
        for _, pattern, handler in self._handlers:
            if _matches(levels, pattern):
                try:
                    handler(topic, payload)
                except Exception:
                    self.stats.handler_errors += 1
                    if not self._handler_failed:
                        self._handler_failed = True
                        log.exception(
                            "MQTT: a message handler failed on %s (further failures are counted)",
                            topic,
                        )

    # --- error classification ------------------------------------------------------------

    @staticmethod
    def _describe(exc: BaseException) -> str:
        if isinstance(exc, TimeoutError):
            return "timed out"
        text = str(exc) or type(exc).__name__
        return text.split("\n", 1)[0][:200]

    def _fatal_error(self, exc: BaseException) -> BrokerError | None:
        s = self.settings
        code = (
            _reason_value(getattr(exc, "rc", None)) if isinstance(exc, MqttConnectError) else None
        )
        if code is not None and code in _REFUSED_FOR_GOOD:
            reason = _REFUSED_FOR_GOOD[code]
            if code in _AUTH_CODES and s.username is not None:
                message = (
                    f"the MQTT broker {s.display_url} refused user {s.username!r}: {reason} "
                    "(check the user name and password in the URL)"
                )
            elif code in _AUTH_CODES:
                message = (
                    f"the MQTT broker {s.display_url} refused an anonymous login: {reason} "
                    "(it wants mqtt://USER:PASSWORD@host:port/prefix)"
                )
            else:
                message = f"the MQTT broker {s.display_url} refused the connection: {reason} (code {code})"
            return BrokerRefusedError(message, code)
        text = str(exc)
        if "SSL" not in text and "SSL" in self._paho_errors.text:
            text = self._paho_errors.text.removeprefix("failed to receive on socket: ")
        if s.tls is not None and ("SSL" in text or "certificate" in text.lower() or "TLS" in text):
            return BrokerTlsError(
                f"TLS with the MQTT broker {s.display_url} failed: {text.splitlines()[0][:200]} "
                "(check the CA file, the client certificate and key, or allow a host-name mismatch "
                "with the insecure option)"
            )
        return None
