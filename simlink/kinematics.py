"""Kinematic multirotor model: a pure, vectorized ``step(state, command, limits, dt, ground)``.

Frame: local ENU in metres about the scenario origin (x east, y north, z up). Velocities in m/s,
accelerations in m/s^2, headings in radians clockwise from north (the MAVLink/NED convention).
Every array has a leading vehicle axis of length N, so one call steps the whole fleet.

The model is a point mass with a cascaded controller: a position target becomes a desired
velocity (proportional, braking-limited so the vehicle can stop at the target), the velocity
follows the desired one under acceleration limits, and the heading turns at a bounded rate.
Horizontal (x, y) and vertical (z) channels are controlled independently: each channel follows
its position target when that is finite, else its velocity target, else brakes to a stop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mission.scenario import Scenario

GRAVITY_M_S2 = 9.80665

GroundFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""Ground height z (m, ENU) at arrays of x, y (m)."""


def _require_positive(obj: object) -> None:
    """Every float field of the dataclass ``obj`` must be positive and finite."""
    for name, value in vars(obj).items():
        if isinstance(value, float | int) and (not np.isfinite(value) or value <= 0):
            raise ValueError(
                f"{type(obj).__name__}.{name} must be positive and finite, got {value}"
            )


@dataclass(frozen=True)
class Limits:
    """Kinematic limits of one airframe (applied to every vehicle of the fleet).

    Speeds in m/s, accelerations in m/s^2, ``max_yaw_rate`` in rad/s, ``position_gain`` in 1/s
    (desired speed per metre of position error, before the braking and speed limits).
    """

    max_horizontal_speed: float
    max_climb_rate: float
    max_descent_rate: float
    max_horizontal_accel: float
    max_vertical_accel: float
    max_yaw_rate: float
    position_gain: float = 1.0

    def __post_init__(self) -> None:
        _require_positive(self)

    @classmethod
    def default_envelope(cls, cruise: float) -> Limits:
        """The default envelope for a cruise speed ``cruise`` (any length unit per second):
        horizontal speed 2.5 times it, climb 0.75, descent 0.5, horizontal acceleration 1.5
        cruise speeds per second, vertical 1.0, yaw rate 90 deg/s."""
        return cls(
            max_horizontal_speed=2.5 * cruise,
            max_climb_rate=0.75 * cruise,
            max_descent_rate=0.5 * cruise,
            max_horizontal_accel=1.5 * cruise,
            max_vertical_accel=1.0 * cruise,
            max_yaw_rate=np.radians(90.0),
        )


@dataclass(frozen=True)
class VehicleProfile:
    """Flight envelope and autopilot defaults of the emulated airframe, in metres and seconds.

    Derived from a scenario by :meth:`for_scenario` so that a scenario scaled to ``unit_m``
    metres per unit flies the same shape in the same time: speeds scale with the scenario's
    cruise speed (units/s times ``unit_m``), lengths with ``unit_m``.
    """

    limits: Limits
    cruise_speed_m_s: float
    land_speed_m_s: float
    takeoff_speed_m_s: float
    acceptance_radius_m: float
    takeoff_altitude_m: float
    rtl_altitude_m: float
    touchdown_speed_m_s: float

    def __post_init__(self) -> None:
        _require_positive(self)

    @classmethod
    def for_scenario(cls, scenario: Scenario, unit_m: float) -> VehicleProfile:
        """The default envelope for ``scenario`` flown at ``unit_m`` metres per unit.

        With ``V`` the scenario's cruise speed in m/s: maximum horizontal speed 2.5 V, climb
        0.75 V, descent 0.5 V, landing 0.35 V, horizontal acceleration 1.5 V per second,
        vertical 1.0 V per second, yaw rate 90 deg/s; acceptance radius 1 unit; take-off height
        the start point's height above ground (so a default take-off ends where plans begin);
        RTL height the highest terrain above home plus the scenario's minimum clearance.
        """
        if unit_m <= 0 or not np.isfinite(unit_m):
            raise ValueError(f"unit_m must be positive, got {unit_m}")
        v = scenario.uavs.speed * unit_m
        terrain = scenario.terrain_model()
        start = np.asarray(scenario.uavs.start[0], dtype=float)
        ground = float(terrain.height(start[0], start[1]))
        takeoff_units = max(start[2] - ground, 1.0)
        size = scenario.space.size
        _, _, heights = terrain.sample_grid(size[0], size[1], max(min(size[0], size[1]) / 100, 0.5))
        rtl_units = float(heights.max()) - ground + scenario.constraints.min_clearance
        rtl_units = max(rtl_units, takeoff_units)
        limits = Limits.default_envelope(v)
        return cls(
            limits=limits,
            cruise_speed_m_s=v,
            land_speed_m_s=0.35 * v,
            takeoff_speed_m_s=0.75 * v,
            acceptance_radius_m=1.0 * unit_m,
            takeoff_altitude_m=takeoff_units * unit_m,
            rtl_altitude_m=rtl_units * unit_m,
            touchdown_speed_m_s=0.6 * v,
        )


