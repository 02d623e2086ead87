"""Reading one parameter by name: ``PARAM_REQUEST_READ`` answered by ``PARAM_VALUE``.

The MAVLink parameter protocol has no acknowledgement other than the value itself: the request
is resent every ``timeout_s`` (default 1 s), ``retries`` times, and a vehicle that never
answers -- or has no such parameter, which PX4 and ArduPilot answer with silence -- ends in
:class:`ParamTimeout`. Only a ``PARAM_VALUE`` from the target with the requested ``param_id``
counts (vehicles stream other values after a ``PARAM_SET`` by anybody).

Integer parameters travel in the float ``param_value``: PX4 copies their bytes
(``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``), ArduPilot converts them
(``..._C_CAST``); ``bytewise`` says which, and :func:`decode_param_value` undoes it.
"""

from __future__ import annotations

import struct

from companion.dialect import Message, mavlink
from companion.protocols.base import Addressing, Machine, ProtocolTimeout

_INT_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: "<I",
    mavlink.MAV_PARAM_TYPE_UINT16: "<I",
    mavlink.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink.MAV_PARAM_TYPE_INT8: "<i",
    mavlink.MAV_PARAM_TYPE_INT16: "<i",
    mavlink.MAV_PARAM_TYPE_INT32: "<i",
}
"""The integer parameter types, and how PX4's bytes in the float read back (struct format)."""


class ParamTimeout(ProtocolTimeout):
    """No ``PARAM_VALUE`` for the parameter within the timeouts and retries."""


def decode_param_value(raw: float, param_type: int, *, bytewise: bool) -> float:
    """The value of a ``PARAM_VALUE``'s ``param_value`` of ``param_type``."""
    int_format = _INT_FORMATS.get(param_type)
    if int_format is None or not bytewise:
        return float(raw)
    return float(struct.unpack(int_format, struct.pack("<f", raw))[0])


def _param_id(value: str | bytes) -> str:
    text = value.decode("ascii", "replace") if isinstance(value, bytes) else value
    return text.split("\x00", 1)[0]


class ParamRead(Machine[float]):
    """Reads parameter ``name`` (at most 16 characters) of the target; the outcome is its
    value (float; integers decoded as ``bytewise`` says)."""

    message_types = frozenset({"PARAM_VALUE"})

    def __init__(
        self,
        name: str,
        addr: Addressing,
        *,
        bytewise: bool,
        timeout_s: float = 1.0,
        retries: int = 3,
    ) -> None:
        super().__init__()
        if not 0 < len(name) <= 16:
            raise ValueError(f"a parameter name has 1 to 16 characters, got {name!r}")
        if timeout_s <= 0 or retries < 0:
            raise ValueError(f"need timeout_s > 0 and retries >= 0, got {timeout_s}, {retries}")
        self.name = name
        self.addr = addr
        self.bytewise = bytewise
        self.timeout_s = timeout_s
        self.retries = retries
        self.sent = 0

    def _request(self, now: float) -> list[Message]:
        self.sent += 1
        self.deadline = now + self.timeout_s
        return [
            mavlink.MAVLink_param_request_read_message(
                self.addr.target_system, self.addr.target_component, self.name.encode(), -1
            )
        ]

    def start(self, now: float) -> list[Message]:
        return self._request(now)

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or not self.addr.from_target(msg) or _param_id(msg.param_id) != self.name:
            return []
        return self._finish(
            decode_param_value(msg.param_value, msg.param_type, bytewise=self.bytewise)
        )

    def poll(self, now: float) -> list[Message]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self.sent > self.retries:
            return self._fail(
                ParamTimeout(f"no PARAM_VALUE for {self.name} after {self.sent} requests")
            )
        return self._request(now)
