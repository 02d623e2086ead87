"""The handlers behind ``mission upload``, ``mission download`` and ``mission clear`` (and
``companion mission ...``): argument parsing lives in :mod:`companion.mission_commands`.

Exit codes are those of :mod:`companion.mission_commands`: failures are raised as
:class:`mission.cli.CommandError` carrying 2 (bad input), 3 (refused by the vehicle) or
4 (no vehicle / timeout).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from companion.connection import MavlinkConnection, NoVehicleError
from companion.dialect import mavlink
from companion.items import GeoPoint, Mission, MissionItem, from_wire, stores_home_as_item0, to_wire
from companion.mission_commands import EXIT_BAD_INPUT, EXIT_REFUSED, EXIT_TIMEOUT
from companion.mission_files import mission_format_for, read_mission_file, write_mission_file
from companion.plan_file import MissionFileError, plan_uav
from companion.plan_mission import (
    MissionOptions,
    MissionValidationError,
    planned_route,
    route_to_mission,
    validate_mission,
    validate_route,
)
from companion.protocols.base import ProtocolTimeout
from companion.protocols.command import Command, CommandRefused, CommandSender
from companion.protocols.mission import (
    DEFAULT_RETRIES,
    MissionClear,
    MissionDownload,
    MissionTransferError,
    VerifiedUpload,
)
from companion.signals import EXIT_SIGINT, describe, exit_code_for, signals_cancel_task
from companion.transports import LinkOpenError
from companion.urls import LinkUrlError
from companion.vehicle import Vehicle
from mission.cli import CommandError
from mission.planning import Plan, UavPlan
from mission.scenario import Scenario, ScenarioError, load_scenario

T = TypeVar("T")

HOME_TIMEOUT_S = 3.0
"""How long to wait for HOME_POSITION after asking for it."""
SETTLE_S = 1.2
"""Without ``--sysid``: how long to keep listening after the first vehicle, to notice others."""


def run_cli(make: Callable[[], Awaitable[T]]) -> T:
    """Run a command coroutine; Ctrl-C and SIGTERM cancel it cleanly (exit 130 / 143); expected
    failures become :class:`CommandError` with the documented exit code."""
    received: list[int] = []

    async def main() -> T:
        with signals_cancel_task(received):
            return await make()

    try:
        return asyncio.run(main())
    except (asyncio.CancelledError, KeyboardInterrupt):
        code = exit_code_for(received) if received else EXIT_SIGINT
        raise CommandError(describe(code), code, is_error=False) from None
    except (MissionFileError, MissionValidationError, ScenarioError, LinkUrlError) as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None
    except MissionTransferError as exc:
        raise CommandError(str(exc), EXIT_TIMEOUT if exc.result is None else EXIT_REFUSED) from None
    except CommandRefused as exc:
        raise CommandError(str(exc), EXIT_REFUSED) from None
    except (NoVehicleError, ProtocolTimeout, LinkOpenError) as exc:
        raise CommandError(str(exc), EXIT_TIMEOUT) from None


def _say(text: str) -> None:
    print(text, file=sys.stdout, flush=True)


def _connection(args: argparse.Namespace) -> MavlinkConnection:
    try:
        return MavlinkConnection(args.connect, source_system=args.source_system)
    except ValueError as exc:
        if isinstance(exc, LinkUrlError):
            raise
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None


def _retries(args: argparse.Namespace) -> int:
    r = DEFAULT_RETRIES if getattr(args, "retries", None) is None else args.retries
    if r < 0:
        raise CommandError(f"--retries must be >= 0, got {r}", EXIT_BAD_INPUT)
    return r


async def pick_vehicle(conn: MavlinkConnection, sysid: int | None, timeout_s: float) -> Vehicle:
    """The vehicle ``sysid``, or the only vehicle heard; CommandError(2) if several answer."""
    vehicle = await conn.wait_vehicle(sysid, timeout_s=timeout_s)
    if sysid is not None:
        return vehicle
    await asyncio.sleep(SETTLE_S)
    heard = sorted(s for s, v in conn.vehicles.items() if v.connected)
    if len(heard) > 1:
        raise CommandError(
            f"several vehicles answer ({', '.join(map(str, heard))}); choose one with --sysid",
            EXIT_BAD_INPUT,
        )
    return vehicle


async def fetch_home(
    conn: MavlinkConnection, vehicle: Vehicle, timeout_s: float = HOME_TIMEOUT_S
) -> GeoPoint | None:
    """The vehicle's home from HOME_POSITION, asking for it with ``MAV_CMD_REQUEST_MESSAGE``
    (then the older ``MAV_CMD_GET_HOME_POSITION``) if none has arrived; None if it never comes."""
    if vehicle.home is not None:
        return vehicle.home
    with conn.messages("HOME_POSITION", sysid=vehicle.sysid) as stream:
        addr = conn.addressing(vehicle)
        for command in (
            Command.long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION),
            Command.long(mavlink.MAV_CMD_GET_HOME_POSITION),
        ):
            with contextlib.suppress(CommandRefused, ProtocolTimeout):
                await conn.run(CommandSender(command, addr), vehicle)
                break
        msg = await stream.get_or_none(timeout_s)
    if msg is not None and vehicle.home is None:
        with contextlib.suppress(ValueError):
            return GeoPoint.from_home_position(msg)
    return vehicle.home


# -- upload ----------------------------------------------------------------------------------


@dataclass
class _Job:
    """One mission to upload: to vehicle ``sysid`` (None: the only one heard)."""

    sysid: int | None
    uav: UavPlan | None = None
    mission: Mission | None = None
    vehicle: Vehicle | None = None
    wire: list[MissionItem] | None = None


def _plan_jobs(plan: Plan, args: argparse.Namespace) -> list[_Job]:
    if args.uav is not None:
        return [_Job(args.sysid if args.sysid is not None else None, plan_uav(plan, args.uav))]
    if args.sysid is not None:
        ids = {u.id for u in plan.uavs}
        if args.sysid in ids:
            return [_Job(args.sysid, plan_uav(plan, args.sysid))]
        if len(plan.uavs) == 1:
            return [_Job(args.sysid, plan.uavs[0])]
        raise MissionFileError(
            f"the plan has no UAV {args.sysid}; choose one of {sorted(ids)} with --uav"
        )
    if len(plan.uavs) == 1:
        return [_Job(None, plan.uavs[0])]
    return [_Job(u.id, u) for u in plan.uavs]


def _options(args: argparse.Namespace) -> MissionOptions:
    try:
        return MissionOptions(
            unit_m=args.unit_m, altitude_frame=args.frame, speed_m_s=args.speed_m_s
        )
    except ValueError as exc:
        raise CommandError(str(exc), EXIT_BAD_INPUT) from None


async def _upload(args: argparse.Namespace) -> int:
    loaded = read_mission_file(args.file)
    options = _options(args)
    retries = _retries(args)
    routes: dict[int, Any] = {}
    check_scenario: Scenario | None = None
    if isinstance(loaded, Plan):
        if args.scenario:
            raise CommandError(
                "--scenario applies to .plan/.waypoints files; a plan.json is checked against "
                "the scenario it was planned in, which it carries",
                EXIT_BAD_INPUT,
            )
        # The plan's own scenario (as planned: UAV count, home, terrain, threats) is used for
        # the geodesy and for every check, never a built-in of the same name.
        scenario = loaded.scenario
        jobs = _plan_jobs(loaded, args)
        for job in jobs:
            assert job.uav is not None
            route = planned_route(scenario, job.uav, options)
            try:
                validate_route(scenario, route)
            except MissionValidationError as exc:
                raise MissionValidationError(
                    exc.problems, subject=f"UAV {job.uav.id}'s mission"
                ) from None
            routes[job.uav.id] = route
    else:
        if args.uav is not None:
            raise CommandError("--uav only applies to plan.json files", EXIT_BAD_INPUT)
        check_scenario = load_scenario(args.scenario) if args.scenario else None
        scenario = check_scenario
        jobs = [_Job(args.sysid, mission=loaded)]

    async with _connection(args) as conn:
        if len(jobs) == 1:
            jobs[0].vehicle = await pick_vehicle(conn, jobs[0].sysid, args.timeout)
        else:
            vehicles = await conn.wait_vehicles([j.sysid for j in jobs], timeout_s=args.timeout)  # type: ignore[misc]
            for job, vehicle in zip(jobs, vehicles, strict=True):
                job.vehicle = vehicle
        # Build and validate every mission before sending anything to anyone.
        for job in jobs:
            vehicle = job.vehicle
            assert vehicle is not None
            if job.uav is not None:
                needs_home = options.altitude_frame == "relative"
                home = (
                    await fetch_home(conn, vehicle)
                    if needs_home or stores_home_as_item0(vehicle.autopilot)
                    else None
                )
                if needs_home and home is None:
                    raise NoVehicleError(
                        f"vehicle {vehicle.sysid} reported no HOME_POSITION within {HOME_TIMEOUT_S:g} s; "
                        "relative altitudes need it (or use --frame amsl)"
                    )
                job.mission = route_to_mission(
                    scenario, routes[job.uav.id], vehicle_home=home, options=options
                )
                subject = f"UAV {job.uav.id}'s mission"
                unit_m = options.unit_for(scenario)
            else:
                home = (
                    await fetch_home(conn, vehicle)
                    if check_scenario is not None or stores_home_as_item0(vehicle.autopilot)
                    else None
                )
                subject = f"mission {args.file}"
                unit_m = options.unit_for(check_scenario) if check_scenario is not None else 1.0
            assert job.mission is not None
            if scenario is not None:
                try:
                    validate_mission(job.mission, scenario, unit_m=unit_m, vehicle_home=home)
                except MissionValidationError as exc:
                    raise MissionValidationError(exc.problems, subject=subject) from None
            job.wire = to_wire(job.mission, vehicle.autopilot, home)
        for job in jobs:
            vehicle = job.vehicle
            assert vehicle is not None and job.wire is not None
            t0 = time.monotonic()
            upload = VerifiedUpload(
                job.wire,
                conn.addressing(vehicle),
                retries=retries,
                skip_first=stores_home_as_item0(vehicle.autopilot),
            )
            await conn.run(upload, vehicle)
            checked = (
                " (final ack lost; confirmed by download)" if upload.verified_by_download else ""
            )
            _say(
                f"vehicle {vehicle.sysid} ({vehicle.autopilot_name}): uploaded {len(job.wire)} mission items "
                f"in {time.monotonic() - t0:.2f} s{checked}"
            )
    return 0


def upload_command(args: argparse.Namespace) -> int:
    return run_cli(lambda: _upload(args))


# -- download / clear ------------------------------------------------------------------------


async def _download(args: argparse.Namespace) -> int:
    mission_format_for(args.output)
    retries = _retries(args)
    async with _connection(args) as conn:
        vehicle = await pick_vehicle(conn, args.sysid, args.timeout)
        items = await conn.run(MissionDownload(conn.addressing(vehicle), retries=retries), vehicle)
        home = (
            None
            if stores_home_as_item0(vehicle.autopilot)
            else await fetch_home(conn, vehicle, 1.5)
        )
        mission = from_wire(items, vehicle.autopilot, home)
        fmt = write_mission_file(args.output, mission, autopilot=vehicle.autopilot)
    _say(
        f"vehicle {vehicle.sysid} ({vehicle.autopilot_name}): downloaded {len(items)} mission items to {args.output} ({fmt})"
    )
    return 0


def download_command(args: argparse.Namespace) -> int:
    return run_cli(lambda: _download(args))


async def _clear(args: argparse.Namespace) -> int:
    retries = _retries(args)
    async with _connection(args) as conn:
        vehicle = await pick_vehicle(conn, args.sysid, args.timeout)
        await conn.run(MissionClear(conn.addressing(vehicle), retries=retries), vehicle)
    _say(f"vehicle {vehicle.sysid} ({vehicle.autopilot_name}): mission cleared")
    return 0


def clear_command(args: argparse.Namespace) -> int:
    return run_cli(lambda: _clear(args))
