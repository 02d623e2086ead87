"""pymavlink as the codec: the MAVLink 2 dialect, a robust parser and per-vehicle packers.

The ``ardupilotmega`` dialect is used for both personalities: it contains the common set plus
ArduPilot's messages (EKF_STATUS_REPORT).
"""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)

MAVLinkMessage = mavlink.MAVLink_message

__all__ = ["MAVLinkMessage", "Packer", "Parser", "mavlink"]


class Parser:
    """Feeds raw bytes to a pymavlink parser and returns only the well-formed messages.

    Bad CRCs, garbage, truncated frames and unknown message ids are dropped (and counted);
    the parser never raises. One parser per byte stream (a TCP connection, a UDP peer).
    """

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self.bad_packets = 0

    def feed(self, data: bytes) -> list[MAVLinkMessage]:
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink can raise on pathological input
            log.debug("parser reset after %r", exc)
            self.bad_packets += 1
            self._mav = mavlink.MAVLink(None)
            self._mav.robust_parsing = True
            return []
        good = []
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data) or m.get_msgId() < 0:
                self.bad_packets += 1
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self.bad_packets += 1
                continue
            good.append(m)
        return good


class Packer:
    """Serializes messages as MAVLink 2 frames from one system/component (sequence counter)."""

    def __init__(self, sysid: int, compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.sysid = sysid
        self.compid = compid

    def pack(self, msg: MAVLinkMessage) -> bytes:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return data
