"""Plans become missions: ENU routes to MAVLink items, and validation before any upload.

A planned UAV's route (see :func:`companion.route.resample_route`) becomes:

====  ========================  ==============================================================
0     ``MAV_CMD_NAV_TAKEOFF``   at the start, climbing to the start's altitude
1     ``MAV_CMD_DO_CHANGE_SPEED`` ground speed = scenario speed x ``unit_m`` (m/s)
2..   ``MAV_CMD_NAV_WAYPOINT``  every further route point, the goal last
last  ``MAV_CMD_NAV_LAND``      at the goal
====  ========================  ==============================================================

Positions go from scenario ENU (units) to WGS84 about the scenario's home with
:mod:`mission.geo` (times ``unit_m``, overridable to fly a scenario scaled). Altitudes are, by
``altitude_frame``: ``"relative"`` (default, ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT``) metres above
the vehicle's home as its HOME_POSITION reports it; ``"amsl"`` (``MAV_FRAME_GLOBAL_INT``); or
``"terrain"`` (``MAV_FRAME_GLOBAL_TERRAIN_ALT_INT``) metres above the scenario's terrain.

:func:`validate_mission` converts the items actually to be uploaded back to ENU and checks that
every positional item and every straight leg between them lies inside the space, keeps the
clearance above the terrain and stays out of every threat hemisphere (the climb after take-off
and the descent to land are checked against threats and the space only). Any violation raises
:class:`MissionValidationError` listing all of them; callers upload nothing then.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.dialect import mavlink
from companion.items import GeoPoint, Mission, MissionItem
from companion.route import check_legs, resample_route
from mission.geo import enu_to_geodetic, geodetic_to_enu
from mission.planning import UavPlan
from mission.scenario import Scenario

ALTITUDE_FRAMES = {
    "relative": mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    "amsl": mavlink.MAV_FRAME_GLOBAL_INT,
    "terrain": mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
MAX_PROBLEMS_SHOWN = 5
"""Problems spelled out in a MissionValidationError's message (all are in ``problems``)."""
DEVIATION_FRACTION_OF_SEPARATION = 0.25
"""Default ``max_deviation``: a quarter of the UAV separation R2."""


class MissionValidationError(ValueError):
    """A mission breaks the scenario's constraints; ``problems`` lists every violation."""

    def __init__(self, problems: list[str], *, subject: str = "mission") -> None:
        self.problems = list(problems)
        n = len(self.problems)
        head = f"{subject} refused before upload: {n} problem{'s' if n != 1 else ''}"
        shown = "; ".join(self.problems[:MAX_PROBLEMS_SHOWN])
        more = f"; and {n - MAX_PROBLEMS_SHOWN} more" if n > MAX_PROBLEMS_SHOWN else ""
        super().__init__(f"{head}: {shown}{more}")


@dataclass(frozen=True)
class MissionOptions:
    """How to turn a plan into items. ``unit_m``/``speed_m_s``/``max_deviation`` default to
    the scenario's ``unit_m``, ``speed * unit_m`` and a quarter of its separation (units)."""

    unit_m: float | None = None
    altitude_frame: str = "relative"
    speed_m_s: float | None = None
    max_deviation: float | None = None
    resample: bool = True

    def __post_init__(self) -> None:
        if self.altitude_frame not in ALTITUDE_FRAMES:
            raise ValueError(
                f"altitude_frame must be one of {list(ALTITUDE_FRAMES)}, got {self.altitude_frame!r}"
            )
        for name in ("unit_m", "speed_m_s", "max_deviation"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v}")

    def unit_for(self, scenario: Scenario) -> float:
        return self.unit_m if self.unit_m is not None else scenario.unit_m


@dataclass(frozen=True)
class ItemPosition:
    """A positional mission item in scenario ENU: its index in the mission, its kind
    (``"takeoff"``, ``"waypoint"``, ``"land"``) and where it is."""

    index: int
    kind: str
    enu: np.ndarray


def planned_route(
    scenario: Scenario, uav: UavPlan, options: MissionOptions = MissionOptions()
) -> np.ndarray:
    """The ENU route (units) to fly for ``uav``: its waypoints, resampled against the
    scenario's constraints along its trajectory (see :mod:`companion.route`)."""
    if not options.resample:
        return np.asarray(uav.waypoints, dtype=float).copy()
    dev = options.max_deviation
    if dev is None:
        dev = DEVIATION_FRACTION_OF_SEPARATION * scenario.uavs.separation
    return resample_route(scenario, uav.waypoints, uav.trajectory, max_deviation=dev)


def _altitudes(
    scenario: Scenario,
    enu: np.ndarray,
    lla: np.ndarray,
    frame: str,
    home_alt_m: float | None,
    unit_m: float,
) -> np.ndarray:
    if frame == "amsl":
        return lla[:, 2]
    if frame == "terrain":
        ground = scenario.terrain_model().height(enu[:, 0], enu[:, 1])
        return (enu[:, 2] - ground) * unit_m
    if home_alt_m is None:
        raise ValueError("relative altitudes need the vehicle's home altitude (HOME_POSITION)")
    return lla[:, 2] - home_alt_m


