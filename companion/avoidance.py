"""The avoidance supervisor of one vehicle: when to take over, where to go, when to hand back.

Pure decision logic, no I/O: the caller feeds the vehicle's position and velocity and the
obstacles it knows, with the time, and acts on the returned :class:`Decision`
(:mod:`companion.avoidance_link` does that over MAVLink). Frames and units: scenario ENU units,
velocities in units/s, times in vehicle seconds (:mod:`companion.vehicle_clock`).

It mirrors the episode logic of the offline simulation (:mod:`mission.flight`):

- **Follow.** While the vehicle flies its mission, every new piece of information (its own
  position, an obstacle report) is checked with :func:`mission.binn.threat_mask`: an obstacle
  inside the sensor range whose predicted closest approach to the vehicle's *planned* track over
  the threat horizon (from where it is, straight to the next route vertex, then along the route,
  at the cruise speed) comes within its radius plus the safety margin. Obstacles move at
  constant velocity, except where the caller knows their future (another vehicle of the fleet
  flying its own plan: a threat when :func:`timed_min_distance` between both planned tracks is
  below the separation plus ``uav_margin``). A threat starts an episode: :attr:`Decision.START`.
- **Avoid.** Every ``binn.period_s`` the BINN step (:func:`mission.binn.binn_step`) is run from
  the vehicle's current position towards a rejoin point ``rejoin_lookahead_cells`` steps ahead on
  the route, with the route stretch up to it enhanced and the visible obstacles and the static
  world (terrain clearance, threats, space) as inputs; the target candidate's way is judged to
  the rejoin point and on along the route at the cruise speed, as the autopilot will fly it
  (``BinnParams.target_way`` with ``onward``). Its winning direction becomes the setpoint
  segment: for the step taken at ``t_k`` from ``p_k`` with velocity ``v_k`` the setpoint at time
  ``t`` is the position ``p_k + v_k (t - t_k + setpoint_lead_s)`` with the velocity ``v_k`` as
  feed-forward, so the vehicle flies the segment at the cruise speed instead of stopping at the
  end of each step (PX4 and ArduPilot add a position target's velocity to their position
  controller's output, as the emulator does). ``setpoint_lead_s`` (default 0) puts the position
  ahead instead, a carrot for controllers that ignore the feed-forward.
- **Rejoin.** An update at which the vehicle is within one (local) step of the route, nothing
  threatens its planned track from there, and the straight leg the autopilot will fly to the
  next route vertex keeps out of the threat zones and above the ground
  (:meth:`AvoidanceSupervisor.rejoin_leg_clear`) ends the episode (:attr:`Decision.END` with the route
  vertex to resume at: the first one beyond its progress, or the next one when the vehicle is
  already abreast of it, :meth:`AvoidanceSupervisor.handback_vertex`). So does
  ``max_episode_s`` (not rejoined). While the caller hands the vehicle back, setpoints continue along the route.

Progress along the route (arc length ``s``) only grows: it is the projection of the vehicle's
position onto the stretch ``[s, s + 2 lookahead + step]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from enum import StrEnum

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
from mission.polyline import Polyline

REJOIN_SAMPLE = 0.25
"""Spacing (units) of the checks along the leg from the rejoin point to the resume vertex."""


class Phase(StrEnum):
    """What the supervisor is doing."""

    WAITING = "waiting"
    """The vehicle has not reached the start of its route yet (taking off)."""
    FOLLOW = "follow"
    """The autopilot flies the mission; threats are checked."""
    AVOIDING = "avoiding"
    """Local planning: the caller streams :meth:`AvoidanceSupervisor.setpoint`."""
    RESUMING = "resuming"
    """The episode ended; the caller is handing the vehicle back to its mission."""
    DONE = "done"
    """Past the last route vertex (landing): nothing more to supervise."""


class Decision(StrEnum):
    NONE = "none"
    START = "start"
    """An episode began: stream setpoints, then take over (PX4 OFFBOARD, ArduPilot GUIDED)."""
    END = "end"
    """The episode ended: set the current mission item to the resume vertex's, back to AUTO."""


