"""Obstacle and fleet tracks through a real Mosquitto broker."""

from __future__ import annotations

import asyncio
import logging
import subprocess
import sys
import time
from collections import Counter

import numpy as np
import pytest

from companion.mqtt import (
    Backoff,
    BrokerConnection,
    FeedOptions,
    Frame,
    LossReason,
    MqttTelemetry,
    ObstacleTrack,
    RejectKind,
    TopicLayout,
    TrackFeed,
    TrackLost,
    TrackOrigin,
    VehicleState,
    encode_obstacle,
    parse_broker_url,
)
from mission.geo import enu_to_geodetic
from mission.scenario import load_scenario
from tests.mqtt.aio import run, wait_until
from tests.mqtt.payloads import bad_fleet_cases, bad_obstacle_cases, obstacle_bytes
from tests.mqtt_broker import MosquittoBroker

SCENARIO = load_scenario("paper:dynamic-1")
FRAME = Frame.of(SCENARIO, unit_m=10.0)
FAST = Backoff(0.05, 0.4)


def publisher(broker: MosquittoBroker, name: str = "pub") -> BrokerConnection:
    return BrokerConnection(parse_broker_url(broker.url()), client_id=name, backoff=FAST)


def pub_and_feed(
    broker: MosquittoBroker, *, queue_size: int = 5000, **feed_options
) -> tuple[BrokerConnection, BrokerConnection, TrackFeed, TopicLayout]:
    """A publishing connection, and a feed on a connection of its own (enter all three)."""
    settings = parse_broker_url(broker.url())
    conn = BrokerConnection(settings, client_id="feed", backoff=FAST, queue_size=queue_size)
    feed = TrackFeed(conn, frame=FRAME, **feed_options)
    return publisher(broker), conn, feed, TopicLayout(settings.prefix)


def test_obstacle_tracks_round_trip_in_scenario_units(broker: MosquittoBroker):
    clock_offset = 1000.0

    async def main():
        pub, conn, feed, layout = pub_and_feed(
            broker, clock=lambda: time.monotonic() + clock_offset
        )
        async with pub, conn, feed:
            stream = feed.events()
            lla = enu_to_geodetic(np.array([40.0, 50.0, 6.0]), FRAME.home, FRAME.unit_m)
            sent_at = time.time()
            await pub.publish(
                layout.obstacle("adsb:4CA1FA"),
                encode_obstacle(
                    track_id="adsb:4CA1FA",
                    source="adsb",
                    time_unix=sent_at,
                    frame="wgs84",
                    position=lla,
                    velocity_m_s=[-30.0, 0.0, 0.0],
                    radius_m=150.0,
                    ttl_s=4.0,
                ),
            )
            await pub.publish(layout.obstacle("r1"), obstacle_bytes(time.time()))
            got = [await stream.next(5.0), await stream.next(5.0)]
            return got, feed.tracks(), feed.stats

    got, live, stats = run(main())
    by_id = {t.track_id: t for t in got}
    assert set(by_id) == {"adsb:4CA1FA", "r1"} and set(live) == set(by_id)
    a = by_id["adsb:4CA1FA"]
    assert isinstance(a, ObstacleTrack) and a.origin is TrackOrigin.OBSTACLE and a.source == "adsb"
    np.testing.assert_allclose(a.position, [40.0, 50.0, 6.0], atol=1e-6)
    np.testing.assert_allclose(a.velocity, [-3.0, 0.0, 0.0])
    assert a.radius == pytest.approx(15.0) and a.ttl_s == 4.0
    assert a.time_s >= clock_offset  # on the consumer's clock
    r = by_id["r1"]
    np.testing.assert_allclose(r.position, [100.0, 200.0, 50.0])  # ENU metres / 10
    assert stats.accepted == 2 and stats.rejected == {}


