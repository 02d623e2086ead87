"""The simulated world: the fleet's kinematic state, the terrain and the moving obstacles.

Everything here is in the scaled metric frame: local ENU metres about the scenario origin
(the space's south-west ground corner, at ``home``), i.e. scenario units times ``unit_m``.
The world steps all vehicles at once with :func:`simlink.kinematics.step` and reports, per
step, which vehicles touched the ground while airborne, reached their navigation target or
have a timer due, so that only those vehicles' autopilots run Python code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mission.fleet import spawn_points
from mission.geo import enu_to_geodetic, geodetic_to_enu
from mission.obstacles import obstacle_states
from mission.scenario import Home, Scenario
from simlink.kinematics import Command, State, VehicleProfile, step


@dataclass(frozen=True)
class StepEvents:
    """Per-vehicle masks (N,) produced by one :meth:`World.step`."""

    contact: np.ndarray
    arrived: np.ndarray
    timer_due: np.ndarray

    @property
    def any(self) -> np.ndarray:
        return self.contact | self.arrived | self.timer_due


class World:
    """Fleet state, terrain and obstacles of one emulator run (metres, seconds)."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        unit_m: float,
        home: Home,
        vehicles: int,
        profile: VehicleProfile,
    ) -> None:
        if vehicles < 1:
            raise ValueError(f"vehicles must be at least 1, got {vehicles}")
        self.scenario = (
            scenario.with_uav_count(vehicles) if vehicles != scenario.uavs.count else scenario
        )
        self.unit_m = float(unit_m)
        self.home = home
        self.profile = profile
        self.n = vehicles
        self._terrain = self.scenario.terrain_model()
        spawn = spawn_points(self.scenario) * self.unit_m
        spawn[:, 2] = self.ground(spawn[:, 0], spawn[:, 1])
        self.spawn_m = spawn
        self.spawn_geodetic = self.to_geodetic(spawn)
        self.state = State.at_rest(spawn)
        self.command = Command.idle(vehicles)
        self.landed = np.ones(vehicles, dtype=bool)
        self.in_transition = np.zeros(vehicles, dtype=bool)
        self.arrival_target = np.full((vehicles, 3), np.nan)
        self.arrival_radius = np.full(vehicles, np.nan)
        self.next_deadline = np.full(vehicles, np.inf)
        self.prev_velocity = self.state.velocity
        self.time_s = 0.0
        self.obstacle_clock_start_s: float | None = None
        self._obstacles = self.scenario.obstacles
        self.obstacle_radius_m = np.array([o.radius for o in self._obstacles]) * self.unit_m

    # -- frames ---------------------------------------------------------------------------------

    def ground(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Terrain height (m, ENU z) under x, y (m)."""
        u = self.unit_m
        return self._terrain.height(np.asarray(x_m) / u, np.asarray(y_m) / u) * u

    def to_geodetic(self, enu_m: np.ndarray) -> np.ndarray:
        """(..., 3) ENU m -> (..., 3) [lat deg, lon deg, alt m AMSL]."""
        return enu_to_geodetic(enu_m, self.home, unit_m=1.0)

    def to_enu(self, lla: np.ndarray) -> np.ndarray:
        """(..., 3) [lat deg, lon deg, alt m AMSL] -> (..., 3) ENU m."""
        return geodetic_to_enu(lla, self.home, unit_m=1.0)

    # -- obstacles --------------------------------------------------------------------------------

    @property
    def obstacle_count(self) -> int:
        return len(self._obstacles)

    def obstacle_time_s(self) -> float:
        """Scenario time of the obstacles: 0 until the first vehicle leaves the ground."""
        if self.obstacle_clock_start_s is None:
            return 0.0
        return self.time_s - self.obstacle_clock_start_s

    def obstacles_m(self) -> tuple[np.ndarray, np.ndarray]:
        """Obstacle positions (M, 3) m ENU and velocities (M, 3) m/s at the current time."""
        if not self._obstacles:
            empty = np.zeros((0, 3))
            return empty, empty
        pos, vel = obstacle_states(self._obstacles, self.scenario.space, self.obstacle_time_s())
        return (
            pos * self.unit_m,
            vel * self.unit_m if self.obstacle_clock_start_s is not None else vel * 0.0,
        )

    # -- stepping ---------------------------------------------------------------------------------

    def step(self, dt: float) -> StepEvents:
        airborne = ~self.landed
        self.prev_velocity = self.state.velocity
        self.state, contact = step(self.state, self.command, self.profile.limits, dt, self.ground)
        self.time_s += dt
        if self.obstacle_clock_start_s is None and airborne.any():
            self.obstacle_clock_start_s = self.time_s - dt
        pos = self.state.position
        d = np.linalg.norm(pos - self.arrival_target, axis=1)
        arrived = d <= self.arrival_radius  # NaN compares False
        return StepEvents(
            contact=contact & airborne,
            arrived=arrived,
            timer_due=self.next_deadline <= self.time_s,
        )