def companion_binn() -> BinnParams:
    """The BINN parameters the companion flies with: the defaults, with the target
    candidate's way judged against the moving obstacles (``BinnParams.target_way``) and
    blocked escapes that tie going to the one that ends farthest away
    (``BinnParams.escape_ties``: vehicles of the fleet that block each other move apart) and
    continuations that level off above the ground instead of passing under an obstacle
    through it (``BinnParams.level_continuations``)."""
    return BinnParams(target_way=True, escape_ties=True, level_continuations=True)


@dataclass(frozen=True)
class AvoidanceParams:
    """How the supervisor decides; distances in units, speeds in units/s, times in seconds.

    ``speed`` is the cruise speed, ``separation`` the distance the fleet keeps. Two vehicles on
    their plans conflict when their planned tracks come within ``separation + uav_margin``;
    in local steps (and when off its plan) another vehicle is a sphere whose reach is
    ``separation + uav_avoid_margin``: wider, because both may turn within a step.
    ``avoid_speed_factor``: the local steps are flown at this multiple of the cruise speed
    (1.5: an obstacle sweeping along the route at 3 units/s must not simply overtake a UAV that
    cruises at 1.7); ``outrun_speed_factor``: at this one (2.0: 3.4 units/s; never less) when an
    obstacle that threatens at the update is faster than that, so that a UAV with no way
    beside, over or under an obstacle coming along its route can stay ahead of it. Not always:
    between vehicles of the fleet (at the cruise speed) the faster steps only carry a vehicle
    further into its neighbours (its goal overshot, the turn lagging behind the step).
    Within ``goal_approach_cells`` cruise steps of its goal (5.1 units by default; 0: never)
    the steps slow to the cruise speed, unless outrunning: the goals of a fleet are as little as
    1.5 separations apart, and a vehicle handed back there at the local speed overshoots its
    goal into its neighbour's.
    Multirotors have the margin -- PX4's MPC_XY_VEL_MAX is 2.4 times its MPC_XY_CRUISE by
    default, the emulator's limit 2.5 times. ``accel_per_speed``: the horizontal acceleration
    the vehicles are assumed to change their velocity with, in cruise speeds per second (1.5:
    the emulator's default envelope; ``companion run`` reads ArduPilot's WPNAV_ACCEL, the
    limit GUIDED flies position targets with; PX4 sends OFFBOARD position setpoints straight
    to its position controller, limited by its tilt rather than a parameter of this kind),
    for the escape when every candidate is blocked
    (:attr:`mission.binn.BinnParams.escape_accel`; 0: turns taken at once).
    ``align_updates``: when a vehicle of the fleet chooses a local step, every other one that
    avoids out of step with it chooses its next step at once
    (:meth:`companion.fleet_flight.FleetFlight.align_updates`). ``enabled`` False only watches
    (threats are counted, never acted on: ``--no-avoidance``).
    """

    speed: float
    separation: float
    binn: BinnParams = field(default_factory=companion_binn)
    uav_margin: float = 0.5
    uav_avoid_margin: float = 1.5
    rejoin_lookahead_cells: float = 3.0
    max_episode_s: float = 120.0
    setpoint_rate_hz: float = 25.0
    setpoint_lead_s: float = 0.0
    prestream_s: float = 0.25
    start_tolerance: float = 1.0
    goal_radius: float = 1.0
    avoid_speed_factor: float = 1.5
    outrun_speed_factor: float = 2.0
    goal_approach_cells: float = 3.0
    accel_per_speed: float = 1.5
    align_updates: bool = True
    enabled: bool = True

    def __post_init__(self) -> None:
        for name in (
            "speed",
            "separation",
            "rejoin_lookahead_cells",
            "max_episode_s",
            "setpoint_rate_hz",
            "start_tolerance",
            "goal_radius",
            "avoid_speed_factor",
            "outrun_speed_factor",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"AvoidanceParams.{name} must be positive, got {value!r}")
        for name in (
            "uav_margin",
            "uav_avoid_margin",
            "setpoint_lead_s",
            "prestream_s",
            "goal_approach_cells",
            "accel_per_speed",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"AvoidanceParams.{name} must be >= 0, got {value!r}")
        if self.setpoint_rate_hz < 20.0:
            raise ValueError(
                f"AvoidanceParams.setpoint_rate_hz must be at least 20, got {self.setpoint_rate_hz!r}"
            )

    @property
    def step(self) -> float:
        """Distance flown per update period (units)."""
        return self.speed * self.binn.period_s

    @property
    def local_step(self) -> float:
        """Length of one BINN step (units): the avoidance speed times the update period."""
        return self.speed * self.avoid_speed_factor * self.binn.period_s

    @property
    def step_binn(self) -> BinnParams:
        """The BINN parameters of the local steps: ``binn`` with the escape's acceleration
        (units/s^2) set from ``accel_per_speed`` (unless that is 0)."""
        if self.accel_per_speed == 0:
            return self.binn
        return replace(self.binn, escape_accel=self.speed * self.accel_per_speed)

    @property
    def uav_radius(self) -> float:
        """Radius other vehicles are given as obstacles (their reach with the step's safety
        margin is ``separation + uav_avoid_margin``)."""
        return max(self.separation + self.uav_avoid_margin - self.binn.safety_margin, 0.0)


