"""companion.framing gives what pymavlink gives: the same bytes for every message of the dialect,
the same decoded messages, and the same parse results for any mix of good and bad input."""

from __future__ import annotations

import math
import string

import numpy as np
import pytest

from companion.dialect import mavlink, new_codec
from companion.framing import (
    FramePacker,
    decode_frame,
    frame_key,
    frame_length,
    packed,
    parse_frames,
    payload_of,
)

CLASSES = sorted(mavlink.mavlink_map.values(), key=lambda c: c.id)
INT_RANGES = {
    "int8_t": (-(2**7), 2**7), "uint8_t": (0, 2**8), "int16_t": (-(2**15), 2**15),
    "uint16_t": (0, 2**16), "int32_t": (-(2**31), 2**31), "uint32_t": (0, 2**32),
    "int64_t": (-(2**63), 2**63), "uint64_t": (0, 2**64), "uint8_t_mavlink_version": (0, 2**8),
}  # fmt: skip


def _scalar(kind: str, rng: np.random.Generator, zero: bool):
    if kind in ("float", "double"):
        if zero:
            return 0.0
        value = float(rng.choice([rng.normal(0, 1e3), math.nan, math.inf, -0.0, 1.5]))
        return float(np.float32(value)) if kind == "float" else value
    lo, hi = INT_RANGES[kind]
    return 0 if zero else int(rng.integers(lo, hi, dtype=np.uint64 if lo == 0 else np.int64))


def random_message(cls: type, rng: np.random.Generator, zero_fraction: float):
    """An instance of ``cls`` with random field values (some zero, so that MAVLink 2's
    truncation of trailing zero bytes is exercised)."""
    array_len = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    args = []
    for name, kind in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = array_len[name]
        zero = rng.random() < zero_fraction
        if kind == "char":
            size = n or 1
            length = 0 if zero else int(rng.integers(1, size + 1))
            args.append("".join(rng.choice(list(string.ascii_letters), length)).encode())
        elif n:
            args.append([_scalar(kind, rng, zero or rng.random() < 0.3) for _ in range(n)])
        else:
            args.append(_scalar(kind, rng, zero))
    return cls(*args)


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def assert_fields_equal(mine, ref) -> None:
    assert type(mine) is type(ref)
    for name in ref.fieldnames:
        assert _same(getattr(mine, name), getattr(ref, name)), name


def assert_same_message(mine, ref) -> None:
    assert type(mine) is type(ref)
    for name in ref.fieldnames:
        assert _same(getattr(mine, name), getattr(ref, name)), name
    hm, hr = mine.get_header(), ref.get_header()
    assert vars(hm) == vars(hr)
    assert mine.get_msgbuf() == ref.get_msgbuf()
    assert mine.get_payload() == ref.get_payload()
    assert mine.get_crc() == ref.get_crc()
    assert mine.get_signed() == ref.get_signed()


@pytest.mark.parametrize("zero_fraction", [0.0, 0.5, 1.0])
def test_every_message_packs_and_decodes_as_pymavlink_does(zero_fraction):
    rng = np.random.default_rng(int(zero_fraction * 10))
    packer = FramePacker(245, 191)
    ref_codec = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
    decoder = mavlink.MAVLink(None)
    for cls in CLASSES:
        for _ in range(3):
            msg = random_message(cls, rng, zero_fraction)
            seq = int(rng.integers(0, 256))
            packer.seq = ref_codec.seq = seq
            mine = packer.pack(msg)
            assert packer.seq == (seq + 1) % 256
            ref = bytes(msg.pack(ref_codec))
            assert mine == ref, cls.msgname
            assert frame_length(mine) == len(mine)
            decoded = decode_frame(bytearray(mine))
            assert decoded is not None, cls.msgname
            assert_same_message(decoded, decoder.decode(bytearray(ref)))
            # the raw path: header fields, checked full-length payload, Packed framing
            assert frame_key(mine) == 245 << 24 | cls.id
            full = payload_of(msg)
            packer.seq = seq
            again = packed(type(msg), full)
            assert packer.pack(again) == ref, cls.msgname
            assert_fields_equal(again.message(), msg)


