"""Helpers for companion tests against the built-in emulator (simlink), in-process or as a
subprocess, over real loopback sockets. The companion itself never imports simlink; only the
tests bring the two together, and they meet on the wire."""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import AsyncIterator, Awaitable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import TypeVar

from companion.connection import MavlinkConnection
from companion.dialect import mavlink
from companion.items import GeoPoint, Mission, MissionItem
from companion.mission_cli import fetch_home
from companion.vehicle import Vehicle
from mission.geo import enu_to_geodetic
from mission.scenario import Home
from simlink import Emulator, EmulatorConfig

T = TypeVar("T")
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
TEST_TIMEOUT_S = 120.0


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that was free a moment ago (OS-chosen, high)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(coro: Awaitable[T], timeout_s: float = TEST_TIMEOUT_S) -> T:
    """Run ``coro`` with a hard bound on its wall time."""
    return asyncio.run(asyncio.wait_for(coro, timeout_s))  # type: ignore[arg-type]


def emulator_endpoint(autopilot: str) -> tuple[str, str]:
    """(the emulator's endpoint, the URL our client connects with) on a fresh loopback port:
    PX4 SITL style UDP (the emulator sends to our port), ArduPilot SITL style TCP."""
    if autopilot == "px4":
        port = free_port()
        return f"udpout://127.0.0.1:{port}", f"udpin://127.0.0.1:{port}"
    port = free_port(socket.SOCK_STREAM)
    return f"tcpin://127.0.0.1:{port}", f"tcpout://127.0.0.1:{port}"


@dataclass
class Rig:
    """An emulator, our connection to its vehicle, the vehicle and the home it reports, and
    the URL a further client connects with."""

    emu: Emulator
    conn: MavlinkConnection
    vehicle: Vehicle
    home: GeoPoint
    url: str


@asynccontextmanager
async def emulated_vehicle(
    autopilot: str, *, loss: float = 0.0, seed: int = 0
) -> AsyncIterator[Rig]:
    """One emulated vehicle of ``autopilot`` ("px4" or "ardupilot") losing ``loss`` of the
    packets each way (seeded), with a companion connection to it."""
    endpoint, url = emulator_endpoint(autopilot)
    config = EmulatorConfig(
        scenario="paper:dynamic-1",
        vehicles=1,
        autopilot=autopilot,
        unit_m=1.0,
        loss=loss,
        seed=seed,
        endpoints={0: [endpoint]},
    )
    async with Emulator(config) as emu, MavlinkConnection([url]) as conn:
        vehicle = await conn.wait_vehicle(1, timeout_s=15.0)
        home = None
        for _ in range(5):  # HOME_POSITION (and the request for it) may be lost too
            home = await fetch_home(conn, vehicle)
            if home is not None:
                break
        assert home is not None, "the emulator never reported its home"
        yield Rig(emu, conn, vehicle, home, url)


def survey_mission(home: GeoPoint, waypoints: int, *, altitude_m: float = 8.0) -> Mission:
    """Take-off, ``waypoints`` waypoints on a lawn-mower pattern north-east of ``home`` (a few
    metres apart, altitudes relative to home) and a landing, as wire items."""
    k = range(waypoints)
    enu = [[2.0 + 3.0 * (i % 5), 2.0 + 2.5 * (i // 5), altitude_m + 0.5 * (i % 3)] for i in k]
    lla = enu_to_geodetic(enu, Home(home.lat_deg, home.lon_deg, home.alt_m), 1.0)
    nan = math.nan

    def at(lat: float, lon: float) -> tuple[int, int]:
        return round(lat * 1e7), round(lon * 1e7)

    hx, hy = at(home.lat_deg, home.lon_deg)
    items = [MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, REL, 0, 0, 0, nan, hx, hy, altitude_m)]
    for (lat, lon, _), (_, _, up) in zip(lla, enu, strict=True):
        items.append(
            MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, REL, 0, 0, 0, nan, *at(lat, lon), up)
        )
    last = items[-1]
    items.append(MissionItem(mavlink.MAV_CMD_NAV_LAND, REL, 0, 0, 0, nan, last.x, last.y, 0.0))
    return Mission(tuple(items), home)
