"""The ``plan.json`` written by ``mission plan``, read with :func:`mission.planning.load_plan`.

The planner's reader parses the file into a :class:`mission.planning.Plan` (the scenario the
plan was made in, embedded in full, and one :class:`~mission.planning.UavPlan` per UAV, in
scenario units, ENU). On top of it the companion checks what uploading needs: UAV ids are
distinct positive integers (they are matched to MAVLink system ids), every UAV has at least two
finite waypoints and a finite trajectory, and departures are not negative. Every problem is one
:class:`MissionFileError` naming the file, the field and the problem.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mission.planning import Plan, UavPlan, load_plan
from mission.planning import plan_from_dict as planning_plan_from_dict
from mission.scenario import ScenarioError

PlanFile = Plan
"""The companion's earlier name for a loaded plan.json (now the planner's :class:`Plan`)."""
PlannedUav = UavPlan
"""The companion's earlier name for one UAV's plan (now the planner's :class:`UavPlan`)."""


class MissionFileError(ValueError):
    """A mission file (plan.json, .plan, .waypoints) is malformed; the message names the file
    and the problem."""


def plan_uav(plan: Plan, uav_id: int) -> UavPlan:
    """The UAV ``uav_id`` of ``plan``; :class:`MissionFileError` listing the ids if absent."""
    for u in plan.uavs:
        if u.id == uav_id:
            return u
    ids = ", ".join(str(u.id) for u in plan.uavs)
    raise MissionFileError(f"the plan has no UAV {uav_id} (UAVs: {ids})")


def check_plan(plan: Plan, origin: str) -> Plan:
    """Raise :class:`MissionFileError` unless ``plan`` can be turned into missions."""
    if not plan.uavs:
        raise MissionFileError(f"{origin}: uavs: the plan has no UAVs")
    seen: set[int] = set()
    for i, u in enumerate(plan.uavs):
        where = f"{origin}: uavs[{i}]"
        if u.id < 1:
            raise MissionFileError(f"{where}.id: must be a positive integer, got {u.id}")
        if u.id in seen:
            raise MissionFileError(f"{where}.id: UAV {u.id} appears twice")
        seen.add(u.id)
        if len(u.waypoints) < 2:
            raise MissionFileError(
                f"{where}.waypoints: needs at least 2 points (start and goal), got {len(u.waypoints)}"
            )
        for name in ("waypoints", "trajectory"):
            if not np.all(np.isfinite(getattr(u, name))):
                raise MissionFileError(f"{where}.{name}: contains NaN or infinite coordinates")
        if not (math.isfinite(u.departure_s) and u.departure_s >= 0):
            raise MissionFileError(
                f"{where}.departure_s: must be a number >= 0, got {u.departure_s}"
            )
    return plan


def plan_from_dict(data: Mapping[str, Any], *, origin: str = "plan.json") -> Plan:
    """Parse plan.json content already read as JSON (see the module docstring)."""
    if not isinstance(data, dict):
        raise MissionFileError(f"{origin}: a plan must be a JSON object")
    try:
        plan = planning_plan_from_dict(data, origin=origin)
    except ScenarioError as exc:
        raise MissionFileError(str(exc)) from None
    return check_plan(plan, origin)


def load_plan_file(path: str | Path) -> Plan:
    """Read a plan.json with :func:`mission.planning.load_plan`; raises :class:`MissionFileError`."""
    try:
        plan = load_plan(path)
    except ScenarioError as exc:
        raise MissionFileError(str(exc)) from None
    return check_plan(plan, str(path))