@dataclass(frozen=True)
class State:
    """Fleet state: ``position`` (N, 3) m ENU, ``velocity`` (N, 3) m/s ENU, ``heading`` (N,) rad
    clockwise from north."""

    position: np.ndarray
    velocity: np.ndarray
    heading: np.ndarray

    @classmethod
    def at_rest(cls, position: np.ndarray, heading: np.ndarray | None = None) -> State:
        p = np.array(position, dtype=float).reshape(-1, 3)
        h = np.zeros(len(p)) if heading is None else np.array(heading, dtype=float)
        return cls(p, np.zeros_like(p), h)


@dataclass
class Command:
    """What each vehicle is asked to do this step; NaN means "not commanded".

    ``target_position`` (N, 3) m ENU per channel (x, y together; z alone);
    ``target_velocity`` (N, 3) m/s ENU, a velocity command or, with a position target, a
    feed-forward; ``speed_limit`` (N,) horizontal m/s; ``climb_limit`` and ``descent_limit``
    (N,) m/s (positive numbers); ``target_heading`` (N,) rad (NaN: face the direction of
    horizontal motion); ``yaw_rate`` (N,) rad/s (used when finite and no heading is given);
    ``powered`` (N,) bool: motors running. An unpowered vehicle in the air falls.
    ``track_start`` (N, 3) m ENU: where the current leg began (NaN: no leg). With a full 3D
    position target, a vehicle with a leg flies the straight line from ``track_start`` to the
    target, as PX4 and ArduPilot do between mission waypoints (see :func:`step`).
    """

    target_position: np.ndarray
    target_velocity: np.ndarray
    speed_limit: np.ndarray
    climb_limit: np.ndarray
    descent_limit: np.ndarray
    target_heading: np.ndarray
    yaw_rate: np.ndarray
    powered: np.ndarray
    track_start: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.track_start is None:
            self.track_start = np.full(self.target_position.shape, np.nan)

    @classmethod
    def idle(cls, n: int) -> Command:
        nan3 = np.full((n, 3), np.nan)
        return cls(
            target_position=nan3.copy(),
            target_velocity=nan3.copy(),
            speed_limit=np.full(n, np.inf),
            climb_limit=np.full(n, np.inf),
            descent_limit=np.full(n, np.inf),
            target_heading=np.full(n, np.nan),
            yaw_rate=np.full(n, np.nan),
            powered=np.zeros(n, dtype=bool),
            track_start=nan3.copy(),
        )


def _braked_speed(distance: np.ndarray, accel: float, gain: float) -> np.ndarray:
    """Speed (m/s) from which the vehicle can still stop within ``distance`` (m)."""
    return np.minimum(np.sqrt(2.0 * accel * distance), gain * distance)


