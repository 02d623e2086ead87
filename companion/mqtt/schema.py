"""The MQTT wire format: topic layout and JSON payloads (schema version 1), pure functions.

Topics under a prefix ``P`` (see ``docs/mqtt.md``)::

    P/obstacles/{track_id}          an obstacle track (radar, UTM/Remote ID feed, the emulator)
    P/fleet/{companion}/{vehicle}   one companion's vehicle: position and remaining trajectory
    P/status/{companion}            retained: is that companion online (its last will says no)
    P/ready/{companion}             retained: its share of a split fleet is uploaded and waits
                                    for the common start (empty once it has started or left)

Every payload is a UTF-8 JSON object with ``"v": 1``. Units are SI on the wire: metres, m/s,
seconds; ``time`` is Unix time (UTC seconds) of the observation. ``frame`` is ``"wgs84"``
(``position`` = [lat_deg, lon_deg, alt_m AMSL]) or ``"enu"`` (``position`` = [east_m, north_m,
up_m] from the scenario's home, which every participant must share). ``velocity_m_s`` is always
[east, north, up]. Unknown fields are ignored (a later minor addition must not break receivers).

Decoding never raises anything but :class:`PayloadRejected`, whose ``kind`` says what was wrong.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

SCHEMA_VERSION = 1
FRAMES = ("wgs84", "enu")
FLEET_ID_PREFIX = "fleet:"
"""Track ids of other companions' vehicles: ``fleet:{companion}:{vehicle}``; reserved."""

TRACK_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.:\-]{0,63}")
"""Obstacle track ids: 1-64 characters, letters, digits, ``_ . : -``, starting alphanumeric."""
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,31}")
"""Companion, vehicle and source names: 1-32 characters, letters, digits, ``_ . -``."""

Vec3 = tuple[float, float, float]
_NO_TRAJECTORY = np.zeros((0, 4))
_NO_TRAJECTORY.flags.writeable = False


class RejectKind(StrEnum):
    """Why a received message was dropped; each kind is counted and logged once."""

    OVERSIZE = "oversize"
    RATE_LIMITED = "rate_limited"
    BAD_TOPIC = "bad_topic"
    MALFORMED_JSON = "malformed_json"
    SCHEMA_VERSION = "schema_version"
    MISSING_FIELD = "missing_field"
    WRONG_TYPE = "wrong_type"
    NON_FINITE = "non_finite"
    OUT_OF_RANGE = "out_of_range"
    ID_MISMATCH = "id_mismatch"
    STALE = "stale"
    FUTURE = "future"
    TOO_MANY_TRACKS = "too_many_tracks"


class PayloadRejected(Exception):
    """A message that must not reach the consumer; ``kind`` classifies it, ``detail`` explains."""

    def __init__(self, kind: RejectKind, detail: str) -> None:
        super().__init__(f"{kind.value}: {detail}")
        self.kind = kind
        self.detail = detail


