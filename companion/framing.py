"""MAVLink frames in and out, on pymavlink's message classes, with a short path for the common
case.

pymavlink stays the codec: its generated classes define every message (fields, wire order,
arrays, strings, ``crc_extra``), its generated ``pack`` methods build every payload, and its
``MAVLink.decode`` / ``parse_buffer`` handle everything unusual. What this module adds is
the framing of the common case in fewer Python steps, because on a request/answer link (a
mission transfer is one round trip per item) the codec's per-message overhead is most of a
Python client's time:

- :func:`parse_frames`: complete frames at the front of the received bytes are cut out by
  their header's length instead of being fed through ``parse_buffer``'s byte-level state
  machine, and an unsigned MAVLink 2 frame of a known message whose checksum is right is
  decoded by :func:`decode_frame`; any other frame (MAVLink 1, signed, unknown id, bad
  checksum, wrong length) goes to pymavlink's ``decode``, and bytes that do not start a
  complete frame to ``parse_buffer``.
- :class:`FramePacker`: the payload from pymavlink's generated ``pack``, framed as MAVLink 2
  (trailing zero bytes of the payload dropped, as the protocol and pymavlink do, header,
  CRC-16/MCRF4XX with the message's ``crc_extra``) without pymavlink's intermediate objects.

Both give what pymavlink gives, byte for byte and field for field; ``tests/companion/
test_framing.py`` checks that for every message of the dialect. Signing is not supported by
either short path (the connection never signs; signed frames are decoded by pymavlink).

Frame layout (MAVLink 2): ``0xFD``, payload length, incompat flags, compat flags, sequence,
system id, component id, message id (3 bytes, little-endian), payload, checksum (2 bytes,
little-endian), then a 13-byte signature if incompat flag 0x01 is set. MAVLink 1: ``0xFE``,
length, sequence, system id, component id, message id (1 byte), payload, checksum.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable, Sequence
from typing import NamedTuple

from companion.dialect import Message, mavlink

MARKER_V1 = mavlink.PROTOCOL_MARKER_V1
MARKER_V2 = mavlink.PROTOCOL_MARKER_V2
FLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
HEADER_LEN_V2 = mavlink.HEADER_LEN_V2
OVERHEAD_V1 = mavlink.HEADER_LEN_V1 + 2
"""Bytes of a MAVLink 1 frame besides its payload: header (with the marker) and checksum."""
OVERHEAD_V2 = mavlink.HEADER_LEN_V2 + 2
SIGNATURE_LEN = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN


def _x25(data: bytes) -> int:
    return mavlink.x25crc(data).crc


crc16: Callable[[bytes], int] = mavlink.mcrf4xx or _x25
"""CRC-16/MCRF4XX (MAVLink's X.25 checksum, start value 0xFFFF) of ``data``: fastcrc's, which
pymavlink uses when it is installed (it is one of pymavlink's requirements), else pymavlink's
own Python one."""

_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_BYTE = [bytes((i,)) for i in range(256)]


def frame_length(data: bytes | bytearray | memoryview, offset: int = 0) -> int:
    """Length in bytes of the MAVLink frame that starts at ``data[offset]`` according to its
    header (payload length, signature flag), or 0 when no well-formed header starts there
    (another byte, fewer than 3 bytes, incompat flags other than "signed")."""
    if len(data) - offset < 3:
        return 0
    marker = data[offset]
    if marker == MARKER_V2:
        flags = data[offset + 2]
        if flags & ~FLAG_SIGNED:
            return 0
        return data[offset + 1] + OVERHEAD_V2 + (SIGNATURE_LEN if flags & FLAG_SIGNED else 0)
    if marker == MARKER_V1:
        return data[offset + 1] + OVERHEAD_V1
    return 0


# -- decoding -----------------------------------------------------------------------------------

Fields = Callable[[tuple], Sequence]
"""Turns a payload's unpacked values (wire order) into constructor arguments."""


def _field_builder(cls: type[Message]) -> Fields:
    """The constructor arguments of ``cls`` from its unpacked payload, as pymavlink's decode
    builds them: ``orders`` maps each field (declaration order) to its place in wire order,
    ``lengths`` counts the struct values of each wire field (numeric arrays are lists, char
    arrays one bytes value with trailing NULs removed)."""
    lengths = list(cls.lengths)
    starts = [sum(lengths[:i]) for i in range(len(lengths))]
    plan = [(starts[o], lengths[o]) for o in cls.orders]
    strings = [i for i, t in enumerate(cls.fieldtypes) if t == "char"]
    if all(n == 1 for _, n in plan):
        picks = [start for start, _ in plan]
        if not strings and len(picks) > 1:
            return operator.itemgetter(*picks)  # the common case, without a Python frame

        def scalars(values: tuple) -> list:
            fields = [values[i] for i in picks]
            for i in strings:
                fields[i] = fields[i].rstrip(b"\x00")
            return fields

        return scalars

    def with_arrays(values: tuple) -> list:
        fields = [values[s] if n == 1 else list(values[s : s + n]) for s, n in plan]
        for i in strings:
            fields[i] = fields[i].rstrip(b"\x00")
        return fields

    return with_arrays


class _Decoder:
    __slots__ = ("cls", "crc_extra", "fields", "size", "unpack")

    def __init__(self, cls: type[Message]) -> None:
        self.cls = cls
        self.crc_extra = bytes((cls.crc_extra,))
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.fields = _field_builder(cls)


_decoders: dict[int, _Decoder] = {}


def decode_frame(frame: bytearray) -> Message | None:
    """``frame`` (one complete MAVLink 2 frame) as the pymavlink message its ``decode`` makes,
    or ``None`` when the frame is not an unsigned MAVLink 2 frame of a message in the dialect
    with a right checksum and length (then pymavlink's ``decode`` has to judge it)."""
    if len(frame) < OVERHEAD_V2 or frame[0] != MARKER_V2 or frame[2]:
        return None
    plen = frame[1]
    end = HEADER_LEN_V2 + plen
    if len(frame) != end + 2:
        return None
    msgid = frame[7] | frame[8] << 8 | frame[9] << 16
    dec = _decoders.get(msgid)
    if dec is None:
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None:
            return None
        dec = _decoders[msgid] = _Decoder(cls)
    crc = frame[end] | frame[end + 1] << 8
    if crc16(bytes(frame[1:end]) + dec.crc_extra) != crc:
        return None
    payload = bytes(frame[HEADER_LEN_V2:end])
    if plen < dec.size:
        payload += bytes(dec.size - plen)  # MAVLink 2 drops trailing zero bytes
    elif plen > dec.size:
        payload = payload[: dec.size]
    msg = dec.cls(*dec.fields(dec.unpack(payload)))
    msg._msgbuf = frame
    msg._payload = frame[6:end]  # what pymavlink's decode stores
    msg._crc = crc
    header = msg._header  # made by the constructor with this msgid and zero flags
    header.compat_flags = frame[3]
    header.mlen = plen
    header.seq = frame[4]
    header.srcSystem = frame[5]
    header.srcComponent = frame[6]
    return msg


def parse_frames(codec: mavlink.MAVLink, data: bytes | bytearray) -> list[Message]:
    """The messages in ``data`` as ``codec.parse_buffer(data)`` returns them (bad frames as
    ``MAVLink_bad_data``, unknown ids as ``MAVLink_unknown``; a partial frame at the end is kept
    in ``codec`` for the next call), by the short path of the module docstring while ``codec``
    holds no partial frame. May raise what ``parse_buffer`` raises."""
    msgs: list[Message] = []
    offset, end = 0, len(data)
    if not codec.buf_len():
        while offset < end:
            n = frame_length(data, offset)
            if n == 0 or offset + n > end:
                break
            frame = bytearray(data[offset : offset + n])
            offset += n
            msg = decode_frame(frame)
            if msg is None:
                try:
                    msg = codec.decode(frame)
                except mavlink.MAVError as exc:
                    msg = mavlink.MAVLink_bad_data(frame, exc.message)
            msgs.append(msg)
    if offset < end:
        msgs += codec.parse_buffer(data[offset:] if offset else data) or []
    return msgs


def frame_key(data: bytes) -> int:
    """``system id << 24 | message id`` when ``data`` is exactly one unsigned MAVLink 2 frame
    by its header (the checksum is not checked: the raw takers do that), else -1. The
    common datagram (or stream chunk) of a request/answer link, looked at without decoding."""
    n = len(data)
    if n < OVERHEAD_V2 or data[0] != MARKER_V2 or data[2] or data[1] + OVERHEAD_V2 != n:
        return -1
    return data[5] << 24 | data[7] | data[8] << 8 | data[9] << 16


# -- encoding -----------------------------------------------------------------------------------


class Packed(NamedTuple):
    """A message encoded in advance, ready to be framed by :meth:`FramePacker.frame`: its id,
    its ``crc_extra`` and its payload with MAVLink 2's trailing zero bytes already dropped
    (see :func:`packed`). Protocol machines may answer with these instead of pymavlink
    messages on a hot path (a mission upload's items), to skip building and packing a
    message object per answer."""

    msgid: int
    crc_extra: int
    payload: bytes

    def message(self) -> Message:
        """The pymavlink message these bytes encode (for tests, logs and error messages)."""
        cls = mavlink.mavlink_map[self.msgid]
        full = self.payload + bytes(cls.unpacker.size - len(self.payload))
        return cls(*_field_builder(cls)(cls.unpacker.unpack(full)))


def packed(cls: type[Message], payload: bytes) -> Packed:
    """``payload`` (the full-length payload of a ``cls`` message in wire order, as ``struct``
    packs it) as a :class:`Packed` message."""
    return Packed(cls.id, cls.crc_extra, payload.rstrip(b"\x00") or payload[:1])


def _return_payload(
    mav: object, crc_extra: int, payload: bytes, force_mavlink1: bool = False
) -> bytes:
    return payload


def payload_of(msg: Message) -> bytes:
    """``msg``'s full-length payload as its pymavlink ``pack`` builds it (wire order, arrays,
    strings), before framing. Every generated ``pack`` hands its payload to ``self._pack``;
    an instance attribute of that name catches it there."""
    msg._pack = _return_payload  # type: ignore[method-assign]
    try:
        return msg.pack(None)  # type: ignore[arg-type]
    finally:
        del msg._pack


class FramePacker:
    """Packs messages as MAVLink 2 frames from ``source_system``/``source_component``,
    numbering them with :attr:`seq` (0-255, advanced by every :meth:`pack`); the bytes are
    those of pymavlink's ``msg.pack`` on a codec with the same ids and sequence number."""

    def __init__(self, source_system: int, source_component: int) -> None:
        if not 0 <= source_system <= 255 or not 0 <= source_component <= 255:
            raise ValueError(
                f"source ids must be in 0..255, got {source_system}/{source_component}"
            )
        self.source_system = source_system
        self.source_component = source_component
        self.seq = 0

    def pack(self, msg: Message | Packed) -> bytes:
        """``msg`` (a pymavlink message or a :class:`Packed` one) as one frame with the next
        sequence number."""
        if type(msg) is Packed:
            return self.frame(*msg)
        full = payload_of(msg)
        cls = type(msg)  # not msg.id: a field may be called "id" (RAW_IMU's is)
        # MAVLink 2 drops trailing zero bytes but keeps at least one
        return self.frame(cls.id, cls.crc_extra, full.rstrip(b"\x00") or full[:1])

    def frame(self, msgid: int, crc_extra: int, payload: bytes) -> bytes:
        """A frame of message ``msgid`` around ``payload`` (trailing zeros already dropped)
        with the next sequence number."""
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        frame = _HEADER_V2.pack(
            MARKER_V2, len(payload), 0, 0, seq,
            self.source_system, self.source_component, msgid & 0xFFFF, msgid >> 16,
        ) + payload  # fmt: skip
        return frame + _CRC.pack(crc16(frame[1:] + _BYTE[crc_extra]))
