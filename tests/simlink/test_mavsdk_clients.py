"""MAVSDK (the real client library) against the in-process emulator."""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import asynccontextmanager
from typing import Any, TypeVar

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, System
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync, MissionRawError
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

from simlink import Emulator, EmulatorConfig
from tests.simlink.helpers import free_ports, offset

T = TypeVar("T")
WAIT_S = 30.0


def run(coro: Awaitable[T]) -> T:
    return asyncio.run(asyncio.wait_for(coro, timeout=120))  # type: ignore[arg-type]


async def first(
    stream: AsyncIterator[Any], cond: Callable[[Any], bool], timeout_s: float = WAIT_S
) -> Any:
    async def scan() -> Any:
        async for value in stream:
            if cond(value):
                return value
        raise AssertionError("stream ended")

    try:
        return await asyncio.wait_for(scan(), timeout_s)
    finally:
        await stream.aclose()


@asynccontextmanager
async def connect(url: str) -> AsyncIterator[System]:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(url)
        system = await mavsdk.first_autopilot(timeout_s=15.0)
        assert system is not None, "MAVSDK did not discover the vehicle"
        yield system


def px4_config(ports: list[int], speedup: float = 20.0, **kw: Any) -> EmulatorConfig:
    return EmulatorConfig(
        vehicles=len(ports),
        speedup=speedup,
        unit_m=1.0,
        endpoints={i: [f"udpout://127.0.0.1:{p}"] for i, p in enumerate(ports)},
        **kw,
    )


def mission_items(
    lat: float, lon: float, count: int, frame: int = 6, first_seq: int = 0
) -> list[MissionItem]:
    items = []
    for k in range(count):
        la, lo = offset(lat, lon, 3.0 * (k % 5), 2.0 * (k // 5))  # clear of the threats
        items.append(
            MissionItem(
                seq=first_seq + k,
                frame=frame,
                command=16,
                current=1 if first_seq + k == 0 else 0,
                autocontinue=1,
                param1=0.0,
                param2=0.0,
                param3=0.0,
                param4=math.nan,
                x=round(la * 1e7),
                y=round(lo * 1e7),
                z=5.0,
                mission_type=0,
            )
        )
    return items


def test_px4_discovery_mission_of_50_items_and_land() -> None:
    (port,) = free_ports(1)

    async def scenario() -> None:
        async with (
            Emulator(px4_config([port])) as emu,
            connect(f"udpin://127.0.0.1:{port}") as system,
        ):
            assert await system.get_system_id() == 1
            tel, action, mission = (
                TelemetryAsync(system),
                ActionAsync(system),
                MissionRawAsync(system),
            )
            health = await first(
                tel.subscribe_health(), lambda h: h.is_global_position_ok and h.is_home_position_ok
            )
            assert health.is_armable
            home = await tel.home()
            items = mission_items(home.latitude_deg, home.longitude_deg, 50)
            await mission.upload_mission(items)
            downloaded = await mission.download_mission()
            assert [(i.seq, i.x, i.y, i.command) for i in downloaded] == [
                (i.seq, i.x, i.y, i.command) for i in items
            ]
            await action.arm()
            await first(tel.subscribe_armed(), bool)
            await action.takeoff()
            await first(tel.subscribe_in_air(), bool)
            await mission.start_mission()
            progress = mission.subscribe_mission_progress()
            done = await first(progress, lambda p: p.total == 50 and p.current == 50, 60.0)
            assert done.current == done.total
            assert await mission.is_mission_finished()
            assert emu.autopilots[0].reached_last_item
            await action.land()
            await first(tel.subscribe_landed_state(), lambda s: s == LandedState.ON_GROUND)
            await first(tel.subscribe_armed(), lambda a: not a)  # PX4 auto-disarms after landing
        rep = emu.report()["vehicles"][0]
        assert rep["reached_last_item"] and rep["collisions"] == []
        assert rep["distance_m"] > 40.0

    run(scenario())


def test_px4_goto_and_return_to_launch() -> None:
    (port,) = free_ports(1)

    async def scenario() -> None:
        async with (
            Emulator(px4_config([port])) as emu,
            connect(f"udpin://127.0.0.1:{port}") as system,
        ):
            tel, action = TelemetryAsync(system), ActionAsync(system)
            await first(tel.subscribe_health(), lambda h: h.is_home_position_ok)
            home = await tel.home()
            await action.arm()
            await action.takeoff()
            await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.0)
            la, lo = offset(home.latitude_deg, home.longitude_deg, 8.0, 6.0)
            await action.goto_location(la, lo, home.absolute_altitude_m + 6.0, 0.0)
            away = await first(
                tel.subscribe_position(),
                lambda p: abs(p.latitude_deg - la) < 1e-5 and abs(p.longitude_deg - lo) < 1e-5,
            )
            assert away.relative_altitude_m > 5.0
            await action.return_to_launch()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.RETURN_TO_LAUNCH)
            await first(tel.subscribe_armed(), lambda a: not a)
            back = await tel.position()
            assert abs(back.latitude_deg - home.latitude_deg) < 1e-5
            assert abs(back.longitude_deg - home.longitude_deg) < 1e-5
            assert back.relative_altitude_m < 0.5
        assert emu.report()["vehicles"][0]["collisions"] == []

    run(scenario())


