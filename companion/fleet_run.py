"""``companion run`` as a function: connect, discover, plan, upload, start, fly with avoidance,
land, report.

:func:`run_fleet` returns the exit code and writes the report once the missions are uploaded
(also when the flight is interrupted, hits its time limit or a vehicle refuses to start). Exit codes: 0 every vehicle reached its goal; 5 the
flight ended (or hit its time limit) with some vehicle short of its goal; 2 bad input (scenario,
options, a vehicle not at its planned start, a mission that breaks the constraints); 3 a vehicle
refused (an upload or a command); 4 no vehicle, no HOME_POSITION, or a vehicle stopped
answering; 130 / 143 interrupted by SIGINT / SIGTERM.

On SIGINT / SIGTERM, and when the time limit passes, the vehicles still flying are stopped as
``on_exit`` says: ``hold`` (default; PX4 Hold / ArduPilot LOITER: nobody watches the obstacles
any more, so nobody flies on), ``land`` (land where they are), or ``continue`` (missions keep
running; only vehicles under the companion's control are put on hold). Then the report is
written and the process exits.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from companion.avoidance import AvoidanceParams, companion_binn
from companion.connection import MavlinkConnection
from companion.fleet_flight import FleetFlight
from companion.fleet_setup import (
    DEFAULT_THREAT_BUFFER,
    FleetSetupError,
    build_missions,
    discover_fleet,
    plan_fleet,
    read_guided_accels,
    read_transponders,
    separation_margin_for,
    start_all,
    upload_all,
)
from companion.flight_log import fleet_report, write_report
from companion.local_frame import LocalFrame
from companion.mission_commands import EXIT_BAD_INPUT, EXIT_TIMEOUT
from companion.mqtt.schema import NAME as _NAME
from companion.mqtt.settings import BrokerSettings
from companion.mqtt.start_barrier import plan_fingerprint
from companion.plan_mission import MissionOptions
from companion.signals import describe, exit_code_for, signals_cancel_task
from companion.vehicle_clock import VehicleClock
from mission.binn import BinnParams
from mission.cli import CommandError
from mission.flight import world_of
from mission.scenario import Scenario, load_scenario

log = logging.getLogger(__name__)

EXIT_OK = 0
EXIT_NOT_REACHED = 5
ON_EXIT_ACTIONS = ("hold", "land", "continue")


@dataclass(frozen=True)
class RunConfig:
    """Everything ``companion run`` needs (see ``companion run --help`` for each option)."""

    connect: tuple[str, ...]
    scenario: str
    algorithm: str = "hho-pd"
    seed: int = 1
    iterations: int | None = None
    unit_m: float | None = None
    vehicles: int | None = None
    avoidance: bool = True
    report: Path | None = None
    tlog_dir: Path | None = None
    obstacle_radius: float | None = None
    timeout_s: float = 10.0
    time_limit_s: float | None = None
    on_exit: str = "hold"
    source_system: int = 245
    range_sensor: bool = True
    threat_buffer: float = DEFAULT_THREAT_BUFFER
    plan_apart: bool = False
    reflections: bool | None = None
    avoid_speed_factor: float = 1.5
    outrun_speed_factor: float = 2.0
    binn: BinnParams = field(default_factory=companion_binn)
    extra_meta: dict[str, Any] = field(default_factory=dict)
    fleet_size: int | None = None
    """UAVs planned together (default: the vehicles found); with ``uavs`` this companion flies
    only some of them (a fleet split between companions)."""
    uavs: tuple[int, ...] | None = None
    """The planned UAV numbers (1-based) this companion flies, in the order of its vehicles'
    system ids (default: all ``fleet_size``)."""
    mqtt: BrokerSettings | None = None
    """Obstacle tracks and fleet state over this broker (:mod:`companion.fleet_mqtt`)."""
    fleet_start_timeout_s: float = 120.0
    """With ``uavs`` and ``mqtt``: the longest wait (wall s) for the other companions' UAVs
    before the common start (:mod:`companion.mqtt.start_barrier`)."""
    mqtt_id: str | None = None
    mqtt_fleet_rate_hz: float = 5.0
    mqtt_connect_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if not self.connect:
            raise ValueError("give at least one --connect URL")
        if self.fleet_size is not None and self.fleet_size < 1:
            raise ValueError(f"--fleet-size must be at least 1, got {self.fleet_size}")
        if self.uavs is not None:
            if self.fleet_size is None:
                raise ValueError("--uavs needs --fleet-size (how many UAVs are planned together)")
            if not self.uavs or len(set(self.uavs)) != len(self.uavs):
                raise ValueError(f"--uavs must name distinct UAVs, got {list(self.uavs)}")
            bad = [u for u in self.uavs if not 1 <= u <= self.fleet_size]
            if bad:
                raise ValueError(
                    f"--uavs {bad[0]} is not in 1..{self.fleet_size} (the --fleet-size)"
                )
            if self.vehicles is not None and self.vehicles != len(self.uavs):
                raise ValueError(
                    f"--vehicles {self.vehicles} differs from the {len(self.uavs)} UAVs of --uavs"
                )
        for option, factor in (
            ("--avoid-speed-factor", self.avoid_speed_factor),
            ("--outrun-speed-factor", self.outrun_speed_factor),
        ):
            if not (math.isfinite(factor) and factor > 0):
                raise ValueError(f"{option} must be positive, got {factor}")
        if not (math.isfinite(self.fleet_start_timeout_s) and self.fleet_start_timeout_s > 0):
            raise ValueError(
                f"--fleet-start-timeout-s must be positive, got {self.fleet_start_timeout_s}"
            )
        if self.mqtt is None and self.mqtt_id is not None:
            raise ValueError("--mqtt-id needs --mqtt")
        if self.mqtt_id is not None and not _NAME.fullmatch(self.mqtt_id):
            raise ValueError(
                f"--mqtt-id must be 1-32 of letters, digits, '_', '.', '-', got {self.mqtt_id!r}"
            )
        if not (math.isfinite(self.mqtt_fleet_rate_hz) and 0 < self.mqtt_fleet_rate_hz <= 100):
            raise ValueError(
                f"--mqtt-fleet-rate-hz must be in (0, 100], got {self.mqtt_fleet_rate_hz}"
            )
        if self.on_exit not in ON_EXIT_ACTIONS:
            raise ValueError(f"--on-exit must be one of {ON_EXIT_ACTIONS}, got {self.on_exit!r}")
        if not (math.isfinite(self.threat_buffer) and self.threat_buffer >= 0):
            raise ValueError(f"--threat-buffer must be >= 0, got {self.threat_buffer}")
        for name in ("unit_m", "obstacle_radius", "time_limit_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"--{name.replace('_', '-')} must be a positive number, got {v}")
        if not self.timeout_s > 0:
            raise ValueError(f"--timeout must be positive, got {self.timeout_s}")
        if self.vehicles is not None and self.vehicles < 1:
            raise ValueError(f"--vehicles must be at least 1, got {self.vehicles}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")


def default_obstacle_radius(scenario: Scenario) -> float:
    """ADS-B reports carry no size: the largest obstacle radius of the scenario (units), or 1."""
    return max((o.radius for o in scenario.obstacles), default=1.0)


def _say(text: str) -> None:
    print(text, file=sys.stdout, flush=True)


async def run_fleet(
    config: RunConfig,
    *,
    say: Callable[[str], None] = _say,
    signals: list[int] | None = None,
) -> int:
    """Fly the fleet (module docstring); returns the exit code. ``signals`` collects the
    signal that interrupted the run (set by :func:`run_command`)."""
    scenario = load_scenario(config.scenario)
    options = MissionOptions(unit_m=config.unit_m)
    unit_m = options.unit_for(scenario)
    frame = LocalFrame.of(scenario, unit_m)
    radius = config.obstacle_radius or default_obstacle_radius(scenario)
    wall0 = time.monotonic()
    meta: dict[str, Any] = {
        "scenario": scenario.name,
        "scenario_ref": config.scenario,
        "algorithm": config.algorithm,
        "seed": config.seed,
        "avoidance": config.avoidance,
        "obstacle_radius": radius,
        "threat_buffer": config.threat_buffer,
        "plan_apart": config.plan_apart,
        **config.extra_meta,
    }
    clock = VehicleClock()
    async with contextlib.AsyncExitStack() as stack:
        mqtt = None
        if config.mqtt is not None:
            mqtt = await _connect_mqtt(config, scenario, unit_m, clock, say)
            stack.push_async_exit(mqtt)
        conn = await stack.enter_async_context(
            MavlinkConnection(
                list(config.connect), source_system=config.source_system, tlog_dir=config.tlog_dir
            )
        )
        count = len(config.uavs) if config.uavs is not None else config.vehicles
        vehicles = await discover_fleet(conn, count=count, timeout_s=config.timeout_s)
        names = ", ".join(f"{v.sysid} ({v.autopilot_name})" for v in vehicles)
        say(f"companion: {len(vehicles)} vehicle(s): {names}")
        # Read while the fleet is planned.
        transponders = asyncio.ensure_future(read_transponders(conn, vehicles))
        accels = asyncio.ensure_future(read_guided_accels(conn, vehicles))
        stack.callback(transponders.cancel)
        stack.callback(accels.cancel)
        fleet_size = config.fleet_size or len(vehicles)
        flying = config.uavs or tuple(range(1, fleet_size + 1))
        if len(flying) != len(vehicles):
            raise FleetSetupError(
                f"found {len(vehicles)} vehicle(s) for the {len(flying)} planned UAV(s) "
                f"{list(flying)} of a fleet of {fleet_size}: use --vehicles, --fleet-size, --uavs"
            )
        flown_scenario = scenario.with_uav_count(fleet_size)
        params = AvoidanceParams(
            speed=flown_scenario.uavs.speed,
            separation=flown_scenario.uavs.separation,
            binn=config.binn,
            enabled=config.avoidance,
            avoid_speed_factor=config.avoid_speed_factor,
            outrun_speed_factor=config.outrun_speed_factor,
        )
        t0 = time.monotonic()
        # --plan-apart: plan the pairs as far apart as the local steps keep two vehicles
        # (separation + uav_avoid_margin) or the take-off and landing rings allow; without it
        # a plan's closest pairs (at the separation) start episodes as soon as both fly it.
        fleet_plan = await plan_fleet(
            scenario,
            fleet_size,
            algorithm=config.algorithm,
            seed=config.seed,
            iterations=config.iterations,
            threat_buffer=config.threat_buffer,
            separation_margin=separation_margin_for(flown_scenario, params.uav_avoid_margin)
            if config.plan_apart
            else 0.0,
        )
        meta["planning"] = {
            "wall_time_s": round(time.monotonic() - t0, 3),
            "feasible": fleet_plan.feasible,
            "planned_separation": fleet_plan.scenario.uavs.separation,
            "min_separation": fleet_plan.min_separation
            if math.isfinite(fleet_plan.min_separation)
            else None,
            "fleet_size": fleet_size,
            "uavs": list(flying),
        }
        say(
            f"companion: planned {len(fleet_plan.uavs)} UAV(s) with {config.algorithm} "
            f"in {time.monotonic() - t0:.1f} s (feasible: {fleet_plan.feasible}; "
            f"{fleet_plan.scenario.uavs.separation:.2f} units apart)"
            + (f"; flying UAV(s) {', '.join(map(str, flying))}" if config.uavs else "")
        )
        fingerprint = plan_fingerprint(
            [u.waypoints for u in fleet_plan.uavs], [u.departure_s for u in fleet_plan.uavs]
        )
        meta["planning"]["fingerprint"] = fingerprint
        by_id = {u.id: u for u in fleet_plan.uavs}
        fleet_plan = replace(fleet_plan, uavs=[by_id[u] for u in flying])
        missions = await build_missions(
            conn, vehicles, fleet_plan, options, scenario=flown_scenario
        )
        await upload_all(conn, vehicles, missions)
        say(f"companion: uploaded {sum(len(m.wire) for m in missions)} mission items")
        if mqtt is not None and config.uavs is not None:
            meta["fleet_start"] = await _common_start(
                mqtt, config, fingerprint=fingerprint, fleet_size=fleet_size, say=say
            )
        reflect = (
            config.reflections
            if config.reflections is not None
            else any(o.motion == "sweep" for o in flown_scenario.obstacles)
        )
        meta["reflections"] = reflect
        params = _with_vehicle_accel(params, await accels, unit_m, meta, say)
        flight = FleetFlight(
            conn,
            vehicles,
            missions,
            frame=frame,
            params=params,
            world=world_of(flown_scenario),
            obstacle_radius=radius,
            clock=clock,
            use_range_sensor=config.range_sensor,
            reflect_in=flown_scenario.space if reflect else None,
        )
        meta["accel_per_speed"]["value"] = round(flight.params.accel_per_speed, 4)  # as flown
        addresses = await transponders
        for sysid, address in addresses.items():
            flight.transponders.set_address(sysid, address)
        if addresses:
            say(
                "companion: ADS-B of the fleet's transponders ignored: "
                + ", ".join(f"{s} {a:06X}" for s, a in sorted(addresses.items()))
            )
        if mqtt is not None:
            mqtt.attach(flight)
        exit_code = EXIT_NOT_REACHED
        completed = False
        try:
            async with flight:
                await start_all(conn, vehicles, missions)
                start_s = flight.clock.now()
                say(f"companion: missions started at vehicle time {start_s:.1f} s")
                limit = config.time_limit_s or _time_limit(missions, params.speed)
                completed = await flight.wait(time_limit_s=start_s + limit)
                if not completed:
                    await flight.stop_vehicles(config.on_exit)
        except asyncio.CancelledError:
            meta["interrupted"] = True
            exit_code = exit_code_for(signals)
            with contextlib.suppress(BaseException):
                await asyncio.shield(flight.stop_vehicles(config.on_exit))
            raise
        finally:
            meta.setdefault("interrupted", False)
            meta["wall_time_s"] = round(time.monotonic() - wall0, 3)
            goal_radius = params.goal_radius
            report = fleet_report(flight, meta=meta, goal_radius=goal_radius)
            if not meta["interrupted"]:
                all_reached = all(v["reached_goal"] for v in report["vehicles"])
                exit_code = EXIT_OK if completed and all_reached else EXIT_NOT_REACHED
            if mqtt is not None:
                mqtt.detach()
                report["mqtt"] = mqtt.report()
            report["exit_code"] = exit_code
            report["outcome"] = _outcome(report, completed)
            if config.report is not None:
                write_report(config.report, report)
            _summary(report, say)
    return exit_code


async def _common_start(
    mqtt: Any, config: RunConfig, *, fingerprint: str, fleet_size: int, say: Callable[[str], None]
) -> dict[str, Any]:
    """Wait over the broker until every UAV of the split fleet is uploaded, then until the
    agreed start (:mod:`companion.mqtt.start_barrier`); returns the report's ``fleet_start``.

    Raises:
        CommandError: the companions disagree (exit 2) or the fleet is incomplete in time
            (exit 4); no vehicle is armed yet.
    """
    from companion.mqtt.start_barrier import FleetStartConflict, FleetStartError

    assert config.uavs is not None
    say(
        f"companion: UAV(s) {', '.join(map(str, config.uavs))} ready; waiting for the rest of "
        f"the fleet of {fleet_size} (plan {fingerprint})"
    )
    asked = time.time()
    try:
        start = await mqtt.start_barrier.wait(
            plan=fingerprint,
            fleet_size=fleet_size,
            uavs=config.uavs,
            timeout_s=config.fleet_start_timeout_s,
        )
    except FleetStartError as exc:
        code = EXIT_BAD_INPUT if isinstance(exc, FleetStartConflict) else EXIT_TIMEOUT
        raise CommandError(str(exc), code) from None
    lag = time.time() - start
    say(f"companion: fleet complete; common start after {start - asked:.2f} s of waiting")
    return {"start_unix": start, "waited_s": round(start - asked, 3), "late_s": round(lag, 4)}


async def _connect_mqtt(
    config: RunConfig,
    scenario: Scenario,
    unit_m: float,
    clock: VehicleClock,
    say: Callable[[str], None],
):
    """Connect to the broker before anything else (bounded): a refused login, a failed TLS
    handshake or an unreachable broker stop the run with one line before any vehicle is
    touched. Returns the entered :class:`~companion.fleet_mqtt.FleetMqtt`."""
    import os

    from companion.fleet_mqtt import FleetMqtt
    from companion.mqtt import BrokerError, BrokerUnavailableError

    assert config.mqtt is not None
    mqtt = FleetMqtt.for_scenario(
        config.mqtt,
        companion_id=config.mqtt_id or f"companion-{os.getpid()}",
        scenario=scenario,
        unit_m=unit_m,
        clock=clock,
        fleet_rate_hz=config.mqtt_fleet_rate_hz,
        connect_timeout_s=config.mqtt_connect_timeout_s,
    )
    try:
        await mqtt.__aenter__()
    except BrokerError as exc:
        code = EXIT_TIMEOUT if isinstance(exc, BrokerUnavailableError) else EXIT_BAD_INPUT
        raise CommandError(str(exc), code) from None
    say(
        f"companion: MQTT broker {config.mqtt.display_url} connected as "
        f"{mqtt.telemetry.companion_id}"
    )
    return mqtt


def _with_vehicle_accel(
    params: AvoidanceParams,
    accels_m_s2: dict[int, float],
    unit_m: float,
    meta: dict[str, Any],
    say: Callable[[str], None],
) -> AvoidanceParams:
    """``params`` with ``accel_per_speed`` from the slowest-turning vehicle's acceleration
    (m/s^2, :func:`~companion.fleet_setup.read_guided_accels`), if any was read; the report's
    ``accel_per_speed`` {``value``, ``source``} says which."""
    if not accels_m_s2:
        meta["accel_per_speed"] = {"value": params.accel_per_speed, "source": "default"}
        return params
    sysid = min(accels_m_s2, key=accels_m_s2.__getitem__)
    value = accels_m_s2[sysid] / (params.speed * unit_m)
    source = f"WPNAV_ACCEL of vehicle {sysid} ({accels_m_s2[sysid]:g} m/s^2)"
    meta["accel_per_speed"] = {"value": value, "source": source}
    say(f"companion: escapes judged at {value:.2f} cruise speeds per second ({source})")
    return replace(params, accel_per_speed=value)


def _time_limit(missions, speed: float) -> float:
    """Default flight time limit (vehicle s): twice the slowest planned flight plus two
    minutes (as :mod:`mission.flight`)."""
    longest = 0.0
    for m in missions:
        legs = math.fsum(
            float(((m.route[i + 1] - m.route[i]) ** 2).sum()) ** 0.5
            for i in range(len(m.route) - 1)
        )
        longest = max(longest, m.departure_s + legs / speed)
    return 2.0 * longest + 120.0


def _outcome(report: dict[str, Any], completed: bool) -> str:
    if report.get("interrupted"):
        return "interrupted"
    if not completed:
        return "time limit"
    reached = sum(v["reached_goal"] for v in report["vehicles"])
    return f"{reached} of {len(report['vehicles'])} reached their goals"


def _summary(report: dict[str, Any], say: Callable[[str], None]) -> None:
    for v in report["vehicles"]:
        eps = v["avoidance_episodes"]
        say(
            f"companion: vehicle {v['sysid']}: {'reached its goal' if v['reached_goal'] else 'did NOT reach its goal'}, "
            f"{v['distance_m']:.1f} m flown, {len(eps)} avoidance episode(s), "
            f"{v['setpoints_sent']} setpoints"
        )
    say(f"companion: {report['outcome']} (exit {report['exit_code']})")


def run_command(make: Callable[[list[int]], Any]) -> int:
    """Run ``make(signals)`` (a coroutine factory) with SIGINT and SIGTERM cancelling it; the
    signal is appended to ``signals`` first. Expected failures become :class:`CommandError`
    with their exit code (:func:`companion.mission_cli.run_cli` maps them)."""
    from companion.fleet_setup import FleetSetupError
    from companion.mission_cli import run_cli

    received: list[int] = []

    async def main() -> int:
        try:
            with signals_cancel_task(received):
                return await make(received)
        except asyncio.CancelledError:
            code = exit_code_for(received)
            raise CommandError(describe(code), code, is_error=False) from None
        except (FleetSetupError, ValueError) as exc:
            if isinstance(exc, CommandError):
                raise
            raise CommandError(str(exc), EXIT_BAD_INPUT) from None

    return run_cli(main)
