"""``simlink --mqtt URL``: the emulator's ground-truth obstacle tracks on an MQTT broker.

Every dynamic obstacle ``k`` is published on ``{prefix}/obstacles/adsb:{ICAO}`` (``ICAO`` =
``ICAO_BASE + k`` as six upper-case hex digits, the address its ADSB_VEHICLE carries, so that a
receiver merging both sources sees one obstacle) in the wire format of ``docs/mqtt.md`` (schema
1, ``wgs84`` frame, QoS 0, not retained) at ``rate_hz`` messages per obstacle per wall-clock
second. This is an implementation of that document independent of the companion's (simlink
and companion meet only on the wire).

The broker going away does not disturb the flight: the publisher reconnects with exponential
backoff and jitter; only a refused login or TLS failure at start-up is an error
(:class:`MqttStartError`, one line).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import ssl
import time
from dataclasses import dataclass
from urllib.parse import unquote, urlsplit

import aiomqtt
import numpy as np

from simlink.sensors import ICAO_BASE
from simlink.world import World

log = logging.getLogger(__name__)
SCHEMA_VERSION = 1
SOURCE = "simlink"


class MqttStartError(ValueError):
    """The broker URL is malformed, or the broker refused us at start-up."""


@dataclass(frozen=True)
class BrokerTarget:
    """Where to publish: host, port, credentials, topic prefix, TLS context (``mqtts``)."""

    host: str
    port: int
    prefix: str
    username: str | None
    password: str | None
    tls: ssl.SSLContext | None

    @classmethod
    def parse(cls, url: str, *, ca_file: str | None = None, insecure: bool = False) -> BrokerTarget:
        parts = urlsplit(url)
        if parts.scheme not in ("mqtt", "mqtts"):
            raise MqttStartError(
                f"--mqtt {url!r}: use mqtt://[user:pass@]host:port/prefix or mqtts://"
            )
        try:
            port = parts.port or (8883 if parts.scheme == "mqtts" else 1883)
        except ValueError as exc:
            raise MqttStartError(f"--mqtt: {exc}") from None
        prefix = parts.path.strip("/") or "binn-hho"
        if not parts.hostname or any(c in prefix for c in "+#$") or "//" in prefix:
            raise MqttStartError("--mqtt needs a host and a prefix without wildcards")
        tls = None
        if parts.scheme == "mqtts":
            try:
                tls = ssl.create_default_context(cafile=ca_file)
            except (OSError, ssl.SSLError) as exc:
                raise MqttStartError(f"--mqtt-ca {ca_file!r}: {exc}") from None
            tls.check_hostname = not insecure
        elif ca_file or insecure:
            raise MqttStartError("--mqtt-ca / --mqtt-insecure need an mqtts:// URL")
        return cls(
            parts.hostname,
            port,
            prefix,
            unquote(parts.username) if parts.username else None,
            unquote(parts.password) if parts.password is not None else None,
            tls,
        )

    @property
    def shown(self) -> str:
        user = f"{self.username}@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{user}{self.host}:{self.port}/{self.prefix}"


def track_payloads(world: World, ttl_s: float, now_unix: float) -> list[tuple[str, bytes]]:
    """``(track id, JSON payload)`` of every obstacle at the world's current time."""
    pos, vel = world.obstacles_m()
    if len(pos) == 0:
        return []
    lla = world.to_geodetic(pos)
    out = []
    for k in range(len(pos)):
        track_id = f"adsb:{ICAO_BASE + k:06X}"
        body = {
            "v": SCHEMA_VERSION,
            "id": track_id,
            "source": SOURCE,
            "time": now_unix,
            "frame": "wgs84",
            "position": [float(c) for c in lla[k]],
            "velocity_m_s": [float(c) for c in vel[k]],
            "radius_m": float(world.obstacle_radius_m[k]),
            "ttl_s": ttl_s,
        }
        out.append((track_id, json.dumps(body, separators=(",", ":")).encode()))
    return out


