"""What the companion knows about one vehicle, from the messages it sends."""

from __future__ import annotations

import contextlib

from companion.dialect import Message, mavlink
from companion.items import GeoPoint
from companion.protocols.base import Addressing
from companion.protocols.modes import autopilot_name, is_armed, mode_name


class Vehicle:
    """A vehicle (an autopilot component heard by its HEARTBEAT) on a connection.

    Updated by the connection as messages arrive; read it, do not write it. ``latest`` holds the
    newest message of each type from this system, except the mission-transfer requests and
    items a running transfer takes undecoded (the connection's raw path: they reach the
    transfer, the streams and the tlog, not ``latest``). Times are on the connection's clock (s).
    """

    def __init__(self, heartbeat: Message, now: float) -> None:
        self.sysid: int = heartbeat.get_srcSystem()
        self.compid: int = heartbeat.get_srcComponent()
        self.autopilot: int = heartbeat.autopilot
        self.mav_type: int = heartbeat.type
        self.heartbeat: Message = heartbeat
        self.first_seen_s = now
        self.last_heartbeat_s = now
        self.connected = True
        self.home: GeoPoint | None = None
        self.latest: dict[str, Message] = {}
        self.route: tuple[object, object] | None = None
        """(transport, peer) the vehicle was last heard through."""

    def __repr__(self) -> str:
        state = "connected" if self.connected else "lost"
        return f"<Vehicle sysid={self.sysid} {autopilot_name(self.autopilot)} {self.mode} {state}>"

    @property
    def autopilot_name(self) -> str:
        return autopilot_name(self.autopilot)

    @property
    def armed(self) -> bool:
        return is_armed(self.heartbeat)

    @property
    def custom_mode(self) -> int:
        return self.heartbeat.custom_mode

    @property
    def mode(self) -> str:
        """Flight mode name from the last HEARTBEAT (see :mod:`companion.protocols.modes`)."""
        return mode_name(self.autopilot, self.heartbeat.custom_mode)

    def addressing(self, own_system: int, own_component: int) -> Addressing:
        return Addressing(own_system, own_component, self.sysid, self.compid)

    def update(self, msg: Message, now: float) -> bool:
        """Take in a message from this system; returns True when it was the autopilot's
        HEARTBEAT (the one that keeps the link alive)."""
        kind = msg.get_type()
        self.latest[kind] = msg
        if kind == "HOME_POSITION":
            with contextlib.suppress(ValueError):
                self.home = GeoPoint.from_home_position(msg)
        if (
            kind == "HEARTBEAT"
            and msg.get_srcComponent() == self.compid
            and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
        ):
            self.heartbeat = msg
            self.autopilot = msg.autopilot
            self.mav_type = msg.type
            self.last_heartbeat_s = now
            return True
        return False
