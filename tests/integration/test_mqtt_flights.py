"""``companion run --mqtt`` end to end: the emulator, the companions and a real Mosquitto broker
as separate processes on 127.0.0.1.

The emulator's ADS-B and range sensor are off (``--adsb-rate-hz 0 --obstacle-distance-rate-hz
0``): the obstacles reach a companion only as the emulator's ground truth over the broker
(``simlink --mqtt``), and the vehicles of another companion only as its fleet messages. The
emulator's referee judges every flight.
"""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import aiomqtt
import pytest

from tests.integration.flights import ROOT, free_port
from tests.integration.mqtt_flights import (
    MISSIONS_STARTED,
    CompanionProcess,
    fly_over_broker,
    simlink_mqtt_args,
)
from tests.mqtt.payloads import bad_fleet_cases, bad_obstacle_cases, obstacle_bytes
from tests.mqtt_broker import MosquittoBroker, TlsMaterial

pytestmark = pytest.mark.timeout(240)

SCENARIO = "paper:dynamic-1"
OBSTACLES = {"adsb:C0FFE0", "adsb:C0FFE1"}
USERS = {"alice": "s3cret:pw@1"}
DROP_LINE = re.compile(r"MQTT feed: dropped a message on \S+ \((\w+):")


def _judged_safe(referee: dict) -> None:
    for v in referee["vehicles"]:
        assert v["collisions"] == [], (v["sysid"], v["collisions"])
        assert v["reached_goal"], v["sysid"]


def test_obstacles_only_over_mqtt_are_avoided_with_a_password_broker(tmp_path: Path):
    """paper:dynamic-1 with the obstacles only over MQTT, on a broker that wants a password:
    the companion avoids (episodes against the MQTT tracks) and the referee sees no collision."""
    with MosquittoBroker(tmp_path / "broker", users=USERS) as broker:
        url = broker.url(user="alice")
        flight = fly_over_broker(
            tmp_path / "flight",
            scenario=SCENARIO,
            mqtt_url=url,
            speedup=10.0,
            unit_m=1.0,
            companions=[((0,), ["--mqtt-id", "c1"])],
        )
    (companion,) = flight.companions
    assert companion.returncode == 0, companion.stdout + companion.stderr
    assert "MQTT broker mqtt://alice:***@127.0.0.1" in companion.stdout
    assert "s3cret" not in companion.stdout + companion.stderr
    _judged_safe(flight.referee)
    report = companion.report
    (vehicle,) = report["vehicles"]
    episodes = vehicle["avoidance_episodes"]
    assert episodes and any(e["reason"] in OBSTACLES for e in episodes), episodes
    sources = {o["id"]: o["sources"] for o in report["obstacles"]}
    assert sources == {tid: ["mqtt"] for tid in OBSTACLES}  # nothing came over MAVLink
    mqtt = report["mqtt"]
    assert mqtt["feed"]["rejected"] == {} and mqtt["bridge"]["obstacle_updates"] > 50
    assert mqtt["connection"]["connects"] == 1 and mqtt["fleet"]["published"] > 0
    assert report["tracker"]["out_of_order"] == 0


def test_a_refused_or_unreachable_broker_stops_the_run_before_any_vehicle_arms(tmp_path: Path):
    port = free_port()
    referee = tmp_path / "simlink-report.json"
    args = simlink_mqtt_args(
        scenario=SCENARIO, vehicles=1, speedup=10.0, unit_m=1.0, report=referee,
        endpoints=[f"udpout://127.0.0.1:{port}"], mqtt_url=None,
    )  # fmt: skip
    from simlink.process import SimlinkProcess

    with MosquittoBroker(tmp_path / "broker", users=USERS) as broker:
        closed = f"mqtt://127.0.0.1:{free_port()}/test"
        cases = [
            (broker.url(user="alice", password="wrong"), 2, "refused user 'alice': not authorized"),
            (broker.url(), 2, "refused an anonymous login"),
            (closed, 4, "cannot reach the MQTT broker mqtt://127.0.0.1:"),
        ]
        with SimlinkProcess(args, cwd=str(ROOT)):
            for url, code, words in cases:
                started = time.monotonic()
                proc = subprocess.run(
                    [sys.executable, "-m", "companion", "run", "--scenario", SCENARIO,
                     "--unit-m", "1", "--connect", f"udpin://127.0.0.1:{port}", "--mqtt", url],
                    capture_output=True, text=True, timeout=60, cwd=ROOT,
                )  # fmt: skip
                assert proc.returncode == code, proc.stdout + proc.stderr
                lines = proc.stderr.strip().splitlines()
                assert len(lines) == 1 and lines[0].startswith("companion: error: "), lines
                assert words in lines[0] and "Traceback" not in proc.stderr
                assert "wrong" not in proc.stderr  # the password is never shown
                assert "vehicle(s)" not in proc.stdout  # it stopped before discovery
                assert time.monotonic() - started < 20.0
    (judged,) = json.loads(referee.read_text())["vehicles"]
    assert judged["flight_time_s"] == 0.0 and judged["distance_m"] == 0.0  # never took off


