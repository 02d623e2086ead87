"""``mission upload`` / ``mission download`` against the emulator running as a subprocess
(``python -m simlink``), in all three file formats, with exit codes checked; and MAVSDK's
MissionRaw importing our ``.plan``, uploading it to the emulator, and our client downloading
what MAVSDK put there."""

from __future__ import annotations

import asyncio
import subprocess
import sys
from pathlib import Path

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mission_raw.mission_raw import MissionRawAsync

from companion.connection import MavlinkConnection
from companion.dialect import mavlink
from companion.items import GeoPoint, from_wire
from companion.mission_cli import fetch_home
from companion.mission_files import read_mission_file, write_mission_file
from companion.plan_file import load_plan_file, plan_uav
from companion.plan_mission import MissionOptions, planned_route, route_to_mission
from companion.protocols.mission import MissionDownload
from mission import cli as mission_cli
from simlink import Emulator, EmulatorConfig
from simlink.process import SimlinkProcess
from tests.companion.emulator import emulator_endpoint, free_port, run, survey_mission

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "paper:dynamic-1"
TERRAIN = mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT


@pytest.fixture(scope="module")
def plan_json(tmp_path_factory) -> Path:
    """A feasible plan from ``mission plan`` (one UAV over paper:dynamic-1)."""
    out = tmp_path_factory.mktemp("plan") / "plan.json"
    argv = ["plan", "--scenario", SCENARIO, "--iterations", "20", "--population", "20"]
    assert mission_cli.main([*argv, "--seed", "1", "--out", str(out), "--quiet"]) == 0
    return out


def _simlink(autopilot: str) -> tuple[list[str], str]:
    endpoint, url = emulator_endpoint(autopilot)
    args = ["--scenario", SCENARIO, "--vehicles", "1", "--unit-m", "1", "--autopilot", autopilot]
    return [*args, "--endpoint", f"0={endpoint}"], url


def _mission(*argv: str) -> int:
    return mission_cli.main([*argv[:1], "--connect", *argv[1:2], "--sysid", "1", *argv[2:]])


async def _vehicle_home(url: str) -> GeoPoint:
    async with MavlinkConnection([url]) as conn:
        home = await fetch_home(conn, await conn.wait_vehicle(1, timeout_s=15.0))
    assert home is not None
    return home


@pytest.mark.parametrize(
    ("autopilot", "formats"),
    [
        ("px4", ("a.plan", "b.waypoints", "c.plan")),
        ("ardupilot", ("a.waypoints", "b.plan", "c.waypoints")),
    ],
)
def test_round_trip_through_every_file_format(autopilot, formats, plan_json, tmp_path, capsys):
    args, url = _simlink(autopilot)
    files = [tmp_path / name for name in formats]
    with SimlinkProcess(args, cwd=str(ROOT)) as sim:
        home = run(_vehicle_home(url))
        # plan.json -> vehicle -> file 1 -> vehicle -> file 2 -> vehicle -> file 3
        assert _mission("upload", url, "--unit-m", "1", str(plan_json)) == 0
        for k, path in enumerate(files):
            if k:
                assert _mission("upload", url, str(files[k - 1])) == 0
            assert _mission("download", url, "-o", str(path)) == 0
        # terrain frames: PX4 refuses them (exit 3, old mission kept), ArduPilot accepts them;
        # a plan.json with --scenario is bad input (exit 2) and sends nothing
        terrain = _mission("upload", url, "--unit-m", "1", "--frame", "terrain", str(plan_json))
        with_scenario = _mission("upload", url, "--scenario", SCENARIO, str(plan_json))
        # the last download from a real process, exit code and all
        done = subprocess.run(
            [sys.executable, "-m", "mission", "download", "--connect", url, "--sysid", "1",
             "-o", str(tmp_path / "last.waypoints")],
            cwd=ROOT, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert sim.proc is not None and sim.proc.poll() is None
    err = capsys.readouterr().err
    plan = load_plan_file(plan_json)
    first, second, third = (read_mission_file(p) for p in files)
    last = read_mission_file(tmp_path / "last.waypoints")
    # What the vehicle got from the plan.json is the plan's own conversion about the plan's
    # embedded scenario, with the home the vehicle reports.
    options = MissionOptions(unit_m=1.0)
    route = planned_route(plan.scenario, plan_uav(plan, 1), options)
    expected = route_to_mission(plan.scenario, route, vehicle_home=home, options=options)
    assert first.items == expected.items and len(first.items) >= 4
    assert second.items == first.items and third.items == first.items
    assert first.home == second.home == third.home
    assert with_scenario == 2 and "a plan.json is checked against the scenario" in err
    assert done.returncode == 0 and "downloaded" in done.stdout and done.stderr == ""
    if autopilot == "px4":
        assert terrain == 3 and "MAV_MISSION_UNSUPPORTED_FRAME" in err
        assert last.items == first.items  # the refused upload changed nothing
    else:
        assert terrain == 0 and len(last.items) == len(first.items)
        assert {it.frame for it in last.items if it.command != 178} == {TERRAIN}


def test_mavsdk_uploads_our_plan_file_and_our_client_downloads_the_same_items(tmp_path):
    """MAVSDK's QGroundControl importer turns our ``.plan`` into frame-3 items; MissionRaw
    uploads them to the emulator; our client downloads them (frame 6, degE7) unchanged."""
    mavsdk_port, our_port = free_port(), free_port()
    endpoints = [f"udpout://127.0.0.1:{mavsdk_port}", f"udpout://127.0.0.1:{our_port}"]
    config = EmulatorConfig(scenario=SCENARIO, vehicles=1, unit_m=1.0, endpoints={0: endpoints})
    path = tmp_path / "ours.plan"

    async def main():
        gcs = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with (
            Emulator(config),
            Mavsdk(gcs) as mavsdk,
            MavlinkConnection([f"udpin://127.0.0.1:{our_port}"]) as conn,
        ):
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{mavsdk_port}")
            system = await mavsdk.first_autopilot(timeout_s=15.0)
            assert system is not None, "MAVSDK did not discover the vehicle"
            vehicle = await conn.wait_vehicle(1, timeout_s=15.0)
            home = await fetch_home(conn, vehicle)
            assert home is not None
            mission = survey_mission(home, 6)
            write_mission_file(path, mission)
            raw = MissionRawAsync(system)
            imported = (await raw.import_qgroundcontrol_mission(str(path))).mission_items
            await asyncio.wait_for(raw.upload_mission(imported), 30.0)
            items = await conn.run(MissionDownload(conn.addressing(vehicle)), vehicle)
            return mission, imported, items

    mission, imported, items = run(main())
    assert {it.frame for it in imported} == {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT}
    assert from_wire(items, mavlink.MAV_AUTOPILOT_PX4).items == mission.items
