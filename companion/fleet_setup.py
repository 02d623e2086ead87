"""Before a fleet flies: discover the vehicles, plan them together, build, check and upload every
mission, then start them all.

- **Discovery.** After the first vehicle is heard, the companion listens ``settle_s`` more (or
  until ``count`` vehicles answer, when given). The k-th smallest system id flies planned UAV k
  (so sysid k flies UAV k when the ids are 1..N, as the emulator numbers them).
- **Planning.** All N vehicles are planned together by :func:`mission.planning.plan` (prioritized
  space-time planning keeps the separation), in a worker thread so the link stays serviced.
  The threat zones are inflated by ``threat_buffer`` units for planning (and for the resampling
  of the routes), while the missions are validated against the true ones: the planner's
  routes may graze a threat hemisphere (its constraint is only ``> 0``), and an autopilot cuts
  corners by up to its acceptance radius and tracks its legs with some error.
- **Checks before anything is sent.** Each vehicle must stand below its planned take-off point
  (within ``start_tolerance_m`` horizontally) and report a HOME_POSITION; every mission is
  converted (:func:`companion.plan_mission.route_to_mission`) and validated
  (:func:`companion.plan_mission.validate_mission`) before the first upload starts.
- **Start.** :func:`companion.protocols.modes.start_mission` for every vehicle at once: PX4 arm and
  MISSION; ArduPilot GUIDED, arm, take-off to the route's start height, AUTO.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.distance import pdist

from companion.connection import MavlinkConnection, NoVehicleError
from companion.dialect import mavlink
from companion.items import GeoPoint, MissionItem, stores_home_as_item0, to_wire
from companion.local_frame import LocalFrame
from companion.mission_cli import fetch_home
from companion.plan_mission import (
    MissionOptions,
    MissionValidationError,
    planned_route,
    route_to_mission,
    validate_mission,
)
from companion.protocols.base import ProtocolError
from companion.protocols.mission import MissionUpload
from companion.protocols.modes import start_mission
from companion.protocols.params import ParamRead
from companion.vehicle import Vehicle
from mission.fleet import landing_points, spawn_points
from mission.planning import Plan, UavPlan, plan
from mission.scenario import Scenario, UavSpec

TAKEOFF_ITEMS = 2
"""Mission items before the first waypoint: take-off and the speed change."""


class FleetSetupError(ValueError):
    """The vehicles cannot fly the plan as they stand (wrong place, no home, ...)."""


@dataclass(frozen=True, eq=False)
class VehicleMission:
    """What one vehicle flies: planned UAV ``uav_id``'s ``route`` (M, 3) ENU units (take-off
    point first, goal last; the autopilot flies straight legs between them), the ``wire`` items
    uploaded, its reported ``home`` and the plan's dense ``trajectory``."""

    sysid: int
    uav_id: int
    autopilot: int
    route: np.ndarray
    wire: tuple[MissionItem, ...]
    home: GeoPoint
    takeoff_alt_m: float
    trajectory: np.ndarray
    departure_s: float

    @property
    def first_waypoint_seq(self) -> int:
        """Wire sequence number of route vertex 1 (ArduPilot's home item 0 shifts it by one)."""
        return TAKEOFF_ITEMS + (1 if stores_home_as_item0(self.autopilot) else 0)

    def resume_seq(self, vertex: int) -> int:
        """Wire sequence number of the waypoint at route vertex ``vertex`` (>= 1)."""
        if not 1 <= vertex < len(self.route):
            raise ValueError(f"route vertex must be in 1..{len(self.route) - 1}, got {vertex}")
        return self.first_waypoint_seq + vertex - 1

    @property
    def goal(self) -> np.ndarray:
        return self.route[-1]