def test_a_fleet_split_between_two_companions_keeps_its_separation_through_the_broker(
    tmp_path: Path,
):
    """Six emulated vehicles, UAVs 1-3 flown by companion c1 and 4-6 by c2, each on its own
    MAVLink links and with no ADS-B: each sees the other's vehicles only over the broker. The
    fleet rate is 20 per wall second: at 4x that is 5 per vehicle second, what the default
    5 Hz gives a real-time flight."""
    RATE = ("--mqtt-fleet-rate-hz", "20")
    with MosquittoBroker(tmp_path / "broker") as broker:
        flight = fly_over_broker(
            tmp_path / "flight",
            scenario=SCENARIO,
            mqtt_url=broker.url(),
            speedup=4.0,
            unit_m=5.0,
            companions=[
                ((0, 1, 2), ["--mqtt-id", "c1", "--fleet-size", "6", "--uavs", "1-3", *RATE]),
                ((3, 4, 5), ["--mqtt-id", "c2", "--fleet-size", "6", "--uavs", "4-6", *RATE]),
            ],
        )
    for c in flight.companions:
        assert c.returncode == 0, c.stdout + c.stderr
    _judged_safe(flight.referee)
    separation_m = 2.0 * 5.0  # paper:dynamic-1's R2 = 2 units at 5 m per unit
    for v in flight.referee["vehicles"]:
        assert v["min_vehicle_distance_m"] >= separation_m, (v["sysid"], v)
    c1, c2 = (c.report for c in flight.companions)
    # both halves started at the instant agreed over the broker (P/ready/...)
    assert c1["fleet_start"]["start_unix"] == c2["fleet_start"]["start_unix"]
    assert c1["planning"]["fingerprint"] == c2["planning"]["fingerprint"]
    for c in flight.companions:
        assert "waiting for the rest of the fleet of 6" in c.stdout, c.stdout
        assert 0 <= c.report["fleet_start"]["late_s"] < 5.0  # at the start, not a timeout
    assert [v["uav_id"] for v in c1["vehicles"]] == [1, 2, 3]
    assert [v["sysid"] for v in c2["vehicles"]] == [4, 5, 6]
    assert [v["uav_id"] for v in c2["vehicles"]] == [4, 5, 6]
    for mine, theirs, report in (("c1", "c2", c1), ("c2", "c1", c2)):
        ids = {o["id"] for o in report["obstacles"]}
        assert {f"fleet:{theirs}:uav{n}" for n in ((4, 5, 6) if mine == "c1" else (1, 2, 3))} <= ids
        assert not any(i.startswith(f"fleet:{mine}:") for i in ids)
        assert report["mqtt"]["bridge"]["fleet_updates"] > 100
        assert report["mqtt"]["feed"]["own_ignored"] > 0
    # the other companion's vehicles were in the way at least once (and avoided)
    reasons = [
        e["reason"] for r in (c1, c2) for v in r["vehicles"] for e in v["avoidance_episodes"]
    ]
    assert any(r.startswith("fleet:") for r in reasons), reasons


