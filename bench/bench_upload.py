"""Time to upload (and download) N mission items over loopback: the companion's client next to
MAVSDK's MissionRaw, against the same emulator in the same run.

The emulator runs as a subprocess (``python -m simlink``; PX4 personality over UDP by default,
one endpoint per client, or ArduPilot over TCP), so it shares no process with the clients. Both
upload the same wire items (take-off, N - 2 waypoints, land, relative altitudes), in
alternating order; each figure is the median (and minimum) over ``--repeats`` repetitions. On
a shared machine the minimum is the steadier figure (the least disturbed transfer).

Each client runs only while it is measured: every repetition opens a fresh session per client
(ours: a :class:`~companion.connection.MavlinkConnection`; MAVSDK: a ``Mavsdk`` instance),
waits for the vehicle, uploads once to warm up, then times one upload and one download, and
closes. Our client runs :class:`companion.protocols.mission.VerifiedUpload` (what ``mission
upload`` uses) and :class:`~companion.protocols.mission.MissionDownload`; MAVSDK runs
``MissionRaw.upload_mission`` / ``download_mission`` through its Python bindings.

Like for like: ``VerifiedUpload`` downloads the mission only when the vehicle's final ACK was
in doubt (lost, or an error after the repeated last item); the bench counts those read-backs
and the messages resent after a timeout (both 0 on a clean loopback), so "up" is the plain
protocol upload on both sides; "up+down" adds a full read-back (download) to both.

Besides wall time it prints CPU time per transfer (medians): the bench process's (the client
measured; the other one is not running) and the emulator's (Linux ``schedstat``). On a busy
2-core machine the vehicle and the client mostly take turns on one core, so a transfer's wall
time is close to the sum of the two, and each evicts the other's data from the core's caches.

``--pin`` (Linux) models the vehicle as a processor of its own, as a real autopilot is: the
emulator runs on one CPU and this process (both clients, MAVSDK's ``mavsdk_server`` included)
on another, the same for both clients. ``--same-cpu`` puts all of them on one CPU: the case
the scheduler mostly chooses on a 2-core machine (it wakes the receiver where the sender ran),
made steady, where every step of a client costs more because the vehicle's work in between
evicts it from the caches. Without either the scheduler places them.

    python -m bench.bench_upload [--items 100] [--repeats 31] [--autopilot px4|ardupilot]
                                 [--pin | --same-cpu]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import socket
import statistics
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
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


def emulator_cpu_s(pid: int) -> float:
    """CPU seconds the process ``pid`` has used, all threads (Linux schedstat); NaN elsewhere."""
    total = 0
    try:
        for stat in Path(f"/proc/{pid}/task").glob("*/schedstat"):
            total += int(stat.read_text().split()[0])
    except (OSError, ValueError):
        return math.nan
    return total * 1e-9


Figures = dict[str, list[float]]
"""Per measured transfer kind ("ours up", ...): wall, client CPU or emulator CPU seconds."""


class Meter:
    """Times transfers: wall seconds, this process's CPU seconds, the emulator's CPU seconds."""

    def __init__(self, emulator_pid: int) -> None:
        self.emulator_pid = emulator_pid
        self.wall: Figures = {}
        self.client_cpu: Figures = {}
        self.emulator_cpu: Figures = {}

    async def measure(self, name: str, transfer: Callable[[], Awaitable[object]]) -> None:
        c0, e0, t0 = time.process_time(), emulator_cpu_s(self.emulator_pid), time.perf_counter()
        await transfer()
        t1, c1, e1 = time.perf_counter(), time.process_time(), emulator_cpu_s(self.emulator_pid)
        self.wall.setdefault(name, []).append(t1 - t0)
        self.client_cpu.setdefault(name, []).append(c1 - c0)
        self.emulator_cpu.setdefault(name, []).append(e1 - e0)


@dataclass
class OursCounts:
    read_backs: int = 0
    """Uploads that VerifiedUpload settled by downloading the mission."""
    resends: int = 0
    """Messages our machines resent after a timeout (uploads and downloads)."""


def pin_cpus(same: bool = False) -> tuple[int, int]:
    """CPUs for (the emulator, the clients): two this process may run on, or with ``same`` one
    for both; this process moves to the clients'. Exits with a message when ``--pin`` finds
    fewer than two."""
    cpus = sorted(os.sched_getaffinity(0))
    if same:
        os.sched_setaffinity(0, {cpus[-1]})
        return cpus[-1], cpus[-1]
    if len(cpus) < 2:
        raise SystemExit(f"--pin needs two CPUs, this process may use {len(cpus)}")
    os.sched_setaffinity(0, {cpus[-1]})
    return cpus[-2], cpus[-1]


async def bench(
    items_count: int, repeats: int, autopilot: str, cpus: tuple[int, int] | None = None
) -> tuple[Meter, OursCounts]:
    """Alternating sessions of both clients; ``cpus``: (the emulator's, this process's)."""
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
    counts = OursCounts()
    with SimlinkProcess(args, cwd=str(ROOT)) as sim:
        assert sim.proc is not None
        if cpus is not None:
            os.sched_setaffinity(sim.proc.pid, {cpus[0]})
        meter = Meter(sim.proc.pid)
        async with MavlinkConnection([ours_url]) as conn:
            vehicle = await conn.wait_vehicle(1, timeout_s=15.0)
            home = await fetch_home(conn, vehicle)
            if home is None:
                raise SystemExit("the emulated vehicle reported no home")
            home_first = stores_home_as_item0(vehicle.autopilot)
            # ArduPilot's home item 0 counts as one of the N items
            mission = Mission(tuple(lawnmower(home, items_count - home_first)), home)
            wire = to_wire(mission, vehicle.autopilot, home)

        async def ours() -> None:
            await ours_transfers(ours_url, wire, home_first, meter, counts)

        async def mavsdk() -> None:
            await mavsdk_transfers(theirs_url, as_mavsdk(wire), meter)

        for r in range(repeats):
            for step in (ours, mavsdk) if r % 2 == 0 else (mavsdk, ours):
                await step()
    return meter, counts


async def ours_transfers(
    url: str, wire: list[MissionItem], home_first: bool, meter: Meter, counts: OursCounts
) -> None:
    """One session of our client: connect, one warm-up upload, a timed upload and download."""
    async with MavlinkConnection([url]) as conn:
        vehicle = await conn.wait_vehicle(1, timeout_s=15.0)
        addr = conn.addressing(vehicle)

        def upload() -> VerifiedUpload:
            return VerifiedUpload(wire, addr, skip_first=home_first)

        await conn.run(upload(), vehicle)
        machines: list[VerifiedUpload | MissionDownload] = []

        async def put() -> None:  # the machine is made inside the timing, like MAVSDK's items
            machines.append(upload())
            await conn.run(machines[-1], vehicle)

        async def get() -> None:
            machines.append(MissionDownload(addr))
            assert len(await conn.run(machines[-1], vehicle)) == len(wire)

        await meter.measure("ours up", put)
        await meter.measure("ours down", get)
        up, down = machines
        assert isinstance(up, VerifiedUpload) and isinstance(down, MissionDownload)
        counts.read_backs += up.download is not None
        counts.resends += up.upload.resends + down.resends


async def mavsdk_transfers(url: str, items: list[MavsdkItem], meter: Meter) -> None:
    """One MAVSDK session: connect, one warm-up upload, then a timed upload and download."""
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
        await meter.measure("mavsdk up", up)
        await meter.measure("mavsdk down", down)


def median_ci(values: list[float], level: float = 0.95) -> tuple[float, float]:
    """A distribution-free confidence interval for the median of ``values``: the order
    statistics whose ranks a Binomial(n, 1/2) count puts just outside ``level`` (the sign
    test's interval; at least ``level`` coverage). The whole range when n is too small."""
    ordered = sorted(values)
    n = len(ordered)
    tail, below = (1.0 - level) / 2.0, 0.0
    j = 0  # P(Binomial(n, 1/2) <= j - 1) <= tail
    for k in range(n // 2):
        below += math.comb(n, k) / 2.0**n
        if below > tail:
            break
        j = k + 1
    if j == 0:
        return ordered[0], ordered[-1]
    return ordered[j - 1], ordered[n - j]


def _ms(values: list[float]) -> str:
    return f"{statistics.median(values) * 1e3:8.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--items", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=31)
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    placement = parser.add_mutually_exclusive_group()
    placement.add_argument(
        "--pin", action="store_true", help="emulator on one CPU, both clients on another"
    )
    placement.add_argument(
        "--same-cpu", action="store_true", help="emulator and both clients on one CPU"
    )
    args = parser.parse_args()
    if args.items < 3 or args.repeats < 1:
        parser.error("--items must be >= 3 and --repeats >= 1")
    cpus = pin_cpus(same=args.same_cpu) if args.pin or args.same_cpu else None
    meter, counts = asyncio.run(bench(args.items, args.repeats, args.autopilot, cpus))
    wall, ccpu, ecpu = meter.wall, meter.client_cpu, meter.emulator_cpu
    for who in ("ours", "mavsdk"):  # an upload and its read-back, per repetition
        for fig in (wall, ccpu, ecpu):
            fig[f"{who} up+down"] = [a + b for a, b in zip(fig[f"{who} up"], fig[f"{who} down"], strict=True)]  # fmt: skip
    print(
        f"mission transfer of {args.items} items over loopback to simlink ({args.autopilot}), "
        f"{args.repeats} repetitions, each client alone while measured"
        f"{f' (emulator on CPU {cpus[0]}, clients on CPU {cpus[1]})' if cpus else ''}; "
        f"python {sys.version.split()[0]}; load average after the run "
        f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}"
    )
    print(
        f"{'':15} {'median ms':>9} {'min ms':>8} {'items/s':>8} {'client CPU ms':>14} "
        f"{'simlink CPU ms':>15}"
    )
    order = ("up", "down", "up+down")
    for name in [f"{who} {kind}" for kind in order for who in ("ours", "mavsdk")]:
        med = statistics.median(wall[name])
        print(
            f"{name:15} {med * 1e3:9.1f} {min(wall[name]) * 1e3:8.1f} {args.items / med:8.0f} "
            f"{_ms(ccpu[name]):>14} {_ms(ecpu[name]):>15}"
        )
    print(
        f"ours: {counts.read_backs} of {args.repeats} uploads needed VerifiedUpload's read-back; "
        f"{counts.resends} messages resent after a timeout"
    )
    for kind in order:
        ours, theirs = wall[f"ours {kind}"], wall[f"mavsdk {kind}"]
        print(
            f"ours / mavsdk {kind:7} time: {statistics.median(ours) / statistics.median(theirs):.2f} "
            f"(medians), {min(ours) / min(theirs):.2f} (minimums); below 1: ours is faster"
        )
    print("paired, per repetition (both clients measured back to back):")
    for kind in order:
        ratios = [a / b for a, b in zip(wall[f"ours {kind}"], wall[f"mavsdk {kind}"], strict=True)]
        low, high = median_ci(ratios)
        faster = sum(r < 1.0 for r in ratios)
        print(
            f"ours / mavsdk {kind:7} median ratio {statistics.median(ratios):.2f}, 95% CI "
            f"[{low:.2f}, {high:.2f}]; ours faster in {faster} of {len(ratios)}"
        )


if __name__ == "__main__":
    main()