def test_px4_offboard_position_setpoint_reached_then_stop() -> None:
    (port,) = free_ports(1)

    async def scenario() -> None:
        # MAVSDK streams offboard setpoints at 20 Hz wall-clock: at 5x that is one setpoint per
        # 0.25 simulated s, well inside PX4's 1 s offboard-loss time.
        async with (
            Emulator(px4_config([port], speedup=5.0)),
            connect(f"udpin://127.0.0.1:{port}") as system,
        ):
            tel, action, offboard = (
                TelemetryAsync(system),
                ActionAsync(system),
                OffboardAsync(system),
            )
            await first(tel.subscribe_health(), lambda h: h.is_local_position_ok)
            await action.arm()
            await offboard.set_position_ned(PositionNedYaw(0.0, 0.0, -4.0, 0.0))
            await offboard.start()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD)
            await offboard.set_position_ned(PositionNedYaw(6.0, -3.0, -4.0, 90.0))
            reached = await first(
                tel.subscribe_position_velocity_ned(),
                lambda pv: (
                    abs(pv.position.north_m - 6.0) < 0.3
                    and abs(pv.position.east_m + 3.0) < 0.3
                    and abs(pv.position.down_m + 4.0) < 0.3
                ),
            )
            assert reached is not None
            await offboard.stop()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)
            pv = await tel.position_velocity_ned()
            assert abs(pv.position.north_m - 6.0) < 1.0 and pv.position.down_m < -3.0

    run(scenario())


def test_ardupilot_home_item_guided_takeoff_and_auto_mission() -> None:
    (port,) = free_ports(1, socket.SOCK_STREAM)

    async def scenario() -> None:
        config = EmulatorConfig(
            autopilot="ardupilot",
            vehicles=1,
            speedup=20.0,
            unit_m=1.0,
            endpoints={0: [f"tcpin://127.0.0.1:{port}"]},
        )
        async with Emulator(config) as emu, connect(f"tcpout://127.0.0.1:{port}") as system:
            tel, action, mission = (
                TelemetryAsync(system),
                ActionAsync(system),
                MissionRawAsync(system),
            )
            position = await first(tel.subscribe_position(), lambda p: p.latitude_deg != 0.0)
            lat, lon = position.latitude_deg, position.longitude_deg
            home = MissionItem(
                seq=0,
                frame=0,
                command=16,
                current=1,
                autocontinue=1,
                param1=0.0,
                param2=0.0,
                param3=0.0,
                param4=0.0,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=float(position.absolute_altitude_m),
                mission_type=0,
            )
            items = [home, *mission_items(lat, lon, 6, frame=3, first_seq=1)]
            await mission.upload_mission(items)
            downloaded = await mission.download_mission()
            assert len(downloaded) == 7
            assert downloaded[0].x == round(lat * 1e7) and downloaded[0].frame == 0  # item 0: home
            await action.set_takeoff_altitude(5.0)
            await action.arm()
            await action.takeoff()  # MAVSDK switches ArduPilot to GUIDED first
            assert emu.autopilots[0].mode_number == 4
            await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.5)
            await mission.start_mission()
            done = await first(
                mission.subscribe_mission_progress(),
                lambda p: p.total == 7 and p.current == 7,
                60.0,
            )
            assert done.current == 7
            await action.land()
            await first(tel.subscribe_armed(), lambda a: not a)  # ArduCopter disarms after landing
        rep = emu.report()["vehicles"][0]
        assert rep["reached_last_item"] and rep["collisions"] == []

    run(scenario())


def test_three_vehicles_each_flown_by_its_own_client() -> None:
    ports = free_ports(3)

    async def fly(url: str, sysid: int) -> float:
        async with connect(url) as system:
            assert await system.get_system_id() == sysid
            tel, action = TelemetryAsync(system), ActionAsync(system)
            await first(tel.subscribe_health(), lambda h: h.is_home_position_ok)
            await action.arm()
            await action.takeoff()
            top = await first(tel.subscribe_position(), lambda p: p.relative_altitude_m > 4.0)
            await action.land()
            await first(tel.subscribe_armed(), lambda a: not a)
            return top.relative_altitude_m

    async def scenario() -> None:
        async with Emulator(px4_config(ports, speedup=10.0)) as emu:
            urls = [v.client_urls[0] for v in emu.vehicles]
            assert urls == [f"udpin://127.0.0.1:{p}" for p in ports]
            tops = await asyncio.gather(*(fly(u, i + 1) for i, u in enumerate(urls)))
            assert all(t > 4.0 for t in tops)
        rep = emu.report()
        assert [v["sysid"] for v in rep["vehicles"]] == [1, 2, 3]
        for v in rep["vehicles"]:
            assert v["flight_time_s"] > 1.0 and v["collisions"] == []
            assert v["min_vehicle_distance_m"] is not None and v["min_vehicle_distance_m"] > 2.0

    run(scenario())


def test_mission_transfer_survives_packet_loss() -> None:
    (port,) = free_ports(1)

    async def scenario() -> None:
        async with (
            Emulator(px4_config([port], loss=0.1, seed=7)) as emu,
            connect(f"udpin://127.0.0.1:{port}") as system,
        ):
            tel, mission = TelemetryAsync(system), MissionRawAsync(system)
            # Telemetry.home() answers NaN until a HOME_POSITION got through: wait for one.
            home = await first(tel.subscribe_home(), lambda h: math.isfinite(h.latitude_deg))
            items = mission_items(home.latitude_deg, home.longitude_deg, 20)
            # MAVSDK gives up if the vehicle's final MISSION_ACK is lost (it does not repeat the
            # last item), so a client retries the whole transfer, at most three times here.
            for attempt in range(3):
                try:
                    await mission.upload_mission(items)
                    got = await mission.download_mission()
                    break
                except MissionRawError:
                    if attempt == 2:
                        raise
            assert [(i.x, i.y) for i in got] == [(i.x, i.y) for i in items]
        assert emu.dropped_packets > 0

    run(scenario())