def test_a_split_fleet_that_cannot_agree_on_a_start_never_arms(tmp_path: Path):
    """c1 flies UAVs 1-3 of a 6-UAV plan. Nobody announces UAVs 4-6 -> exit 4 after the
    start timeout; a retained announcement of c2 for another plan -> exit 2 at once. One
    line each naming what is wrong, and the referee's vehicles never took off."""
    ports = [free_port() for _ in range(6)]  # the six emulated vehicles; c1 links to 1-3
    referee = tmp_path / "simlink-report.json"
    args = simlink_mqtt_args(
        scenario=SCENARIO, vehicles=6, speedup=10.0, unit_m=1.0, report=referee,
        endpoints=[f"udpout://127.0.0.1:{p}" for p in ports], mqtt_url=None,
    )  # fmt: skip
    from companion.mqtt import BrokerConnection, TopicLayout, parse_broker_url
    from companion.mqtt.schema import encode_ready
    from simlink.process import SimlinkProcess

    def companion_run(url: str, *extra: str) -> subprocess.CompletedProcess:
        links = [a for p in ports[:3] for a in ("--connect", f"udpin://127.0.0.1:{p}")]
        return subprocess.run(
            [sys.executable, "-m", "companion", "run", "--scenario", SCENARIO, "--unit-m", "1",
             *links, "--mqtt", url, "--mqtt-id", "c1", "--fleet-size", "6", "--uavs", "1-3",
             "--iterations", "20", *extra],
            capture_output=True, text=True, timeout=90, cwd=ROOT,
        )  # fmt: skip

    async def announce_other_plan(url: str) -> None:
        settings = parse_broker_url(url)
        async with BrokerConnection(settings, client_id="setup") as conn:
            await conn.wait_connected(5.0)
            payload = encode_ready(companion="c2", session="x", plan="ffffffffffffffff",
                                   fleet_size=6, uavs=[4, 5, 6], time_unix=time.time())  # fmt: skip
            await conn.publish(
                TopicLayout(settings.prefix).ready("c2"), payload, qos=1, retain=True
            )

    with MosquittoBroker(tmp_path / "broker") as broker, SimlinkProcess(args, cwd=str(ROOT)):
        url = broker.url()
        started = time.monotonic()
        alone = companion_run(url, "--fleet-start-timeout-s", "1.5")
        assert alone.returncode == 4, alone.stdout + alone.stderr
        (line,) = alone.stderr.strip().splitlines()
        assert line.startswith("companion: error: no companion announced UAV(s) [4, 5, 6]"), line
        assert "waiting for the rest of the fleet of 6" in alone.stdout
        assert time.monotonic() - started < 60.0
        asyncio.run(announce_other_plan(url))
        other = companion_run(url)
        assert other.returncode == 2, other.stdout + other.stderr
        (line,) = other.stderr.strip().splitlines()
        assert "companion 'c2' is ready to fly UAV(s) [4, 5, 6] of another plan" in line, line
        assert "Traceback" not in alone.stderr + other.stderr
    for judged in json.loads(referee.read_text())["vehicles"]:
        assert judged["flight_time_s"] == 0.0 and judged["distance_m"] == 0.0  # never took off


def test_a_broker_restart_mid_flight_leaves_the_mavlink_side_flying(tmp_path: Path):
    """The broker is stopped for 2.5 s right after the missions start: the companion keeps
    flying, its MQTT tracks go stale during the outage (not frozen), it reconnects with
    backoff and the tracks come back."""
    outage: dict[str, float] = {}

    with MosquittoBroker(tmp_path / "broker") as broker:

        def restart(companions: list[CompanionProcess]) -> None:
            companions[0].wait_for(MISSIONS_STARTED, 60.0)
            time.sleep(0.3)
            outage["stop"] = time.monotonic()
            broker.stop()
            time.sleep(2.5)
            broker.start()
            outage["start"] = time.monotonic()

        flight = fly_over_broker(
            tmp_path / "flight",
            scenario=SCENARIO,
            mqtt_url=broker.url(),
            speedup=4.0,
            unit_m=1.0,
            companions=[((0,), ["--mqtt-id", "c1"])],
            during=restart,
        )
    (companion,) = flight.companions
    assert companion.returncode == 0, companion.stdout + companion.stderr
    assert flight.referee["vehicles"][0]["reached_goal"]
    err = companion.stderr
    assert "MQTT: lost the broker" in err and re.search(r"MQTT: connected to \S+ after", err), err
    mqtt = companion.report["mqtt"]
    assert mqtt["connection"]["connects"] == 2 and mqtt["connection"]["disconnects"] == 1
    stale = [row for row in mqtt["losses"] if row[3] == "stale"]
    assert {row[2] for row in stale} == OBSTACLES  # both obstacles went stale ...
    for mono_s, *_ in stale:  # ... while the broker was away
        assert outage["stop"] < mono_s < outage["start"] + 1.0, (stale, outage)
    assert mqtt["feed"]["lost_stale"] >= 2
    # the tracks came back after the restart: samples after the outage
    vehicle_track = companion.report["vehicles"][0]["track"]
    assert vehicle_track and companion.report["vehicles"][0]["reached_goal"]
    assert mqtt["bridge"]["obstacle_updates"] > 40


async def _publish_bad(url_host: str, port: int, prefix: str) -> Counter:
    """Every kind of bad payload once or more on the companion's topics, and a flood on one
    track id; returns the kinds sent (the flood counted as rate_limited)."""
    now = time.time()
    sent: Counter = Counter()
    async with aiomqtt.Client(url_host, port, identifier="hostile-feed") as client:
        for kind, track_id, payload in bad_obstacle_cases(now):
            await client.publish(f"{prefix}/obstacles/{track_id}", payload)
            sent[kind.value] += 1
        for kind, payload in bad_fleet_cases(now):
            await client.publish(f"{prefix}/fleet/c2/uav1", payload)
            sent[kind.value] += 1
        await client.publish(f"{prefix}/obstacles/big", b"{" + b" " * 20_000 + b"}")
        sent["oversize"] += 1
        far = obstacle_bytes(
            now, id="flood-1", position=[5000.0, 5000.0, 500.0], velocity_m_s=[0.0, 0.0, 0.0]
        )
        for _ in range(600):
            await client.publish(f"{prefix}/obstacles/flood-1", far)
        sent["rate_limited"] += 1
    return sent


