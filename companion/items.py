"""Missions as the autopilot stores them: MAVLink mission items in ``MISSION_ITEM_INT`` form.

A :class:`MissionItem` holds exactly what goes on the wire (``x``/``y`` are integers: degrees
times 1e7 for global frames; ``param1..4`` and ``z`` are float32 values), so that an item
uploaded and downloaded again compares equal. Transfer metadata (``seq``, ``current``,
``mission_type``, addressing) is not part of an item.

A :class:`Mission` is the ordered items *without* ArduPilot's home item 0 plus an optional
planned home position; :func:`to_wire` and :func:`from_wire` convert to and from the item list a
given autopilot stores (ArduPilot: home first).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from companion.dialect import mavlink

GLOBAL_INT_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
LEGACY_TO_INT_FRAME = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
"""Float-coordinate global frames and their ``_INT`` equivalents."""

NAV_COMMANDS_WITH_POSITION = {
    mavlink.MAV_CMD_NAV_WAYPOINT,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    mavlink.MAV_CMD_NAV_LOITER_TURNS,
    mavlink.MAV_CMD_NAV_LOITER_TIME,
    mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LOITER_TO_ALT,
    mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT,
}
"""Commands whose x, y, z are a position the vehicle flies to."""

INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1


_FLOAT32 = struct.Struct("<f")


def f32(value: float) -> float:
    """``value`` rounded to the nearest float32 (what MAVLink float fields carry); beyond the
    float32 range, infinity of its sign."""
    try:
        return _FLOAT32.unpack(_FLOAT32.pack(value))[0]
    except OverflowError:
        return math.copysign(math.inf, value)


def _same_float(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


@dataclass(frozen=True, eq=False)
class MissionItem:
    """One mission item. ``x``/``y``: latitude/longitude in degE7 for global frames (raw
    integers otherwise); ``z``: altitude in metres in ``frame``'s reference. Equality treats
    NaN parameters as equal (NaN means "use the default" in MAVLink)."""

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    autocontinue: bool = True

    def __post_init__(self) -> None:
        if not 0 <= int(self.command) <= 65535:
            raise ValueError(f"command must be a uint16, got {self.command}")
        if not 0 <= int(self.frame) <= 255:
            raise ValueError(f"frame must be a uint8, got {self.frame}")
        for name in ("x", "y"):
            v = int(getattr(self, name))
            if not INT32_MIN <= v <= INT32_MAX:
                raise ValueError(f"{name} must fit in int32, got {v}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "command", int(self.command))
        object.__setattr__(self, "frame", int(self.frame))
        for name in ("param1", "param2", "param3", "param4", "z"):
            object.__setattr__(self, name, f32(float(getattr(self, name))))
        object.__setattr__(self, "autocontinue", bool(self.autocontinue))
        if self.frame in GLOBAL_INT_FRAMES:
            if not -900_000_000 <= self.x <= 900_000_000:
                raise ValueError(f"x: latitude {self.x / 1e7:g} deg outside [-90, 90]")
            if not -1_800_000_000 <= self.y <= 1_800_000_000:
                raise ValueError(f"y: longitude {self.y / 1e7:g} deg outside [-180, 180]")

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    @property
    def is_global(self) -> bool:
        """True when x/y are degE7 latitude/longitude."""
        return self.frame in GLOBAL_INT_FRAMES

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @property
    def has_position(self) -> bool:
        """True for navigation commands whose x, y, z the vehicle flies to."""
        return self.command in NAV_COMMANDS_WITH_POSITION and self.is_global

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MissionItem):
            return NotImplemented
        return (
            self.command == other.command
            and self.frame == other.frame
            and self.x == other.x
            and self.y == other.y
            and self.autocontinue == other.autocontinue
            and all(_same_float(a, b) for a, b in zip(self.params, other.params, strict=True))
            and _same_float(self.z, other.z)
        )

    def __hash__(self) -> int:
        return hash((self.command, self.frame, self.x, self.y, self.autocontinue))

    def to_message(
        self,
        seq: int,
        *,
        target_system: int,
        target_component: int,
        current: bool = False,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
    ) -> mavlink.MAVLink_mission_item_int_message:
        """This item as a ``MISSION_ITEM_INT`` with sequence number ``seq``."""
        return mavlink.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            seq,
            self.frame,
            self.command,
            1 if current else 0,
            1 if self.autocontinue else 0,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            mission_type,
        )

    @classmethod
    def from_wire(
        cls,
        command: int,
        frame: int,
        param1: float,
        param2: float,
        param3: float,
        param4: float,
        x: int,
        y: int,
        z: float,
        autocontinue: int,
    ) -> MissionItem:
        """The item :meth:`from_message` makes of a MISSION_ITEM_INT, from its fields as
        ``struct`` unpacks its payload (uint16 command, uint8 frame, float32 parameters and
        ``z``, int32 ``x``/``y``): what the wire types guarantee is not checked again (a
        download builds one per item); a global item's coordinates still are."""
        frame = LEGACY_TO_INT_FRAME.get(frame, frame)
        if frame in GLOBAL_INT_FRAMES and not (
            -900_000_000 <= x <= 900_000_000 and -1_800_000_000 <= y <= 1_800_000_000
        ):  # the constructor raises the error that says which
            return cls(command, frame, param1, param2, param3, param4, x, y, z, bool(autocontinue))
        item = object.__new__(cls)
        item.__dict__.update(
            command=command, frame=frame, param1=param1, param2=param2, param3=param3,
            param4=param4, x=x, y=y, z=z, autocontinue=bool(autocontinue),
        )  # fmt: skip
        return item

    @classmethod
    def from_message(cls, msg: mavlink.MAVLink_message) -> MissionItem:
        """From a ``MISSION_ITEM_INT`` or a legacy float ``MISSION_ITEM``; global frames always
        come out in their ``_INT`` form (5, 6, 11) with degE7 coordinates.

        A legacy MISSION_ITEM's float degrees are scaled by 1e7. A MISSION_ITEM_INT may carry
        the float frame numbers (0, 3, 10): ArduPilot reports every downloaded item that way,
        and MAVSDK uploads QGroundControl files that way; both PX4 and ArduPilot read its
        coordinates as degE7 all the same, so only the frame number is translated."""
        frame = LEGACY_TO_INT_FRAME.get(msg.frame, msg.frame)
        if msg.get_type() == "MISSION_ITEM":
            scale = 1e7 if frame in GLOBAL_INT_FRAMES else 1.0
            x, y = round(msg.x * scale), round(msg.y * scale)
        else:
            x, y = msg.x, msg.y
        return cls(
            command=msg.command,
            frame=frame,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=x,
            y=y,
            z=msg.z,
            autocontinue=bool(msg.autocontinue),
        )