def route_to_mission(
    scenario: Scenario,
    route: np.ndarray,
    *,
    vehicle_home: GeoPoint | None,
    options: MissionOptions = MissionOptions(),
) -> Mission:
    """Items for ``route`` ``(n >= 2, 3)`` (ENU units): take-off at ``route[0]``, speed,
    waypoints ``route[1:]``, land at ``route[-1]`` (see the module docstring). Relative
    altitudes are above ``vehicle_home``, or above the ground below the start when it is None;
    that home becomes the mission's planned home."""
    enu = np.asarray(route, dtype=float)
    if enu.ndim != 2 or enu.shape[1] != 3 or len(enu) < 2:
        raise ValueError(f"route must be an (n >= 2, 3) array, got shape {enu.shape}")
    unit_m = options.unit_for(scenario)
    frame_name = options.altitude_frame
    frame = ALTITUDE_FRAMES[frame_name]
    home = vehicle_home if vehicle_home is not None else ground_home(scenario, enu[0], unit_m)
    home_alt = home.alt_m
    lla = enu_to_geodetic(enu, scenario.home, unit_m)
    alt = _altitudes(scenario, enu, lla, frame_name, home_alt, unit_m)
    goal_ground = enu[-1].copy()
    goal_ground[2] = float(scenario.terrain_model().height(goal_ground[0], goal_ground[1]))
    goal_lla = enu_to_geodetic(goal_ground[None, :], scenario.home, unit_m)
    land_alt = float(
        _altitudes(scenario, goal_ground[None, :], goal_lla, frame_name, home_alt, unit_m)[0]
    )
    lat_e7 = np.round(lla[:, 0] * 1e7).astype(np.int64)
    lon_e7 = np.round(lla[:, 1] * 1e7).astype(np.int64)
    nan = float("nan")
    speed = options.speed_m_s if options.speed_m_s is not None else scenario.uavs.speed * unit_m
    items = [
        MissionItem(
            mavlink.MAV_CMD_NAV_TAKEOFF,
            frame,
            0.0,
            0.0,
            0.0,
            nan,
            int(lat_e7[0]),
            int(lon_e7[0]),
            float(alt[0]),
        ),
        MissionItem(
            mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_FRAME_MISSION, 1.0, speed, -1.0, 0.0
        ),
    ]
    items += [
        MissionItem(
            mavlink.MAV_CMD_NAV_WAYPOINT, frame, 0.0, 0.0, 0.0, nan, int(la), int(lo), float(z)
        )
        for la, lo, z in zip(lat_e7[1:], lon_e7[1:], alt[1:], strict=True)
    ]
    items.append(
        MissionItem(
            mavlink.MAV_CMD_NAV_LAND,
            frame,
            0.0,
            0.0,
            0.0,
            nan,
            int(lat_e7[-1]),
            int(lon_e7[-1]),
            land_alt,
        )
    )
    return Mission(tuple(items), home)


def ground_home(scenario: Scenario, start: np.ndarray, unit_m: float) -> GeoPoint:
    """The WGS84 point on the terrain below ``start`` (ENU units): where a vehicle spawned for
    this plan reports its home."""
    p = np.asarray(start, dtype=float).copy()
    p[2] = float(scenario.terrain_model().height(p[0], p[1]))
    g = enu_to_geodetic(p, scenario.home, unit_m)
    return GeoPoint(float(g[0]), float(g[1]), float(g[2]))


def item_positions(
    mission: Mission, scenario: Scenario, *, unit_m: float, vehicle_home: GeoPoint | None
) -> list[ItemPosition]:
    """ENU positions (units) of the mission's positional items, converted back from what
    would be uploaded. Raises MissionValidationError for items whose frame cannot be placed."""
    out: list[ItemPosition] = []
    problems = []
    terrain = scenario.terrain_model()
    for i, it in enumerate(mission.items):
        if not it.has_position:
            if it.command in (
                mavlink.MAV_CMD_NAV_WAYPOINT,
                mavlink.MAV_CMD_NAV_TAKEOFF,
                mavlink.MAV_CMD_NAV_LAND,
            ):
                problems.append(
                    f"item {i}: frame {it.frame} is not a global frame; cannot check it"
                )
            continue
        lat, lon = it.lat_deg, it.lon_deg
        if it.frame == mavlink.MAV_FRAME_GLOBAL_INT:
            enu = geodetic_to_enu(np.array([lat, lon, it.z]), scenario.home, unit_m)
        elif it.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
            if vehicle_home is None:
                problems.append(
                    f"item {i}: relative altitude but the vehicle's home altitude is unknown"
                )
                continue
            enu = geodetic_to_enu(
                np.array([lat, lon, it.z + vehicle_home.alt_m]), scenario.home, unit_m
            )
        else:  # terrain frame: metres above the scenario's terrain
            horiz = geodetic_to_enu(
                np.array([lat, lon, scenario.home.alt_m]), scenario.home, unit_m
            )
            enu = np.array(
                [horiz[0], horiz[1], float(terrain.height(horiz[0], horiz[1])) + it.z / unit_m]
            )
        kind = {mavlink.MAV_CMD_NAV_TAKEOFF: "takeoff", mavlink.MAV_CMD_NAV_LAND: "land"}.get(
            it.command, "waypoint"
        )
        out.append(ItemPosition(i, kind, np.asarray(enu, dtype=float)))
    if problems:
        raise MissionValidationError(problems)
    return out


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ")"


