"""A small parameter table served over the MAVLink parameter protocol.

PX4 encodes integer parameters bytewise in PARAM_VALUE's float field; ArduPilot casts them
(MAVLink's PARAM_ENCODE_BYTEWISE and PARAM_ENCODE_C_CAST capabilities). Values set by a client
call ``on_change(name, value)`` so the autopilot can apply them (speeds, radii, timeouts).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Hashable
from dataclasses import dataclass

from simlink.mavlink_codec import MAVLinkMessage, mavlink

INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT_TYPES = frozenset(
    {
        mavlink.MAV_PARAM_TYPE_UINT8,
        mavlink.MAV_PARAM_TYPE_INT8,
        mavlink.MAV_PARAM_TYPE_UINT16,
        mavlink.MAV_PARAM_TYPE_INT16,
        mavlink.MAV_PARAM_TYPE_UINT32,
        mavlink.MAV_PARAM_TYPE_INT32,
    }
)


@dataclass
class Param:
    name: str
    value: float
    type: int


class ParamTable:
    """Named parameters with PARAM_REQUEST_LIST / _READ / PARAM_SET handling."""

    def __init__(
        self,
        params: list[Param],
        *,
        bytewise: bool,
        on_change: Callable[[str, float], None] | None = None,
    ) -> None:
        for p in params:
            if len(p.name) > 16:
                raise ValueError(f"parameter name {p.name!r} is longer than 16 characters")
        self._params = {p.name: p for p in params}
        self._order = [p.name for p in params]
        self.bytewise = bytewise
        self._on_change = on_change

    def __getitem__(self, name: str) -> float:
        return self._params[name].value

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def set(self, name: str, value: float) -> None:
        p = self._params[name]
        p.value = float(int(value)) if p.type in INT_TYPES else float(value)
        if self._on_change is not None:
            self._on_change(name, p.value)

    def _encode(self, p: Param) -> float:
        if p.type in INT_TYPES and self.bytewise:
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
        return float(p.value)

    def _decode(self, raw: float, ptype: int) -> float:
        if ptype in INT_TYPES and self.bytewise:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        return float(raw)

    def value_message(self, name: str) -> MAVLinkMessage:
        p = self._params[name]
        return mavlink.MAVLink_param_value_message(
            p.name.encode(), self._encode(p), p.type, len(self._order), self._order.index(name)
        )

    def handle(
        self, msg: MAVLinkMessage, route: Hashable, sysid: int
    ) -> list[tuple[MAVLinkMessage, Hashable]]:
        kind = msg.get_type()
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return []
        if msg.target_system not in (0, sysid):
            return []
        if kind == "PARAM_REQUEST_LIST":
            return [(self.value_message(n), route) for n in self._order]
        name = _param_name(msg.param_id)
        if kind == "PARAM_REQUEST_READ":
            index = int(msg.param_index)
            if index >= 0:
                if index >= len(self._order):
                    return []
                name = self._order[index]
            if name not in self._params:
                return []  # like PX4 and ArduPilot: an unknown name gets no answer
            return [(self.value_message(name), route)]
        if name not in self._params:
            return []
        value = self._decode(float(msg.param_value), int(msg.param_type))
        if math.isfinite(value):
            self.set(name, value)
        return [(self.value_message(name), route)]


def _param_name(raw: object) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]