def test_frames_the_short_path_leaves_to_pymavlink():
    heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    good = FramePacker(1, 1).pack(heartbeat)
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x55
    unknown = bytearray(good)
    unknown[7:10] = b"\x39\x30\x00"
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frame_v1 = bytes(heartbeat.pack(v1, force_mavlink1=True))
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = bytes(heartbeat.pack(signer))
    for frame in (bad_crc, unknown, frame_v1, signed, good[:-1]):
        assert decode_frame(bytearray(frame)) is None
    for frame in (frame_v1, signed, good[:-1], good + good, b"\xfd" + good):
        assert frame_key(bytes(frame)) == -1  # only exactly one unsigned v2 frame
    assert frame_key(bytes(unknown)) == 1 << 24 | 12345  # ids are read, not judged
    assert frame_length(frame_v1) == len(frame_v1)
    assert frame_length(signed) == len(signed)
    assert frame_length(b"\xfd\x09\x02") == 0  # unknown incompat flag
    assert frame_length(b"\x55\x09\x00") == 0 and frame_length(b"\xfd\x09") == 0


def _outcome(msgs) -> list[tuple]:
    out = []
    for m in msgs:
        if m.get_type() == "BAD_DATA":
            out.append(("BAD_DATA", bytes(m.data)))
        else:
            out.append((m.get_type(), bytes(m.get_msgbuf())))
    return out


def test_parse_frames_matches_parse_buffer_on_hostile_streams():
    rng = np.random.default_rng(7)
    packer = FramePacker(1, 1)
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    pieces = []
    for cls in CLASSES[::7]:
        frame = bytearray(packer.pack(random_message(cls, rng, 0.3)))
        pieces.append(bytes(frame))
        bad = bytearray(frame)
        bad[int(rng.integers(1, len(bad)))] ^= 1 << int(rng.integers(0, 8))
        pieces.append(bytes(bad))
    heartbeat = mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
    pieces.append(bytes(heartbeat.pack(v1, True)))
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    pieces.append(bytes(heartbeat.pack(signer)))
    pieces += [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in (1, 5, 40)]
    pieces += [b"\xfd", b"\xfe\x03", b"text without markers"]
    for trial in range(40):
        order = rng.permutation(len(pieces))
        stream = b"".join(pieces[i] for i in order)
        cuts = np.sort(rng.integers(0, len(stream), int(rng.integers(0, 30))))
        chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
        ref_codec, codec = new_codec(245, 191), new_codec(245, 191)
        ref, mine = [], []
        for chunk in chunks:
            ref += ref_codec.parse_buffer(chunk) or []
            mine += parse_frames(codec, chunk)
        assert _outcome(mine) == _outcome(ref), trial
        assert codec.buf_len() == ref_codec.buf_len()


def test_f32_rounds_as_numpy_float32_does():
    from companion.items import f32

    rng = np.random.default_rng(3)
    values = [0.0, -0.0, 1e-46, -1e-46, 1e-40, 3.4028235e38, 3.4028236e38, 3.5e38, -1e39, 1e308]
    values += list(rng.normal(0, 1e3, 2000)) + list(
        rng.uniform(-1, 1, 500) * 10.0 ** rng.integers(-45, 39, 500)
    )
    with np.errstate(over="ignore"):
        for v in values:
            assert f32(v) == float(np.float32(v)), v
    assert math.isnan(f32(math.nan)) and f32(math.inf) == math.inf and f32(-math.inf) == -math.inf


def test_both_checksum_implementations_agree():
    from companion import framing

    rng = np.random.default_rng(11)
    assert framing.crc16(b"123456789") == 0x6F91  # the CRC-16/MCRF4XX check value
    for n in (0, 1, 9, 60, 280):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert framing.crc16(data) == framing._x25(data)
