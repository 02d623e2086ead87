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

The per-tick work is a few numpy calls on small arrays, so their fixed cost is the running time:
one table per tick of what the UAVs see (:class:`_Tick`), arc-length queries in plain floats
(:class:`_Route`), the threat test written out. Each element is computed with the same operations
as the plain formulation (``mission.binn.threat_mask``, ``Polyline``), so the flights are the
same to the bit (``tests/mission/test_flight_pins.py``, ``docs/experiments.md``). With numba
(the ``fast`` extra) the BINN step, the visibility and threat test, the route queries and the
path following run as compiled twins (:mod:`mission._numba_flight`) that give the same bits
as this numpy code; they are used only after passing a check against it.
"""

from __future__ import annotations

import time
from bisect import bisect_left, bisect_right
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any, NamedTuple

import numpy as np

from mission.binn import (
    BinnParams,
    StaticWorld,
    binn_next_position,
    closest_approach,
    step_kernels,
)
from mission.obstacles import obstacle_states
from mission.polyline import Polyline, closest_on_stretch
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


def _binn_planner(params: BinnParams, nb: Any = None) -> LocalPlanner:
    def plan(state, obstacles, *, target, path_points, world):
        return binn_next_position(
            state, obstacles, params, target=target, path_points=path_points, world=world, nb=nb
        )

    return plan


def _potential_planner(params: BinnParams, nb: Any = None) -> LocalPlanner:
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


Point = tuple[float, float, float]


class _Route:
    """A global path's arc-length queries for single arc lengths, in plain floats.

    The same values as :meth:`Polyline.at` and :meth:`Polyline.between`, bit for bit: the
    segment is found by bisection and interpolated with ``numpy.interp``'s formula
    (``slope * (s - s_j) + p_j``, exact at the vertices), without a numpy call per query."""

    def __init__(self, line: Polyline) -> None:
        self.points = line.points
        self.arc = line.arc
        self.length = line.length
        self._arc: list[float] = line.arc.tolist()
        self._pts: list[Point] = [tuple(p) for p in line.points.tolist()]

    def at(self, s: float) -> Point:
        """Position at arc length ``s`` (clipped to the path)."""
        s = min(max(s, 0.0), self.length)
        arc = self._arc
        j = bisect_right(arc, s) - 1
        if j >= len(arc) - 1:
            return self._pts[-1]
        s0 = arc[j]
        if s0 == s:
            return self._pts[j]
        ds = arc[j + 1] - s0
        off = s - s0
        (ax, ay, az), (bx, by, bz) = self._pts[j], self._pts[j + 1]
        return (bx - ax) / ds * off + ax, (by - ay) / ds * off + ay, (bz - az) / ds * off + az

    def between(self, s0: float, s1: float) -> tuple[list[float], list[Point]]:
        """Arc lengths and points of the stretch [s0, s1]: its ends plus the vertices inside."""
        s0 = min(max(s0, 0.0), self.length)
        s1 = min(max(s1, s0), self.length)
        i0 = bisect_right(self._arc, s0)
        i1 = bisect_left(self._arc, s1)
        return (
            [s0, *self._arc[i0:i1], s1],
            [self.at(s0), *self._pts[i0:i1], self.at(s1)],
        )

    def stretch(self, s0: float, s1: float, lead: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`between` as arrays, arc lengths (n,) and points (n, 3), after ``lead`` rows
        left for the caller to fill."""
        s0 = min(max(s0, 0.0), self.length)
        s1 = min(max(s1, s0), self.length)
        i0 = bisect_right(self._arc, s0)
        i1 = max(bisect_left(self._arc, s1), i0)
        n = lead + i1 - i0 + 2
        arcs = np.empty(n)
        pts = np.empty((n, 3))
        arcs[lead + 1 : n - 1] = self.arc[i0:i1]
        pts[lead + 1 : n - 1] = self.points[i0:i1]
        arcs[: lead + 1] = s0
        arcs[n - 1] = s1
        pts[lead] = self.at(s0)
        pts[n - 1] = self.at(s1)
        return arcs, pts

    def project(
        self, point: np.ndarray, s_from: float, s_to: float, nb: Any = None
    ) -> tuple[float, float]:
        """:meth:`Polyline.project`: the closest point of [s_from, s_to], ``(arc, distance)``
        (by the compiled kernels ``nb`` when given)."""
        if nb is not None:
            return nb.project(self.arc, self.points, float(s_from), float(s_to), point)
        return closest_on_stretch(*self.stretch(s_from, s_to), point)