@dataclass
class Episode:
    """One spell of local planning, in vehicle seconds and scenario units.

    ``steps``: rows ``[t, x, y, z, nx, ny, nz]``, the position at each BINN update and the
    step's next position; ``setpoints``: rows ``[t, x, y, z]`` of every setpoint sent.
    ``takeover_s``: when the autopilot ACKed the switch to external control (confirmed by a
    HEARTBEAT later); ``handback_s``: when it ACKed the mission mode.
    """

    index: int
    start_s: float
    reason: str
    start_position: np.ndarray
    end_s: float | None = None
    rejoined: bool = False
    resume_vertex: int | None = None
    steps: list[list[float]] = field(default_factory=list)
    setpoints: list[list[float]] = field(default_factory=list)
    takeover_s: float | None = None
    handback_s: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def setpoint_rate_hz(self) -> float | None:
        """Setpoints per vehicle second over the stream (None with fewer than two)."""
        if len(self.setpoints) < 2:
            return None
        span = self.setpoints[-1][0] - self.setpoints[0][0]
        return (len(self.setpoints) - 1) / span if span > 0 else None

    @property
    def max_setpoint_gap_s(self) -> float:
        """Longest vehicle-time gap between consecutive setpoints (0 with fewer than two)."""
        if len(self.setpoints) < 2:
            return 0.0
        t = np.array([row[0] for row in self.setpoints])
        return float(np.diff(t).max())


