"""The companion's flight report (``companion run --report out.json``).

Positions are scenario ENU units (``unit_m`` metres each) about the scenario's home, times are
vehicle seconds on the companion's clock (the reference vehicle's ``time_boot_ms``), distances
named ``_m`` are metres. Layout::

    {"format": "companion-flight/1", "scenario", "scenario_ref", "algorithm", "seed", "unit_m",
     "avoidance", "exit_code", "outcome", "interrupted", "wall_time_s", "clock_rate",
     "planning": {"wall_time_s", "feasible", "planned_separation", "min_separation", ...},
     "vehicles": [{"sysid", "uav_id", "autopilot", "reached_goal", "landed", "crashed",
        "last_item_reached", "goal", "final_position", "goal_distance_m", "distance_m",
        "flight_time_s", "threats_detected", "first_threat", "route", "trajectory", "track",
        "avoidance_episodes": [{"index", "start_s", "end_s", "reason", "rejoined",
           "resume_vertex", "resume_seq", "takeover_s", "handback_s", "setpoint_count",
           "max_setpoint_gap_s", "setpoint_rate_hz", "setpoints": [[t, x, y, z]],
           "steps": [[t, x, y, z, nx, ny, nz]], "notes"}],
        "statustexts": [[t, severity, text]]}],
     "obstacles": [{"id", "sources", "radius", "track": [[t, x, y, z]]}],
     "tracker": {...}, "link": {...}}

``reached_goal``: the vehicle flew, landed (disarmed, not crashed) within ``goal_radius`` units
horizontally of its planned goal, and reported its last mission item reached.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from companion.avoidance import Episode
from companion.fleet_flight import FleetFlight
from companion.protocols.modes import autopilot_name

REPORT_FORMAT = "companion-flight/1"


def _round(rows: Any, digits: int = 4) -> Any:
    return np.round(np.asarray(rows, dtype=float), digits).tolist()


def episode_report(episode: Episode, resume_seq: int | None) -> dict[str, Any]:
    end = episode.end_s
    count = len(episode.setpoints)
    rate = episode.setpoint_rate_hz
    return {
        "index": episode.index,
        "start_s": round(episode.start_s, 3),
        "end_s": None if end is None else round(end, 3),
        "reason": episode.reason,
        "rejoined": episode.rejoined,
        "resume_vertex": episode.resume_vertex,
        "resume_seq": resume_seq,
        "takeover_s": None if episode.takeover_s is None else round(episode.takeover_s, 3),
        "handback_s": None if episode.handback_s is None else round(episode.handback_s, 3),
        "setpoint_count": count,
        "max_setpoint_gap_s": round(episode.max_setpoint_gap_s, 4),
        "setpoint_rate_hz": None if rate is None else round(rate, 2),
        "setpoints": _round(episode.setpoints),
        "steps": _round(episode.steps),
        "notes": list(episode.notes),
    }


def vehicle_report(flight: FleetFlight, sysid: int, goal_radius: float) -> dict[str, Any]:
    track = flight.tracks[sysid]
    mission = flight.missions[sysid]
    sup = flight.supervisors[sysid]
    unit_m = flight.frame.unit_m
    final = track.position
    goal = mission.goal
    goal_distance = float(np.linalg.norm(final[:2] - goal[:2])) if final is not None else math.inf
    last_seq = len(mission.wire) - 1
    crashed = track.emergency
    landed = track.finished and not crashed
    reached = bool(landed and goal_distance <= goal_radius and (last_seq in track.reached))
    episodes = []
    for e in sup.episodes:
        seq = None
        if e.resume_vertex is not None and e.resume_vertex >= 1:
            seq = mission.resume_seq(e.resume_vertex)
        episodes.append(episode_report(e, seq))
    flight_time = (
        track.last_airborne_s - track.first_airborne_s
        if track.first_airborne_s is not None and track.last_airborne_s is not None
        else 0.0
    )
    return {
        "sysid": sysid,
        "uav_id": mission.uav_id,
        "autopilot": autopilot_name(mission.autopilot),
        "reached_goal": reached,
        "landed": landed,
        "crashed": crashed,
        "last_item_reached": last_seq in track.reached,
        "goal": _round(goal),
        "final_position": None if final is None else _round(final),
        "goal_distance_m": round(goal_distance * unit_m, 3)
        if math.isfinite(goal_distance)
        else None,
        "distance_m": round(track.distance_units * unit_m, 3),
        "flight_time_s": round(flight_time, 3),
        "threats_detected": sup.threats_seen,
        "first_threat": None
        if sup.first_threat is None
        else {"t_s": round(sup.first_threat[0], 3), "with": sup.first_threat[1]},
        "setpoints_sent": flight.links[sysid].setpoints_sent,
        "route": _round(mission.route),
        "trajectory": _round(mission.trajectory),
        "track": _round(track.track),
        "avoidance_episodes": episodes,
        "statustexts": flight.statustexts[sysid],
    }


def fleet_report(
    flight: FleetFlight,
    *,
    meta: dict[str, Any],
    goal_radius: float,
) -> dict[str, Any]:
    """The report of ``flight`` (see the module docstring); ``meta`` adds the top-level keys."""
    obstacles = [
        {
            "id": tid,
            "sources": sorted(flight.obstacle_sources.get(tid, ())),
            "radius": round(flight.obstacle_radii.get(tid, math.nan), 4),
            "track": _round(rows),
        }
        for tid, rows in sorted(flight.obstacle_log.items())
    ]
    report: dict[str, Any] = {"format": REPORT_FORMAT, **meta}
    report["unit_m"] = flight.frame.unit_m
    report["clock_rate"] = round(flight.clock.rate, 3)
    report["vehicles"] = [vehicle_report(flight, s, goal_radius) for s in sorted(flight.tracks)]
    report["obstacles"] = obstacles
    report["tracker"] = asdict(flight.tracker.stats)
    report["fleet_transponders"] = flight.transponders.report()
    report["link"] = asdict(flight.conn.stats)
    return report


def write_report(path: str | Path, report: dict[str, Any]) -> Path:
    """Write ``report`` as JSON to ``path`` atomically (a temporary file renamed over it)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(report, f, indent=1, allow_nan=False, default=_json_default)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def _json_default(value: Any) -> Any:
    if isinstance(value, np.integer | np.floating):
        return value.item()
    if isinstance(value, set | frozenset):
        return sorted(value)
    raise TypeError(f"cannot write {type(value).__name__} to a report")
