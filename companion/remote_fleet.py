"""Vehicles flown by *other* companions, as this companion's flight sees them.

Another companion publishes each of its vehicles (over MQTT, :mod:`companion.fleet_mqtt`): the
position and velocity, the keep-out radius, where it will fly while it flies its plan, takes off
or lands (empty while it avoids; its velocity is then the intended one, and the one it flies
comes too), its transponder's address, and a right-of-way
rank, its planned UAV number (none while it takes off or lands: it gives way to nobody). :class:`RemoteVehicle` is that state on
this companion's clock and frame (scenario ENU units, vehicle seconds).

Right of way mirrors the one between the vehicles of one companion
(:mod:`companion.fleet_flight`): between two vehicles that both fly their plans, only the one
with the larger rank starts an episode, judged on the other's planned trajectory; a remote
vehicle off its plan (no trajectory) is predicted at constant velocity and may make any of ours
avoid; equal or missing ranks let both judge on the trajectory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

_EMPTY = np.zeros((0, 4))
_EMPTY.flags.writeable = False


@dataclass(frozen=True, eq=False)
class RemoteVehicle:
    """Another companion's vehicle observed at ``time_s`` (this companion's clock, vehicle s).

    ``position`` (3,) units, ``velocity`` (3,) units/s, ``radius`` units (the keep-out radius
    its companion asks for), ``trajectory`` ``(N, 4)`` rows ``[t_s, x, y, z]`` on this clock
    (empty when it is off its plan), ``priority`` its right-of-way rank (lower goes first) or
    None. ``companion`` names who flies it. ``flown_velocity`` (units/s): the velocity it
    reports, when ``velocity`` is its intention (while it avoids); ``icao`` its ADS-B Out
    address; both None when not sent.
    """

    track_id: str
    companion: str
    time_s: float
    position: np.ndarray
    velocity: np.ndarray
    radius: float
    trajectory: np.ndarray = field(default_factory=lambda: _EMPTY)
    priority: int | None = None
    flown_velocity: np.ndarray | None = None
    icao: int | None = None

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=float).reshape(-1)
        v = np.asarray(self.velocity, dtype=float).reshape(-1)
        if (
            p.shape != (3,)
            or v.shape != (3,)
            or not (np.isfinite(p).all() and np.isfinite(v).all())
        ):
            raise ValueError(f"{self.track_id}: position and velocity must be 3 finite numbers")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"{self.track_id}: radius must be positive, got {self.radius!r}")
        t = np.asarray(self.trajectory, dtype=float)
        if t.ndim != 2 or t.shape[1] != 4:
            raise ValueError(f"{self.track_id}: trajectory must be (N, 4), got {t.shape}")
        if self.flown_velocity is not None:
            flown = np.asarray(self.flown_velocity, dtype=float).reshape(-1)
            if flown.shape != (3,) or not np.isfinite(flown).all():
                raise ValueError(f"{self.track_id}: flown_velocity must be 3 finite numbers")
            object.__setattr__(self, "flown_velocity", flown)
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "velocity", v)
        object.__setattr__(self, "trajectory", t)

    @property
    def on_plan(self) -> bool:
        """Does it fly its plan (it published a trajectory with at least two points)?"""
        return len(self.trajectory) >= 2

    def position_at(self, t_s: float) -> np.ndarray:
        """Constant-velocity prediction at ``t_s`` (units)."""
        return self.position + self.velocity * (t_s - self.time_s)

    def future(self, now_s: float) -> np.ndarray:
        """Its planned trajectory as rows ``[t from now_s, x, y, z]`` (what
        :meth:`companion.avoidance.AvoidanceSupervisor.check` takes as a known future)."""
        rows = self.trajectory.copy()
        rows[:, 0] -= now_s
        return rows

    def gives_way_to(self, priority: int | None) -> bool:
        """True when a vehicle of rank ``priority`` on its plan has the right of way over this
        one (both ranks known, ours smaller)."""
        return self.priority is not None and priority is not None and priority < self.priority
