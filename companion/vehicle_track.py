"""What the companion observes of one flying vehicle, in the planning frame.

Fed with the vehicle's ``GLOBAL_POSITION_INT`` (position, velocity), ``ATTITUDE`` (heading),
``HEARTBEAT`` (armed, mode, emergency), ``EXTENDED_SYS_STATE`` (landed state) and
``MISSION_ITEM_REACHED``. Positions are scenario ENU units, velocities units/s, times vehicle
seconds on the supervisor's clock at receipt. The flown track is kept at ``sample_interval_s``
(plus every sample at which the caller asks for it with ``mark``); the distance flown sums every
position received.
"""

from __future__ import annotations

import math

import numpy as np

from companion.dialect import Message, mavlink
from companion.local_frame import LocalFrame
from companion.protocols.modes import is_armed


class VehicleTrack:
    """Observed state of vehicle ``sysid`` (see the module docstring)."""

    def __init__(self, sysid: int, frame: LocalFrame, *, sample_interval_s: float = 0.5) -> None:
        if not sample_interval_s > 0:
            raise ValueError(f"sample_interval_s must be positive, got {sample_interval_s!r}")
        self.sysid = sysid
        self.frame = frame
        self.sample_interval_s = sample_interval_s
        self.position: np.ndarray | None = None
        self.velocity = np.zeros(3)
        self.time_s = -math.inf
        self.heading_rad = 0.0
        self.armed = False
        self.custom_mode: int | None = None
        self.emergency = False
        self.landed_state = mavlink.MAV_LANDED_STATE_UNDEFINED
        self.relative_alt_m = 0.0
        self.airborne_seen = False
        self.reached: set[int] = set()
        self.track: list[list[float]] = []
        self.distance_units = 0.0
        self.first_airborne_s: float | None = None
        self.last_airborne_s: float | None = None
        self._last_sample_s = -math.inf

    @property
    def airborne(self) -> bool:
        """In the air now (armed and not reported on the ground)."""
        return (
            self.armed
            and self.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND
            and (
                self.landed_state != mavlink.MAV_LANDED_STATE_UNDEFINED or self.relative_alt_m > 0.5
            )
        )

    def position_at(self, now_s: float) -> np.ndarray | None:
        """Position extrapolated to ``now_s`` with the last velocity (at most 1 s ahead)."""
        if self.position is None:
            return None
        dt = min(max(now_s - self.time_s, 0.0), 1.0)
        return self.position + self.velocity * dt

    def on_position(self, msg: Message, now_s: float) -> None:
        p = self.frame.to_enu(msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0)
        if not np.all(np.isfinite(p)):
            return
        if self.position is not None:
            self.distance_units += float(np.linalg.norm(p - self.position))
        self.position = p
        self.velocity = self.frame.ned_cm_s_to_enu(msg.vx, msg.vy, msg.vz)
        self.time_s = now_s
        self.relative_alt_m = msg.relative_alt / 1000.0
        if msg.hdg != 65535:
            self.heading_rad = math.radians(msg.hdg / 100.0)
        if self.airborne:
            self.airborne_seen = True
            if self.first_airborne_s is None:
                self.first_airborne_s = now_s
            self.last_airborne_s = now_s
        if now_s - self._last_sample_s >= self.sample_interval_s:
            self.mark(now_s)

    def mark(self, now_s: float) -> None:
        """Add the current position to the track now."""
        if self.position is not None:
            self.track.append([float(now_s), *(float(v) for v in self.position)])
            self._last_sample_s = now_s

    def on_attitude(self, msg: Message) -> None:
        if math.isfinite(msg.yaw):
            self.heading_rad = float(msg.yaw) % (2.0 * math.pi)

    def on_heartbeat(self, msg: Message) -> None:
        self.armed = is_armed(msg)
        self.custom_mode = int(msg.custom_mode)
        self.emergency = msg.system_status == mavlink.MAV_STATE_EMERGENCY
        if self.airborne:
            self.airborne_seen = True

    def on_extended_sys_state(self, msg: Message) -> None:
        self.landed_state = int(msg.landed_state)
        if self.airborne:
            self.airborne_seen = True

    def on_item_reached(self, msg: Message) -> None:
        self.reached.add(int(msg.seq))

    @property
    def finished(self) -> bool:
        """Flew and is now disarmed (landed and auto-disarmed, or crashed)."""
        return self.airborne_seen and not self.armed