def test_every_bad_payload_is_counted_once_logged_once_and_never_delivered(
    broker: MosquittoBroker, caplog
):
    now = time.time()
    obstacle_cases = bad_obstacle_cases(now)
    fleet_cases = bad_fleet_cases(now)
    oversize = obstacle_bytes(now, padding="x" * 20_000)
    expected = Counter(kind for kind, _, _ in obstacle_cases) + Counter(
        kind for kind, _ in fleet_cases
    )
    expected[RejectKind.OVERSIZE] += 1
    total = len(obstacle_cases) + len(fleet_cases) + 2  # + oversize + the good one

    delivered: list = []

    async def main():
        pub, conn, feed, layout = pub_and_feed(broker, companion_id="c1", on_event=delivered.append)
        async with pub, conn, feed:
            for _, track_id, payload in obstacle_cases:
                assert await pub.publish(layout.obstacle(track_id), payload)
            for _, payload in fleet_cases:
                assert await pub.publish(layout.fleet("c2", "uav1"), payload)
            assert await pub.publish(layout.obstacle("r1"), oversize)
            assert await pub.publish(
                layout.obstacle("good"), obstacle_bytes(time.time(), id="good")
            )
            await wait_until(lambda: feed.stats.received >= total, 10.0, "every message to arrive")
            return feed.stats, conn.stats

    with caplog.at_level(logging.WARNING, logger="companion.mqtt"):
        stats, conn_stats = run(main())
    assert dict(stats.rejected) == dict(expected)
    assert stats.accepted == 1 and [e.track_id for e in delivered] == ["good"]
    assert stats.received == stats.accepted + sum(stats.rejected.values())
    assert conn_stats.handler_errors == 0
    drop_logs = Counter(
        r.args[2]
        for r in caplog.records
        if r.levelno == logging.WARNING and "dropped a message" in r.msg
    )
    assert drop_logs == {kind.value: 1 for kind in expected}


def test_a_flood_is_rate_limited_and_the_feed_still_works(broker: MosquittoBroker):
    options = FeedOptions(
        rate_limit_hz=200.0, rate_burst=50, per_track_rate_hz=20.0, per_track_burst=5
    )
    flood = 2000

    async def main():
        pub, conn, feed, layout = pub_and_feed(broker, queue_size=500, options=options)
        async with pub, conn, feed:
            now = time.time()
            started = time.monotonic()
            payloads = [
                (layout.obstacle(f"f{i}"), obstacle_bytes(now, id=f"f{i}")) for i in range(flood)
            ]
            for topic, payload in payloads:
                await pub.publish(topic, payload)
            await wait_until(
                lambda: conn.stats.received + conn.stats.queue_overflow >= flood,
                15.0,
                "the flood to be drained",
            )
            elapsed = time.monotonic() - started
            flood_stats = (
                feed.stats.accepted,
                dict(feed.stats.rejected),
                conn.stats.received,
                conn.stats.queue_overflow,
            )
            # one track hammered: its own budget applies too
            await asyncio.sleep(0.5)
            base = feed.stats.accepted
            for _ in range(200):
                await pub.publish(layout.obstacle("f0"), obstacle_bytes(time.time(), id="f0"))
            await wait_until(
                lambda: conn.stats.received + conn.stats.queue_overflow >= flood + 200,
                10.0,
                "hammer",
            )
            hammer_accepted = feed.stats.accepted - base
            # after the flood a normal update still gets through
            stream = feed.events()
            await asyncio.sleep(0.3)
            await pub.publish(layout.obstacle("after"), obstacle_bytes(time.time(), id="after"))
            event = await stream.next(5.0)
            return flood_stats, elapsed, hammer_accepted, event, pub.stats

    (accepted, rejected, received, overflow), elapsed, hammer_accepted, event, pub_stats = run(
        main()
    )
    assert pub_stats.published == flood + 201
    assert received + overflow == flood  # everything the broker delivered is accounted for
    assert accepted <= 50 + 200.0 * elapsed + 1
    assert (
        set(rejected) == {RejectKind.RATE_LIMITED}
        and accepted + rejected[RejectKind.RATE_LIMITED] == received
    )
    assert hammer_accepted <= 5 + 20.0 * 12  # per-track burst + rate over the bounded wait
    assert isinstance(event, ObstacleTrack) and event.track_id == "after"


def test_the_table_size_is_bounded(broker: MosquittoBroker):
    async def main():
        pub, conn, feed, layout = pub_and_feed(broker, options=FeedOptions(max_tracks=3))
        async with pub, conn, feed:
            for i in range(5):
                await pub.publish(layout.obstacle(f"t{i}"), obstacle_bytes(time.time(), id=f"t{i}"))
            await wait_until(lambda: feed.stats.received >= 5, 5.0, "5 messages")
            # an update of a known track is still accepted
            await pub.publish(layout.obstacle("t0"), obstacle_bytes(time.time(), id="t0"))
            await wait_until(lambda: feed.stats.received >= 6, 5.0, "the update")
            return feed.tracks(), feed.stats

    live, stats = run(main())
    assert len(live) == 3 and stats.accepted == 4
    assert stats.rejected == {RejectKind.TOO_MANY_TRACKS: 2}