def step(
    state: State, command: Command, limits: Limits, dt: float, ground: GroundFn
) -> tuple[State, np.ndarray]:
    """Advance the fleet by ``dt`` seconds.

    Returns the new state and a boolean (N,) mask of vehicles that are in contact with the
    ground after the step (their altitude is clamped to the ground height and their downward
    velocity removed). Pure: the inputs are not modified.
    """
    if dt <= 0:
        raise ValueError(f"dt must be positive, got {dt}")
    pos, vel = state.position, state.velocity
    tp, tv = command.target_position, command.target_velocity
    lim = limits

    # Horizontal channel: position target -> desired velocity, else velocity target, else stop.
    err_xy = tp[:, :2] - pos[:, :2]
    has_pos_xy = np.isfinite(err_xy).all(axis=1)
    err_xy = np.where(has_pos_xy[:, None], err_xy, 0.0)
    dist_xy = np.hypot(err_xy[:, 0], err_xy[:, 1])
    speed_cap = np.minimum(command.speed_limit, lim.max_horizontal_speed)
    speed = np.minimum(
        _braked_speed(dist_xy, lim.max_horizontal_accel, lim.position_gain), speed_cap
    )
    with np.errstate(invalid="ignore", divide="ignore"):
        unit_xy = np.where(dist_xy[:, None] > 1e-9, err_xy / dist_xy[:, None], 0.0)
    ff_xy = np.where(np.isfinite(tv[:, :2]), tv[:, :2], 0.0)
    v_xy = np.where(has_pos_xy[:, None], unit_xy * speed[:, None] + ff_xy, ff_xy)
    v_xy_norm = np.hypot(v_xy[:, 0], v_xy[:, 1])
    scale = np.where(v_xy_norm > speed_cap, speed_cap / np.maximum(v_xy_norm, 1e-12), 1.0)
    v_xy = v_xy * scale[:, None]

    # Vertical channel.
    climb = np.minimum(command.climb_limit, lim.max_climb_rate)
    descent = np.minimum(command.descent_limit, lim.max_descent_rate)
    err_z = tp[:, 2] - pos[:, 2]
    has_pos_z = np.isfinite(err_z)
    err_z = np.where(has_pos_z, err_z, 0.0)
    vz_pos = np.sign(err_z) * _braked_speed(
        np.abs(err_z), lim.max_vertical_accel, lim.position_gain
    )
    ff_z = np.where(np.isfinite(tv[:, 2]), tv[:, 2], 0.0)
    v_z = np.clip(np.where(has_pos_z, vz_pos + ff_z, ff_z), -descent, climb)

    on_leg = has_pos_xy & has_pos_z & np.isfinite(command.track_start).all(axis=1)
    if on_leg.any():
        v_leg = _line_velocity(
            pos[on_leg], command.track_start[on_leg], tp[on_leg], speed_cap[on_leg],
            climb[on_leg], descent[on_leg], lim,
        )  # fmt: skip
        v_xy[on_leg] = v_leg[:, :2]
        v_z[on_leg] = v_leg[:, 2]

    # Velocity follows the desired one under acceleration limits.
    dv_xy = v_xy - vel[:, :2]
    dv_norm = np.hypot(dv_xy[:, 0], dv_xy[:, 1])
    max_dv = lim.max_horizontal_accel * dt
    dv_xy = dv_xy * np.where(dv_norm > max_dv, max_dv / np.maximum(dv_norm, 1e-12), 1.0)[:, None]
    max_dvz = lim.max_vertical_accel * dt
    dv_z = np.clip(v_z - vel[:, 2], -max_dvz, max_dvz)
    new_vel = np.empty_like(vel)
    new_vel[:, :2] = vel[:, :2] + dv_xy
    new_vel[:, 2] = vel[:, 2] + dv_z

    powered = command.powered
    # Unpowered: free fall in the air, at rest on the ground (handled by the contact below).
    falling_vel = vel.copy()
    falling_vel[:, 2] -= GRAVITY_M_S2 * dt
    new_vel = np.where(powered[:, None], new_vel, falling_vel)

    new_pos = pos + 0.5 * (vel + new_vel) * dt
    ground_z = ground(new_pos[:, 0], new_pos[:, 1])
    contact = new_pos[:, 2] <= ground_z
    new_pos[:, 2] = np.where(contact, ground_z, new_pos[:, 2])
    new_vel[:, 2] = np.where(contact, np.maximum(new_vel[:, 2], 0.0), new_vel[:, 2])
    at_rest = contact & ~powered
    new_vel = np.where(at_rest[:, None], 0.0, new_vel)

    # Heading: the commanded one, else the direction of travel, else a commanded rate.
    ground_speed = np.hypot(new_vel[:, 0], new_vel[:, 1])
    travel_heading = np.arctan2(new_vel[:, 0], new_vel[:, 1])  # ENU east/north -> from north
    moving = ground_speed > 0.2 * max(lim.max_horizontal_speed, 1e-9) / 2.5
    desired = np.where(
        np.isfinite(command.target_heading),
        command.target_heading,
        np.where(moving & powered, travel_heading, np.nan),
    )
    heading = state.heading
    max_turn = lim.max_yaw_rate * dt
    turn = np.clip(
        _wrap_pi(np.where(np.isfinite(desired), desired, heading) - heading), -max_turn, max_turn
    )
    rate = np.where(np.isfinite(command.yaw_rate), command.yaw_rate, 0.0)
    rate_turn = np.clip(rate, -lim.max_yaw_rate, lim.max_yaw_rate) * dt
    turn = np.where(np.isfinite(desired), turn, np.where(powered, rate_turn, 0.0))
    new_heading = np.mod(heading + turn, 2.0 * np.pi)
    return State(new_pos, new_vel, new_heading), contact


