"""The ``plan.json`` written by ``mission plan``: a scenario and every UAV's planned path.

Keys read here: ``scenario`` (the full scenario as ``Scenario.to_dict()`` gives it),
``scenario_ref``, ``algorithm``, ``seed``, and ``uavs``: a list of ``{"id": 1..N, "waypoints":
[[x, y, z], ...] (start and goal included), "trajectory": [[x, y, z], ...] (dense, optional),
"departure_s": s (optional)}``, all in scenario units, ENU. Other keys are ignored.

This reader will give way to ``mission.planning.load_plan`` once the planner lands; it checks
only what the companion needs and names the offending key on any problem.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mission.scenario import Scenario, ScenarioError, scenario_from_dict


class MissionFileError(ValueError):
    """A mission file (plan.json, .plan, .waypoints) is malformed; the message names the file
    and the problem."""


@dataclass(frozen=True)
class PlannedUav:
    """One UAV's plan: ``waypoints`` ``(n, 3)`` (start first, goal last) and an optional dense
    ``trajectory`` ``(m, 3)``, in scenario units; ``departure_s`` after the mission start."""

    id: int
    waypoints: np.ndarray
    trajectory: np.ndarray | None
    departure_s: float = 0.0


@dataclass(frozen=True)
class PlanFile:
    """A parsed plan.json."""

    scenario: Scenario
    uavs: tuple[PlannedUav, ...]
    scenario_ref: str = ""
    algorithm: str = ""
    seed: int | None = None

    def uav(self, uav_id: int) -> PlannedUav:
        for u in self.uavs:
            if u.id == uav_id:
                return u
        ids = ", ".join(str(u.id) for u in self.uavs)
        raise MissionFileError(f"the plan has no UAV {uav_id} (UAVs: {ids})")


def _points(value: Any, where: str, origin: str, min_count: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise MissionFileError(f"{origin}: {where}: must be a list of [x, y, z] points") from None
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < min_count:
        raise MissionFileError(
            f"{origin}: {where}: must be a list of at least {min_count} [x, y, z] points, "
            f"got shape {list(arr.shape)}"
        )
    if not np.all(np.isfinite(arr)):
        raise MissionFileError(f"{origin}: {where}: contains NaN or infinite coordinates")
    return arr


def plan_from_dict(data: Mapping[str, Any], *, origin: str = "plan.json") -> PlanFile:
    """Validate and build a :class:`PlanFile` from parsed JSON."""
    if not isinstance(data, Mapping):
        raise MissionFileError(f"{origin}: a plan must be a JSON object")
    for key in ("scenario", "uavs"):
        if key not in data:
            raise MissionFileError(f"{origin}: missing required key {key!r}")
    try:
        scenario = scenario_from_dict(data["scenario"], origin=f"{origin}: scenario")
    except ScenarioError as exc:
        raise MissionFileError(str(exc)) from None
    uavs_data = data["uavs"]
    if not isinstance(uavs_data, list) or not uavs_data:
        raise MissionFileError(f"{origin}: uavs: must be a non-empty list")
    uavs = []
    seen: set[int] = set()
    for i, u in enumerate(uavs_data):
        where = f"uavs[{i}]"
        if not isinstance(u, Mapping):
            raise MissionFileError(f"{origin}: {where}: must be an object")
        uid = u.get("id")
        if isinstance(uid, bool) or not isinstance(uid, int) or uid < 1:
            raise MissionFileError(f"{origin}: {where}.id: must be a positive integer, got {uid!r}")
        if uid in seen:
            raise MissionFileError(f"{origin}: {where}.id: UAV {uid} appears twice")
        seen.add(uid)
        if "waypoints" not in u:
            raise MissionFileError(f"{origin}: {where}.waypoints: missing")
        waypoints = _points(u["waypoints"], f"{where}.waypoints", origin, 2)
        trajectory = None
        if u.get("trajectory") is not None:
            trajectory = _points(u["trajectory"], f"{where}.trajectory", origin, 2)
        dep = u.get("departure_s", 0.0)
        if (
            isinstance(dep, bool)
            or not isinstance(dep, int | float)
            or not np.isfinite(dep)
            or dep < 0
        ):
            raise MissionFileError(
                f"{origin}: {where}.departure_s: must be a number >= 0, got {dep!r}"
            )
        uavs.append(PlannedUav(uid, waypoints, trajectory, float(dep)))
    seed = data.get("seed")
    return PlanFile(
        scenario=scenario,
        uavs=tuple(uavs),
        scenario_ref=str(data.get("scenario_ref", "")),
        algorithm=str(data.get("algorithm", "")),
        seed=seed if isinstance(seed, int) and not isinstance(seed, bool) else None,
    )


def load_plan_file(path: str | Path) -> PlanFile:
    """Read a plan.json; raises :class:`MissionFileError`."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MissionFileError(f"{p}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"{p}: not valid JSON: {exc}") from None
    return plan_from_dict(data, origin=str(p))
