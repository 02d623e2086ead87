"""MAVSDK (4.x, the C library through ctypes) imports the mission files we write: its MissionRaw
importer reads our QGroundControl ``.plan`` and its Mission Planner importer our ``.waypoints``.
MAVSDK needs a discovered autopilot to create the plugin; the pymavlink peer provides one."""

from __future__ import annotations

import asyncio
import math

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync

from companion.items import LEGACY_TO_INT_FRAME
from companion.mission_files import write_mission_file
from tests.companion.peer import VehiclePeer
from tests.companion.test_cli import free_port
from tests.companion.test_mission_files import EXPECTED


def _same(ours, theirs) -> bool:
    def eq(a: float, b: float) -> bool:
        return a == b or (math.isnan(a) and math.isnan(b))

    return (
        LEGACY_TO_INT_FRAME.get(theirs.frame, theirs.frame) == ours.frame
        and theirs.command == ours.command
        and (theirs.x, theirs.y) == (ours.x, ours.y)
        and all(
            eq(a, b)
            for a, b in zip(
                ours.params,
                (theirs.param1, theirs.param2, theirs.param3, theirs.param4),
                strict=True,
            )
        )
        and eq(ours.z, theirs.z)
        and bool(theirs.autocontinue) == ours.autocontinue
    )


def test_mavsdk_imports_our_plan_and_waypoints(tmp_path):
    plan, wpl = tmp_path / "ours.plan", tmp_path / "ours.waypoints"
    write_mission_file(plan, EXPECTED)
    write_mission_file(wpl, EXPECTED)

    async def main():
        port = free_port()
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            with VehiclePeer(port):
                system = await mavsdk.first_autopilot(timeout_s=10.0)
                assert system is not None
                raw = MissionRawAsync(system)
                from_plan = await raw.import_qgroundcontrol_mission(str(plan))
                from_wpl = await raw.import_mission_planner_mission(str(wpl))
        return from_plan, from_wpl

    from_plan, from_wpl = asyncio.run(asyncio.wait_for(main(), 30))
    items = from_plan.mission_items
    assert len(items) == len(EXPECTED.items)
    assert [it.seq for it in items] == list(range(len(items))) and items[0].current == 1
    assert all(_same(o, t) for o, t in zip(EXPECTED.items, items, strict=True))
    # Mission Planner's importer keeps line 0 (our home) as item 0
    home, *rest = from_wpl.mission_items
    assert (home.x, home.y, home.z) == (473977420, 85455940, 488.0)
    assert all(_same(o, t) for o, t in zip(EXPECTED.items, rest, strict=True))