def _line_velocity(
    pos: np.ndarray,
    start: np.ndarray,
    target: np.ndarray,
    speed_cap: np.ndarray,
    climb: np.ndarray,
    descent: np.ndarray,
    lim: Limits,
) -> np.ndarray:
    """Desired velocity (K, 3) m/s to fly the straight 3D line from ``start`` to ``target``.

    Along the line: the largest speed whose horizontal part stays within ``speed_cap`` and whose
    vertical part within ``climb``/``descent``, braking so that the vehicle can stop at the
    target (with the acceleration of the line's direction). Across it: the offset from the
    closest point of the line times the position gain. The sum is then limited per channel."""
    leg = target - start
    length = np.linalg.norm(leg, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(length[:, None] > 1e-9, leg / length[:, None], 0.0)
    u_xy = np.hypot(u[:, 0], u[:, 1])
    u_z = u[:, 2]
    tiny = 1e-9
    cap = np.minimum(
        np.where(u_xy > tiny, speed_cap / np.maximum(u_xy, tiny), np.inf),
        np.where(
            u_z > tiny,
            climb / np.maximum(u_z, tiny),
            np.where(u_z < -tiny, descent / np.maximum(-u_z, tiny), np.inf),
        ),
    )
    accel = np.minimum(
        np.where(u_xy > tiny, lim.max_horizontal_accel / np.maximum(u_xy, tiny), np.inf),
        np.where(
            np.abs(u_z) > tiny, lim.max_vertical_accel / np.maximum(np.abs(u_z), tiny), np.inf
        ),
    )
    along = np.clip(np.einsum("ij,ij->i", pos - start, u), 0.0, length)
    closest = start + u * along[:, None]
    remaining = np.linalg.norm(target - pos, axis=1)
    speed = np.minimum(
        np.minimum(np.sqrt(2.0 * accel * remaining), lim.position_gain * remaining), cap
    )
    v = u * speed[:, None] + lim.position_gain * (closest - pos)
    short = length <= 1e-9
    v[short] = lim.position_gain * (target[short] - pos[short])
    v_xy = np.hypot(v[:, 0], v[:, 1])
    v[:, :2] *= np.where(v_xy > speed_cap, speed_cap / np.maximum(v_xy, tiny), 1.0)[:, None]
    v[:, 2] = np.clip(v[:, 2], -descent, climb)
    return v


def _wrap_pi(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi
