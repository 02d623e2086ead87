"""Reaction latency of the avoidance supervisor: from the ADSB_VEHICLE that creates a threat to
the first avoidance setpoint, over UDP loopback.

A scripted PX4-like vehicle runs in its own process (plain sockets and pymavlink): it flies a
straight mission leg east at the cruise speed (GLOBAL_POSITION_INT at 20 Hz, HEARTBEAT at 1 Hz,
``time_boot_ms`` at real time), acknowledges commands and reflects mode switches in its next
HEARTBEAT, and answers MISSION_SET_CURRENT. Each trial it sends one ADSB_VEHICLE putting an
obstacle on its path ahead, coming towards it, and measures ``time.monotonic()`` (one clock
for both processes on Linux) from just before that ``sendto`` to the arrival of the first
SET_POSITION_TARGET_GLOBAL_INT. Then it moves the obstacle far away, the companion hands the
vehicle back (OFFBOARD -> MISSION) and the next trial starts after a random pause.

The companion side is the real thing: :class:`companion.fleet_flight.FleetFlight` on a
:class:`companion.connection.MavlinkConnection`, with the BINN update period shortened to
0.2 s (it only paces how soon an episode can end, not the reaction). Also printed: the part of
each latency spent inside the companion (from the datagram's arrival in its event loop to the
setpoint's ``sendto``), measured in-process.

Run from the repository root: ``python bench/bench_reaction.py [--trials 100] [--seed 1]``.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import multiprocessing as mp
import socket
import statistics
import time

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.avoidance import AvoidanceParams
from companion.connection import MavlinkConnection
from companion.fleet_flight import FleetFlight
from companion.fleet_setup import VehicleMission
from companion.items import GeoPoint
from companion.local_frame import LocalFrame
from companion.vehicle import Vehicle
from companion.vehicle_clock import VehicleClock
from mission.binn import BinnParams
from mission.scenario import Home

HOME = Home(47.397742, 8.545594, 488.0)
FRAME = LocalFrame(HOME, unit_m=1.0)
SPEED = 1.7
Y, Z = 50.0, 10.0
ROUTE = np.array([[0.0, Y, Z], [300.0, Y, Z], [600.0, Y, Z]])
PX4_MISSION = (4 << 16) | (4 << 24)
OBSTACLE_RADIUS = 4.0


def _peer(
    companion_port: int,
    peer_port: int,
    trials: int,
    seed: int,
    out: mp.Queue,
    mqtt: tuple[str, int, str] | None = None,
) -> None:
    """The scripted vehicle (see the module docstring); puts the latencies (s) on ``out``.

    With ``mqtt = (host, port, prefix)`` every other trial (the even ones) puts the obstacle
    on ``prefix/obstacles/adsb:C0FFE0`` instead of sending ADSB_VEHICLE (the same id: one
    obstacle, whichever way it came), with paho-mqtt's client publishing from its own thread;
    ``out`` then gets ``(channel, latency)`` pairs."""
    rng = np.random.default_rng(seed)
    publish = _mqtt_publisher(mqtt) if mqtt is not None else None
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", peer_port))
    sock.setblocking(False)
    dest = ("127.0.0.1", companion_port)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    t0 = time.monotonic()
    state = {"mode": PX4_MISSION, "handbacks": 0}

    def send(msg) -> None:
        sock.sendto(msg.pack(mav), dest)

    def heartbeat() -> None:
        base = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        )
        send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, state["mode"],
                mavlink.MAV_STATE_ACTIVE, 3,
            )
        )  # fmt: skip

    def position(t: float) -> np.ndarray:
        return np.array([min(SPEED * t, 590.0), Y, Z])

    def adsb(p: np.ndarray, heading_deg: float, speed: float) -> mavlink.MAVLink_message:
        lat, lon, alt = FRAME.to_geodetic(p)
        flags = (
            mavlink.ADSB_FLAGS_VALID_COORDS | mavlink.ADSB_FLAGS_VALID_ALTITUDE
            | mavlink.ADSB_FLAGS_VALID_HEADING | mavlink.ADSB_FLAGS_VALID_VELOCITY
        )  # fmt: skip
        return mavlink.MAVLink_adsb_vehicle_message(
            0xC0FFE0, round(lat * 1e7), round(lon * 1e7), mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC,
            round(alt * 1000), round(heading_deg * 100) % 36000, round(speed * 100), 0,
            b"BENCH", mavlink.ADSB_EMITTER_TYPE_UAV, 0, flags, 0,
        )  # fmt: skip

    def pump(until: float, stop_on=None):
        """Stream telemetry and answer the companion until ``until`` (or ``stop_on(msg)``)."""
        next_pos = next_hb = time.monotonic()
        while (now := time.monotonic()) < until:
            t = now - t0
            if now >= next_pos:
                lat, lon, alt = FRAME.to_geodetic(position(t))
                send(
                    mavlink.MAVLink_global_position_int_message(
                        int(t * 1000), round(lat * 1e7), round(lon * 1e7), round(alt * 1000),
                        round((alt - HOME.alt_m) * 1000), 0, round(SPEED * 100), 0, 9000,
                    )
                )  # fmt: skip
                next_pos += 0.05
            if now >= next_hb:
                heartbeat()
                next_hb += 1.0
            try:
                data = sock.recv(4096)
            except BlockingIOError:
                time.sleep(0.0005)
                continue
            arrived = time.monotonic()
            for msg in mav.parse_buffer(data) or []:
                kind = msg.get_type()
                if stop_on is not None and stop_on(msg):
                    return msg, arrived
                if kind == "COMMAND_LONG":
                    if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                        state["mode"] = (int(msg.param2) << 16) | (int(msg.param3) << 24)
                        state["handbacks"] += state["mode"] == PX4_MISSION
                    send(
                        mavlink.MAVLink_command_ack_message(
                            msg.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 245, 191
                        )
                    )
                    heartbeat()
                elif kind == "MISSION_SET_CURRENT":
                    send(mavlink.MAVLink_mission_current_message(msg.seq, 3, 3, 1))
        return None, time.monotonic()

    far = np.array([0.0, 400.0, Z])
    pump(time.monotonic() + 2.0)  # let the companion find us and settle into following
    latencies = []
    for _ in range(trials):
        pump(time.monotonic() + float(rng.uniform(0.3, 0.8)))
        here = position(time.monotonic() - t0)
        ahead = here + np.array([rng.uniform(15.0, 25.0), rng.uniform(-1.0, 1.0), 0.0])
        over_mqtt = publish is not None and len(latencies) % 2 == 0
        msg = adsb(ahead, 270.0, 3.0)
        sent = time.monotonic()
        if over_mqtt:
            publish(ahead, (-3.0, 0.0, 0.0))
        else:
            send(msg)
        reply, arrived = pump(
            sent + 5.0, stop_on=lambda m: m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"
        )
        latency = arrived - sent if reply is not None else math.inf
        latencies.append(("mqtt" if over_mqtt else "adsb", latency) if mqtt else latency)
        handbacks = state["handbacks"]
        if over_mqtt:
            publish(far, (0.0, 0.0, 0.0))
        send(adsb(far, 0.0, 0.0))
        # wait until the companion hands back (MISSION again), at most 10 s
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and state["handbacks"] == handbacks:
            pump(time.monotonic() + 0.05)
    out.put(latencies)
    sock.close()


def _mqtt_publisher(mqtt: tuple[str, int, str]):
    """``publish(position, velocity)``: the obstacle as an MQTT track (schema v1, ENU metres;
    the frame's unit is 1 m) from a paho-mqtt client whose network loop runs in a thread."""
    import json

    import paho.mqtt.client as paho

    host, port, prefix = mqtt
    client = paho.Client(paho.CallbackAPIVersion.VERSION2, client_id="bench-radar")
    client.connect(host, port)
    client.loop_start()
    topic = f"{prefix}/obstacles/adsb:C0FFE0"

    def publish(position, velocity) -> None:
        body = {
            "v": 1, "id": "adsb:C0FFE0", "source": "bench", "time": time.time(), "frame": "enu",
            "position": [float(c) for c in position], "velocity_m_s": list(velocity),
            "radius_m": OBSTACLE_RADIUS, "ttl_s": 5.0,
        }  # fmt: skip
        client.publish(topic, json.dumps(body), qos=0)

    return publish


def reaction_flight(
    conn: MavlinkConnection, vehicle: Vehicle, clock: VehicleClock | None = None
) -> FleetFlight:
    """The companion's flight of one vehicle along :data:`ROUTE`, as both reaction benchmarks
    fly it (BINN period 0.2 s, no range sensor, any start position accepted)."""
    mission = VehicleMission(
        sysid=1, uav_id=1, autopilot=vehicle.autopilot, route=ROUTE, wire=(),
        home=GeoPoint(HOME.lat, HOME.lon, HOME.alt_m), takeoff_alt_m=Z,
        trajectory=ROUTE, departure_s=0.0,
    )  # fmt: skip
    params = AvoidanceParams(
        speed=SPEED, separation=2.0, binn=BinnParams(period_s=0.2), start_tolerance=1e9
    )
    return FleetFlight(
        conn, [vehicle], [mission], frame=FRAME, params=params, world=None,
        obstacle_radius=OBSTACLE_RADIUS, clock=clock, use_range_sensor=False,
    )  # fmt: skip


async def _companion(port: int, peer_port: int, trials: int, done: mp.Queue) -> list[float]:
    async with MavlinkConnection(f"udpin://127.0.0.1:{port}") as conn:
        vehicle = await conn.wait_vehicle(timeout_s=10.0)
        flight = reaction_flight(conn, vehicle)
        inside: list[float] = []
        link = flight.links[1]
        original = flight.handle

        def timed_handle(msg):
            started = time.monotonic()
            before = len(link.first_setpoint_wall_s)
            original(msg)
            flight.decide()
            if len(link.first_setpoint_wall_s) > before:
                inside.append(link.first_setpoint_wall_s[-1] - started)

        flight.handle = timed_handle  # type: ignore[method-assign]
        async with flight:
            while done.empty():
                await asyncio.sleep(0.2)
        return inside


def _stats(values: list[float]) -> str:
    ms = sorted(v * 1000 for v in values if math.isfinite(v))
    if not ms:
        return "no samples"
    p99 = ms[min(len(ms) - 1, math.ceil(0.99 * len(ms)) - 1)]
    return (
        f"p50 {statistics.median(ms):6.2f} ms   p99 {p99:6.2f} ms   max {ms[-1]:6.2f} ms   "
        f"(n = {len(ms)}, missed {len(values) - len(ms)})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    ports = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        ports.append(s.getsockname()[1])
        s.close()
    companion_port, peer_port = ports
    out: mp.Queue = mp.get_context("fork").Queue()
    peer = mp.get_context("fork").Process(
        target=_peer, args=(companion_port, peer_port, args.trials, args.seed, out)
    )
    peer.start()
    try:
        inside = asyncio.run(_companion(companion_port, peer_port, args.trials, out))
        latencies = out.get(timeout=10.0)
    finally:
        peer.join(timeout=10.0)
        if peer.is_alive():
            peer.terminate()
    print(f"reaction latency, ADSB_VEHICLE sent -> first setpoint received ({args.trials} trials):")
    print(f"  over UDP loopback:       {_stats(latencies)}")
    print(f"  inside the companion:    {_stats(inside)}")
    print("  target: p99 <= 20 ms on loopback (2-core machine shared with other work)")


if __name__ == "__main__":
    main()
