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
from typing import Any

import numpy as np

from simlink.world import World


class Referee:
    """Accumulates per-vehicle metrics (vectorized over the fleet); :meth:`sample` is called
    after every world step."""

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
        n, m, k = world.n, world.obstacle_count, len(self.threat_radius)
        self.sysids = sysids
        self.distance_m = np.zeros(n)
        self.airborne_s = np.zeros(n)
        self.min_clearance_m = np.full(n, math.inf)
        self.min_threat_m = np.full((n, k), math.inf)
        self.min_obstacle_m = np.full((n, m), math.inf)
        self.min_vehicle_m = np.full((n, n), math.inf)
        self.min_goal_m = np.full(n, math.inf)
        self.collisions: list[list[dict[str, Any]]] = [[] for _ in range(n)]
        self.tracks: list[list[list[float]]] = [[] for _ in range(n)]
        self._in_threat = np.zeros((n, k), dtype=bool)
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
        air = airborne
        self.distance_m += np.linalg.norm(pos - self._last_pos, axis=1) * air
        self._last_pos = pos.copy()
        self.airborne_s += dt * air
        events: list[tuple[int, str, Any]] = []
        if air.any():
            clearance = pos[:, 2] - w.ground(pos[:, 0], pos[:, 1])
            np.minimum(
                self.min_clearance_m,
                np.where(cruising, clearance, np.inf),
                out=self.min_clearance_m,
            )
            if len(self.threat_radius):
                d = (
                    np.linalg.norm(pos[:, None, :] - self.threat_center[None], axis=2)
                    - self.threat_radius
                )
                inside = (d < 0) & air[:, None]
                np.minimum(
                    self.min_threat_m, np.where(air[:, None], d, np.inf), out=self.min_threat_m
                )
                events += [
                    (int(i), "threat", int(k)) for i, k in np.argwhere(inside & ~self._in_threat)
                ]
                self._in_threat = inside
            obs_pos, _ = w.obstacles_m()
            if len(obs_pos):
                d = np.linalg.norm(pos[:, None, :] - obs_pos[None], axis=2) - w.obstacle_radius_m
                hit = (d < self.body_radius_m) & air[:, None]
                np.minimum(
                    self.min_obstacle_m, np.where(air[:, None], d, np.inf), out=self.min_obstacle_m
                )
                events += [
                    (int(i), "obstacle", int(k)) for i, k in np.argwhere(hit & ~self._in_obstacle)
                ]
                self._in_obstacle = hit
            if self.goal_points_m is not None:
                gd = np.hypot(*(pos[:, :2] - self.goal_points_m[:, :2]).T)
                np.minimum(self.min_goal_m, np.where(air, gd, np.inf), out=self.min_goal_m)
            if w.n > 1:
                d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=2)
                relevant = air[:, None] | air[None, :]
                np.fill_diagonal(relevant, False)
                hit = relevant & (d < 2 * self.body_radius_m)
                np.minimum(
                    self.min_vehicle_m, np.where(relevant, d, np.inf), out=self.min_vehicle_m
                )
                events += [
                    (int(i), "vehicle", int(self.sysids[k]))
                    for i, k in np.argwhere(hit & ~self._in_vehicle)
                ]
                self._in_vehicle = hit
        t = w.time_s
        for i, kind, other in events:
            self.collisions[i].append({"t_s": round(t, 3), "kind": kind, "with": other})
        if t >= self._next_track:
            self._record_tracks()
            self._next_track = t + self.track_interval_s
        return events

    def record_crash(self, i: int) -> None:
        self.min_clearance_m[i] = min(self.min_clearance_m[i], 0.0)
        self.collisions[i].append(
            {"t_s": round(self.world.time_s, 3), "kind": "terrain", "with": None}
        )

    def _record_tracks(self) -> None:
        t = round(self.world.time_s, 3)
        for track, p in zip(self.tracks, self.world.state.position, strict=True):
            track.append([t, float(p[0]), float(p[1]), float(p[2])])
        obs_pos, _ = self.world.obstacles_m()
        for k, p in enumerate(obs_pos):
            self.obstacle_tracks[k].append([t, float(p[0]), float(p[1]), float(p[2])])

    def report(self, reached_last_item: list[bool]) -> dict[str, Any]:
        """The flight report (JSON-ready); tracks in [t_s, lat_deg, lon_deg, alt_m AMSL]."""
        self._record_tracks()
        w = self.world
        vehicles = []
        for i, sysid in enumerate(self.sysids):
            others = np.delete(self.min_vehicle_m[i], i)
            vehicles.append(
                {
                    "sysid": sysid,
                    "track": _geodetic_track(w, self.tracks[i]),
                    "distance_m": round(float(self.distance_m[i]), 3),
                    "flight_time_s": round(float(self.airborne_s[i]), 3),
                    "reached_last_item": bool(reached_last_item[i]),
                    "reached_goal": bool(self.min_goal_m[i] <= self.goal_radius_m),
                    "min_goal_distance_m": _finite(self.min_goal_m[i]),
                    "min_terrain_clearance_m": _finite(self.min_clearance_m[i]),
                    "min_threat_margin_m": _finite(
                        float(self.min_threat_m[i].min(initial=math.inf))
                    ),
                    "min_threat_margin_by_threat_m": [_finite(v) for v in self.min_threat_m[i]],
                    "min_obstacle_distance_m": _finite(
                        float(self.min_obstacle_m[i].min(initial=math.inf))
                    ),
                    "min_obstacle_distance_by_obstacle_m": [
                        _finite(v) for v in self.min_obstacle_m[i]
                    ],
                    "min_vehicle_distance_m": _finite(float(others.min(initial=math.inf))),
                    "min_vehicle_distance_by_sysid_m": {
                        str(self.sysids[k]): _finite(self.min_vehicle_m[i, k])
                        for k in range(w.n)
                        if k != i
                    },
                    "collisions": self.collisions[i],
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