def validate_positions(scenario: Scenario, positions: list[ItemPosition]) -> list[str]:
    """Every constraint violation of the items and legs (empty list: the mission is good)."""
    if not positions:
        return ["the mission has no positional items"]
    problems: list[str] = []
    terrain = scenario.terrain_model()
    pts = np.array([p.enu for p in positions])
    kinds = [p.kind for p in positions]
    clearance = scenario.constraints.min_clearance
    inside = scenario.space.contains(pts)
    ground = terrain.height(pts[:, 0], pts[:, 1])
    for k, pos in enumerate(positions):
        label = f"item {pos.index} ({pos.kind} at ENU {_fmt(pos.enu)})"
        if pos.kind == "land":
            continue
        if not inside[k]:
            problems.append(f"{label} lies outside the space [0, {list(scenario.space.size)}]")
        height = pts[k, 2] - ground[k]
        if height < clearance - 1e-6:
            problems.append(
                f"{label} is {height:.3f} units above the terrain, below the clearance {clearance:g}"
            )
        for t_i, th in enumerate(scenario.threats):
            d = float(np.linalg.norm(pts[k] - np.asarray(th.center)))
            if d <= th.radius:
                problems.append(
                    f"{label} lies inside threat {t_i} (centre {list(th.center)}, radius {th.radius:g}, distance {d:.3f})"
                )
    # The path actually flown: a landing flies level to above its point and then descends.
    flown = pts.copy()
    for k, kind in enumerate(kinds):
        if kind == "land" and k > 0:
            flown[k, 2] = flown[k - 1, 2]
    if len(flown) >= 2:
        report = check_legs(scenario, flown)
        for k in np.flatnonzero(~report.ok):
            a, b = positions[k], positions[k + 1]
            label = f"leg from item {a.index} to item {b.index}"
            if report.outside[k]:
                problems.append(f"{label} leaves the space")
            if report.min_clearance[k] < clearance - 1e-6:
                problems.append(
                    f"{label} comes {report.min_clearance[k]:.3f} units above the terrain, below the clearance {clearance:g}"
                )
            if report.threat[k] >= 0:
                problems.append(
                    f"{label} enters threat {int(report.threat[k])} by {report.threat_depth[k]:.3f} units"
                )
            if report.too_steep[k]:
                problems.append(
                    f"{label} climbs or descends steeper than {scenario.constraints.max_climb_deg:g} degrees"
                )
    # Vertical segments: climb from the ground to the take-off point, descent to land.
    for k, kind in enumerate(kinds):
        if kind not in ("takeoff", "land"):
            continue
        top = flown[k]
        bottom = top.copy()
        bottom[2] = float(ground[k])
        column = np.linspace(bottom, top, 50)
        for t_i, th in enumerate(scenario.threats):
            d = np.linalg.norm(column - np.asarray(th.center), axis=1)
            if np.any(d <= th.radius):
                what = "climb to" if kind == "takeoff" else "descent at"
                problems.append(f"the {what} item {positions[k].index} passes through threat {t_i}")
    return problems


def validate_mission(
    mission: Mission, scenario: Scenario, *, unit_m: float, vehicle_home: GeoPoint | None
) -> None:
    """Raise :class:`MissionValidationError` unless ``mission`` keeps the scenario's
    constraints (see the module docstring)."""
    positions = item_positions(mission, scenario, unit_m=unit_m, vehicle_home=vehicle_home)
    problems = validate_positions(scenario, positions)
    if problems:
        raise MissionValidationError(problems)


def validate_route(scenario: Scenario, route: np.ndarray) -> None:
    """Check an ENU route before any conversion (take-off at its first point, landing at its
    last) so a bad plan fails before a link is even opened."""
    pts = np.asarray(route, dtype=float)
    kinds = ["takeoff"] + ["waypoint"] * (len(pts) - 1)
    positions = [
        ItemPosition(0 if k == 0 else k + 1, kind, p)
        for k, (kind, p) in enumerate(zip(kinds, pts, strict=True))
    ]
    positions.append(ItemPosition(len(pts) + 1, "land", pts[-1]))
    problems = validate_positions(scenario, positions)
    if problems:
        raise MissionValidationError(problems)
