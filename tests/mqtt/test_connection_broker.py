"""The broker connection against a real Mosquitto: logins, TLS, outages, cancellation."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest

from companion.mqtt import (
    Backoff,
    BrokerConnection,
    BrokerRefusedError,
    BrokerTlsError,
    BrokerUnavailableError,
    Frame,
    LossReason,
    MqttTelemetry,
    ObstacleTrack,
    TlsOptions,
    TopicLayout,
    TrackFeed,
    TrackLost,
    parse_broker_url,
)
from mission.scenario import load_scenario
from tests.mqtt.aio import run, wait_until
from tests.mqtt.payloads import obstacle_bytes
from tests.mqtt_broker import MosquittoBroker, TlsMaterial

FRAME = Frame.of(load_scenario("paper:dynamic-1"), unit_m=10.0)
FAST = Backoff(0.05, 0.4)


async def round_trip(url: str, tls: TlsOptions | None = None) -> bytes:
    """Publish one message to ourselves through the broker at ``url``; returns it."""
    settings = parse_broker_url(url, tls=tls)
    got: asyncio.Queue[bytes] = asyncio.Queue()
    conn = BrokerConnection(
        settings, client_id="rt", backoff=FAST, require_connection=True, connect_timeout_s=3.0
    )
    conn.subscribe(f"{settings.prefix}/echo", lambda _t, p: got.put_nowait(p))
    async with conn:
        assert await conn.publish(f"{settings.prefix}/echo", b"ping")
        async with asyncio.timeout(5.0):
            return await got.get()


def refused(url: str, tls: TlsOptions | None = None) -> Exception:
    async def main():
        conn = BrokerConnection(
            parse_broker_url(url, tls=tls), client_id="x", backoff=FAST, connect_timeout_s=3.0
        )
        started = time.monotonic()
        with pytest.raises(Exception) as info:
            async with conn:
                pass
        return info.value, conn, time.monotonic() - started

    error, conn, _ = run(main())
    assert not conn.connected and conn.stats.connects == 0
    return error


def test_username_and_password_are_required_and_checked(auth_broker: MosquittoBroker):
    assert run(round_trip(auth_broker.url(user="alice"))) == b"ping"  # ':' and '@' in the password
    assert run(round_trip(auth_broker.url(user="bob"))) == b"ping"

    wrong = refused(auth_broker.url(user="alice", password="not-it"))
    assert isinstance(wrong, BrokerRefusedError)
    assert str(wrong).startswith(
        f"the MQTT broker mqtt://alice:***@127.0.0.1:{auth_broker.port}/test refused user 'alice'"
    )
    assert "not authorized" in str(wrong) and "check the user name and password" in str(wrong)
    assert "not-it" not in str(wrong) and "\n" not in str(wrong)

    unknown = refused(auth_broker.url(user="mallory", password="x"))
    assert isinstance(unknown, BrokerRefusedError) and "refused user 'mallory'" in str(unknown)

    anonymous = refused(auth_broker.url())
    assert isinstance(anonymous, BrokerRefusedError) and "refused an anonymous login" in str(
        anonymous
    )
    assert "mqtt://USER:PASSWORD@" in str(anonymous)


def test_tls_with_the_brokers_ca_works_and_without_it_fails_clearly(
    tmp_path: Path, tls_material: TlsMaterial
):
    with MosquittoBroker(tmp_path / "b", tls=tls_material) as broker:
        assert run(round_trip(broker.url(), TlsOptions(ca_file=tls_material.ca_file))) == b"ping"
        error = refused(broker.url())  # the system's CAs do not know our test CA
        assert isinstance(error, BrokerTlsError)
        assert "certificate verify failed" in str(error) and "check the CA file" in str(error)


def test_tls_host_name_mismatch_and_the_insecure_option(tmp_path: Path):
    material = TlsMaterial.generate(tmp_path / "tls", server_names=("broker.invalid",))
    with MosquittoBroker(tmp_path / "b", tls=material) as broker:
        error = refused(broker.url(), TlsOptions(ca_file=material.ca_file))
        assert isinstance(error, BrokerTlsError) and "127.0.0.1" in str(error)
        assert (
            run(round_trip(broker.url(), TlsOptions(ca_file=material.ca_file, insecure=True)))
            == b"ping"
        )


def test_tls_client_certificate_required(tmp_path: Path, tls_material: TlsMaterial):
    with MosquittoBroker(tmp_path / "b", tls=tls_material, require_certificate=True) as broker:
        with_cert = TlsOptions(
            ca_file=tls_material.ca_file,
            cert_file=tls_material.client_cert,
            key_file=tls_material.client_key,
        )
        assert run(round_trip(broker.url(), with_cert)) == b"ping"
        error = refused(broker.url(), TlsOptions(ca_file=tls_material.ca_file))
        assert isinstance(error, BrokerTlsError) and "certificate required" in str(error)


def test_an_unreachable_broker_is_retried_until_it_appears(tmp_path: Path):
    broker = MosquittoBroker(tmp_path)  # port chosen, broker not started yet

    async def main():
        strict = BrokerConnection(
            parse_broker_url(broker.url()),
            client_id="strict",
            require_connection=True,
            connect_timeout_s=1.0,
        )
        with pytest.raises(BrokerUnavailableError) as info:
            async with strict:
                pass
        conn = BrokerConnection(
            parse_broker_url(broker.url()), client_id="patient", backoff=FAST, connect_timeout_s=1.0
        )
        async with conn:
            assert not conn.connected
            assert not await conn.publish("test/x", b"1")  # dropped, not raised
            await wait_until(lambda: conn.stats.failed_attempts >= 3, 5.0, "a few retries")
            broker.start()
            try:
                assert await conn.wait_connected(5.0)
                return str(info.value), conn.stats
            finally:
                broker.stop()

    message, stats = run(main())
    assert f"cannot reach the MQTT broker mqtt://127.0.0.1:{broker.port}/test" in message
    assert "Connection refused" in message
    assert stats.connects == 1 and stats.publish_dropped == 1


def test_broker_restart_mid_stream_reconnects_with_backoff_and_tracks_go_stale(
    broker: MosquittoBroker,
):
    settings = parse_broker_url(broker.url())
    topic = TopicLayout(settings.prefix).obstacle("r1")
    events: list = []

    async def keep_publishing(pub: BrokerConnection, sent: list[bool]) -> None:
        while True:
            sent.append(await pub.publish(topic, obstacle_bytes(time.time(), ttl_s=0.4)))
            await asyncio.sleep(0.05)

    async def main():
        pub = BrokerConnection(
            settings, client_id="radar", backoff=FAST, rng=np.random.default_rng(1)
        )
        conn = BrokerConnection(
            settings, client_id="feed", backoff=FAST, rng=np.random.default_rng(2)
        )
        feed = TrackFeed(conn, frame=FRAME, on_event=events.append)
        sent: list[bool] = []
        async with pub, conn, feed, asyncio.TaskGroup() as group:
            task = group.create_task(keep_publishing(pub, sent))
            await wait_until(lambda: "r1" in feed.tracks(), 5.0, "the first track")
            broker.kill()
            killed_at = len(events)
            await wait_until(lambda: not conn.connected, 5.0, "the loss to be noticed")
            await wait_until(lambda: "r1" not in feed.tracks(), 3.0, "the track to go stale")
            stale = [e for e in events[killed_at:] if isinstance(e, TrackLost)]
            await wait_until(
                lambda: conn.stats.failed_attempts >= 3, 5.0, "several reconnect attempts"
            )
            delays = list(conn.stats.retry_delays_s)
            broker.start()
            resumed_from = len(events)
            await wait_until(
                lambda: any(isinstance(e, ObstacleTrack) for e in events[resumed_from:]),
                10.0,
                "tracks to resume",
            )
            task.cancel()
            return stale, delays, conn.stats, pub.stats, sent

    stale, delays, stats, pub_stats, sent = run(main())
    assert [(e.track_id, e.reason) for e in stale] == [("r1", LossReason.STALE)]
    assert stats.connects == 2 and stats.disconnects == 1 and stats.failed_attempts >= 3
    # exponential backoff with jitter: attempt k waits in [0.5, 1) x min(max, min * 2^k)
    for k, d in enumerate(delays):
        base = min(FAST.max_s, FAST.min_s * 2**k)
        assert 0.5 * base <= d < base
    assert pub_stats.publish_dropped > 0 and not all(
        sent
    )  # publishing during the outage dropped, never raised
    assert pub_stats.connects == 2


def test_cancellation_closes_everything_and_says_offline(broker: MosquittoBroker):
    settings = parse_broker_url(broker.url())
    statuses: list[bytes] = []

    async def companion(ready: asyncio.Event) -> None:
        async with MqttTelemetry(settings, frame=FRAME, companion_id="c5", backoff=FAST):
            ready.set()
            await asyncio.Event().wait()

    async def main():
        observer = BrokerConnection(settings, client_id="observer", backoff=FAST)
        observer.subscribe("test/status/c5", lambda _t, p: statuses.append(p))
        before = set(asyncio.all_tasks())
        async with observer:
            ready = asyncio.Event()
            task = asyncio.create_task(companion(ready))
            async with asyncio.timeout(5.0):
                await ready.wait()
            await wait_until(lambda: len(statuses) >= 1, 5.0, "the online status")
            task.cancel()
            async with asyncio.timeout(5.0):
                with pytest.raises(asyncio.CancelledError):
                    await task
            await wait_until(lambda: len(statuses) >= 2, 5.0, "the offline status")
        await asyncio.sleep(0.01)  # let already-cancelled helper tasks finish unwinding
        return [t for t in asyncio.all_tasks() - before if not t.done()]

    leftovers = run(main())
    assert leftovers == []
    assert b'"online":true' in statuses[0] and b'"online":false' in statuses[-1]
    log = broker.log_tail(50)
    assert "Client c5-" in log and "disconnected." in log


def test_an_error_of_the_owner_leaves_the_context_as_itself(broker: MosquittoBroker):
    """An exception raised inside ``async with MqttTelemetry(...)`` comes out unchanged (not
    wrapped in an ExceptionGroup by the background tasks' TaskGroups), and nothing is left
    running."""
    settings = parse_broker_url(broker.url())

    class OwnersError(Exception):
        pass

    async def main():
        before = set(asyncio.all_tasks())
        with pytest.raises(OwnersError, match="no vehicle"):
            async with MqttTelemetry(settings, frame=FRAME, companion_id="c6", backoff=FAST):
                raise OwnersError("no vehicle")
        await asyncio.sleep(0.01)
        return [t for t in asyncio.all_tasks() - before if not t.done()]

    assert run(main()) == []
