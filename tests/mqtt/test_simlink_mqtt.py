"""``simlink --mqtt``: the emulator's ground truth, read back by the companion's feed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from companion.mqtt import (
    Backoff,
    BrokerConnection,
    Frame,
    TrackFeed,
    TrackOrigin,
    parse_broker_url,
)
from mission.scenario import load_scenario
from simlink import Emulator, EmulatorConfig
from tests.mqtt.aio import run, wait_until
from tests.mqtt_broker import MosquittoBroker, free_port

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = load_scenario("paper:dynamic-1")
UNIT_M = 1.0


def emulator_config(url: str, **kw) -> EmulatorConfig:
    return EmulatorConfig(
        scenario=SCENARIO,
        vehicles=1,
        speedup=10.0,
        unit_m=UNIT_M,
        adsb_rate_hz=0.0,
        endpoints={0: [f"udpout://127.0.0.1:{free_port()}"]},
        mqtt_url=url,
        mqtt_rate_hz=20.0,
        **kw,
    )


def feed_for(broker: MosquittoBroker) -> tuple[BrokerConnection, TrackFeed]:
    conn = BrokerConnection(
        parse_broker_url(broker.url()), client_id="companion", backoff=Backoff(0.05, 0.4)
    )
    return conn, TrackFeed(conn, frame=Frame.of(SCENARIO, UNIT_M))


def test_ground_truth_tracks_pass_the_companions_validation(broker: MosquittoBroker):
    expected = {f"adsb:{0xC0FFE0 + k:06X}": o for k, o in enumerate(SCENARIO.obstacles)}

    async def main():
        conn, feed = feed_for(broker)
        async with conn, feed, Emulator(emulator_config(broker.url())) as emu:
            await wait_until(lambda: set(feed.tracks()) == set(expected), 10.0, "every obstacle")
            return feed.tracks(), feed.stats, emu.mqtt.published

    tracks, stats, published = run(main())
    assert stats.rejected == {} and published >= len(expected)
    for track_id, obstacle in expected.items():
        t = tracks[track_id]
        assert t.origin is TrackOrigin.OBSTACLE and t.source == "simlink"
        # vehicles on the ground: the obstacles' clock has not started, they sit at their start
        np.testing.assert_allclose(t.position, obstacle.start, atol=1e-6)
        assert t.radius == obstacle.radius and t.velocity == (0.0, 0.0, 0.0)


def test_the_emulator_outlives_a_broker_restart(broker: MosquittoBroker):
    async def main():
        conn, feed = feed_for(broker)
        async with conn, feed, Emulator(emulator_config(broker.url())) as emu:
            await wait_until(lambda: len(feed.tracks()) == len(SCENARIO.obstacles), 10.0, "tracks")
            broker.kill()
            sim_before = emu.sim_time_s
            await wait_until(lambda: not feed.tracks(), 5.0, "tracks to go stale")
            assert emu.sim_time_s > sim_before  # the flight goes on without the broker
            broker.start()
            await wait_until(
                lambda: len(feed.tracks()) == len(SCENARIO.obstacles), 15.0, "tracks again"
            )
            return emu.mqtt.connects

    assert run(main()) == 2


def test_a_refused_login_stops_simlink_with_one_line(auth_broker: MosquittoBroker):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "simlink",
            "--vehicles",
            "1",
            "--endpoint",
            f"0=udpout://127.0.0.1:{free_port()}",
            "--mqtt",
            auth_broker.url(user="alice", password="nope"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2, result.stderr
    assert "simlink: error: MQTT broker mqtt://alice@127.0.0.1:" in result.stderr
    assert "Not authorized" in result.stderr and "Traceback" not in result.stderr
    assert "nope" not in result.stderr