async def discover_fleet(
    conn: MavlinkConnection,
    *,
    count: int | None,
    timeout_s: float,
    settle_s: float = 1.5,
) -> list[Vehicle]:
    """The vehicles to fly, by system id; see the module docstring. ``NoVehicleError`` when none
    (or fewer than ``count``) answer within ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    await conn.wait_vehicle(timeout_s=timeout_s)
    seen = 0
    quiet_until = loop.time() + settle_s
    while True:
        heard = sorted(s for s, v in conn.vehicles.items() if v.connected)
        if count is not None and len(heard) >= count:
            break
        if len(heard) != seen:
            seen = len(heard)
            quiet_until = loop.time() + settle_s
        now = loop.time()
        if count is None and now >= quiet_until:
            break
        if now >= deadline:
            if count is not None:
                raise NoVehicleError(
                    f"only {len(heard)} of {count} vehicles answered within {timeout_s:g} s "
                    f"(heard: {', '.join(map(str, heard)) or 'none'}; {conn.link_summary()})"
                )
            break
        await asyncio.sleep(0.05)
    vehicles = [conn.vehicles[s] for s in sorted(conn.vehicles) if conn.vehicles[s].connected]
    return vehicles[:count] if count is not None else vehicles


DEFAULT_THREAT_BUFFER = 1.0
"""Units added to every threat radius for planning (the emulator's acceptance radius)."""


def planning_scenario(
    scenario: Scenario, threat_buffer: float, separation_margin: float = 0.0
) -> Scenario:
    """``scenario`` with every threat radius grown by ``threat_buffer`` units, but never so
    much that a UAV's start or goal falls inside it, and the separation the plan keeps grown by
    ``separation_margin`` units, its take-off and landing points where they were (the rings
    :func:`mission.fleet.spawn_points` spreads by the separation, pinned, since the vehicles
    are already standing there)."""
    for name, value in (("threat_buffer", threat_buffer), ("separation_margin", separation_margin)):
        if value < 0 or not np.isfinite(value):
            raise ValueError(f"{name} must be >= 0, got {value!r}")
    starts, goals = spawn_points(scenario), landing_points(scenario)
    if separation_margin > 0:
        u = scenario.uavs
        pinned = UavSpec(
            u.count,
            tuple(map(tuple, starts.tolist())),
            tuple(map(tuple, goals.tolist())),
            u.separation + separation_margin,
            u.speed,
        )
        scenario = replace(scenario, uavs=pinned)
    if threat_buffer == 0 or not scenario.threats:
        return scenario
    ends = np.vstack([starts, goals])
    grown = []
    for t in scenario.threats:
        room = float(np.linalg.norm(ends - np.asarray(t.center), axis=1).min()) - t.radius
        grown.append(replace(t, radius=t.radius + max(min(threat_buffer, 0.9 * room), 0.0)))
    return replace(scenario, threats=tuple(grown))


ENDPOINT_ROOM = 0.97
"""Fraction of the distance between the closest two take-off (or landing) points that the
planned separation may take up: the planner wants its separation strictly kept."""


def separation_margin_for(scenario: Scenario, wanted: float) -> float:
    """The separation margin (units) to plan ``scenario``'s fleet with: ``wanted``, or less when
    the take-off and landing points are closer than the separation plus ``wanted`` (their
    closest pair's distance times :data:`ENDPOINT_ROOM`, less the separation; never below 0).
    0 for a single UAV: nothing to keep apart."""
    if scenario.uavs.count < 2:
        return 0.0
    closest = min(float(pdist(p).min()) for p in (spawn_points(scenario), landing_points(scenario)))
    room = ENDPOINT_ROOM * closest - scenario.uavs.separation
    return max(min(wanted, room), 0.0)


async def plan_fleet(
    scenario: Scenario,
    count: int,
    *,
    algorithm: str,
    seed: int,
    iterations: int | None = None,
    threat_buffer: float = DEFAULT_THREAT_BUFFER,
    separation_margin: float = 0.0,
) -> Plan:
    """:func:`mission.planning.plan` for ``count`` UAVs around threats grown by
    ``threat_buffer`` units, apart by the separation plus ``separation_margin`` units
    (:func:`planning_scenario`), in a worker thread. The margin is a preference: when no
    feasible plan keeps it, the fleet is planned again at the separation itself and that plan
    is returned if it is feasible. The plan's ``scenario`` is the one planned in (its
    ``uavs.separation`` tells which)."""
    fleet = scenario.with_uav_count(count)

    def planned(margin: float) -> Plan:
        grown = planning_scenario(fleet, threat_buffer, margin)
        return plan(grown, algorithm=algorithm, seed=seed, iterations=iterations)

    result = await asyncio.to_thread(planned, separation_margin)
    if result.feasible or separation_margin == 0:
        return result
    fallback = await asyncio.to_thread(planned, 0.0)
    return fallback if fallback.feasible else result


async def current_position(
    conn: MavlinkConnection, vehicle: Vehicle, frame: LocalFrame, timeout_s: float = 5.0
) -> np.ndarray:
    """The vehicle's ENU position (units) from its next GLOBAL_POSITION_INT."""
    msg = vehicle.latest.get("GLOBAL_POSITION_INT")
    if msg is None:
        try:
            msg = await conn.wait_message(
                "GLOBAL_POSITION_INT", sysid=vehicle.sysid, timeout_s=timeout_s
            )
        except TimeoutError:
            raise NoVehicleError(
                f"vehicle {vehicle.sysid} sent no GLOBAL_POSITION_INT within {timeout_s:g} s"
            ) from None
    return frame.to_enu(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)


async def build_missions(
    conn: MavlinkConnection,
    vehicles: Sequence[Vehicle],
    fleet_plan: Plan,
    options: MissionOptions,
    *,
    scenario: Scenario,
    start_tolerance_m: float = 5.0,
) -> list[VehicleMission]:
    """Every vehicle's mission, its route resampled in the plan's scenario and validated against
    ``scenario`` (the true one); raises :class:`FleetSetupError` or
    :class:`MissionValidationError` before anything is uploaded."""
    unit_m = options.unit_for(scenario)
    frame = LocalFrame.of(scenario, unit_m)
    out = []
    problems = []
    for vehicle, uav in zip(vehicles, fleet_plan.uavs, strict=True):
        here = await current_position(conn, vehicle, frame)
        start = np.asarray(uav.waypoints[0], dtype=float)
        off_m = float(np.linalg.norm(here[:2] - start[:2])) * unit_m
        if off_m > start_tolerance_m:
            problems.append(
                f"vehicle {vehicle.sysid} stands {off_m:.1f} m from the take-off point of planned "
                f"UAV {uav.id} (ENU {start[0]:.2f}, {start[1]:.2f}); it must start there"
            )
            continue
        home = await fetch_home(conn, vehicle)
        if home is None:
            raise NoVehicleError(f"vehicle {vehicle.sysid} reported no HOME_POSITION")
        out.append(
            _vehicle_mission(fleet_plan.scenario, scenario, vehicle, uav, home, options, frame)
        )
    if problems:
        raise FleetSetupError("; ".join(problems))
    return out


def _vehicle_mission(
    route_scenario: Scenario,
    scenario: Scenario,
    vehicle: Vehicle,
    uav: UavPlan,
    home: GeoPoint,
    options: MissionOptions,
    frame: LocalFrame,
) -> VehicleMission:
    route = planned_route(route_scenario, uav, options)
    mission = route_to_mission(scenario, route, vehicle_home=home, options=options)
    try:
        validate_mission(mission, scenario, unit_m=frame.unit_m, vehicle_home=home)
    except MissionValidationError as exc:
        raise MissionValidationError(exc.problems, subject=f"UAV {uav.id}'s mission") from None
    takeoff_alt_m = float(frame.to_geodetic(route[0])[2]) - home.alt_m
    return VehicleMission(
        sysid=vehicle.sysid,
        uav_id=uav.id,
        autopilot=vehicle.autopilot,
        route=np.asarray(route, dtype=float),
        wire=tuple(to_wire(mission, vehicle.autopilot, home)),
        home=home,
        takeoff_alt_m=max(takeoff_alt_m, 1.0),
        trajectory=np.asarray(uav.trajectory, dtype=float),
        departure_s=float(uav.departure_s),
    )


TRANSPONDER_PARAM = "ADSB_ICAO_ID"
"""The parameter that holds a vehicle's ADS-B Out address, on PX4 and ArduPilot alike."""
GUIDED_ACCEL_PARAM = "WPNAV_ACCEL"
"""ArduPilot Copter: the horizontal acceleration (cm/s^2) GUIDED flies position targets with."""


async def read_param(
    conn: MavlinkConnection, vehicle: Vehicle, name: str, *, timeout_s: float = 1.0
) -> float | None:
    """Parameter ``name`` of ``vehicle``, or None when it does not answer three requests
    ``timeout_s`` apart (PX4 and ArduPilot do not answer for a parameter they lack)."""
    read = ParamRead(
        name,
        conn.addressing(vehicle),
        bytewise=vehicle.autopilot == mavlink.MAV_AUTOPILOT_PX4,
        timeout_s=timeout_s,
        retries=2,
    )
    try:
        return await conn.run(read, vehicle)
    except ProtocolError:
        return None


async def read_transponders(
    conn: MavlinkConnection, vehicles: Sequence[Vehicle], *, timeout_s: float = 1.0
) -> dict[int, int]:
    """Every vehicle's ADS-B Out address (``ADSB_ICAO_ID``) by system id, all read at once.
    A vehicle without the parameter, or with no valid address in it (0, -1, more than 24
    bits), has none."""
    found = await asyncio.gather(
        *(read_param(conn, v, TRANSPONDER_PARAM, timeout_s=timeout_s) for v in vehicles)
    )
    return {
        v.sysid: int(a) for v, a in zip(vehicles, found, strict=True) if a and 0 < a <= 0xFFFFFF
    }


async def read_guided_accels(
    conn: MavlinkConnection, vehicles: Sequence[Vehicle], *, timeout_s: float = 1.0
) -> dict[int, float]:
    """The horizontal acceleration (m/s^2) of every ArduPilot vehicle in GUIDED
    (``WPNAV_ACCEL``) by system id. PX4 has no such limit for OFFBOARD position setpoints (its
    MPC_ACC_HOR shapes the trajectories of its own modes; offboard setpoints go straight to
    the position controller), so PX4 vehicles are not asked."""
    ardupilot = [v for v in vehicles if v.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA]
    found = await asyncio.gather(
        *(read_param(conn, v, GUIDED_ACCEL_PARAM, timeout_s=timeout_s) for v in ardupilot)
    )
    return {v.sysid: a / 100.0 for v, a in zip(ardupilot, found, strict=True) if a and a > 0}


async def upload_all(
    conn: MavlinkConnection, vehicles: Sequence[Vehicle], missions: Sequence[VehicleMission]
) -> None:
    """Upload every mission at once; the first failure raises (typed, see MissionUpload)."""
    await asyncio.gather(
        *(
            conn.run(MissionUpload(list(m.wire), conn.addressing(v)), v)
            for v, m in zip(vehicles, missions, strict=True)
        )
    )


async def start_all(
    conn: MavlinkConnection, vehicles: Sequence[Vehicle], missions: Sequence[VehicleMission]
) -> None:
    """Arm and start every mission at once (see the module docstring)."""
    await asyncio.gather(
        *(
            conn.run(
                start_mission(v.autopilot, conn.addressing(v), takeoff_alt_m=m.takeoff_alt_m), v
            )
            for v, m in zip(vehicles, missions, strict=True)
        )
    )