@dataclass(frozen=True)
class GeoPoint:
    """A WGS84 position: degrees, degrees, metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def __post_init__(self) -> None:
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"lat_deg must be in [-90, 90], got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"lon_deg must be in [-180, 180], got {self.lon_deg}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"alt_m must be finite, got {self.alt_m}")

    @classmethod
    def from_home_position(cls, msg: mavlink.MAVLink_message) -> GeoPoint:
        """From ``HOME_POSITION`` (degE7, degE7, mm AMSL)."""
        return cls(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)


@dataclass(frozen=True)
class Mission:
    """A flight plan: the items the vehicle executes, in order, and where it was planned to
    take off from (``home``; QGroundControl's ``plannedHomePosition``)."""

    items: tuple[MissionItem, ...]
    home: GeoPoint | None = field(default=None)

    def __post_init__(self) -> None:
        object.__setattr__(self, "items", tuple(self.items))
        for i, item in enumerate(self.items):
            if not isinstance(item, MissionItem):
                raise ValueError(f"items[{i}] must be a MissionItem, got {type(item).__name__}")


def home_item(home: GeoPoint) -> MissionItem:
    """ArduPilot's item 0: the home position as a waypoint in the AMSL frame."""
    return MissionItem(
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        frame=mavlink.MAV_FRAME_GLOBAL_INT,
        x=round(home.lat_deg * 1e7),
        y=round(home.lon_deg * 1e7),
        z=home.alt_m,
    )


def stores_home_as_item0(autopilot: int) -> bool:
    """True for autopilots (ArduPilot) whose mission item 0 is the home position."""
    return autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA


def to_wire(
    mission: Mission, autopilot: int, vehicle_home: GeoPoint | None = None
) -> list[MissionItem]:
    """The item list to upload to ``autopilot``: ArduPilot gets a home item 0 first (the
    vehicle's reported home, else the mission's planned home, else zeros; ArduPilot replaces it
    with its own home anyway)."""
    items = list(mission.items)
    if stores_home_as_item0(autopilot):
        home = vehicle_home or mission.home
        items.insert(
            0,
            home_item(home)
            if home
            else MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_INT),
        )
    return items


def from_wire(
    items: Sequence[MissionItem], autopilot: int, vehicle_home: GeoPoint | None = None
) -> Mission:
    """A downloaded item list as a :class:`Mission` (ArduPilot's item 0 becomes ``home``)."""
    items = list(items)
    home = vehicle_home
    if stores_home_as_item0(autopilot) and items:
        first = items.pop(0)
        if first.is_global and (first.x or first.y):
            home = GeoPoint(first.lat_deg, first.lon_deg, first.z)
    return Mission(tuple(items), home)
