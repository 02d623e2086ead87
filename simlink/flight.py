"""Guidance behaviours shared by both personalities: what one vehicle is doing right now.

A :class:`Flight` owns row ``index`` of the world's command arrays and writes it when the
behaviour changes (take off, hold, go to, land, follow a setpoint). Positions are ENU metres,
speeds m/s, headings radians clockwise from north. Events come back from the world step:
:meth:`Flight.on_arrival` when the navigation target is reached, :meth:`Flight.on_contact`
when the vehicle touches the ground while airborne.
"""

from __future__ import annotations

import enum
import math

import numpy as np

from simlink.world import World


class Phase(enum.Enum):
    """What the guidance is doing (independent of the personality's mode names)."""

    GROUND = "ground"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    GOTO = "goto"
    LAND = "land"
    SETPOINT = "setpoint"


class Contact(enum.Enum):
    """How a ground contact in flight ended."""

    TOUCHDOWN = "touchdown"
    CRASH = "crash"


class Flight:
    """Behaviour of one vehicle: writes the world's command row ``index``."""

    def __init__(self, world: World, index: int) -> None:
        self.world = world
        self.i = index
        self._phase = Phase.GROUND
        self.armed = False
        self.cruise_speed_m_s = world.profile.cruise_speed_m_s
        self.land_speed_m_s = world.profile.land_speed_m_s
        self.takeoff_speed_m_s = world.profile.takeoff_speed_m_s
        self._clear()

    # -- state ------------------------------------------------------------------------------

    @property
    def phase(self) -> Phase:
        return self._phase

    @phase.setter
    def phase(self, value: Phase) -> None:
        self._phase = value
        self.world.in_transition[self.i] = value in (Phase.TAKEOFF, Phase.LAND)

    @property
    def position(self) -> np.ndarray:
        return self.world.state.position[self.i]

    @property
    def velocity(self) -> np.ndarray:
        return self.world.state.velocity[self.i]

    @property
    def heading(self) -> float:
        return float(self.world.state.heading[self.i])

    @property
    def landed(self) -> bool:
        return bool(self.world.landed[self.i])

    def ground_below(self) -> float:
        p = self.position
        return float(self.world.ground(p[0], p[1]))

    # -- command row ------------------------------------------------------------------------

    def _clear(self) -> None:
        c, i = self.world.command, self.i
        c.target_position[i] = np.nan
        c.target_velocity[i] = np.nan
        c.speed_limit[i] = self.cruise_speed_m_s
        c.climb_limit[i] = np.inf
        c.descent_limit[i] = np.inf
        c.target_heading[i] = np.nan
        c.yaw_rate[i] = np.nan
        c.powered[i] = self.armed and not self.landed
        self.world.arrival_target[i] = np.nan
        self.world.arrival_radius[i] = np.nan

    def _expect_arrival(self, target: np.ndarray, radius_m: float) -> None:
        self.world.arrival_target[self.i] = target
        self.world.arrival_radius[self.i] = radius_m

    def set_armed(self, armed: bool) -> None:
        self.armed = armed
        self.world.command.powered[self.i] = armed and not self.landed
        if not armed and self.landed:
            self.on_ground()

    # -- behaviours -------------------------------------------------------------------------

    def on_ground(self) -> None:
        """Sit on the ground (motors idle or off)."""
        self.world.landed[self.i] = True
        self.phase = Phase.GROUND
        self._clear()

    def takeoff(self, altitude_z_m: float, *, tolerance_m: float) -> None:
        """Climb vertically to ENU altitude ``altitude_z_m``; arrival is signalled."""
        p = self.position.copy()
        self.world.landed[self.i] = False
        self.phase = Phase.TAKEOFF
        self._clear()
        c, i = self.world.command, self.i
        target = np.array([p[0], p[1], altitude_z_m])
        c.target_position[i] = target
        c.climb_limit[i] = self.takeoff_speed_m_s
        c.target_heading[i] = self.heading
        c.powered[i] = True
        self._expect_arrival(target, tolerance_m)

    def hold(self, at: np.ndarray | None = None, heading: float = math.nan) -> None:
        """Hover at ``at`` (default: where the vehicle is now)."""
        if self.landed:
            self.on_ground()
            return
        self.phase = Phase.HOLD
        self._clear()
        target = self.position.copy() if at is None else np.asarray(at, dtype=float)
        self.world.command.target_position[self.i] = target
        self.world.command.target_heading[self.i] = self.heading if math.isnan(heading) else heading

    def goto(
        self,
        target: np.ndarray,
        *,
        radius_m: float,
        speed_m_s: float | None = None,
        heading: float = math.nan,
    ) -> None:
        """Fly to ``target`` at cruise speed; arrival within ``radius_m`` is signalled."""
        self.phase = Phase.GOTO
        self._clear()
        c, i = self.world.command, self.i
        target = np.asarray(target, dtype=float)
        c.target_position[i] = target
        c.speed_limit[i] = self.cruise_speed_m_s if speed_m_s is None else speed_m_s
        c.target_heading[i] = heading
        c.powered[i] = True
        self._expect_arrival(target, radius_m)

    def land(self, at_xy: np.ndarray | None = None) -> None:
        """Descend at the landing speed over ``at_xy`` (default: here) until touchdown."""
        if self.landed:
            self.on_ground()
            return
        p = self.position
        xy = p[:2].copy() if at_xy is None else np.asarray(at_xy, dtype=float)[:2]
        self.phase = Phase.LAND
        self._clear()
        c, i = self.world.command, self.i
        c.target_position[i] = [xy[0], xy[1], np.nan]
        c.target_velocity[i] = [np.nan, np.nan, -self.land_speed_m_s]
        c.descent_limit[i] = self.land_speed_m_s
        c.target_heading[i] = self.heading
        c.powered[i] = True

    def follow(
        self,
        position: np.ndarray,
        velocity: np.ndarray,
        heading: float = math.nan,
        yaw_rate: float = math.nan,
    ) -> None:
        """Track an external setpoint: per channel a position (NaN: none) and a velocity."""
        self.phase = Phase.SETPOINT
        self._clear()
        c, i = self.world.command, self.i
        c.target_position[i] = position
        c.target_velocity[i] = velocity
        c.speed_limit[i] = np.inf
        c.target_heading[i] = heading
        c.yaw_rate[i] = yaw_rate
        c.powered[i] = True
        if self.landed:
            self.world.landed[self.i] = False

    # -- events -----------------------------------------------------------------------------

    def classify_contact(self, velocity_before: np.ndarray) -> Contact:
        """Touchdown if the contact was soft (vertical speed within the touchdown speed and
        little horizontal speed), else a crash."""
        limit = self.world.profile.touchdown_speed_m_s
        vz = -float(velocity_before[2])
        vxy = float(np.hypot(velocity_before[0], velocity_before[1]))
        if vz <= limit and vxy <= 0.5 * limit:
            return Contact.TOUCHDOWN
        return Contact.CRASH
