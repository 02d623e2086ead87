"""The MAVLink codec: pymavlink's generated MAVLink 2 ``ardupilotmega`` dialect (a superset of
``common``), imported directly.

``pymavlink.mavutil.mavlink`` is chosen by environment variables at import time (MAVLink 1
unless ``MAVLINK20`` is set) and is shared process-wide, so the companion imports the v2
dialect module itself instead of calling ``mavutil.set_dialect``: it gets the very same
``MAVLink`` class that ``mavutil.mavlink`` is with ``MAVLINK20=1``, without changing global
state another package in the process may depend on. The v2 parser also reads MAVLink 1
frames; everything we send is MAVLink 2.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

Message = mavlink.MAVLink_message
"""Any decoded or to-be-packed pymavlink message."""

HEADER_LEN_V1 = mavlink.HEADER_LEN_V1


def new_codec(source_system: int, source_component: int) -> mavlink.MAVLink:
    """A pymavlink codec (one per peer byte stream) that turns bad input into
    ``MAVLink_bad_data`` values instead of raising."""
    codec = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
    codec.robust_parsing = True
    return codec


def reset_parser(codec: mavlink.MAVLink) -> int:
    """Drop any partial frame buffered in ``codec``; returns the number of bytes dropped.

    Used after each UDP datagram (a MAVLink frame never spans datagrams, so leftovers are a
    truncated frame that would otherwise corrupt the next datagram's first frame).
    """
    left = codec.buf_len()
    codec.buf = bytearray()
    codec.buf_index = 0
    codec.expected_length = HEADER_LEN_V1 + 2
    return left