def test_tracks_go_stale_when_not_refreshed(broker: MosquittoBroker):
    async def main():
        pub, conn, feed, layout = pub_and_feed(broker)
        async with pub, conn, feed:
            stream = feed.events()
            await pub.publish(
                layout.obstacle("short"), obstacle_bytes(time.time(), id="short", ttl_s=0.3)
            )
            await pub.publish(
                layout.obstacle("long"), obstacle_bytes(time.time(), id="long", ttl_s=20.0)
            )
            events = [await stream.next(5.0) for _ in range(3)]
            return events, feed.tracks(), feed.stats

    events, live, stats = run(main())
    lost = [e for e in events if isinstance(e, TrackLost)]
    assert [(e.track_id, e.reason) for e in lost] == [("short", LossReason.STALE)]
    assert set(live) == {"long"} and stats.lost_stale == 1


def telemetry(
    broker: MosquittoBroker, companion_id: str, events: list | None = None, **kw
) -> MqttTelemetry:
    return MqttTelemetry(
        parse_broker_url(broker.url()),
        frame=FRAME,
        companion_id=companion_id,
        on_event=None if events is None else events.append,
        fleet_rate_hz=20.0,
        backoff=FAST,
        **kw,
    )


def vehicle(name: str, x: float) -> VehicleState:
    plan = np.array([[0.0, x, 20.0, 5.0], [2.0, x + 4.0, 20.0, 5.0], [4.0, x + 8.0, 22.0, 5.0]])
    return VehicleState(name, (x, 20.0, 5.0), (2.0, 0.0, 0.0), 0.5, plan)


def test_fleet_states_become_other_companions_tracks_and_own_vehicles_are_ignored(
    broker: MosquittoBroker,
):
    events1: list = []

    async def keep_updating(c1: MqttTelemetry, c2: MqttTelemetry) -> None:
        while True:  # as a companion does with every new vehicle position
            c1.fleet.update(vehicle("uav1", 10.0))
            c1.fleet.update(vehicle("uav2", 30.0))
            c2.fleet.update(vehicle("uav1", 50.0))
            await asyncio.sleep(0.05)

    async def main():
        async with telemetry(broker, "c1", events1) as c1:
            async with telemetry(broker, "c2") as c2, asyncio.TaskGroup() as group:
                updates = group.create_task(keep_updating(c1, c2))
                await wait_until(
                    lambda: len(c2.feed.tracks()) == 2 and len(c1.feed.tracks()) == 1,
                    5.0,
                    "fleet tracks",
                )
                seen1, seen2 = c1.feed.tracks(), c2.feed.tracks()
                own_ignored = c1.feed.stats.own_ignored
                updates.cancel()
            c1.fleet.remove("uav1")
            c1.fleet.remove("uav2")
            # c2 left cleanly: its status says offline and c1 drops c2's vehicle at once
            await wait_until(lambda: not c1.feed.tracks(), 2.0, "c2's vehicle to be dropped")
            return seen1, seen2, own_ignored

    seen1, seen2, own_ignored = run(main())
    assert set(seen1) == {"fleet:c2:uav1"}
    assert set(seen2) == {"fleet:c1:uav1", "fleet:c1:uav2"}
    assert own_ignored > 0
    t = seen2["fleet:c1:uav2"]
    assert t.origin is TrackOrigin.FLEET and t.companion == "c1"
    np.testing.assert_allclose(t.position, [30.0, 20.0, 5.0], atol=1e-6)
    np.testing.assert_allclose(t.velocity, [2.0, 0.0, 0.0], atol=1e-9)
    assert t.radius == pytest.approx(0.5)
    np.testing.assert_allclose(
        t.trajectory[:, 1:], [[30.0, 20.0, 5.0], [34.0, 20.0, 5.0], [38.0, 22.0, 5.0]], atol=1e-6
    )
    np.testing.assert_allclose(np.diff(t.trajectory[:, 0]), [2.0, 2.0])
    offline = [e for e in events1 if isinstance(e, TrackLost)]
    assert [(e.track_id, e.reason) for e in offline] == [("fleet:c2:uav1", LossReason.OFFLINE)]


