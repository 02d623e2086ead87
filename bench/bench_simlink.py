"""Achieved real-time factor of simlink for 1, 6 and 50 vehicles with telemetry on.

Every vehicle flies an endless square mission (DO_JUMP back to the first waypoint), all
telemetry streams are on at their default rates and are sent over UDP to a sink socket that
reads and discards them. Each run asks for an unreachable speed-up, so the emulator runs as
fast as this machine allows; the figure is simulated seconds per wall-clock second (median
of ``--repeats`` runs). A second row runs 50 vehicles at speed-up 1 to show they keep real
time.

    python bench/bench_simlink.py [--seconds 3] [--repeats 3]
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import statistics
import time

from mission.geo import enu_to_geodetic
from simlink import Emulator, EmulatorConfig
from simlink.autopilot import CommandRequest
from simlink.mavlink_codec import mavlink
from simlink.mission_items import MissionItem


def square_mission(emu: Emulator, i: int) -> tuple[MissionItem, ...]:
    w = emu.world
    x, y, _ = w.spawn_m[i]
    z = w.spawn_m[i][2] + w.profile.takeoff_altitude_m
    corners = [(x, y, z), (x + 8, y, z), (x + 8, y + 8, z), (x, y + 8, z)]
    items = [
        MissionItem(
            0,
            6,
            mavlink.MAV_CMD_NAV_TAKEOFF,
            1,
            1,
            0,
            0,
            0,
            0,
            0.0,
            0.0,
            w.profile.takeoff_altitude_m,
        )
    ]
    for k, c in enumerate(corners, start=1):
        lat, lon, alt = enu_to_geodetic(c, w.home, unit_m=1.0)
        items.append(
            MissionItem(
                k,
                3,
                mavlink.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0,
                0,
                0,
                0,
                float(lat),
                float(lon),
                alt - emu.autopilots[i].home_geodetic[2],
            )
        )
    items.append(MissionItem(5, 2, mavlink.MAV_CMD_DO_JUMP, 0, 1, 1, -1, 0, 0, 0, 0, 0))
    return tuple(items)


async def run_once(vehicles: int, seconds: float, speedup: float) -> float:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.setblocking(False)
    port = sink.getsockname()[1]
    loop = asyncio.get_running_loop()
    received = 0

    def drain() -> None:
        nonlocal received
        try:
            while True:
                sink.recv(4096)
                received += 1
        except BlockingIOError:
            pass

    loop.add_reader(sink.fileno(), drain)
    config = EmulatorConfig(
        scenario="paper:static-1" if vehicles > 1 else "paper:dynamic-1",
        vehicles=vehicles,
        unit_m=1.0,
        speedup=speedup,
        endpoints={i: [f"udpout://127.0.0.1:{port}"] for i in range(vehicles)},
    )
    async with Emulator(config) as emu:
        for i, ap in enumerate(emu.autopilots):
            ap.store.replace(square_mission(emu, i))
            ap.sync_mission()
            ap.handle_command(
                CommandRequest(mavlink.MAV_CMD_MISSION_START, (0, 0, 0, 0, 0, 0, 0), None, 245, 190)
            )
        await asyncio.sleep(0.5)  # warm up
        sim0, wall0 = emu.sim_time_s, time.perf_counter()
        await asyncio.sleep(seconds)
        sim1, wall1 = emu.sim_time_s, time.perf_counter()
        flying = sum(not ap.landed for ap in emu.autopilots)
    loop.remove_reader(sink.fileno())
    sink.close()
    assert flying == vehicles, f"only {flying} of {vehicles} vehicles were flying"
    return (sim1 - sim0) / (wall1 - wall0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print(f"simlink real-time factor, {args.seconds:.0f} s wall per run, median of {args.repeats}")
    print(f"{'vehicles':>8} {'speed-up asked':>15} {'achieved RTF':>13}")
    for vehicles, speedup in ((1, 1e6), (6, 1e6), (50, 1e6), (50, 1.0)):
        rtf = statistics.median(
            asyncio.run(run_once(vehicles, args.seconds, speedup)) for _ in range(args.repeats)
        )
        print(f"{vehicles:>8} {speedup:>15.0f} {rtf:>13.1f}")


if __name__ == "__main__":
    main()