class AvoidanceSupervisor:
    """One vehicle's supervisor; see the module docstring.

    ``route`` (M, 3): the route the autopilot flies (straight legs between the mission's
    waypoints, take-off point first, goal last), units; ``world``: the static world local steps
    must respect (None: none).
    """

    def __init__(
        self, route: np.ndarray, params: AvoidanceParams, world: StaticWorld | None = None
    ) -> None:
        self.route = Polyline.through(route)
        self.params = params
        self._step_binn = params.step_binn
        self.world = world
        self.phase = Phase.WAITING
        self.progress = 0.0
        self.position: np.ndarray | None = None
        self.velocity = np.zeros(3)
        self.state_time_s = -math.inf
        self._projected_s = math.inf
        self.episodes: list[Episode] = []
        self.threats_seen = 0
        """Times a threat was detected while following (also with ``enabled`` False)."""
        self.first_threat: tuple[float, str] | None = None
        self._segment: tuple[float, np.ndarray, np.ndarray] | None = None  # t_k, p_k, v_k
        self._next_update_s = math.inf
        self.last_step_s = -math.inf
        """When the last local step was chosen (vehicle s)."""
        self._resume_start: tuple[float, float] | None = None  # (t, s) when the episode ended
        self._threat_active = False

    # -- inputs -----------------------------------------------------------------------------

    @property
    def episode(self) -> Episode | None:
        """The running (or handing back) episode."""
        if self.phase in (Phase.AVOIDING, Phase.RESUMING) and self.episodes:
            return self.episodes[-1]
        return None

    @property
    def next_update_s(self) -> float:
        """When the next BINN update is due (inf unless avoiding)."""
        return self._next_update_s if self.phase is Phase.AVOIDING else math.inf

    def observe(self, now_s: float, position: np.ndarray, velocity: np.ndarray) -> None:
        """The vehicle's position (3,) units and velocity (3,) units/s at ``now_s``."""
        p = np.asarray(position, dtype=float)
        v = np.asarray(velocity, dtype=float)
        if (
            p.shape != (3,)
            or v.shape != (3,)
            or not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)))
        ):
            raise ValueError("position and velocity must be 3 finite numbers each")
        self.position, self.velocity, self.state_time_s = p, v, float(now_s)
        if self.phase is Phase.WAITING:
            start = self.route.start
            tol = self.params.start_tolerance
            if np.linalg.norm(p[:2] - start[:2]) <= tol and p[2] >= start[2] - tol:
                self.phase = Phase.FOLLOW
                self._projected_s = float(now_s)

    def finish(self) -> None:
        """The vehicle landed or stopped: nothing more to decide."""
        self.phase = Phase.DONE
        self._next_update_s = math.inf

    # -- decisions -----------------------------------------------------------------------------

    def check(
        self,
        now_s: float,
        obstacles: Obstacles,
        labels: list[str],
        futures: Mapping[int, np.ndarray | None] | None = None,
    ) -> Decision:
        """Follow: start an episode if an obstacle threatens. Avoiding: run the update if it is
        due. Call on every new position or obstacle report.

        ``futures`` maps an obstacle's index to its known future track (rows ``[t, x, y, z]``, t
        from now; another vehicle of the fleet flying its plan): its threat is judged on that
        track instead of a constant velocity; None means it gives way to this vehicle and never
        starts an episode (it is still avoided while one runs)."""
        if self.position is None:
            return Decision.NONE
        if self.phase is Phase.FOLLOW:
            return self._follow(now_s, obstacles, labels, futures)
        if self.phase is Phase.AVOIDING and now_s >= self._next_update_s:
            return self.update(now_s, obstacles, futures=futures)
        return Decision.NONE

    def _advance(self) -> float:
        """Project the position onto the route ahead; returns the distance off it. The stretch
        searched is ``2 lookahead + step`` long, plus three times what the cruise speed covers
        since the last projection (so a gap in the telemetry cannot strand the progress)."""
        assert self.position is not None
        p = self.params
        lookahead = p.rejoin_lookahead_cells * p.step
        elapsed = max(self.state_time_s - self._projected_s, 0.0)
        self._projected_s = self.state_time_s
        window = 2.0 * lookahead + p.step + 3.0 * p.speed * elapsed
        s, off = self.route.project(self.position, self.progress, self.progress + window)
        self.progress = max(self.progress, s)
        return off

    def _follow(
        self,
        now_s: float,
        obstacles: Obstacles,
        labels: list[str],
        futures: Mapping[int, np.ndarray | None] | None,
    ) -> Decision:
        self._advance()
        if self.progress >= self.route.length - self.params.goal_radius:
            self.finish()
            return Decision.NONE
        mask = self._threats(obstacles, futures)
        if not mask.any():
            self._threat_active = False
            return Decision.NONE
        reason = labels[int(np.flatnonzero(mask)[0])] if labels else "obstacle"
        if not self._threat_active:
            self.threats_seen += 1
            if self.first_threat is None:
                self.first_threat = (float(now_s), reason)
        self._threat_active = True
        if not self.params.enabled:
            return Decision.NONE
        assert self.position is not None
        self.episodes.append(
            Episode(len(self.episodes) + 1, float(now_s), reason, self.position.copy())
        )
        self.phase = Phase.AVOIDING
        self.update(now_s, obstacles, rejoin=False, futures=futures, threats=mask)
        return Decision.START

    def update(
        self,
        now_s: float,
        obstacles: Obstacles,
        *,
        rejoin: bool = True,
        futures: Mapping[int, np.ndarray | None] | None = None,
        threats: np.ndarray | None = None,
    ) -> Decision:
        """One BINN update (avoiding only): end the episode if the vehicle has rejoined, else
        choose the next step. Returns END when the episode ended. ``threats``: the threat mask
        over ``obstacles`` when the caller has just computed it (the episode's start)."""
        if self.phase is not Phase.AVOIDING or self.position is None:
            return Decision.NONE
        p = self.params
        episode = self.episodes[-1]
        self._next_update_s = now_s + p.binn.period_s
        off = self._advance()
        if threats is None:
            threats = self._threats(obstacles, futures)
        if rejoin:
            if off <= max(p.step, p.local_step) and not threats.any() and self.rejoin_leg_clear():
                return self._end(now_s, rejoined=True)
            if now_s - episode.start_s >= p.max_episode_s:
                episode.notes.append(f"gave up after {p.max_episode_s:g} s without rejoining")
                return self._end(now_s, rejoined=False)
        lookahead = p.rejoin_lookahead_cells * p.step
        s_target = min(self.progress + lookahead, self.route.length)
        _, path_points = self.route.between(self.progress, s_target)
        # Beyond the rejoin point the autopilot flies the route at the cruise speed: that is the
        # target candidate's way on (BinnParams.target_way), over the whole reference window.
        window_s = 2.0 * p.binn.period_s + p.binn.reference_horizon_s
        _, onward = self.route.between(s_target, s_target + p.speed * window_s)
        mask = visible(self.position, obstacles, p.binn)
        nearby = Obstacles(
            obstacles.positions[mask], obstacles.velocities[mask], obstacles.radii[mask]
        )
        step = binn_step(
            UavState(self.position, self.velocity, self.local_speed(obstacles, threats)),
            nearby,
            self._step_binn,
            target=self.route.at(s_target),
            path_points=path_points,
            world=self.world,
            onward=onward[1:],
            onward_speed=p.speed,
        )
        self._segment = (float(now_s), self.position.copy(), step.velocity.copy())
        self.last_step_s = float(now_s)
        episode.steps.append([float(now_s), *self.position.tolist(), *step.next_position.tolist()])
        if step.blocked:
            episode.notes.append(f"t={now_s:.2f}: every candidate blocked")
        return Decision.NONE

    def bring_update_forward(self, now_s: float) -> None:
        """Make the next BINN update due at ``now_s`` (avoiding only; it runs when the stream
        next looks, within a setpoint period)."""
        if self.phase is Phase.AVOIDING:
            self._next_update_s = min(self._next_update_s, float(now_s))

    def local_speed(self, obstacles: Obstacles, threats: np.ndarray) -> float:
        """The speed (units/s) of the next local step: ``avoid_speed_factor`` times the cruise
        speed, or ``outrun_speed_factor`` times it when an obstacle that threatens (``threats``,
        a mask over ``obstacles``) is faster than that; else the cruise speed within
        ``goal_approach_cells`` cruise steps of the goal."""
        p = self.params
        speed = p.speed * p.avoid_speed_factor
        if threats.any():
            fastest = float(np.sqrt((obstacles.velocities[threats] ** 2).sum(-1)).max())
            if fastest > speed:
                return p.speed * max(p.outrun_speed_factor, p.avoid_speed_factor)
        if self.position is not None:
            to_goal = float(np.linalg.norm(self.route.points[-1] - self.position))
            if to_goal <= p.goal_approach_cells * p.step:
                return min(p.speed, speed)
        return speed

    def _end(self, now_s: float, *, rejoined: bool) -> Decision:
        episode = self.episodes[-1]
        episode.end_s = float(now_s)
        episode.rejoined = rejoined
        episode.resume_vertex = self.handback_vertex()
        # A vertex skipped by the hand-back counts as reached.
        self.progress = max(self.progress, float(self.route.arc[max(episode.resume_vertex - 1, 0)]))
        self.phase = Phase.RESUMING
        self._next_update_s = math.inf
        self._resume_start = (float(now_s), self.progress)
        return Decision.END

    def release(self, now_s: float) -> None:
        """Somebody else took the vehicle during the episode (its mode changed): the episode
        ends, not rejoined and with no hand-back, and the supervisor follows again."""
        if self.phase is not Phase.AVOIDING:
            return
        episode = self.episodes[-1]
        episode.end_s = float(now_s)
        episode.rejoined = False
        self.phase = Phase.FOLLOW
        self._next_update_s = math.inf
        self._segment = None
        self._threat_active = False

    def handed_back(self, now_s: float) -> None:
        """The autopilot flies the mission again (the caller saw AUTO)."""
        if self.phase is Phase.RESUMING:
            if self.episodes:
                self.episodes[-1].handback_s = float(now_s)
            self.phase = Phase.FOLLOW
            self._threat_active = False
            self._segment = None

    def rejoin_leg_clear(self) -> bool:
        """Does the straight leg the autopilot will fly from here to the hand-back vertex
        (:meth:`handback_vertex`) keep out of every threat zone (by the BINN's
        ``threat_margin``), above the ground (by its ``emergency_clearance``) and inside the
        space?"""
        j = self.handback_vertex()
        # A vertex further than the first is chosen only with its leg checked.
        return j != self.resume_vertex() or self._leg_clear(self.route.points[j])

    def _leg_clear(self, target: np.ndarray) -> bool:
        if self.world is None or self.position is None:
            return True
        length = float(np.linalg.norm(target - self.position))
        count = max(2, math.ceil(length / REJOIN_SAMPLE) + 1)
        samples = self.position + (target - self.position) * np.linspace(0.0, 1.0, count)[:, None]
        binn = self.params.binn
        margins = self.world.margins(
            samples, binn.threat_margin, clearance=binn.emergency_clearance
        )
        return bool(np.all(margins >= 0.0))

    def resume_vertex(self) -> int:
        """Index of the first route vertex beyond the vehicle's progress (the goal at most)."""
        ahead = np.flatnonzero(self.route.arc > self.progress + 1e-9)
        return int(ahead[0]) if len(ahead) else len(self.route.arc) - 1

    def handback_vertex(self) -> int:
        """The route vertex an episode that ends now hands back at: the first beyond the
        progress (:meth:`resume_vertex`), or the one after it when the vehicle is already
        abreast of that one (within one local step of it horizontally) and the leg to the next
        is clear (:meth:`rejoin_leg_clear`'s test). An autopilot sent to a vertex it is abreast
        of stops over it to make up the height or turns back to it, in the way of the vehicles
        that follow; the mission's acceptance radius (the emulator's 1 unit, PX4's
        NAV_ACC_RAD) is smaller than a local step."""
        j = self.resume_vertex()
        if j + 1 < len(self.route.points) and self.position is not None:
            abreast = np.hypot(*(self.route.points[j][:2] - self.position[:2]))
            if abreast <= self.params.local_step and self._leg_clear(self.route.points[j + 1]):
                return j + 1
        return j

    # -- setpoints -----------------------------------------------------------------------------

    def setpoint(self, now_s: float) -> np.ndarray:
        """Where the vehicle should head now (3,) units: the carrot on the current BINN segment
        while avoiding, on the route while handing back."""
        lead = self.params.setpoint_lead_s
        if self.phase is Phase.RESUMING and self._resume_start is not None:
            t0, s0 = self._resume_start
            return self.route.at(s0 + self.params.speed * (now_s - t0 + lead))
        if self._segment is not None:
            t_k, p_k, v_k = self._segment
            return p_k + v_k * (now_s - t_k + lead)
        assert self.position is not None
        return self.position.copy()

    def setpoint_velocity(self, now_s: float) -> np.ndarray:
        """The feed-forward velocity (3,) units/s that goes with :meth:`setpoint`."""
        if self.phase is Phase.RESUMING and self._resume_start is not None:
            t0, s0 = self._resume_start
            s_now = s0 + self.params.speed * (now_s - t0)
            if s_now >= self.route.length:
                return np.zeros(3)
            leg = int(np.searchsorted(self.route.arc, s_now, side="right")) - 1
            leg = min(max(leg, 0), len(self.route.points) - 2)
            d = self.route.points[leg + 1] - self.route.points[leg]
            return d / max(float(np.linalg.norm(d)), 1e-12) * self.params.speed
        if self._segment is not None:
            return self._segment[2].copy()
        return np.zeros(3)

    def record_setpoint(self, now_s: float, point: np.ndarray) -> None:
        """Log a setpoint the caller sent."""
        episode = self.episode
        if episode is not None:
            episode.setpoints.append([float(now_s), *np.asarray(point, dtype=float).tolist()])

    # -- threat model --------------------------------------------------------------------------

    def planned_track(self, horizon_s: float, position: np.ndarray | None = None) -> np.ndarray:
        """Rows ``[t, x, y, z]`` (t from now) of the flight the autopilot would make from the
        current position (or ``position``, units): straight to the next route vertex (while
        avoiding, the one it would be handed back at: :meth:`handback_vertex`; while taking
        off, the route's start), then along the route, at the cruise speed, over
        ``horizon_s``; held at the goal after it."""
        here = self.position if position is None else np.asarray(position, dtype=float)
        assert here is not None
        if self.phase is Phase.WAITING:
            j = 0  # climbing to the start of the route
        elif self.phase is Phase.AVOIDING:
            j = self.handback_vertex()
        else:
            j = self.resume_vertex()
        pts = np.vstack([here, self.route.points[j:]])
        legs = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], legs > 1e-9])
        pts = pts[keep]
        if len(pts) < 2:
            return np.array([[0.0, *here]])
        ahead = Polyline.through(pts)
        arcs, points = ahead.between(0.0, self.params.speed * horizon_s)
        return np.column_stack([arcs / self.params.speed, points])

    def _threats(
        self, obstacles: Obstacles, futures: Mapping[int, np.ndarray | None] | None = None
    ) -> np.ndarray:
        assert self.position is not None
        if not len(obstacles):
            return np.zeros(0, dtype=bool)
        binn = self.params.binn
        future = self.planned_track(binn.threat_horizon_s)
        mask = threat_mask(self.position, self.velocity, obstacles, binn, future=future)
        if futures:
            seen = visible(self.position, obstacles, binn)
            for i, theirs in futures.items():
                if theirs is None:
                    mask[i] = False
                    continue
                # Both fly plans: a threat when they would come within the separation plus the
                # margin (the same reach the local steps keep from other vehicles).
                gap = timed_min_distance(future, theirs, until_s=binn.threat_horizon_s)
                mask[i] = bool(seen[i]) and gap < self.params.separation + self.params.uav_margin
        return mask


