"""Good and bad wire payloads shared by the codec tests and the real-broker tests."""

from __future__ import annotations

import json
from typing import Any

from companion.mqtt import RejectKind

_DROP = object()


def obstacle_dict(now: float, **changes: Any) -> dict[str, Any]:
    """A valid obstacle message body (ENU metres); ``changes`` override fields, ``_DROP`` removes."""
    body: dict[str, Any] = {
        "v": 1,
        "id": "r1",
        "source": "radar-1",
        "time": now,
        "frame": "enu",
        "position": [1000.0, 2000.0, 500.0],
        "velocity_m_s": [30.0, 0.0, 0.0],
        "radius_m": 200.0,
        "ttl_s": 5.0,
    }
    body.update(changes)
    return {k: v for k, v in body.items() if v is not _DROP}


def obstacle_bytes(now: float, **changes: Any) -> bytes:
    return json.dumps(obstacle_dict(now, **changes)).encode()


def bad_obstacle_cases(now: float) -> list[tuple[RejectKind, str, bytes]]:
    """``(expected kind, track id in the topic, payload)`` for every validation kind that a
    single message can trigger on ``P/obstacles/{id}``."""
    K = RejectKind
    good = obstacle_bytes
    raw = json.dumps(obstacle_dict(now)).replace('"radius_m": 200.0', '"radius_m": NaN').encode()
    inf = json.dumps(obstacle_dict(now)).replace("[30.0, 0.0, 0.0]", "[1e999, 0.0, 0.0]").encode()
    return [
        (K.MALFORMED_JSON, "r1", b"{bad json"),
        (K.MALFORMED_JSON, "r1", b"\xff\xfe\x00"),
        (K.MALFORMED_JSON, "r1", b""),
        (K.MALFORMED_JSON, "r1", b"[" * 5000 + b"]" * 5000),
        (K.WRONG_TYPE, "r1", b"[1, 2, 3]"),
        (K.WRONG_TYPE, "r1", good(now, position="north")),
        (K.WRONG_TYPE, "r1", good(now, position=[1.0, 2.0])),
        (K.WRONG_TYPE, "r1", good(now, radius_m="5")),
        (K.WRONG_TYPE, "r1", good(now, radius_m=True)),
        (K.WRONG_TYPE, "r1", good(now, id=17)),
        (K.MISSING_FIELD, "r1", good(now, position=_DROP)),
        (K.MISSING_FIELD, "r1", good(now, time=_DROP)),
        (K.MISSING_FIELD, "r1", good(now, source=_DROP)),
        (K.NON_FINITE, "r1", raw),
        (K.NON_FINITE, "r1", inf),
        (K.OUT_OF_RANGE, "r1", good(now, frame="wgs84", position=[91.0, 8.0, 400.0])),
        (K.OUT_OF_RANGE, "r1", good(now, velocity_m_s=[3000.0, 0.0, 0.0])),
        (K.OUT_OF_RANGE, "r1", good(now, radius_m=0.0)),
        (K.OUT_OF_RANGE, "r1", good(now, radius_m=1e6)),
        (K.OUT_OF_RANGE, "r1", good(now, position=[0.0, 0.0, 1e7])),
        (K.OUT_OF_RANGE, "r1", good(now, frame="ecef")),
        (K.OUT_OF_RANGE, "r1", good(now, ttl_s=1e4)),
        (K.OUT_OF_RANGE, "r1", good(now, radius_m=10**400)),
        (K.SCHEMA_VERSION, "r1", good(now, v=2)),
        (K.SCHEMA_VERSION, "r1", good(now, v=_DROP)),
        (K.SCHEMA_VERSION, "r1", good(now, v="1")),
        (K.ID_MISMATCH, "r1", good(now, id="r2")),
        (K.STALE, "r1", good(now - 100.0)),
        (K.FUTURE, "r1", good(now + 100.0)),
        (K.BAD_TOPIC, "fleet:c9:uav1", good(now, id="fleet:c9:uav1")),
        (K.BAD_TOPIC, "x" * 65, good(now, id="x" * 65)),
        (K.BAD_TOPIC, "bad id", good(now, id="bad id")),
    ]


def fleet_dict(
    now: float, companion: str = "c2", vehicle: str = "uav1", **changes: Any
) -> dict[str, Any]:
    body: dict[str, Any] = {
        "v": 1,
        "companion": companion,
        "vehicle": vehicle,
        "time": now,
        "frame": "enu",
        "position": [100.0, 200.0, 50.0],
        "velocity_m_s": [10.0, 0.0, 0.0],
        "radius_m": 50.0,
        "ttl_s": 5.0,
        "trajectory": [
            [0.0, 100.0, 200.0, 50.0],
            [1.0, 110.0, 200.0, 50.0],
            [2.5, 125.0, 205.0, 50.0],
        ],
    }
    body.update(changes)
    return {k: v for k, v in body.items() if v is not _DROP}


def bad_fleet_cases(now: float) -> list[tuple[RejectKind, bytes]]:
    """``(expected kind, payload)`` for ``P/fleet/c2/uav1``."""
    K = RejectKind

    def f(**changes: Any) -> bytes:
        return json.dumps(fleet_dict(now, **changes)).encode()

    return [
        (K.ID_MISMATCH, f(companion="c3")),
        (K.ID_MISMATCH, f(vehicle="uav2")),
        (K.MISSING_FIELD, f(trajectory=_DROP)),
        (K.WRONG_TYPE, f(trajectory={"a": 1})),
        (K.WRONG_TYPE, f(trajectory=[[0.0, 1.0, 2.0]])),
        (K.WRONG_TYPE, f(trajectory=[[0.0, 1.0, 2.0, "x"]])),
        (K.WRONG_TYPE, f(trajectory=[[0.0, 1.0, 2.0, False]])),
        (K.OUT_OF_RANGE, f(trajectory=[[1.0, 1.0, 2.0, 3.0], [0.5, 1.0, 2.0, 3.0]])),
        (K.OUT_OF_RANGE, f(trajectory=[[float(i), 1.0, 2.0, 3.0] for i in range(300)])),
        (K.OUT_OF_RANGE, f(trajectory=[[0.0, 1.0, 2.0, 1e9]])),
        (K.OUT_OF_RANGE, f(trajectory=[[-1.0, 1.0, 2.0, 3.0]])),
    ]
