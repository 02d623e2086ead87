"""The referee: watches every step of the flight and writes the flight report.

All distances are in the scaled metric frame (scenario units times ``unit_m``). Definitions:

- terrain clearance: altitude above the ground directly below, measured while airborne and
  not taking off or landing; a *terrain* collision is a ground contact in flight that was not
  a soft touchdown (the autopilot reports it as a crash).
- threat margin: distance to a radar threat's centre minus its radius (negative inside the
  hemisphere); a *threat* collision is entering a threat hemisphere while airborne.
- obstacle distance: distance from the vehicle centre to an obstacle sphere's surface; an
  *obstacle* collision is that distance dropping below the vehicle body radius.
- vehicle distance: centre-to-centre distance to any other vehicle while at least one of the
  two is airborne; a *vehicle* collision is that distance dropping below two body radii.

A collision is recorded once when it begins (entering the condition), not on every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from simlink.world import World


@dataclass
class _VehicleRecord:
    sysid: int
    track: list[list[float]] = field(default_factory=list)  # [t, x, y, z] ENU m
    distance_m: float = 0.0
    airborne_s: float = 0.0
    min_clearance_m: float = math.inf
    min_threat_m: np.ndarray | None = None
    min_obstacle_m: np.ndarray | None = None
    min_vehicle_m: np.ndarray | None = None
    min_goal_m: float = math.inf
    collisions: list[dict[str, Any]] = field(default_factory=list)


class Referee:
    """Accumulates per-vehicle metrics; :meth:`sample` is called after every world step."""

    def __init__(
        self,
        world: World,
        sysids: list[int],
        *,
        body_radius_m: float,
        track_interval_s: float = 0.5,
        goal_points_m: np.ndarray | None = None,
        goal_radius_m: float | None = None,
    ) -> None:
        if body_radius_m <= 0:
            raise ValueError(f"body_radius_m must be positive, got {body_radius_m}")
        self.world = world
        self.body_radius_m = body_radius_m
        self.track_interval_s = track_interval_s
        s = world.scenario
        u = world.unit_m
        self.threat_center = np.array([t.center for t in s.threats], dtype=float).reshape(-1, 3) * u
        self.threat_radius = np.array([t.radius for t in s.threats], dtype=float) * u
        n, m = world.n, world.obstacle_count
        self.sysids = sysids
        self.records = [_VehicleRecord(sid) for sid in sysids]
        for r in self.records:
            r.min_threat_m = np.full(len(self.threat_radius), math.inf)
            r.min_obstacle_m = np.full(m, math.inf)
            r.min_vehicle_m = np.full(n, math.inf)
        self._in_threat = np.zeros((n, len(self.threat_radius)), dtype=bool)
        self._in_obstacle = np.zeros((n, m), dtype=bool)
        self._in_vehicle = np.zeros((n, n), dtype=bool)
        self._last_pos = world.state.position.copy()
        self._next_track = 0.0
        self.obstacle_tracks: list[list[list[float]]] = [[] for _ in range(m)]
        self.goal_points_m = goal_points_m
        self.goal_radius_m = goal_radius_m if goal_radius_m is not None else u

    def sample(
        self, dt: float, airborne: np.ndarray, cruising: np.ndarray
    ) -> list[tuple[int, str, Any]]:
        """Update the metrics after a step; returns the collisions that began now as
        (vehicle index, kind, with)."""
        w = self.world
        pos = w.state.position
        step_len = np.linalg.norm(pos - self._last_pos, axis=1)
        self._last_pos = pos.copy()
        events: list[tuple[int, str, Any]] = []
        t = w.time_s
        air_idx = np.flatnonzero(airborne)
        for i in air_idx:
            r = self.records[i]
            r.distance_m += float(step_len[i])
            r.airborne_s += dt
        if len(air_idx):
            ground = w.ground(pos[air_idx, 0], pos[air_idx, 1])
            clearance = pos[air_idx, 2] - ground
            for j, i in enumerate(air_idx):
                if cruising[i]:
                    rec = self.records[i]
                    rec.min_clearance_m = min(rec.min_clearance_m, float(clearance[j]))
            if len(self.threat_radius):
                d = (
                    np.linalg.norm(pos[air_idx, None, :] - self.threat_center[None], axis=2)
                    - self.threat_radius
                )
                inside = d < 0
                for j, i in enumerate(air_idx):
                    rec = self.records[i]
                    np.minimum(rec.min_threat_m, d[j], out=rec.min_threat_m)
                    for k in np.flatnonzero(inside[j] & ~self._in_threat[i]):
                        events.append((int(i), "threat", int(k)))
                self._in_threat[air_idx] = inside
            obs_pos, _ = w.obstacles_m()
            if len(obs_pos):
                d = (
                    np.linalg.norm(pos[air_idx, None, :] - obs_pos[None], axis=2)
                    - w.obstacle_radius_m
                )
                hit = d < self.body_radius_m
                for j, i in enumerate(air_idx):
                    rec = self.records[i]
                    np.minimum(rec.min_obstacle_m, d[j], out=rec.min_obstacle_m)
                    for k in np.flatnonzero(hit[j] & ~self._in_obstacle[i]):
                        events.append((int(i), "obstacle", int(k)))
                self._in_obstacle[air_idx] = hit
            if self.goal_points_m is not None:
                gd = np.hypot(*(pos[air_idx, :2] - self.goal_points_m[air_idx, :2]).T)
                for j, i in enumerate(air_idx):
                    self.records[i].min_goal_m = min(self.records[i].min_goal_m, float(gd[j]))
        if w.n > 1 and len(air_idx):
            d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
            relevant = airborne[:, None] | airborne[None, :]
            np.fill_diagonal(relevant, False)
            hit = relevant & (d < 2 * self.body_radius_m)
            for i in range(w.n):
                rec = self.records[i]
                np.minimum(
                    rec.min_vehicle_m, np.where(relevant[i], d[i], np.inf), out=rec.min_vehicle_m
                )
                for k in np.flatnonzero(hit[i] & ~self._in_vehicle[i]):
                    events.append((i, "vehicle", int(self.sysids[k])))
            self._in_vehicle = hit
        for i, kind, other in events:
            self.records[i].collisions.append({"t_s": round(t, 3), "kind": kind, "with": other})
        if t >= self._next_track:
            self._record_tracks()
            self._next_track = t + self.track_interval_s
        return events

    def record_crash(self, i: int) -> None:
        rec = self.records[i]
        rec.min_clearance_m = min(rec.min_clearance_m, 0.0)
        rec.collisions.append({"t_s": round(self.world.time_s, 3), "kind": "terrain", "with": None})

    def _record_tracks(self) -> None:
        t = round(self.world.time_s, 3)
        for rec, p in zip(self.records, self.world.state.position, strict=True):
            rec.track.append([t, float(p[0]), float(p[1]), float(p[2])])
        obs_pos, _ = self.world.obstacles_m()
        for k, p in enumerate(obs_pos):
            self.obstacle_tracks[k].append([t, float(p[0]), float(p[1]), float(p[2])])

    def report(self, reached_last_item: list[bool]) -> dict[str, Any]:
        """The flight report (JSON-ready); tracks in [t_s, lat_deg, lon_deg, alt_m AMSL]."""
        self._record_tracks()
        w = self.world
        vehicles = []
        for i, rec in enumerate(self.records):
            others = np.delete(rec.min_vehicle_m, i)
            by_sysid = {
                str(self.sysids[k]): _finite(rec.min_vehicle_m[k]) for k in range(w.n) if k != i
            }
            vehicles.append(
                {
                    "sysid": rec.sysid,
                    "track": _geodetic_track(w, rec.track),
                    "distance_m": round(rec.distance_m, 3),
                    "flight_time_s": round(rec.airborne_s, 3),
                    "reached_last_item": bool(reached_last_item[i]),
                    "reached_goal": bool(rec.min_goal_m <= self.goal_radius_m),
                    "min_goal_distance_m": _finite(rec.min_goal_m),
                    "min_terrain_clearance_m": _finite(rec.min_clearance_m),
                    "min_threat_margin_m": _finite(float(rec.min_threat_m.min(initial=math.inf))),
                    "min_threat_margin_by_threat_m": [_finite(v) for v in rec.min_threat_m],
                    "min_obstacle_distance_m": _finite(
                        float(rec.min_obstacle_m.min(initial=math.inf))
                    ),
                    "min_obstacle_distance_by_obstacle_m": [_finite(v) for v in rec.min_obstacle_m],
                    "min_vehicle_distance_m": _finite(float(others.min(initial=math.inf))),
                    "min_vehicle_distance_by_sysid_m": by_sysid,
                    "collisions": rec.collisions,
                }
            )
        obstacles = [
            {
                "id": k,
                "radius_m": float(w.obstacle_radius_m[k]),
                "track": _geodetic_track(w, self.obstacle_tracks[k]),
            }
            for k in range(w.obstacle_count)
        ]
        return {
            "scenario": w.scenario.name,
            "unit_m": w.unit_m,
            "sim_time_s": round(w.time_s, 3),
            "body_radius_m": self.body_radius_m,
            "obstacle_clock_start_s": w.obstacle_clock_start_s,
            "vehicles": vehicles,
            "obstacles": obstacles,
        }


def _finite(v: float) -> float | None:
    return round(float(v), 4) if math.isfinite(v) else None


def _geodetic_track(world: World, track: list[list[float]]) -> list[list[float]]:
    if not track:
        return []
    arr = np.asarray(track)
    lla = world.to_geodetic(arr[:, 1:4])
    return [
        [float(t), round(float(a), 8), round(float(b), 8), round(float(c), 3)]
        for t, (a, b, c) in zip(arr[:, 0], lla, strict=True)
    ]
