"""Offline, deterministic flight simulation of a fleet along its global paths with local avoidance.

Every UAV flies its global path (plain data: a dense polyline and a departure time, however it was
planned) at the cruise speed. The simulation advances in fixed ticks of the local planner's update
period. At each tick a UAV in *follow* mode checks whether a moving obstacle or another airborne
UAV threatens its planned track (:func:`mission.binn.threat_mask`); if so it switches to *local*
mode, where the local planner (BINN, or the potential-field baseline) picks one step per tick
towards a rejoin point a few cells ahead on its global path. The episode ends when the UAV is
back within one step of its global path and nothing threatens the path ahead; it then resumes
following from there.

At a tick the UAVs decide one after another in id order, on the positions at the start of the
tick; a UAV that has already decided is seen with the velocity it will fly in this tick (the
setpoint it broadcasts), the others with last tick's; the obstacles come from
:func:`mission.obstacles.obstacle_states`. Nothing is random: the result depends only on the
inputs. Units: scenario units, seconds from t = 0 (the scenario clock the obstacles run on).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any

import numpy as np

from mission.binn import (
    BinnParams,
    Obstacles,
    StaticWorld,
    UavState,
    binn_step,
    threat_mask,
    visible,
)
from mission.obstacles import obstacle_states
from mission.polyline import Polyline
from mission.potential import PotentialParams, potential_step
from mission.scenario import ObstacleSpec, Scenario, Space


class Avoidance(StrEnum):
    """Which local planner reacts to threats."""

    BINN = "binn"
    POTENTIAL = "potential"
    NONE = "none"


@dataclass(frozen=True)
class GlobalPath:
    """One UAV's global path: ``points`` (M, 3) from start to goal (units), flown from
    ``departure_s`` (s) at the cruise speed."""

    uav_id: int
    points: np.ndarray
    departure_s: float = 0.0

    def __post_init__(self) -> None:
        if self.departure_s < 0 or not np.isfinite(self.departure_s):
            raise ValueError(f"GlobalPath.departure_s must be >= 0, got {self.departure_s!r}")
        object.__setattr__(self, "points", Polyline.through(self.points).points)


@dataclass(frozen=True)
class FlightConfig:
    """How the fleet flies. ``speed`` cruise speed (units/s); ``separation`` the minimum distance
    between UAVs (units); ``avoidance`` the local planner; ``binn`` its parameters (the update
    period is the simulation's tick; the potential field takes its period and margins too);
    ``rejoin_lookahead_cells`` how far ahead on the global path (in steps) the rejoin point lies;
    ``uav_margin`` the margin kept beyond the separation from other UAVs (their reach is
    ``separation + uav_margin``: smaller than the obstacles' safety margin, because the global
    plans already keep the separation and would otherwise trigger needless episodes);
    ``max_episode_s`` after which a UAV that has not rejoined gives up avoiding (counted in the
    report); ``time_limit_s`` ends the simulation (default: twice the slowest planned flight plus
    two minutes)."""

    speed: float
    separation: float
    avoidance: Avoidance = Avoidance.BINN
    binn: BinnParams = field(default_factory=BinnParams)
    rejoin_lookahead_cells: float = 3.0
    uav_margin: float = 0.5
    max_episode_s: float = 120.0
    time_limit_s: float | None = None

    def __post_init__(self) -> None:
        if not (np.isfinite(self.uav_margin) and self.uav_margin >= 0):
            raise ValueError(f"FlightConfig.uav_margin must be >= 0, got {self.uav_margin!r}")
        for name in ("speed", "separation", "rejoin_lookahead_cells", "max_episode_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"FlightConfig.{name} must be positive, got {value!r}")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ValueError(
                f"FlightConfig.time_limit_s must be positive, got {self.time_limit_s!r}"
            )
        object.__setattr__(self, "avoidance", Avoidance(self.avoidance))

    @property
    def step(self) -> float:
        """Distance flown per tick (units)."""
        return self.speed * self.binn.period_s


@dataclass(frozen=True)
class Episode:
    """One spell of local planning: from ``start_t`` to ``end_t`` (s), ``steps`` local steps,
    ``reason`` what threatened first (``"obstacle 2"``, ``"uav 3"``), ``rejoined`` whether it
    ended back on the global path (False if it was abandoned after ``max_episode_s``)."""

    start_t: float
    end_t: float
    steps: int
    reason: str
    rejoined: bool


@dataclass(frozen=True)
class UavFlight:
    """What one UAV flew: ``track`` (N, 4) rows ``[t, x, y, z]``, its global ``path`` (M, 3)."""

    uav_id: int
    track: np.ndarray
    path: np.ndarray
    reached_goal: bool
    episodes: tuple[Episode, ...]
    local_compute_s: tuple[float, ...] = ()


@dataclass(frozen=True)
class ObstacleTrack:
    """A moving obstacle's ``track`` (N, 4) rows ``[t, x, y, z]`` (turning points included)."""

    obstacle_id: int
    radius: float
    track: np.ndarray


@dataclass(frozen=True)
class Flight:
    """The outcome of :func:`simulate`."""

    uavs: tuple[UavFlight, ...]
    obstacles: tuple[ObstacleTrack, ...]
    end_t: float


LocalPlanner = Callable[..., np.ndarray]
"""``planner(state, obstacles, *, target, path_points, world) -> next_position``."""


def _binn_planner(params: BinnParams) -> LocalPlanner:
    def plan(state, obstacles, *, target, path_points, world):
        return binn_step(
            state, obstacles, params, target=target, path_points=path_points, world=world
        ).next_position

    return plan


def _potential_planner(params: BinnParams) -> LocalPlanner:
    pf = PotentialParams(
        period_s=params.period_s,
        safety_margin=params.safety_margin,
        threat_margin=params.threat_margin,
    )

    def plan(state, obstacles, *, target, path_points, world):
        return potential_step(state, obstacles, pf, target=target, world=world).next_position

    return plan


class _Mode(Enum):
    WAITING = 0
    FOLLOW = 1
    LOCAL = 2
    DONE = 3


class _Uav:
    """Mutable flight state of one UAV inside :func:`simulate`."""

    def __init__(self, path: GlobalPath, period: float) -> None:
        self.id = path.uav_id
        self.period = period
        self.off_path = False
        self.line = Polyline.through(path.points)
        self.departure = float(path.departure_s)
        self.mode = _Mode.WAITING
        self.s = 0.0
        self.position = self.line.start.copy()
        self.velocity = np.zeros(3)
        self.track: list[np.ndarray] = []
        self.episodes: list[Episode] = []
        self.episode_start = 0.0
        self.episode_steps = 0
        self.episode_reason = ""
        self.compute_s: list[float] = []
        self.reached = False

    def airborne(self) -> bool:
        return self.mode in (_Mode.FOLLOW, _Mode.LOCAL)

    def future(self, speed: float, horizon_s: float) -> np.ndarray:
        """Planned track ahead from the current position: rows [t, x, y, z], t from now.

        Mirrors :meth:`follow`: back from an episode, the first period flies straight onto the
        path one step ahead, then the path's vertices."""
        s0 = self.s + (speed * self.period if self.off_path else 0.0)
        arcs, pts = self.line.between(s0, self.s + speed * horizon_s)
        times = (arcs - self.s) / speed
        rows = np.column_stack([times, pts])
        if self.off_path:
            rows = np.vstack([[0.0, *self.position], rows])
        else:
            rows[0, 1:] = self.position
        return rows

    def follow(self, t0: float, t1: float, speed: float) -> None:
        """Fly the global path from time ``t0`` to ``t1`` (or until the goal)."""
        s_new = self.s + speed * (t1 - t0)
        if self.off_path:
            arcs = np.array([self.s, min(s_new, self.line.length)])
            pts = np.vstack([self.position, self.line.at(arcs[1])])
            self.off_path = False
        else:
            arcs, pts = self.line.between(self.s, s_new)
        times = t0 + (arcs - self.s) / speed
        for t, p in zip(times[1:], pts[1:], strict=True):
            self.track.append(np.array([t, *p]))
        end_t = float(times[-1])
        self.velocity = (pts[-1] - self.position) / max(end_t - t0, 1e-12)
        self.position = pts[-1].copy()
        self.s = float(arcs[-1])
        if self.s >= self.line.length - 1e-9:
            self.mode = _Mode.DONE
            self.reached = True

    def finish_episode(self, t: float, rejoined: bool) -> None:
        self.episodes.append(
            Episode(self.episode_start, t, self.episode_steps, self.episode_reason, rejoined)
        )
        self.mode = _Mode.FOLLOW
        self.off_path = True


def simulate(
    paths: Sequence[GlobalPath],
    obstacles: Sequence[ObstacleSpec],
    space: Space,
    world: StaticWorld | None,
    config: FlightConfig,
) -> Flight:
    """Fly every UAV along its global path with the configured avoidance; see the module doc.

    ``obstacles`` move by :func:`mission.obstacles.obstacle_states` in ``space``; ``world`` (the
    terrain with its clearance, threat zones and the space) constrains local steps.
    """
    if not paths:
        raise ValueError("simulate needs at least one global path")
    ids = [p.uav_id for p in paths]
    if len(set(ids)) != len(ids):
        raise ValueError(f"UAV ids must be unique, got {ids}")
    params = config.binn
    period = params.period_s
    speed = config.speed
    step = config.step
    lookahead = config.rejoin_lookahead_cells * step
    planner = {
        Avoidance.BINN: _binn_planner,
        Avoidance.POTENTIAL: _potential_planner,
        Avoidance.NONE: None,
    }[config.avoidance]
    local = planner(params) if planner is not None else None
    uavs = [_Uav(p, period) for p in paths]
    limit = config.time_limit_s
    if limit is None:
        limit = 2.0 * max(u.departure + u.line.length / speed for u in uavs) + 120.0
    radii = np.array([o.radius for o in obstacles], dtype=float)
    # Other UAVs are spheres whose reach (radius + the step's safety margin) is
    # separation + uav_margin.
    uav_radius = max(config.separation + config.uav_margin - params.safety_margin, 0.0)

    # UAVs decide one after another in id order; each sees the others' positions at the start
    # of the tick and, for those that already decided, the velocity they will fly in it (the
    # setpoint they broadcast), else the one they flew in the last tick.
    uavs.sort(key=lambda u: u.id)
    names = [f"obstacle {i + 1}" for i in range(len(obstacles))]
    k = 0
    t = 0.0
    while t < limit and any(u.mode in (_Mode.WAITING, _Mode.FOLLOW, _Mode.LOCAL) for u in uavs):
        t_next = (k + 1) * period
        obs_pos, obs_vel = obstacle_states(obstacles, space, t)
        moving = Obstacles(obs_pos, obs_vel, radii)
        seen_now = {u.id: (u.position.copy(), u.velocity.copy()) for u in uavs if u.airborne()}
        for u in uavs:
            if u.mode == _Mode.WAITING:
                if u.departure >= t_next - 1e-9:
                    continue
                u.mode = _Mode.FOLLOW
                u.track.append(np.array([u.departure, *u.position]))
                u.follow(u.departure, t_next, speed)
                continue
            if not u.airborne():
                continue
            others = [(i, pv) for i, pv in seen_now.items() if i != u.id]
            seen = moving.concat(
                Obstacles(
                    np.array([p for _, (p, _) in others]).reshape(-1, 3),
                    np.array([v for _, (_, v) in others]).reshape(-1, 3),
                    np.full(len(others), uav_radius),
                )
            )
            labels = names + [f"uav {i}" for i, _ in others]
            decision = _decide(u, t, seen, labels, local, world, config, lookahead, step)
            if decision is None:
                u.follow(t, t_next, speed)
            else:
                started = time.perf_counter()
                nxt = local(
                    UavState(u.position, u.velocity, speed),
                    decision[0],
                    target=decision[1],
                    path_points=decision[2],
                    world=world,
                )
                u.compute_s.append(time.perf_counter() - started)
                u.velocity = (nxt - u.position) / period
                u.position = np.asarray(nxt, dtype=float)
                u.track.append(np.array([t_next, *u.position]))
                u.episode_steps += 1
            if u.id in seen_now:
                seen_now[u.id] = (seen_now[u.id][0], u.velocity.copy())
        k += 1
        t = t_next

    flights = []
    for u in uavs:
        if u.mode == _Mode.LOCAL:
            u.finish_episode(t, rejoined=False)
        track = np.array(u.track) if u.track else np.array([[u.departure, *u.position]])
        flights.append(
            UavFlight(u.id, track, u.line.points, u.reached, tuple(u.episodes), tuple(u.compute_s))
        )
    end_t = max(float(f.track[-1, 0]) for f in flights)
    return Flight(tuple(flights), tuple(obstacle_tracks(obstacles, space, end_t, period)), end_t)


def _decide(
    u: _Uav,
    t: float,
    seen: Obstacles,
    names: list[str],
    local: LocalPlanner | None,
    world: StaticWorld | None,
    config: FlightConfig,
    lookahead: float,
    step: float,
) -> tuple[Obstacles, np.ndarray, np.ndarray] | None:
    """Mode switching at tick ``t``: None to follow the path, else the local planner's inputs
    ``(visible obstacles, target, path points)``."""
    if local is None:
        return None
    params = config.binn
    horizon = params.threat_horizon_s
    if u.mode == _Mode.FOLLOW:
        threat = threat_mask(
            u.position, u.velocity, seen, params, future=u.future(config.speed, horizon)
        )
        if not threat.any():
            return None
        u.mode = _Mode.LOCAL
        u.off_path = True
        u.episode_start = t
        u.episode_steps = 0
        u.episode_reason = names[int(np.flatnonzero(threat)[0])]
    else:
        s_proj, off = u.line.project(u.position, u.s, u.s + 2.0 * lookahead + step)
        u.s = max(u.s, s_proj)
        if off <= step:
            ahead = u.future(config.speed, horizon)
            if not threat_mask(u.position, u.velocity, seen, params, future=ahead).any():
                u.finish_episode(t, rejoined=True)
                return None
        if t - u.episode_start >= config.max_episode_s:
            u.finish_episode(t, rejoined=False)
            return None
    s_target = min(u.s + lookahead, u.line.length)
    _, path_points = u.line.between(u.s, s_target)
    mask = visible(u.position, seen, params)
    nearby = Obstacles(seen.positions[mask], seen.velocities[mask], seen.radii[mask])
    return nearby, u.line.at(s_target), path_points


def obstacle_tracks(
    obstacles: Sequence[ObstacleSpec], space: Space, end_t: float, period: float
) -> list[ObstacleTrack]:
    """Each obstacle's track over [0, end_t] sampled every ``period`` plus its turning points,
    so that linear interpolation between rows is its exact motion."""
    ticks = np.arange(0.0, end_t + period, period)
    ticks = ticks[ticks <= end_t + 1e-9]
    if ticks[-1] < end_t:
        ticks = np.append(ticks, end_t)
    out = []
    for i, o in enumerate(obstacles):
        times = np.union1d(ticks, _turning_times(o, space, end_t))
        pos, _ = obstacle_states([o], space, times)
        out.append(ObstacleTrack(i + 1, float(o.radius), np.column_stack([times, pos[:, 0]])))
    return out


def _turning_times(o: ObstacleSpec, space: Space, end_t: float) -> np.ndarray:
    """Times in (0, end_t) at which a sweeping obstacle reflects off a wall."""
    if o.motion != "sweep":
        return np.zeros(0)
    out = []
    for axis in range(3):
        v = o.velocity[axis]
        lo, hi = o.radius, space.size[axis] - o.radius
        span = hi - lo
        if v == 0 or span <= 0:
            continue
        # raw - lo = (start - lo) + v t crosses multiples of span at the walls.
        x0 = o.start[axis] - lo
        reach = x0 + v * end_t
        m_lo, m_hi = sorted((np.ceil(min(x0, reach) / span), np.floor(max(x0, reach) / span)))
        m = np.arange(m_lo, m_hi + 1)
        t = (m * span - x0) / v
        out.append(t[(t > 1e-9) & (t < end_t - 1e-9)])
    return np.concatenate(out) if out else np.zeros(0)


def world_of(scenario: Scenario) -> StaticWorld:
    """The static world a scenario's UAVs must respect: its terrain with the minimum clearance,
    its threat zones and its space."""
    return StaticWorld(
        scenario.terrain_model(),
        scenario.constraints.min_clearance,
        scenario.threats,
        scenario.space,
    )


def paths_from_plan(plan: Any) -> list[GlobalPath]:
    """Global paths from a plan of :mod:`mission.planning` (anything with ``uavs`` whose items
    have ``id``, a dense ``trajectory`` (M, 3) and ``departure_s``)."""
    return [
        GlobalPath(int(u.id), np.asarray(u.trajectory, dtype=float), float(u.departure_s))
        for u in plan.uavs
    ]


def fly_scenario(
    scenario: Scenario,
    paths: Sequence[GlobalPath],
    *,
    avoidance: Avoidance | str = Avoidance.BINN,
    params: BinnParams | None = None,
) -> Flight:
    """Fly ``paths`` through ``scenario`` (its obstacles, terrain, threats, speed and
    separation) with the chosen avoidance."""
    config = FlightConfig(
        speed=scenario.uavs.speed,
        separation=scenario.uavs.separation,
        avoidance=Avoidance(avoidance),
        binn=params or BinnParams(),
    )
    return simulate(paths, scenario.obstacles, scenario.space, world_of(scenario), config)