class TruthPublisher:
    """Publishes ``world``'s obstacles to ``target`` while :meth:`run` runs."""

    def __init__(
        self,
        world: World,
        target: BrokerTarget,
        *,
        rate_hz: float,
        rng: np.random.Generator,
        client_id: str,
        connect_timeout_s: float = 5.0,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"mqtt rate must be positive, got {rate_hz}")
        self.world = world
        self.target = target
        self.period_s = 1.0 / rate_hz
        self.ttl_s = max(1.0, 3.0 * self.period_s)
        self.rng = rng
        self.client_id = client_id
        self.connect_timeout_s = connect_timeout_s
        self.published = 0
        self.connects = 0

    def _client(self) -> aiomqtt.Client:
        t = self.target
        return aiomqtt.Client(
            t.host,
            t.port,
            username=t.username,
            password=t.password,
            identifier=self.client_id,
            protocol=aiomqtt.ProtocolVersion.V5,
            tls_context=t.tls,
            timeout=self.connect_timeout_s,
            keepalive=10,
        )

    async def check(self) -> None:
        """One bounded connection at start-up: a refused login or TLS failure is fatal here."""
        try:
            async with asyncio.timeout(2 * self.connect_timeout_s), self._client():
                return
        except aiomqtt.MqttCodeError as exc:
            raise MqttStartError(
                f"MQTT broker {self.target.shown} refused the connection: {exc}"
            ) from None
        except (aiomqtt.MqttError, TimeoutError) as exc:
            if "SSL" in str(exc):
                raise MqttStartError(
                    f"TLS with MQTT broker {self.target.shown} failed: {exc}"
                ) from None
            log.warning(
                "MQTT broker %s not reachable yet (%s); will keep trying", self.target.shown, exc
            )

    async def run(self) -> None:
        attempt = 0
        while True:
            try:
                client = self._client()
                async with asyncio.timeout(2 * self.connect_timeout_s):
                    await client.__aenter__()
                self.connects += 1
                attempt = 0
                try:
                    await self._publish_forever(client)
                finally:
                    _retrieve_disconnect_reason(client)
                    with contextlib.suppress(aiomqtt.MqttError, TimeoutError):
                        await client.__aexit__(None, None, None)
            except (aiomqtt.MqttError, TimeoutError, OSError) as exc:
                task = asyncio.current_task()
                if task is not None and task.cancelling():
                    raise asyncio.CancelledError from exc
                delay = min(10.0, 0.5 * 2.0 ** min(attempt, 30)) * float(self.rng.uniform(0.5, 1.0))
                attempt += 1
                log.warning("MQTT broker %s: %s; retrying in %.2f s", self.target.shown, exc, delay)
                await asyncio.sleep(delay)

    async def _publish_forever(self, client: aiomqtt.Client) -> None:
        next_tick = time.monotonic()
        while True:
            for track_id, payload in track_payloads(self.world, self.ttl_s, time.time()):
                await client.publish(f"{self.target.prefix}/obstacles/{track_id}", payload, qos=0)
                self.published += 1
            next_tick = max(next_tick + self.period_s, time.monotonic())
            await asyncio.sleep(next_tick - time.monotonic())


def _retrieve_disconnect_reason(client: aiomqtt.Client) -> None:
    """aiomqtt keeps why the connection dropped in a future that only its message iterator
    reads; a publish-only client must read it, or asyncio reports it as never retrieved."""
    disconnected = getattr(client, "_disconnected", None)
    if (
        isinstance(disconnected, asyncio.Future)
        and disconnected.done()
        and not disconnected.cancelled()
    ):
        disconnected.exception()


async def stop(task: asyncio.Task[None], timeout_s: float = 10.0) -> None:
    """Cancel ``task`` until it is done (aiomqtt's ``wait_for`` on Python 3.11 can swallow one
    cancellation that races with a publish)."""
    deadline = time.monotonic() + timeout_s
    while not task.done() and time.monotonic() < deadline:
        task.cancel()
        await asyncio.wait({task}, timeout=0.05)