def test_bad_payloads_mid_flight_are_counted_logged_once_and_never_reach_the_planner(
    tmp_path: Path,
):
    """Mid-flight, every kind of bad payload and a flood arrive on the companion's topics.
    ADS-B is on as well here: each obstacle is heard both ways and is one track."""
    with MosquittoBroker(tmp_path / "broker") as broker:

        def hostile(companions: list[CompanionProcess]) -> dict:
            companions[0].wait_for(MISSIONS_STARTED, 60.0)
            return {"sent": asyncio.run(_publish_bad("127.0.0.1", broker.port, broker.prefix))}

        flight = fly_over_broker(
            tmp_path / "flight",
            scenario=SCENARIO,
            mqtt_url=broker.url(),
            speedup=10.0,
            unit_m=1.0,
            companions=[((0,), ["--mqtt-id", "c1"])],
            during=hostile,
            adsb_range_m=50.0,
        )
    (companion,) = flight.companions
    assert companion.returncode == 0, companion.stdout + companion.stderr
    _judged_safe(flight.referee)
    sent: Counter = flight.extra["sent"]
    report = companion.report
    rejected = report["mqtt"]["feed"]["rejected"]
    for kind, count in sent.items():
        if kind == "rate_limited":
            assert rejected[kind] >= 500, rejected  # 600 at once: burst 20 + 50/s pass
        else:
            assert rejected[kind] == count, (kind, rejected)
    assert set(rejected) == set(sent)
    logged = Counter(DROP_LINE.findall(companion.stderr))
    assert logged == Counter({kind: 1 for kind in sent}), logged  # once per kind
    assert "Traceback" not in companion.stderr
    # nothing rejected reached the tracker: only the emulator's obstacles and the flood's
    # admitted share (valid, far outside the space) are known
    sources = {o["id"]: o["sources"] for o in report["obstacles"]}
    assert set(sources) <= OBSTACLES | {"flood-1"}, sources
    for track_id in OBSTACLES:  # one obstacle, heard both ways
        assert sources[track_id] == ["adsb", "mqtt"], sources
    feed = report["mqtt"]["feed"]
    assert feed["received"] == (
        feed["accepted"] + sum(rejected.values()) + feed["own_ignored"] + feed["status"]
    )


def test_mqtts_options_reach_the_broker_before_anything_else(tmp_path: Path):
    """``--mqtt mqtts://`` with the TLS options: an untrusted broker certificate stops the run
    (exit 2, one line); with ``--mqtt-ca`` and the client certificate the companion connects
    and goes on to look for vehicles (none here: exit 4 after ``--timeout``)."""
    tls = TlsMaterial.generate(tmp_path / "tls")
    with MosquittoBroker(tmp_path / "broker", tls=tls, require_certificate=True) as broker:
        base = [sys.executable, "-m", "companion", "run", "--scenario", SCENARIO, "--timeout",
                "1", "--connect", f"udpin://127.0.0.1:{free_port()}", "--mqtt", broker.url()]  # fmt: skip
        untrusted = subprocess.run(base, capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert untrusted.returncode == 2, untrusted.stderr
        (line,) = untrusted.stderr.strip().splitlines()
        assert line.startswith("companion: error: TLS with the MQTT broker mqtts://127.0.0.1:")
        trusted = subprocess.run(
            [*base, "--mqtt-ca", str(tls.ca_file), "--mqtt-cert", str(tls.client_cert),
             "--mqtt-key", str(tls.client_key)],
            capture_output=True, text=True, timeout=60, cwd=ROOT,
        )  # fmt: skip
    assert f"MQTT broker mqtts://127.0.0.1:{broker.port}/test connected" in trusted.stdout
    assert trusted.returncode == 4, trusted.stdout + trusted.stderr  # no vehicle answered
    assert "Traceback" not in trusted.stderr + untrusted.stderr
    missing = subprocess.run(
        [*base, "--mqtt-ca", str(tmp_path / "nope.pem")],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert (
        missing.returncode == 2
        and "nope.pem" in missing.stderr
        and "does not exist" in missing.stderr
    )