@dataclass(frozen=True)
class Limits:
    """What counts as absurd. Distances in metres, speeds in m/s, times in seconds."""

    max_speed_m_s: float = 1000.0
    max_radius_m: float = 10_000.0
    min_alt_m: float = -1_000.0
    max_alt_m: float = 50_000.0
    max_enu_m: float = 1_000_000.0
    max_ttl_s: float = 60.0
    max_clock_skew_s: float = 2.0
    """A ``time`` further than this in the future is rejected as ``future``."""
    max_trajectory_points: int = 256
    max_trajectory_s: float = 3600.0

    def __post_init__(self) -> None:
        for name in (
            "max_speed_m_s",
            "max_radius_m",
            "max_enu_m",
            "max_ttl_s",
            "max_clock_skew_s",
            "max_trajectory_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"Limits.{name} must be a positive finite number, got {value!r}")
        if not self.min_alt_m < self.max_alt_m:
            raise ValueError("Limits.min_alt_m must be below max_alt_m")
        if not (isinstance(self.max_trajectory_points, int) and self.max_trajectory_points >= 1):
            raise ValueError("Limits.max_trajectory_points must be a positive int")


DEFAULT_LIMITS = Limits()


@dataclass(frozen=True)
class TrackReport:
    """A decoded obstacle or fleet message, still in wire units (see the module docstring).

    ``trajectory`` is ``(N, 4)``, rows ``[dt_s, p0, p1, p2]``: seconds after ``time_unix`` and a position in
    ``frame``. ``companion``/``vehicle`` are set for fleet messages only.
    """

    track_id: str
    source: str
    time_unix: float
    frame: str
    position: Vec3
    velocity_m_s: Vec3
    radius_m: float
    ttl_s: float | None = None
    trajectory: np.ndarray = field(default_factory=lambda: _NO_TRAJECTORY, compare=False)
    companion: str | None = None
    vehicle: str | None = None
    priority: int | None = None
    """Fleet messages: the vehicle's right-of-way rank (lower goes first), when given."""
    flown_velocity_m_s: Vec3 | None = None
    """Fleet messages: the velocity the vehicle reports, when it differs from ``velocity_m_s``
    (which is then where its companion's setpoints take it)."""
    icao: int | None = None
    """Fleet messages: the vehicle's ADS-B Out address (24 bits), when known."""


@dataclass(frozen=True)
class StatusReport:
    """A companion's presence: ``online`` and the per-process ``session`` nonce."""

    companion: str
    online: bool
    session: str


@dataclass(frozen=True)
class ReadyReport:
    """A companion's announcement that its share of a split fleet waits for the common start.

    ``plan``: the fleet plan's fingerprint (companions flying different plans must not start
    together); ``fleet_size``: UAVs in that plan; ``uavs``: the planned UAV numbers (1-based)
    this companion flies; ``time_unix``: when it became ready (Unix seconds).
    """

    companion: str
    session: str
    plan: str
    fleet_size: int
    uavs: tuple[int, ...]
    time_unix: float


# --- topics ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicLayout:
    """Topic names under one prefix (already validated by :mod:`companion.mqtt.settings`)."""

    prefix: str

    def obstacle(self, track_id: str) -> str:
        return f"{self.prefix}/obstacles/{track_id}"

    def fleet(self, companion: str, vehicle: str) -> str:
        return f"{self.prefix}/fleet/{companion}/{vehicle}"

    def status(self, companion: str) -> str:
        return f"{self.prefix}/status/{companion}"

    def ready(self, companion: str) -> str:
        return f"{self.prefix}/ready/{companion}"

    @property
    def obstacle_filter(self) -> str:
        return f"{self.prefix}/obstacles/+"

    @property
    def fleet_filter(self) -> str:
        return f"{self.prefix}/fleet/+/+"

    @property
    def status_filter(self) -> str:
        return f"{self.prefix}/status/+"

    @property
    def ready_filter(self) -> str:
        return f"{self.prefix}/ready/+"

    def levels_after(self, topic: str, section: str, count: int) -> tuple[str, ...]:
        """The ``count`` levels after ``prefix/section/`` in ``topic``; raises ``BAD_TOPIC``."""
        head = f"{self.prefix}/{section}/"
        if not topic.startswith(head):
            raise PayloadRejected(RejectKind.BAD_TOPIC, f"{topic!r} is not under {head!r}")
        levels = tuple(topic[len(head) :].split("/"))
        if len(levels) != count:
            raise PayloadRejected(
                RejectKind.BAD_TOPIC, f"{topic!r}: expected {count} level(s) after {head!r}"
            )
        return levels


def fleet_track_id(companion: str, vehicle: str) -> str:
    """The obstacle-track id under which other companions see ``vehicle`` of ``companion``."""
    return f"{FLEET_ID_PREFIX}{companion}:{vehicle}"


def check_track_id(track_id: str) -> str:
    if not TRACK_ID.fullmatch(track_id):
        raise PayloadRejected(
            RejectKind.BAD_TOPIC, f"track id {track_id[:80]!r} is not 1-64 of [A-Za-z0-9_.:-]"
        )
    if track_id.startswith(FLEET_ID_PREFIX):
        raise PayloadRejected(
            RejectKind.BAD_TOPIC,
            f"track id {track_id!r} uses the reserved prefix {FLEET_ID_PREFIX!r}",
        )
    return track_id


def check_name(name: str, what: str) -> str:
    if not NAME.fullmatch(name):
        raise PayloadRejected(
            RejectKind.BAD_TOPIC, f"{what} {name[:80]!r} is not 1-32 of [A-Za-z0-9_.-]"
        )
    return name


# --- encoding --------------------------------------------------------------------------------


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def encode_obstacle(
    *,
    track_id: str,
    source: str,
    time_unix: float,
    frame: str,
    position: Sequence[float],
    velocity_m_s: Sequence[float],
    radius_m: float,
    ttl_s: float | None = None,
) -> bytes:
    """The JSON payload of an obstacle track (for ``TopicLayout.obstacle(track_id)``)."""
    body: dict[str, Any] = {
        "v": SCHEMA_VERSION,
        "id": track_id,
        "source": source,
        "time": float(time_unix),
        "frame": frame,
        "position": [float(x) for x in position],
        "velocity_m_s": [float(x) for x in velocity_m_s],
        "radius_m": float(radius_m),
    }
    if ttl_s is not None:
        body["ttl_s"] = float(ttl_s)
    return _dumps(body)


def encode_fleet(
    *,
    companion: str,
    vehicle: str,
    time_unix: float,
    frame: str,
    position: Sequence[float],
    velocity_m_s: Sequence[float],
    radius_m: float,
    ttl_s: float | None,
    trajectory: Sequence[Sequence[float]],
    priority: int | None = None,
    flown_velocity_m_s: Sequence[float] | None = None,
    icao: int | None = None,
) -> bytes:
    """The JSON payload of a fleet state (for ``TopicLayout.fleet(companion, vehicle)``);
    ``trajectory`` rows are ``[dt_s, p0, p1, p2]`` in ``frame``; optional: ``priority`` the
    right-of-way rank (lower goes first), ``flown_velocity_m_s`` the velocity the vehicle
    reports when ``velocity_m_s`` is its intention, ``icao`` its ADS-B Out address."""
    body: dict[str, Any] = {
        "v": SCHEMA_VERSION,
        "companion": companion,
        "vehicle": vehicle,
        "time": float(time_unix),
        "frame": frame,
        "position": [float(x) for x in position],
        "velocity_m_s": [float(x) for x in velocity_m_s],
        "radius_m": float(radius_m),
        "trajectory": [[float(x) for x in row] for row in trajectory],
    }
    if ttl_s is not None:
        body["ttl_s"] = float(ttl_s)
    if priority is not None:
        body["priority"] = int(priority)
    if flown_velocity_m_s is not None:
        body["flown_velocity_m_s"] = [float(x) for x in flown_velocity_m_s]
    if icao is not None:
        body["icao"] = int(icao)
    return _dumps(body)


def encode_status(*, companion: str, online: bool, session: str, time_unix: float) -> bytes:
    return _dumps(
        {
            "v": SCHEMA_VERSION,
            "companion": companion,
            "online": bool(online),
            "session": session,
            "time": float(time_unix),
        }
    )


def encode_ready(
    *,
    companion: str,
    session: str,
    plan: str,
    fleet_size: int,
    uavs: Sequence[int],
    time_unix: float,
) -> bytes:
    return _dumps(
        {
            "v": SCHEMA_VERSION,
            "companion": companion,
            "session": session,
            "plan": plan,
            "fleet_size": int(fleet_size),
            "uavs": [int(u) for u in uavs],
            "time": float(time_unix),
        }
    )


# --- decoding --------------------------------------------------------------------------------


class _NonFinite(ValueError):
    pass


def _reject_constant(name: str) -> float:
    raise _NonFinite(name)


def _load_object(payload: bytes) -> dict[str, Any]:
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise PayloadRejected(RejectKind.MALFORMED_JSON, f"not UTF-8 ({exc.reason})") from None
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except _NonFinite as exc:
        raise PayloadRejected(
            RejectKind.NON_FINITE, f"JSON constant {exc} is not a finite number"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise PayloadRejected(RejectKind.MALFORMED_JSON, str(exc)[:120]) from None
    if not isinstance(obj, dict):
        raise PayloadRejected(
            RejectKind.WRONG_TYPE, f"payload must be a JSON object, got {type(obj).__name__}"
        )
    version = obj.get("v")
    if version is None:
        raise PayloadRejected(RejectKind.SCHEMA_VERSION, "no schema version 'v'")
    if version != SCHEMA_VERSION or isinstance(version, bool):
        raise PayloadRejected(
            RejectKind.SCHEMA_VERSION,
            f"schema version {version!r}, this receiver reads {SCHEMA_VERSION}",
        )
    return obj


def _field(obj: dict[str, Any], key: str) -> Any:
    if key not in obj:
        raise PayloadRejected(RejectKind.MISSING_FIELD, f"missing field {key!r}")
    return obj[key]


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PayloadRejected(
            RejectKind.WRONG_TYPE, f"{what} must be a number, got {type(value).__name__}"
        )
    try:
        number = float(value)
    except OverflowError:
        raise PayloadRejected(RejectKind.OUT_OF_RANGE, f"{what} is too large") from None
    if not math.isfinite(number):
        raise PayloadRejected(RejectKind.NON_FINITE, f"{what} is not finite")
    return number


def _in_range(value: float, lo: float, hi: float, what: str) -> float:
    if not lo <= value <= hi:
        raise PayloadRejected(
            RejectKind.OUT_OF_RANGE, f"{what} = {value:g} is outside [{lo:g}, {hi:g}]"
        )
    return value


def _vector(value: Any, size: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != size:
        raise PayloadRejected(RejectKind.WRONG_TYPE, f"{what} must be a list of {size} numbers")
    return tuple(_number(v, f"{what}[{i}]") for i, v in enumerate(value))


def _string(obj: dict[str, Any], key: str) -> str:
    value = _field(obj, key)
    if not isinstance(value, str):
        raise PayloadRejected(
            RejectKind.WRONG_TYPE, f"{key!r} must be a string, got {type(value).__name__}"
        )
    return value


def _position(frame: str, p: tuple[float, ...], what: str, limits: Limits) -> Vec3:
    if frame == "wgs84":
        _in_range(p[0], -90.0, 90.0, f"{what} latitude")
        _in_range(p[1], -180.0, 180.0, f"{what} longitude")
    else:
        _in_range(p[0], -limits.max_enu_m, limits.max_enu_m, f"{what} east")
        _in_range(p[1], -limits.max_enu_m, limits.max_enu_m, f"{what} north")
    _in_range(p[2], limits.min_alt_m, limits.max_alt_m, f"{what} up/altitude")
    return (p[0], p[1], p[2])


def _kinematics(
    obj: dict[str, Any], now_unix: float, limits: Limits
) -> tuple[float, str, Vec3, Vec3, float, float | None]:
    time_unix = _number(_field(obj, "time"), "time")
    frame = _string(obj, "frame")
    if frame not in FRAMES:
        raise PayloadRejected(
            RejectKind.OUT_OF_RANGE, f"frame {frame[:20]!r} is not one of {FRAMES}"
        )
    position = _position(frame, _vector(_field(obj, "position"), 3, "position"), "position", limits)
    velocity = _velocity(_field(obj, "velocity_m_s"), "velocity_m_s", limits)
    radius_m = _in_range(
        _number(_field(obj, "radius_m"), "radius_m"), 0.0, limits.max_radius_m, "radius_m"
    )
    if radius_m <= 0.0:
        raise PayloadRejected(RejectKind.OUT_OF_RANGE, "radius_m must be positive")
    ttl_s = None
    if obj.get("ttl_s") is not None:
        ttl_s = _in_range(_number(obj["ttl_s"], "ttl_s"), 0.0, limits.max_ttl_s, "ttl_s")
        if ttl_s <= 0.0:
            raise PayloadRejected(RejectKind.OUT_OF_RANGE, "ttl_s must be positive")
    if time_unix - now_unix > limits.max_clock_skew_s:
        raise PayloadRejected(
            RejectKind.FUTURE,
            f"time is {time_unix - now_unix:.3g} s ahead of this clock (> {limits.max_clock_skew_s:g} s skew allowed)",
        )
    return time_unix, frame, position, velocity, radius_m, ttl_s


def _velocity(value: Any, what: str, limits: Limits) -> Vec3:
    """An ENU velocity (m/s) no faster than ``limits.max_speed_m_s``."""
    vx, vy, vz = _vector(value, 3, what)
    _in_range(math.sqrt(vx * vx + vy * vy + vz * vz), 0.0, limits.max_speed_m_s, f"speed |{what}|")
    return vx, vy, vz


def check_fresh(report: TrackReport, now_unix: float, ttl_s: float) -> None:
    """Raise ``STALE`` when ``report`` is older than ``ttl_s`` on arrival."""
    age = now_unix - report.time_unix
    if age > ttl_s:
        raise PayloadRejected(
            RejectKind.STALE,
            f"{report.track_id}: {age:.3g} s old on arrival (time-to-live {ttl_s:g} s)",
        )


def _expect(obj: dict[str, Any], key: str, expected: str) -> None:
    """The string field ``key`` must equal the topic's ``expected`` level (``ID_MISMATCH``)."""
    value = _string(obj, key)
    if value != expected:
        raise PayloadRejected(
            RejectKind.ID_MISMATCH,
            f"payload {key} {value[:80]!r} differs from the topic's {expected!r}",
        )


def decode_obstacle(
    track_id: str, payload: bytes, now_unix: float, limits: Limits = DEFAULT_LIMITS
) -> TrackReport:
    """Decode the payload received on ``P/obstacles/{track_id}`` (``track_id`` already checked)."""
    obj = _load_object(payload)
    _expect(obj, "id", track_id)
    source = _string(obj, "source")
    if not NAME.fullmatch(source):
        raise PayloadRejected(
            RejectKind.OUT_OF_RANGE, f"source {source[:80]!r} is not 1-32 of [A-Za-z0-9_.-]"
        )
    time_unix, frame, position, velocity, radius_m, ttl_s = _kinematics(obj, now_unix, limits)
    return TrackReport(track_id, source, time_unix, frame, position, velocity, radius_m, ttl_s)


def decode_fleet(
    companion: str, vehicle: str, payload: bytes, now_unix: float, limits: Limits = DEFAULT_LIMITS
) -> TrackReport:
    """Decode the payload received on ``P/fleet/{companion}/{vehicle}`` (names already checked)."""
    obj = _load_object(payload)
    _expect(obj, "companion", companion)
    _expect(obj, "vehicle", vehicle)
    time_unix, frame, position, velocity, radius_m, ttl_s = _kinematics(obj, now_unix, limits)
    trajectory = _trajectory(_field(obj, "trajectory"), frame, limits)
    priority = _priority(obj.get("priority"))
    flown = obj.get("flown_velocity_m_s")
    flown_velocity = None if flown is None else _velocity(flown, "flown_velocity_m_s", limits)
    return TrackReport(
        fleet_track_id(companion, vehicle),
        companion,
        time_unix,
        frame,
        position,
        velocity,
        radius_m,
        ttl_s,
        trajectory,
        companion,
        vehicle,
        priority,
        flown_velocity,
        _icao(obj.get("icao")),
    )


MAX_PRIORITY = 1_000_000


def _optional_int(value: Any, name: str, lo: int, hi: int) -> int | None:
    """An optional integer field ``name`` in ``[lo, hi]`` (absent or null: None)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise PayloadRejected(
            RejectKind.WRONG_TYPE, f"{name} must be an integer, got {type(value).__name__}"
        )
    if not lo <= value <= hi:
        raise PayloadRejected(RejectKind.OUT_OF_RANGE, f"{name} {value} is outside [{lo}, {hi}]")
    return value


def _priority(value: Any) -> int | None:
    """The optional ``priority``: an integer in ``[0, MAX_PRIORITY]``."""
    return _optional_int(value, "priority", 0, MAX_PRIORITY)


def _icao(value: Any) -> int | None:
    """The optional ``icao``: a 24-bit ADS-B address other than 0."""
    return _optional_int(value, "icao", 1, 0xFFFFFF)


def _trajectory(rows: Any, frame: str, limits: Limits) -> np.ndarray:
    """``(N, 4)`` read-only float array of ``[dt_s, p0, p1, p2]`` rows, validated as a whole."""
    if not isinstance(rows, list) or not all(type(r) is list and len(r) == 4 for r in rows):
        raise PayloadRejected(
            RejectKind.WRONG_TYPE, "trajectory must be a list of [dt_s, p0, p1, p2]"
        )
    if len(rows) > limits.max_trajectory_points:
        raise PayloadRejected(
            RejectKind.OUT_OF_RANGE,
            f"trajectory has {len(rows)} points (> {limits.max_trajectory_points})",
        )
    if not all(type(x) is float or type(x) is int for r in rows for x in r):
        raise PayloadRejected(RejectKind.WRONG_TYPE, "trajectory entries must be numbers")
    try:
        points = np.array(rows, dtype=float).reshape(len(rows), 4)
    except OverflowError:
        raise PayloadRejected(RejectKind.OUT_OF_RANGE, "trajectory entry is too large") from None
    if not np.isfinite(points).all():
        raise PayloadRejected(RejectKind.NON_FINITE, "trajectory entry is not finite")
    dt_s = points[:, 0]
    if len(points) and (dt_s.min() < 0.0 or dt_s.max() > limits.max_trajectory_s):
        raise PayloadRejected(
            RejectKind.OUT_OF_RANGE, f"trajectory dt_s outside [0, {limits.max_trajectory_s:g}]"
        )
    if np.any(np.diff(dt_s) <= 0.0):
        raise PayloadRejected(RejectKind.OUT_OF_RANGE, "trajectory dt_s is not increasing")
    if frame == "wgs84":
        lo = np.array([-90.0, -180.0, limits.min_alt_m])
        hi = np.array([90.0, 180.0, limits.max_alt_m])
    else:
        lo = np.array([-limits.max_enu_m, -limits.max_enu_m, limits.min_alt_m])
        hi = np.array([limits.max_enu_m, limits.max_enu_m, limits.max_alt_m])
    if np.any((points[:, 1:] < lo) | (points[:, 1:] > hi)):
        raise PayloadRejected(
            RejectKind.OUT_OF_RANGE, f"trajectory position outside the {frame} limits"
        )
    points.flags.writeable = False
    return points


def decode_status(companion: str, payload: bytes) -> StatusReport:
    """Decode the payload received on ``P/status/{companion}``."""
    obj = _load_object(payload)
    _expect(obj, "companion", companion)
    online = _field(obj, "online")
    if not isinstance(online, bool):
        raise PayloadRejected(RejectKind.WRONG_TYPE, "'online' must be true or false")
    session = _string(obj, "session")
    return StatusReport(companion, online, session[:64])


MAX_FLEET_SIZE = 255
"""Largest fleet a ready announcement may describe (one MAVLink system id per UAV)."""


def decode_ready(companion: str, payload: bytes) -> ReadyReport:
    """Decode the payload received on ``P/ready/{companion}`` (not the empty payload that
    clears it: the caller treats that as "not ready")."""
    obj = _load_object(payload)
    _expect(obj, "companion", companion)
    session = _string(obj, "session")[:64]
    plan = _string(obj, "plan")
    if not 1 <= len(plan) <= 64:
        raise PayloadRejected(RejectKind.OUT_OF_RANGE, "'plan' must be 1-64 characters")
    fleet_size = _field(obj, "fleet_size")
    if isinstance(fleet_size, bool) or not isinstance(fleet_size, int):
        raise PayloadRejected(RejectKind.WRONG_TYPE, "'fleet_size' must be an integer")
    if not 1 <= fleet_size <= MAX_FLEET_SIZE:
        raise PayloadRejected(
            RejectKind.OUT_OF_RANGE,
            f"'fleet_size' must be in 1..{MAX_FLEET_SIZE}, got {fleet_size}",
        )
    uavs = _field(obj, "uavs")
    if not isinstance(uavs, list) or not uavs:
        raise PayloadRejected(RejectKind.WRONG_TYPE, "'uavs' must be a non-empty list")
    for u in uavs:
        if isinstance(u, bool) or not isinstance(u, int):
            raise PayloadRejected(RejectKind.WRONG_TYPE, "'uavs' must hold integers")
        if not 1 <= u <= fleet_size:
            raise PayloadRejected(
                RejectKind.OUT_OF_RANGE, f"UAV {u} is outside the fleet of {fleet_size}"
            )
    if len(set(uavs)) != len(uavs):
        raise PayloadRejected(RejectKind.OUT_OF_RANGE, "'uavs' lists a UAV twice")
    time_unix = _number(_field(obj, "time"), "'time'")
    return ReadyReport(companion, session, plan, fleet_size, tuple(sorted(uavs)), time_unix)
