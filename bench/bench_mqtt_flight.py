"""The companion flying with MQTT: reaction latency to a published track, and the message rate
it sustains while flying six vehicles. Real Mosquitto, real sockets, all on 127.0.0.1.

1. **Reaction latency**, publish -> first avoidance setpoint: the scripted PX4-like vehicle of
   ``bench/bench_reaction.py`` (its own process) puts an obstacle on its path ahead, on even
   trials as an MQTT track (paho-mqtt, ``prefix/obstacles/adsb:C0FFE0``) and on odd ones as
   ``ADSB_VEHICLE`` -- the named peer, measured in the same run -- and times from just before
   the publish / ``sendto`` to the arrival of the first SET_POSITION_TARGET_GLOBAL_INT. The
   companion is :class:`companion.fleet_flight.FleetFlight` with the real MQTT bridge
   (:class:`companion.fleet_mqtt.FleetMqtt`). Also printed: the part spent inside the
   companion from the feed's callback to the setpoint's ``sendto``.
2. **Sustained rate while flying six vehicles**: ``simlink`` (6 PX4 vehicles, paper:dynamic-1,
   5 m per unit, speed-up 4, obstacles by ADS-B) and ``companion run --mqtt`` as processes;
   once the missions started, a publisher sends valid tracks of ``--ids`` static obstacles far
   outside the area at a given total rate for ``--flood-s`` wall seconds. From the companion's
   report: what its feed received (rate), dropped from the queue, rate-limited (the feed's
   budget is 2000 messages/s, burst 1000), and how the flight went (every vehicle at its goal,
   the referee's collisions, the longest setpoint gap of any avoidance episode).

    python bench/bench_mqtt_flight.py [--trials 60] [--rates 250,1000,2000] [--flood-s 10]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import multiprocessing as mp
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.*, bench.*

import aiomqtt

from bench.bench_reaction import (
    HOME,
    _peer,
    _stats,
    reaction_flight,
)
from companion.connection import MavlinkConnection
from companion.fleet_mqtt import FleetMqtt
from companion.mqtt import Frame, encode_obstacle, parse_broker_url
from companion.vehicle_clock import VehicleClock
from simlink.process import SimlinkProcess
from tests.integration.flights import free_port
from tests.integration.mqtt_flights import MISSIONS_STARTED, CompanionProcess
from tests.mqtt_broker import MosquittoBroker

ROOT = Path(__file__).resolve().parents[1]


# -- 1. reaction latency -------------------------------------------------------------------------


async def _companion(port: int, url: str, done: mp.Queue) -> list[float]:
    clock = VehicleClock()
    bridge = FleetMqtt(
        parse_broker_url(url), companion_id="bench", frame=Frame(HOME, 1.0), clock=clock
    )
    async with bridge, MavlinkConnection(f"udpin://127.0.0.1:{port}") as conn:
        vehicle = await conn.wait_vehicle(timeout_s=10.0)
        flight = reaction_flight(conn, vehicle, clock)
        link = flight.links[1]
        original = bridge.on_event
        handed: list[float] = []

        def timed(event) -> None:
            handed.append(time.monotonic())
            original(event)

        bridge.telemetry.feed._on_event = timed  # the feed's callback, timed
        bridge.attach(flight)
        async with flight:
            while done.empty():
                await asyncio.sleep(0.2)
        # trial k's episode is the k-th; the even trials came over MQTT: from the last feed
        # callback before its first setpoint to that setpoint's sendto
        inside = []
        for t in link.first_setpoint_wall_s[::2]:
            before = [h for h in handed if h <= t]
            if before:
                inside.append(t - before[-1])
        return inside


def reaction(broker: MosquittoBroker, trials: int, seed: int) -> None:
    companion_port, peer_port = free_port(), free_port()
    out: mp.Queue = mp.get_context("fork").Queue()
    peer = mp.get_context("fork").Process(
        target=_peer,
        args=(companion_port, peer_port, trials, seed, out),
        kwargs={"mqtt": ("127.0.0.1", broker.port, broker.prefix)},
    )
    peer.start()
    try:
        inside = asyncio.run(_companion(companion_port, broker.url(), out))
        pairs = out.get(timeout=10.0)
    finally:
        peer.join(timeout=10.0)
        if peer.is_alive():
            peer.terminate()
    mqtt = [lat for ch, lat in pairs if ch == "mqtt"]
    adsb = [lat for ch, lat in pairs if ch == "adsb"]
    print(f"reaction latency, obstacle sent -> first setpoint received ({trials} trials):")
    print(f"  MQTT track via Mosquitto:   {_stats(mqtt)}")
    print(f"  peer: ADSB_VEHICLE via UDP: {_stats(adsb)}")
    print(f"  inside the companion (feed callback -> setpoint sendto): {_stats(inside)}")
    m = sorted(x for x in mqtt if math.isfinite(x))
    a = sorted(x for x in adsb if math.isfinite(x))
    if m and a:
        print(f"  ratio MQTT / ADS-B, p50: {m[len(m) // 2] / a[len(a) // 2]:.2f}")


# -- 2. sustained rate while flying six vehicles ------------------------------------------------


async def _flood(url_port: int, prefix: str, rate_hz: float, ids: int, duration_s: float) -> int:
    """Publish ``rate_hz`` valid tracks per second over ``ids`` ids for ``duration_s``; returns
    how many went out."""
    sent = 0
    batch = max(1, int(rate_hz / 100))  # 100 batches a second
    async with aiomqtt.Client("127.0.0.1", url_port, identifier="bench-flood") as client:
        start = time.monotonic()
        while (elapsed := time.monotonic() - start) < duration_s:
            due = int(elapsed * rate_hz) + batch
            now = time.time()
            while sent < due:
                k = sent % ids
                payload = encode_obstacle(
                    track_id=f"load-{k}", source="bench", time_unix=now, frame="enu",
                    position=[20_000.0 + 100.0 * k, 20_000.0, 500.0], velocity_m_s=[0.0, 0.0, 0.0],
                    radius_m=10.0, ttl_s=5.0,
                )  # fmt: skip
                await client.publish(f"{prefix}/obstacles/load-{k}", payload)
                sent += 1
            await asyncio.sleep(0.01)
    return sent


def fly_with_flood(work: Path, rate_hz: float, ids: int, flood_s: float) -> dict:
    ports = [free_port() for _ in range(6)]
    referee = work / "simlink-report.json"
    sim_args = [
        "--scenario", "paper:dynamic-1", "--vehicles", "6", "--speedup", "4", "--unit-m", "5",
        "--adsb-range-m", "250", "--report", str(referee),
    ]  # fmt: skip
    for i, p in enumerate(ports):
        sim_args += ["--endpoint", f"{i}=udpout://127.0.0.1:{p}"]
    with MosquittoBroker(work / "broker") as broker, SimlinkProcess(sim_args, cwd=str(ROOT)):
        args = ["--scenario", "paper:dynamic-1", "--unit-m", "5", "--vehicles", "6"]
        for p in ports:
            args += ["--connect", f"udpin://127.0.0.1:{p}"]
        args += ["--report", str(work / "companion-report.json"), "--mqtt", broker.url()]
        companion = CompanionProcess([*args, "--mqtt-id", "c1"], work).start()
        try:
            companion.wait_for(MISSIONS_STARTED, 90.0)
            sent = asyncio.run(_flood(broker.port, broker.prefix, rate_hz, ids, flood_s))
            companion.wait(240.0)
        finally:
            companion.stop()
    report = companion.report
    judged = json.loads(referee.read_text())
    feed = report["mqtt"]["feed"]
    conn = report["mqtt"]["connection"]
    gaps = [e["max_setpoint_gap_s"] for v in report["vehicles"] for e in v["avoidance_episodes"]]
    return {
        "rate_hz": rate_hz,
        "sent": sent,
        "flood_received": feed["received"] - feed["own_ignored"] - feed["status"],
        "queue_overflow": conn["queue_overflow"],
        "rate_limited": feed["rejected"].get("rate_limited", 0),
        "accepted": feed["accepted"],
        "exit_code": companion.returncode,
        "reached": sum(v["reached_goal"] for v in report["vehicles"]),
        "collisions": sum(len(v["collisions"]) for v in judged["vehicles"]),
        "episodes": sum(len(v["avoidance_episodes"]) for v in report["vehicles"]),
        "max_setpoint_gap_s": max(gaps, default=0.0),
        "clock_rate": report["clock_rate"],
    }


def sustained(rates: list[float], ids: int, flood_s: float) -> None:
    print(
        f"\nflying 6 vehicles (paper:dynamic-1, speed-up 4) while {ids} far-away tracks arrive "
        f"for {flood_s:g} s:"
    )
    print(
        "  offered   sent/s   received/s  q-overflow  rate-limited  reached  collisions  "
        "episodes  max setpoint gap (vehicle s)"
    )
    for rate in rates:
        with tempfile.TemporaryDirectory() as tmp:
            r = fly_with_flood(Path(tmp), rate, ids, flood_s)
        print(
            f"  {rate:7.0f}  {r['sent'] / flood_s:7.0f}  {r['flood_received'] / flood_s:10.0f}  "
            f"{r['queue_overflow']:10d}  {r['rate_limited']:12d}  {r['reached']:5d}/6  "
            f"{r['collisions']:10d}  {r['episodes']:8d}  {r['max_setpoint_gap_s']:.3f}"
            f"   (exit {r['exit_code']})",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--rates", default="250,1000,2000", help="offered msg/s, comma-separated")
    ap.add_argument("--ids", type=int, default=100)
    ap.add_argument("--flood-s", type=float, default=10.0)
    ap.add_argument("--skip-reaction", action="store_true")
    args = ap.parse_args()
    if not args.skip_reaction:
        with tempfile.TemporaryDirectory() as tmp, MosquittoBroker(Path(tmp)) as broker:
            reaction(broker, args.trials, args.seed)
    rates = [float(r) for r in args.rates.split(",") if r.strip()]
    if rates:
        sustained(rates, args.ids, args.flood_s)


if __name__ == "__main__":
    main()