def test_a_vehicle_no_longer_updated_is_not_published_frozen(broker: MosquittoBroker):
    async def main():
        async with telemetry(broker, "c1") as c1, telemetry(broker, "c2", fleet_ttl_s=0.3) as c2:

            async def updating() -> None:
                while True:
                    c2.fleet.update(vehicle("uav1", 50.0))
                    await asyncio.sleep(0.05)

            # Updated until c1 has it: a single update could go stale (0.3 s) before the first
            # publish while the connections settle (seen once: 0.415 s old on arrival).
            updates = asyncio.get_running_loop().create_task(updating())
            try:
                await wait_until(lambda: "fleet:c2:uav1" in c1.feed.tracks(), 5.0, "the vehicle")
            finally:
                updates.cancel()
            await wait_until(
                lambda: "fleet:c2:uav1" not in c1.feed.tracks(), 3.0, "the vehicle to go stale"
            )
            published = c2.fleet.published
            await asyncio.sleep(0.3)
            return published, c2.fleet.published

    before, after = run(main())
    assert before == after  # nothing more was published for the silent vehicle


def test_a_killed_companion_is_marked_offline_by_its_last_will(broker: MosquittoBroker):
    script = (
        "import asyncio, sys, numpy as np\n"
        "from companion.mqtt import *\n"
        "from mission.scenario import load_scenario\n"
        "async def main():\n"
        "    frame = Frame.of(load_scenario('paper:dynamic-1'), unit_m=10.0)\n"
        "    async with MqttTelemetry(parse_broker_url(sys.argv[1]), frame=frame, companion_id='c9', fleet_rate_hz=20) as t:\n"
        "        while True:\n"
        "            t.fleet.update(VehicleState('uav1', (1.0, 2.0, 3.0), (0.0, 0.0, 0.0), 0.5))\n"
        "            await asyncio.sleep(0.05)\n"
        "asyncio.run(main())\n"
    )
    events: list = []

    async def main():
        async with telemetry(broker, "c1", events) as c1:
            child = subprocess.Popen([sys.executable, "-c", script, broker.url()])
            try:
                await wait_until(
                    lambda: "fleet:c9:uav1" in c1.feed.tracks(), 10.0, "the child's vehicle"
                )
                child.kill()
                child.wait(5)
                killed = time.monotonic()
                await wait_until(
                    lambda: "fleet:c9:uav1" not in c1.feed.tracks(), 5.0, "the last will"
                )
                return time.monotonic() - killed
            finally:
                if child.poll() is None:
                    child.kill()
                    child.wait(5)

    run(main())
    lost = [e for e in events if isinstance(e, TrackLost)]
    assert [(e.track_id, e.reason) for e in lost] == [("fleet:c9:uav1", LossReason.OFFLINE)]


def test_two_companions_with_the_same_id_are_told(broker: MosquittoBroker, caplog):
    async def main():
        async with telemetry(broker, "c1") as a, telemetry(broker, "c1") as b:
            await wait_until(
                lambda: a.feed.stats.companion_id_clashes and b.feed.stats.companion_id_clashes,
                5.0,
                "clash",
            )

    with caplog.at_level(logging.ERROR, logger="companion.mqtt"):
        run(main())
    assert any("another companion also calls itself 'c1'" in r.getMessage() for r in caplog.records)


def test_a_states_provider_is_asked_every_tick_and_what_it_leaves_out_goes_stale(
    broker: MosquittoBroker,
):
    given = [vehicle("uav1", 10.0), vehicle("uav2", 30.0)]
    ranked = VehicleState(
        "uav3", (5.0, 5.0, 5.0), (0.0, 0.0, 0.0), 0.5, priority=3,
        flown_velocity=(1.0, -2.0, 0.5), icao=0xF1EE03,
    )  # fmt: skip

    async def main():
        async with (
            telemetry(broker, "c1") as c1,
            telemetry(broker, "c2", fleet_states=lambda: [*given, ranked]),
        ):
            names = {"fleet:c2:uav1", "fleet:c2:uav2", "fleet:c2:uav3"}
            await wait_until(lambda: names <= set(c1.feed.tracks()), 5.0, "three vehicles")
            uav3 = c1.feed.tracks()["fleet:c2:uav3"]
            assert uav3.priority == 3 and uav3.icao == 0xF1EE03
            assert uav3.flown_velocity == pytest.approx((1.0, -2.0, 0.5))
            assert c1.feed.tracks()["fleet:c2:uav1"].flown_velocity is None
            given.pop()  # uav2 is no longer given: not published again, stale within its ttl
            await wait_until(
                lambda: "fleet:c2:uav2" not in c1.feed.tracks(), 4.0, "uav2 to go stale"
            )
            return c1.feed.stats

    stats = run(main())
    assert stats.rejected == {} and stats.lost_stale == 1