def timed_min_distance(a: np.ndarray, b: np.ndarray, until_s: float = math.inf) -> float:
    """Smallest distance between two timed tracks (rows ``[t, x, y, z]``, linear between
    rows, holding after their last row) from their common start to the later end, or to
    ``until_s`` (same clock) when that comes first: a track that ends early at its goal holds
    there, but one that goes on past the other's horizon must not meet it where it ends."""
    t0 = max(a[0, 0], b[0, 0])
    t1 = max(min(max(a[-1, 0], b[-1, 0]), until_s), t0)
    t = np.union1d(a[:, 0], b[:, 0])
    t = np.union1d(t[(t >= t0) & (t <= t1)], [t0, t1])
    pa = np.stack([np.interp(t, a[:, 0], a[:, k]) for k in (1, 2, 3)], axis=-1)
    pb = np.stack([np.interp(t, b[:, 0], b[:, k]) for k in (1, 2, 3)], axis=-1)
    r = pa - pb
    if len(t) == 1:
        return float(np.linalg.norm(r[0]))
    r0, dr = r[:-1], np.diff(r, axis=0)
    dd = np.einsum("ij,ij->i", dr, dr)
    with np.errstate(invalid="ignore", divide="ignore"):
        tau = np.where(dd > 0, np.clip(-np.einsum("ij,ij->i", r0, dr) / dd, 0.0, 1.0), 0.0)
    closest = r0 + tau[:, None] * dr
    return float(min(np.sqrt(np.einsum("ij,ij->i", closest, closest)).min(), np.linalg.norm(r[-1])))
