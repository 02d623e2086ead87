"""MQTT track feed: latency and sustained message rate through a real Mosquitto broker.

Prints, each next to a named peer measured in the same run on the same broker:

1. Latency from ``publish()`` of an obstacle track to the feed's ``on_event`` callback
   (validated, converted to the planning frame), p50 and p99, next to a bare aiomqtt subscriber
   that does nothing with the payload.
2. The sustained rate of accepted tracks when a publisher sends as fast as it can (rate limits
   lifted), next to the bare aiomqtt subscriber's receive rate of the same stream.
3. Decoding alone (``decode_obstacle`` + ``track_from_report``, no broker), per message.

    python bench/bench_mqtt.py [--messages 2000] [--latency-messages 400]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.mqtt_broker

import aiomqtt
import numpy as np

from companion.mqtt import (
    Backoff,
    BrokerConnection,
    FeedOptions,
    Frame,
    ObstacleTrack,
    TopicLayout,
    TrackFeed,
    encode_obstacle,
    parse_broker_url,
)
from companion.mqtt.schema import decode_obstacle
from companion.mqtt.tracks import TrackOrigin, track_from_report
from mission.scenario import load_scenario
from tests.mqtt_broker import MosquittoBroker

FRAME = Frame.of(load_scenario("paper:dynamic-1"), unit_m=10.0)
UNLIMITED = FeedOptions(
    rate_limit_hz=1e9,
    rate_burst=10**9,
    per_track_rate_hz=1e9,
    per_track_burst=10**9,
    max_tracks=100_000,
)


def payload(i: int, ids: int) -> tuple[str, bytes]:
    track_id = f"t{i % ids}"
    return track_id, encode_obstacle(
        track_id=track_id,
        source="bench",
        time_unix=time.time(),
        frame="enu",
        position=[100.0 + i % 7, 200.0, 50.0],
        velocity_m_s=[3.0, 0.0, 0.0],
        radius_m=20.0,
        ttl_s=10.0,
    )


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


async def bare_subscriber(url: str, topic: str, on_message) -> aiomqtt.Client:
    settings = parse_broker_url(url)
    client = aiomqtt.Client(
        settings.host, settings.port, identifier="bare", protocol=aiomqtt.ProtocolVersion.V5
    )
    await client.__aenter__()
    await client.subscribe(topic)

    async def reader():
        async for message in client.messages:
            on_message(message.payload)

    client.reader_task = asyncio.create_task(reader())  # type: ignore[attr-defined]
    return client


async def latency(url: str, count: int) -> tuple[list[float], list[float]]:
    settings = parse_broker_url(url)
    layout = TopicLayout(settings.prefix)
    sent: dict[str, float] = {}
    ours: list[float] = []
    bare: list[float] = []

    def on_event(event) -> None:
        if isinstance(event, ObstacleTrack) and event.track_id in sent:
            ours.append(time.perf_counter() - sent[event.track_id])

    def on_bare(raw: bytes) -> None:
        now = time.perf_counter()
        key = raw[raw.index(b'"id":"') + 6 :].split(b'"', 1)[0].decode()
        if key in sent:
            bare.append(now - sent[key])

    pub = BrokerConnection(settings, client_id="bench-pub", backoff=Backoff(0.05, 0.5))
    conn = BrokerConnection(settings, client_id="bench-feed", backoff=Backoff(0.05, 0.5))
    feed = TrackFeed(conn, frame=FRAME, options=UNLIMITED, on_event=on_event)
    async with pub, conn, feed:
        client = await bare_subscriber(url, layout.obstacle_filter, on_bare)
        try:
            await asyncio.sleep(0.2)
            for i in range(count):
                track_id, body = payload(i, count)
                sent[track_id] = time.perf_counter()
                await pub.publish(layout.obstacle(track_id), body)
                await asyncio.sleep(0.005)  # ~200 messages/s: latency, not throughput
            await asyncio.sleep(0.5)
        finally:
            client.reader_task.cancel()  # type: ignore[attr-defined]
            await client.__aexit__(None, None, None)
    return ours, bare


async def throughput(url: str, count: int, ids: int) -> tuple[float, float, int]:
    settings = parse_broker_url(url)
    layout = TopicLayout(settings.prefix)
    bodies = [payload(i, ids) for i in range(count)]
    marks = {"ours": [], "bare": []}

    def on_event(event) -> None:
        if isinstance(event, ObstacleTrack):
            marks["ours"].append(time.perf_counter())

    def on_bare(_raw: bytes) -> None:
        marks["bare"].append(time.perf_counter())

    async def blast(pub: BrokerConnection) -> None:
        for track_id, body in bodies:
            await pub.publish(layout.obstacle(track_id), body)

    async def run_one(name: str) -> float:
        pub = BrokerConnection(settings, client_id=f"bench-pub-{name}", backoff=Backoff(0.05, 0.5))
        if name == "ours":
            conn = BrokerConnection(settings, client_id="bench-feed", queue_size=count + 10)
            feed = TrackFeed(conn, frame=FRAME, options=UNLIMITED, on_event=on_event)
            async with pub, conn, feed:
                await blast(pub)
                deadline = time.monotonic() + 30
                while len(marks[name]) < count and time.monotonic() < deadline:
                    await asyncio.sleep(0.05)
        else:
            async with pub:
                client = await bare_subscriber(url, layout.obstacle_filter, on_bare)
                try:
                    await asyncio.sleep(0.2)
                    await blast(pub)
                    deadline = time.monotonic() + 30
                    while len(marks[name]) < count and time.monotonic() < deadline:
                        await asyncio.sleep(0.05)
                finally:
                    client.reader_task.cancel()  # type: ignore[attr-defined]
                    await client.__aexit__(None, None, None)
        m = marks[name]
        return (len(m) - 1) / (m[-1] - m[0]) if len(m) > 1 else 0.0

    ours = await run_one("ours")
    bare = await run_one("bare")
    return ours, bare, len(marks["ours"])


def decode_rate(count: int) -> float:
    bodies = [payload(i, 100) for i in range(count)]
    now = time.time()
    t0 = time.perf_counter()
    for track_id, body in bodies:
        r = decode_obstacle(track_id, body, now)
        track_from_report(r, FRAME, origin=TrackOrigin.OBSTACLE, time_s=0.0, ttl_s=2.0)
    return count / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--latency-messages", type=int, default=400)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp, MosquittoBroker(Path(tmp)) as broker:
        url = broker.url()
        ours, bare = asyncio.run(latency(url, args.latency_messages))
        print(f"latency publish -> callback over Mosquitto, {len(ours)} messages at ~200/s:")
        print(
            f"  TrackFeed (validated, in planning frame): p50 {pct(ours, 50) * 1e3:.2f} ms, p99 {pct(ours, 99) * 1e3:.2f} ms"
        )
        print(
            f"  bare aiomqtt subscriber (peer):           p50 {pct(bare, 50) * 1e3:.2f} ms, p99 {pct(bare, 99) * 1e3:.2f} ms"
        )
        rate_ours, rate_bare, got = asyncio.run(throughput(url, args.messages, 200))
        print(
            f"sustained rate, {args.messages} messages over 200 track ids, publisher as fast as it can:"
        )
        print(f"  TrackFeed accepted: {rate_ours:,.0f} msg/s ({got} of {args.messages} accepted)")
        print(
            f"  bare aiomqtt subscriber (peer): {rate_bare:,.0f} msg/s; ratio {rate_ours / rate_bare:.2f}"
        )
        rates = [decode_rate(5000) for _ in range(3)]
        print(
            f"decode + frame conversion alone: {statistics.median(rates):,.0f} msg/s (median of 3)"
        )


if __name__ == "__main__":
    main()
