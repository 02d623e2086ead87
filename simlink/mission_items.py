"""Mission items as the vehicle stores them, and conversions to and from the wire forms.

Coordinates are kept in their natural units as floats: degrees for global frames, metres for
local frames, raw param5/param6 for the MISSION frame. MISSION_ITEM_INT carries global
coordinates as degrees * 1e7 and local ones as metres * 1e4 (MAVLink spec); MISSION_ITEM
carries floats.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, replace

from simlink.mavlink_codec import MAVLinkMessage, mavlink

GLOBAL_FRAMES = frozenset(
    {
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
LOCAL_FRAMES = frozenset({mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_ENU})
AMSL_FRAMES = frozenset({mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT})
RELATIVE_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}
)
TERRAIN_FRAMES = frozenset(
    {mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
)
FLOAT_TO_INT_FRAME = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
INT_TO_FLOAT_FRAME = {v: k for k, v in FLOAT_TO_INT_FRAME.items()}


@dataclass(frozen=True)
class MissionItem:
    """One stored mission item (MISSION_ITEM_INT fields, coordinates in natural units)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: float
    y: float
    z: float
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @classmethod
    def from_message(cls, msg: MAVLinkMessage) -> MissionItem:
        """From MISSION_ITEM_INT or the legacy MISSION_ITEM."""
        x, y = float(msg.x), float(msg.y)
        if msg.get_type() == "MISSION_ITEM_INT":
            if msg.frame in GLOBAL_FRAMES:
                x, y = x * 1e-7, y * 1e-7
            elif msg.frame in LOCAL_FRAMES:
                x, y = x * 1e-4, y * 1e-4
        return cls(
            seq=int(msg.seq),
            frame=int(msg.frame),
            command=int(msg.command),
            current=int(msg.current),
            autocontinue=int(msg.autocontinue),
            param1=float(msg.param1),
            param2=float(msg.param2),
            param3=float(msg.param3),
            param4=float(msg.param4),
            x=x,
            y=y,
            z=float(msg.z),
            mission_type=int(getattr(msg, "mission_type", 0)),
        )

    def as_seq(self, seq: int, current: int = 0) -> MissionItem:
        return replace(self, seq=seq, current=current)

    def reported_in(self, int_frames: bool) -> MissionItem:
        """This item with its global frame numbered as ``_INT`` (5/6/11) or float (0/3/10)."""
        table = FLOAT_TO_INT_FRAME if int_frames else INT_TO_FLOAT_FRAME
        frame = table.get(self.frame, self.frame)
        return self if frame == self.frame else replace(self, frame=frame)

    def _fields(self, x: float, y: float) -> tuple:
        return (
            self.seq, self.frame, self.command, self.current, self.autocontinue,
            self.param1, self.param2, self.param3, self.param4, x, y, self.z, self.mission_type,
        )  # fmt: skip

    def to_item_int(self, target_system: int, target_component: int) -> MAVLinkMessage:
        if self.frame in GLOBAL_FRAMES:
            x, y = round(self.x * 1e7), round(self.y * 1e7)
        elif self.frame in LOCAL_FRAMES:
            x, y = round(self.x * 1e4), round(self.y * 1e4)
        else:
            x, y = round(self.x), round(self.y)
        fields = self._fields(_int32(x), _int32(y))
        return mavlink.MAVLink_mission_item_int_message(target_system, target_component, *fields)

    def to_item_float(self, target_system: int, target_component: int) -> MAVLinkMessage:
        fields = self._fields(self.x, self.y)
        return mavlink.MAVLink_mission_item_message(target_system, target_component, *fields)

    def coordinate_problem(self) -> int | None:
        """A MAV_MISSION_RESULT naming a non-finite or out-of-range field, or None."""
        for value, code in (
            (self.param1, mavlink.MAV_MISSION_INVALID_PARAM1),
            (self.param2, mavlink.MAV_MISSION_INVALID_PARAM2),
            (self.param3, mavlink.MAV_MISSION_INVALID_PARAM3),
        ):
            if math.isinf(value):
                return code
        if self.frame in GLOBAL_FRAMES:
            if not (math.isfinite(self.x) and -90.0 <= self.x <= 90.0):
                return mavlink.MAV_MISSION_INVALID_PARAM5_X
            if not (math.isfinite(self.y) and -180.0 <= self.y <= 180.0):
                return mavlink.MAV_MISSION_INVALID_PARAM6_Y
            if not math.isfinite(self.z):
                return mavlink.MAV_MISSION_INVALID_PARAM7
        return None


def _int32(v: int) -> int:
    return max(-(2**31), min(2**31 - 1, int(v)))


def mission_crc(items: tuple[MissionItem, ...]) -> int:
    """An opaque, non-zero identifier of a mission's content (CRC32 of the items)."""
    crc = 0
    for it in items:
        crc = zlib.crc32(
            struct.pack(
                "<HHBB7d",
                it.frame,
                it.command,
                it.autocontinue,
                0,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
            ),
            crc,
        )
    return crc or 1
