"""The wire codec: good payloads decode, every bad kind is classified (no broker)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from companion.mqtt import RejectKind, encode_fleet, encode_obstacle, encode_status
from companion.mqtt.schema import (
    PayloadRejected,
    TopicLayout,
    check_fresh,
    check_track_id,
    decode_fleet,
    decode_obstacle,
    decode_status,
    fleet_track_id,
)
from tests.mqtt.payloads import bad_fleet_cases, bad_obstacle_cases, obstacle_bytes

NOW = 1_800_000_000.0


def decode_like_the_feed(track_id: str, payload: bytes):
    check_track_id(track_id)
    report = decode_obstacle(track_id, payload, NOW)
    check_fresh(report, NOW, report.ttl_s or 2.0)
    return report


def test_obstacle_round_trip_both_frames():
    for frame, pos in (("enu", [1.0, -2.0, 30.0]), ("wgs84", [47.4, 8.5, 520.0])):
        payload = encode_obstacle(
            track_id="adsb:4CA1FA",
            source="radar-1",
            time_unix=NOW - 0.5,
            frame=frame,
            position=pos,
            velocity_m_s=[1.0, 2.0, -0.5],
            radius_m=25.0,
            ttl_s=3.0,
        )
        r = decode_like_the_feed("adsb:4CA1FA", payload)
        assert (r.track_id, r.source, r.frame, r.time_unix, r.ttl_s) == (
            "adsb:4CA1FA",
            "radar-1",
            frame,
            NOW - 0.5,
            3.0,
        )
        assert (
            r.position == tuple(pos) and r.velocity_m_s == (1.0, 2.0, -0.5) and r.radius_m == 25.0
        )
        assert json.loads(payload)["v"] == 1


def test_unknown_fields_are_ignored_and_ttl_is_optional():
    body = json.loads(obstacle_bytes(NOW))
    body["colour"] = "red"
    del body["ttl_s"]
    r = decode_obstacle("r1", json.dumps(body).encode(), NOW)
    assert r.ttl_s is None


@pytest.mark.parametrize("case", range(len(bad_obstacle_cases(NOW))))
def test_every_bad_obstacle_payload_is_classified(case):
    kind, track_id, payload = bad_obstacle_cases(NOW)[case]
    with pytest.raises(PayloadRejected) as info:
        decode_like_the_feed(track_id, payload)
    assert info.value.kind is kind, info.value.detail


def test_fleet_round_trip_and_id_namespace():
    traj = [[0.0, 1.0, 2.0, 3.0], [2.0, 5.0, 2.0, 3.0]]
    payload = encode_fleet(
        companion="c2",
        vehicle="uav1",
        time_unix=NOW,
        frame="enu",
        position=[1.0, 2.0, 3.0],
        velocity_m_s=[2.0, 0.0, 0.0],
        radius_m=10.0,
        ttl_s=2.0,
        trajectory=traj,
    )
    r = decode_fleet("c2", "uav1", payload, NOW)
    assert r.track_id == fleet_track_id("c2", "uav1") == "fleet:c2:uav1"
    assert (r.companion, r.vehicle, r.source) == ("c2", "uav1", "c2")
    np.testing.assert_array_equal(r.trajectory, traj)
    assert not r.trajectory.flags.writeable
    # two companions' vehicles of the same name never clash
    assert fleet_track_id("c1", "uav1") != fleet_track_id("c2", "uav1")


@pytest.mark.parametrize("case", range(len(bad_fleet_cases(NOW))))
def test_every_bad_fleet_payload_is_classified(case):
    kind, payload = bad_fleet_cases(NOW)[case]
    with pytest.raises(PayloadRejected) as info:
        decode_fleet("c2", "uav1", payload, NOW)
    assert info.value.kind is kind, info.value.detail


def test_status_round_trip_and_errors():
    payload = encode_status(companion="c1", online=True, session="ab12", time_unix=NOW)
    s = decode_status("c1", payload)
    assert (s.companion, s.online, s.session) == ("c1", True, "ab12")
    with pytest.raises(PayloadRejected) as info:
        decode_status("c2", payload)
    assert info.value.kind is RejectKind.ID_MISMATCH
    bad = json.dumps({"v": 1, "companion": "c1", "online": "yes", "session": "x"}).encode()
    with pytest.raises(PayloadRejected) as info:
        decode_status("c1", bad)
    assert info.value.kind is RejectKind.WRONG_TYPE


def test_topic_layout():
    t = TopicLayout("site/a")
    assert t.obstacle("r1") == "site/a/obstacles/r1"
    assert t.fleet("c1", "uav2") == "site/a/fleet/c1/uav2"
    assert t.status("c1") == "site/a/status/c1"
    assert (t.obstacle_filter, t.fleet_filter, t.status_filter) == (
        "site/a/obstacles/+",
        "site/a/fleet/+/+",
        "site/a/status/+",
    )
    assert t.levels_after("site/a/fleet/c1/uav2", "fleet", 2) == ("c1", "uav2")
    for topic in ("site/b/fleet/c1/uav2", "site/a/fleet/c1"):
        with pytest.raises(PayloadRejected) as info:
            t.levels_after(topic, "fleet", 2)
        assert info.value.kind is RejectKind.BAD_TOPIC


def test_encoders_refuse_non_finite_values():
    with pytest.raises(ValueError):
        encode_obstacle(
            track_id="r1",
            source="s",
            time_unix=time.time(),
            frame="enu",
            position=[float("nan"), 0, 0],
            velocity_m_s=[0, 0, 0],
            radius_m=1.0,
        )


def fleet_payload(extra: dict, **optional) -> bytes:
    """A fleet state of c2's uav1 (encoded with ``optional``), then ``extra`` set in its JSON."""
    body = json.loads(
        encode_fleet(
            companion="c2", vehicle="uav1", time_unix=NOW, frame="enu",
            position=[1.0, 2.0, 3.0], velocity_m_s=[5.0, 0.0, 0.0], radius_m=10.0,
            ttl_s=2.0, trajectory=[], **optional,
        )
    )  # fmt: skip
    body.update(extra)
    return json.dumps(body).encode()