class _Uav:
    """Mutable flight state of one UAV inside :func:`simulate`."""

    def __init__(self, path: GlobalPath, period: float) -> None:
        self.id = path.uav_id
        self.period = period
        self.off_path = False
        self.route = _Route(Polyline.through(path.points))
        self.departure = float(path.departure_s)
        self.mode = _Mode.WAITING
        self.s = 0.0
        self.position = self.route.points[0].copy()
        self.velocity = np.zeros(3)
        self.track: list[list[float]] = []
        self.episodes: list[Episode] = []
        self.episode_start = 0.0
        self.episode_steps = 0
        self.episode_reason = ""
        self.compute_s: list[float] = []
        self.reached = False

    def airborne(self) -> bool:
        return self.mode is _Mode.FOLLOW or self.mode is _Mode.LOCAL

    def future(self, speed: float, horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Planned track ahead from the current position: times (M,) from now and positions
        (M, 3).

        Mirrors :meth:`follow`: back from an episode, the first period flies straight onto the
        path one step ahead, then the path's vertices."""
        s = self.s
        s0 = s + (speed * self.period if self.off_path else 0.0)
        arcs, pts = self.route.stretch(s0, s + speed * horizon_s, lead=int(self.off_path))
        times = (arcs - s) / speed
        times[0] = 0.0  # the current position: the lead row, or the stretch's start at s
        pts[0] = self.position
        return times, pts

    def follow(self, t0: float, t1: float, speed: float, nb: Any = None) -> None:
        """Fly the global path from time ``t0`` to ``t1`` (or until the goal); ``nb``: the
        compiled kernels (the same bits) or None."""
        if nb is not None:
            rows, self.position, self.velocity, s_end = nb.follow(
                self.route.arc,
                self.route.points,
                self.s,
                self.off_path,
                self.position,
                float(t0),
                float(t1),
                float(speed),
            )
            self.off_path = False
            self.track.extend(rows.tolist())
            self.s = s_end
            if s_end >= self.route.length - 1e-9:
                self.mode = _Mode.DONE
                self.reached = True
            return
        s = self.s
        s_new = s + speed * (t1 - t0)
        if self.off_path:
            end_s = min(s_new, self.route.length)
            arcs = [s, end_s]
            pts = [tuple(self.position.tolist()), self.route.at(end_s)]
            self.off_path = False
        else:
            arcs, pts = self.route.between(s, s_new)
        times = [t0 + (a - s) / speed for a in arcs]
        for t, p in zip(times[1:], pts[1:], strict=True):
            self.track.append([t, *p])
        span = max(times[-1] - t0, 1e-12)
        end = np.array(pts[-1])
        self.velocity = (end - self.position) / span
        self.position = end
        self.s = float(arcs[-1])
        if self.s >= self.route.length - 1e-9:
            self.mode = _Mode.DONE
            self.reached = True

    def finish_episode(self, t: float, rejoined: bool) -> None:
        self.episodes.append(
            Episode(self.episode_start, t, self.episode_steps, self.episode_reason, rejoined)
        )
        self.mode = _Mode.FOLLOW
        self.off_path = True


@dataclass
class _Tick:
    """What the UAVs see during one tick: the moving obstacles, then every UAV airborne at its
    start, as rows of ``positions`` (start of the tick), ``velocities`` (updated as the UAVs
    decide) and ``radii``; ``rows`` maps a UAV id to its row (after the ``names`` of the
    obstacles)."""

    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    rows: dict[int, int]
    names: list[str]
    reach: np.ndarray
    """``radii + safety_margin``."""

    def label(self, row: int) -> str:
        """What row ``row`` is: ``"obstacle 2"``, ``"uav 3"``."""
        if row < len(self.names):
            return self.names[row]
        return next(f"uav {i}" for i, r in self.rows.items() if r == row)


def _obstacle_ticks(
    obstacles: Sequence[ObstacleSpec], space: Space, period: float, chunk: int = 256
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Positions and velocities (K, 3) of the obstacles at the ticks ``k * period``, k = 0, 1,
    ..., computed ``chunk`` ticks at a time (the same values as one call per tick)."""
    k = 0
    while True:
        pos, vel = obstacle_states(obstacles, space, np.arange(k, k + chunk) * period)
        for i in range(chunk):
            yield pos[i], vel[i]
        k += chunk


def simulate(
    paths: Sequence[GlobalPath],
    obstacles: Sequence[ObstacleSpec],
    space: Space,
    world: StaticWorld | None,
    config: FlightConfig,
    *,
    kernel: str | None = None,
) -> Flight:
    """Fly every UAV along its global path with the configured avoidance; see the module doc.

    ``obstacles`` move by :func:`mission.obstacles.obstacle_states` in ``space``; ``world`` (the
    terrain with its clearance, threat zones and the space) constrains local steps.
    ``kernel``: the BINN step, the threat test, the route queries and the path following
    compiled with numba or in numpy (``"auto"``, ``"numba"``, ``"numpy"``; default
    ``$MISSION_KERNEL``, :mod:`mission.kernels`): the same flights to the bit.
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
    nb = step_kernels(kernel)
    local = planner(params, nb) if planner is not None else None
    uavs = [_Uav(p, period) for p in paths]
    limit = config.time_limit_s
    if limit is None:
        limit = 2.0 * max(u.departure + u.route.length / speed for u in uavs) + 120.0
    radii = np.array([o.radius for o in obstacles], dtype=float)
    # Other UAVs are spheres whose reach (radius + the step's safety margin) is
    # separation + uav_margin.
    uav_radius = max(config.separation + config.uav_margin - params.safety_margin, 0.0)

    # UAVs decide one after another in id order; each sees the others' positions at the start
    # of the tick and, for those that already decided, the velocity they will fly in it (the
    # setpoint they broadcast), else the one they flew in the last tick.
    uavs.sort(key=lambda u: u.id)
    names = [f"obstacle {i + 1}" for i in range(len(obstacles))]
    moving = _obstacle_ticks(obstacles, space, period)
    active = (_Mode.WAITING, _Mode.FOLLOW, _Mode.LOCAL)
    # The tick's radii and reaches by the number of airborne UAVs (read only, shared).
    tick_radii: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    k = 0
    t = 0.0
    while t < limit and any(u.mode in active for u in uavs):
        t_next = (k + 1) * period
        obs_pos, obs_vel = next(moving)
        air = [u for u in uavs if u.mode is _Mode.FOLLOW or u.mode is _Mode.LOCAL]
        if len(air) not in tick_radii:
            r = np.concatenate([radii, np.full(len(air), uav_radius)])
            tick_radii[len(air)] = r, r + params.safety_margin
        these_radii, reach = tick_radii[len(air)]
        tick = _Tick(
            np.concatenate([obs_pos, *(u.position[None] for u in air)]),
            np.concatenate([obs_vel, *(u.velocity[None] for u in air)]),
            these_radii,
            {u.id: len(names) + i for i, u in enumerate(air)},
            names,
            reach,
        )
        for u in uavs:
            if u.mode is _Mode.WAITING:
                if u.departure >= t_next - 1e-9:
                    continue
                u.mode = _Mode.FOLLOW
                u.track.append([u.departure, *u.position.tolist()])
                u.follow(u.departure, t_next, speed, nb)
                continue
            if not u.airborne():
                continue
            decision = _decide(u, t, tick, local, config, lookahead, step, nb)
            if decision is None:
                u.follow(t, t_next, speed, nb)
            else:
                started = time.perf_counter()
                nxt = local(
                    _State(u.position, u.velocity, speed),
                    decision[0],
                    target=decision[1],
                    path_points=decision[2],
                    world=world,
                )
                u.compute_s.append(time.perf_counter() - started)
                u.velocity = (nxt - u.position) / period
                u.position = np.asarray(nxt, dtype=float)
                u.track.append([t_next, *u.position.tolist()])
                u.episode_steps += 1
            tick.velocities[tick.rows[u.id]] = u.velocity
        k += 1
        t = t_next

    flights = []
    for u in uavs:
        if u.mode == _Mode.LOCAL:
            u.finish_episode(t, rejoined=False)
        track = np.array(u.track) if u.track else np.array([[u.departure, *u.position]])
        flights.append(
            UavFlight(u.id, track, u.route.points, u.reached, tuple(u.episodes), tuple(u.compute_s))
        )
    end_t = max(float(f.track[-1, 0]) for f in flights)
    return Flight(tuple(flights), tuple(obstacle_tracks(obstacles, space, end_t, period)), end_t)


class _State(NamedTuple):
    """:class:`UavState` without the validation: the simulation's own, already valid, state."""

    position: np.ndarray
    velocity: np.ndarray
    speed: float


@dataclass(frozen=True)
class _Seen:
    """:class:`Obstacles` without the validation: rows the simulation picked from its tick."""

    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray

    def __len__(self) -> int:
        return len(self.radii)


def _visible(u: _Uav, tick: _Tick, params: BinnParams, nb: Any = None) -> np.ndarray:
    """:func:`mission.binn.visible` for every row of the tick but the UAV's own (the distance
    computed as ``numpy.linalg.norm`` does)."""
    if nb is not None:
        own = tick.rows.get(u.id, -1)
        return nb.visible(tick.positions, tick.radii, own, u.position, float(params.sensor_range))
    off = tick.positions - u.position
    d = np.sqrt(np.add.reduce(off * off, axis=1))
    seen = d - tick.radii <= params.sensor_range
    own = tick.rows.get(u.id)
    if own is not None:
        seen[own] = False
    return seen


def _threats(
    u: _Uav,
    tick: _Tick,
    params: BinnParams,
    speed: float,
    seen: np.ndarray | None = None,
) -> np.ndarray:
    """:func:`mission.binn.threat_mask` along the UAV's planned future, for every row of the
    tick but its own (False there); the same arithmetic, row by row. ``seen``: the UAV's
    :func:`_visible` rows when known. (:func:`_first_threat` has the compiled twin.)"""
    seen = _visible(u, tick, params) if seen is None else seen
    if not seen.any():
        return seen
    horizon = params.threat_horizon_s
    times, pts = u.future(speed, horizon)
    if len(times) > 1 and times[-1] > horizon + 1e-9:  # times grow: only the last can be late
        keep = times <= horizon + 1e-9
        times, pts = times[keep], pts[keep]
    reach = tick.reach
    if len(times) < 2:
        moving = _Seen(tick.positions, tick.velocities, tick.radii)
        d, _ = closest_approach(pts, np.zeros((1, 3)), 0.0, horizon, moving)
        return seen & (d[0] < reach)
    return _threats_numpy(times, pts, tick.positions, tick.velocities, reach, seen)


def _first_threat(
    u: _Uav,
    tick: _Tick,
    params: BinnParams,
    speed: float,
    seen: np.ndarray | None,
    nb: Any,
) -> int:
    """The first row of the tick that threatens the UAV (:func:`_threats`), -1 for none;
    in one call of the compiled kernels ``nb`` when given."""
    if nb is not None:
        first = nb.first_threat(
            u.route.arc,
            u.route.points,
            u.s,
            u.off_path,
            float(u.period),
            float(speed),
            float(params.threat_horizon_s),
            u.position,
            tick.positions,
            tick.velocities,
            tick.radii,
            tick.reach,
            tick.rows.get(u.id, -1),
            float(params.sensor_range),
            _NONE_SEEN if seen is None else seen,
            seen is not None,
        )
        if first != -2:
            return first
    threat = _threats(u, tick, params, speed, seen)
    return int(threat.argmax()) if threat.any() else -1


_NONE_SEEN = np.zeros(0, dtype=bool)


def _threats_numpy(
    times: np.ndarray,
    pts: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    reach: np.ndarray,
    seen: np.ndarray,
) -> np.ndarray:
    """The threat test of :func:`_threats` for a future of at least two rows ``times`` (M,)
    and ``pts`` (M, 3) against the rows ``pos``, ``vel`` (K, 3) and ``reach`` (K,) of a tick,
    and-ed with ``seen`` (K,) (what :func:`mission._numba_flight.threats` computes)."""
    t0 = times[:-1]
    dt = np.maximum(times[1:] - t0, 1e-12)
    seg_v = (pts[1:] - pts[:-1]) / dt[:, None]
    rel0 = pts[:-1, None, :] - (pos + vel * t0[:, None, None])
    rel_v = seg_v[:, None, :] - vel
    vv = np.einsum("nkc,nkc->nk", rel_v, rel_v)
    rv = np.einsum("nkc,nkc->nk", rel0, rel_v)
    # min(max()) for numpy.clip: they differ only in the sign of a zero tau, which moves nothing.
    tau = np.minimum(np.maximum(-rv / np.maximum(vv, 1e-12), 0.0), dt[:, None])
    closest = rel0 + rel_v * tau[..., None]
    d = np.sqrt(np.einsum("nkc,nkc->nk", closest, closest))
    return seen & (np.minimum.reduce(d, axis=0) < reach)


def _decide(
    u: _Uav,
    t: float,
    tick: _Tick,
    local: LocalPlanner | None,
    config: FlightConfig,
    lookahead: float,
    step: float,
    nb: Any = None,
) -> tuple[_Seen, np.ndarray, np.ndarray] | None:
    """Mode switching at tick ``t``: None to follow the path, else the local planner's inputs
    ``(visible obstacles, target, path points)``; ``nb`` the compiled kernels or None."""
    if local is None:
        return None
    params = config.binn
    seen = None  # the rows the UAV sees, once computed
    if u.mode is _Mode.FOLLOW:
        first = _first_threat(u, tick, params, config.speed, None, nb)
        if first < 0:
            return None
        u.mode = _Mode.LOCAL
        u.off_path = True
        u.episode_start = t
        u.episode_steps = 0
        u.episode_reason = tick.label(first)
    else:
        s_proj, off = u.route.project(u.position, u.s, u.s + 2.0 * lookahead + step, nb)
        u.s = max(u.s, s_proj)
        seen = _visible(u, tick, params, nb)
        if off <= step and _first_threat(u, tick, params, config.speed, seen, nb) < 0:
            u.finish_episode(t, rejoined=True)
            return None
        if t - u.episode_start >= config.max_episode_s:
            u.finish_episode(t, rejoined=False)
            return None
    s_target = min(u.s + lookahead, u.route.length)
    if nb is not None:
        _, path_points = nb.route_stretch(u.route.arc, u.route.points, u.s, s_target, 0)
    else:
        _, path_points = u.route.stretch(u.s, s_target)
    mask = _visible(u, tick, params, nb) if seen is None else seen
    nearby = _Seen(tick.positions[mask], tick.velocities[mask], tick.radii[mask])
    # The stretch ends at route.at(s_target): s_target lies in [s, length].
    return nearby, path_points[-1].copy(), path_points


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
