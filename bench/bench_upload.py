"""Time to upload (and download) N mission items over loopback: the companion's client next to
MAVSDK's MissionRaw, against the same emulator in the same run.

The emulator runs as a subprocess (``python -m simlink``; PX4 personality over UDP by default,
one endpoint per client, or ArduPilot over TCP), so it shares no process with the clients. Both
upload the same wire items (take-off, N - 2 waypoints, land, relative altitudes) in
alternating order; each figure is the median (and minimum) over ``--repeats`` transfers. On a
shared machine the minimum is the steadier figure (the least disturbed transfer). MAVSDK runs
only while it is measured (a fresh session per repetition, one warm-up upload first). Our
client runs :class:`companion.protocols.mission.VerifiedUpload` (what ``mission upload``
uses) and :class:`~companion.protocols.mission.MissionDownload`; MAVSDK runs
``MissionRaw.upload_mission`` / ``download_mission`` through its Python bindings.

    python -m bench.bench_upload [--items 100] [--repeats 7] [--autopilot px4|ardupilot]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import socket
import statistics
import sys
import time
from collections.abc import Awaitable, Callable
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw import MissionItem as MavsdkItem
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync

from companion.connection import MavlinkConnection
from companion.dialect import mavlink
from companion.items import GeoPoint, Mission, MissionItem, stores_home_as_item0, to_wire
from companion.mission_cli import fetch_home
from companion.protocols.mission import MissionDownload, VerifiedUpload
from simlink.process import SimlinkProcess

ROOT = Path(__file__).resolve().parents[1]
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
DEG_PER_M = 1.0 / 111_320.0


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def lawnmower(home: GeoPoint, count: int) -> list[MissionItem]:
    """Take-off, ``count - 2`` waypoints 3 m apart in rows of 10 north-east of ``home``, land."""
    coslat = math.cos(math.radians(home.lat_deg))

    def at(north_m: float, east_m: float) -> tuple[int, int]:
        lat = home.lat_deg + north_m * DEG_PER_M
        lon = home.lon_deg + east_m * DEG_PER_M / coslat
        return round(lat * 1e7), round(lon * 1e7)

    nan = math.nan
    items = [MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 0, nan, *at(0, 0), 8.0)]
    for k in range(count - 2):
        x, y = at(3.0 * (k // 10), 3.0 * (k % 10))
        items.append(MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, nan, x, y, 8.0))
    last = items[-1]
    items.append(MissionItem(mavlink.MAV_CMD_NAV_LAND, REL, 0, 0, 0, nan, last.x, last.y, 0.0))
    return items


def as_mavsdk(items: list[MissionItem]) -> list[MavsdkItem]:
    return [
        MavsdkItem(
            seq=i, frame=it.frame, command=it.command, current=1 if i == 0 else 0,
            autocontinue=int(it.autocontinue), param1=it.param1, param2=it.param2,
            param3=it.param3, param4=it.param4, x=it.x, y=it.y, z=it.z, mission_type=0,
        )
        for i, it in enumerate(items)
    ]  # fmt: skip


async def timed(make: Callable[[], Awaitable[object]]) -> float:
    t0 = time.perf_counter()
    await make()
    return time.perf_counter() - t0


async def bench(items_count: int, repeats: int, autopilot: str) -> dict[str, list[float]]:
    if autopilot == "px4":
        ours_port, theirs_port = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
        endpoints = [f"udpout://127.0.0.1:{ours_port}", f"udpout://127.0.0.1:{theirs_port}"]
        ours_url, theirs_url = f"udpin://127.0.0.1:{ours_port}", f"udpin://127.0.0.1:{theirs_port}"
    else:
        port = free_port(socket.SOCK_STREAM)
        endpoints = [f"tcpin://127.0.0.1:{port}"]
        ours_url = theirs_url = f"tcpout://127.0.0.1:{port}"
    args = ["--scenario", "paper:dynamic-1", "--vehicles", "1", "--unit-m", "1"]
    args += ["--autopilot", autopilot, *[f"--endpoint=0={e}" for e in endpoints]]
    times: dict[str, list[float]] = {
        k: [] for k in ("ours up", "mavsdk up", "ours down", "mavsdk down")
    }
    with SimlinkProcess(args, cwd=str(ROOT)):
        async with MavlinkConnection([ours_url]) as conn:
            vehicle = await conn.wait_vehicle(1, timeout_s=15.0)
            home = await fetch_home(conn, vehicle)
            if home is None:
                raise SystemExit("the emulated vehicle reported no home")
            home_first = stores_home_as_item0(vehicle.autopilot)
            # ArduPilot's home item 0 counts as one of the N items
            mission = Mission(tuple(lawnmower(home, items_count - home_first)), home)
            wire = to_wire(mission, vehicle.autopilot, home)
            addr = conn.addressing(vehicle)

            async def ours_up() -> None:
                await conn.run(VerifiedUpload(wire, addr, skip_first=home_first), vehicle)

            async def ours_down() -> None:
                got = await conn.run(MissionDownload(addr), vehicle)
                assert len(got) == len(wire)

            async def ours() -> None:
                times["ours up"].append(await timed(ours_up))
                times["ours down"].append(await timed(ours_down))

            async def mavsdk() -> None:
                await mavsdk_transfers(theirs_url, as_mavsdk(wire), times)

            await ours_up()  # warm-up
            for r in range(repeats):
                for step in (ours, mavsdk) if r % 2 == 0 else (mavsdk, ours):
                    await step()
    return times


async def mavsdk_transfers(
    url: str, items: list[MavsdkItem], times: dict[str, list[float]]
) -> None:
    """One MAVSDK session: connect, one warm-up upload, then a timed upload and download.
    MAVSDK is only running while it is measured, so its threads (and any callbacks of its
    Python bindings) take nothing from our client's measurements, and ours nothing from it."""
    gcs = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(gcs) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=15.0)
        if system is None:
            raise SystemExit("MAVSDK did not discover the emulated vehicle")
        raw = MissionRawAsync(system)

        async def up() -> None:
            await asyncio.wait_for(raw.upload_mission(items), 60.0)

        async def down() -> None:
            got = await asyncio.wait_for(raw.download_mission(), 60.0)
            assert len(got) == len(items)

        await up()
        times["mavsdk up"].append(await timed(up))
        times["mavsdk down"].append(await timed(down))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--items", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    args = parser.parse_args()
    if args.items < 3 or args.repeats < 1:
        parser.error("--items must be >= 3 and --repeats >= 1")
    times = asyncio.run(bench(args.items, args.repeats, args.autopilot))
    print(
        f"mission transfer of {args.items} items over loopback to simlink ({args.autopilot}), "
        f"median (min) of {args.repeats}; python {sys.version.split()[0]}"
    )
    print(f"{'':14} {'median ms':>10} {'min ms':>8} {'items/s':>8}")
    for name, values in times.items():
        med = statistics.median(values)
        print(f"{name:14} {med * 1e3:10.1f} {min(values) * 1e3:8.1f} {args.items / med:8.0f}")
    for kind in ("up", "down"):
        ours, theirs = times[f"ours {kind}"], times[f"mavsdk {kind}"]
        print(
            f"ours / mavsdk {kind}load time: {statistics.median(ours) / statistics.median(theirs):.2f} "
            f"(medians), {min(ours) / min(theirs):.2f} (minimums); below 1: ours is faster"
        )


if __name__ == "__main__":
    main()