def test_fleet_priority_is_optional_and_validated():
    def fleet(**extra):
        return fleet_payload(extra, priority=4)

    assert decode_fleet("c2", "uav1", fleet(), NOW).priority == 4
    assert decode_fleet("c2", "uav1", fleet(priority=None), NOW).priority is None
    for bad, kind in (
        (True, RejectKind.WRONG_TYPE),
        (1.5, RejectKind.WRONG_TYPE),
        ("1", RejectKind.WRONG_TYPE),
        (-1, RejectKind.OUT_OF_RANGE),
        (10**7, RejectKind.OUT_OF_RANGE),
    ):
        with pytest.raises(PayloadRejected) as info:
            decode_fleet("c2", "uav1", fleet(priority=bad), NOW)
        assert info.value.kind is kind, bad


def test_fleet_flown_velocity_and_icao_are_optional_and_validated():
    def fleet(**extra):
        return fleet_payload(extra, flown_velocity_m_s=[3.0, 4.0, -0.5], icao=0xF1EE02)

    report = decode_fleet("c2", "uav1", fleet(), NOW)
    assert report.flown_velocity_m_s == (3.0, 4.0, -0.5) and report.icao == 0xF1EE02
    assert report.velocity_m_s == (5.0, 0.0, 0.0)
    bare = decode_fleet("c2", "uav1", fleet(flown_velocity_m_s=None, icao=None), NOW)
    assert bare.flown_velocity_m_s is None and bare.icao is None
    for field, bad, kind in (
        ("flown_velocity_m_s", [1.0, 2.0], RejectKind.WRONG_TYPE),
        ("flown_velocity_m_s", [1e6, 0.0, 0.0], RejectKind.OUT_OF_RANGE),
        ("flown_velocity_m_s", "fast", RejectKind.WRONG_TYPE),
        ("icao", 0, RejectKind.OUT_OF_RANGE),
        ("icao", 0x1000000, RejectKind.OUT_OF_RANGE),
        ("icao", True, RejectKind.WRONG_TYPE),
        ("icao", "F1EE02", RejectKind.WRONG_TYPE),
    ):
        with pytest.raises(PayloadRejected) as info:
            decode_fleet("c2", "uav1", fleet(**{field: bad}), NOW)
        assert info.value.kind is kind, (field, bad)
