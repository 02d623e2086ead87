"""Track records, frame conversion, rate budgets and the expiring table (fake clocks)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from companion.mqtt import Frame, ObstacleTrack, RejectKind, TrackOrigin
from companion.mqtt.fleet import VehicleState, thin_trajectory
from companion.mqtt.schema import decode_fleet, encode_fleet
from companion.mqtt.tracks import RejectCounter, TokenBucket, TrackTable, track_from_report
from mission.geo import enu_to_geodetic
from mission.scenario import load_scenario

SCENARIO = load_scenario("paper:dynamic-1")


def track(track_id="r1", ttl_s=1.0, **kw) -> ObstacleTrack:
    base = dict(
        track_id=track_id,
        source="radar",
        origin=TrackOrigin.OBSTACLE,
        time_s=10.0,
        position=(1.0, 2.0, 3.0),
        velocity=(1.0, 0.0, -0.5),
        radius=0.2,
        ttl_s=ttl_s,
    )
    base.update(kw)
    return ObstacleTrack(**base)


def test_track_validates_fields_and_predicts():
    t = track()
    np.testing.assert_allclose(t.position_at(12.0), [3.0, 2.0, 2.0])
    assert t.companion is None
    for field, value in (
        ("radius", 0.0),
        ("ttl_s", -1.0),
        ("position", (1.0, float("nan"), 0.0)),
        ("track_id", ""),
    ):
        with pytest.raises(ValueError, match=field):
            track(**{field: value})


def test_wire_metres_and_degrees_become_scenario_units():
    frame = Frame.of(SCENARIO, unit_m=10.0)
    enu_units = np.array([[12.0, 34.0, 5.0], [13.0, 35.0, 5.5]])
    lla = enu_to_geodetic(enu_units, frame.home, frame.unit_m)
    payload = encode_fleet(
        companion="c2",
        vehicle="uav1",
        time_unix=1e9,
        frame="wgs84",
        position=lla[0],
        velocity_m_s=[20.0, 0.0, 0.0],
        radius_m=15.0,
        ttl_s=2.0,
        trajectory=[[0.0, *lla[0]], [4.0, *lla[1]]],
    )
    r = decode_fleet("c2", "uav1", payload, 1e9)
    t = track_from_report(r, frame, origin=TrackOrigin.FLEET, time_s=100.0, ttl_s=2.0)
    np.testing.assert_allclose(t.position, enu_units[0], atol=1e-6)
    np.testing.assert_allclose(t.velocity, [2.0, 0.0, 0.0])
    assert t.radius == pytest.approx(1.5)
    np.testing.assert_allclose(t.trajectory[:, 0], [100.0, 104.0])
    np.testing.assert_allclose(t.trajectory[:, 1:], enu_units, atol=1e-6)
    assert t.companion == "c2" and not t.trajectory.flags.writeable
    enu_m = frame.to_units("enu", np.array([120.0, 340.0, 50.0]))
    np.testing.assert_allclose(enu_m, [12.0, 34.0, 5.0])


def test_token_bucket_bounds_a_burst_then_refills():
    b = TokenBucket(rate_hz=10.0, burst=5)
    assert sum(b.allow(0.0) for _ in range(100)) == 5
    assert not b.allow(0.05)
    assert b.allow(0.1)
    # 10 s idle refills only up to the burst
    assert sum(b.allow(10.1) for _ in range(100)) == 5
    with pytest.raises(ValueError):
        TokenBucket(rate_hz=0.0, burst=5)


def test_table_expires_by_ttl_and_counts_room():
    table = TrackTable(max_tracks=2, per_track_rate_hz=10.0, per_track_burst=2)
    table.put(track("a", ttl_s=1.0), now=0.0)
    table.put(track("b", ttl_s=3.0), now=0.0)
    assert not table.has_room_for("c") and table.has_room_for("a")
    assert table.next_expiry() == 1.0
    assert table.expire(0.999) == []
    assert table.expire(1.0) == ["a"]
    table.put(track("b", ttl_s=3.0), now=2.0)  # refreshed: lives to 5.0
    assert table.expire(4.0) == [] and table.expire(5.0) == ["b"]
    assert len(table) == 0 and table.next_expiry() == float("inf")


def test_table_rate_limits_each_known_track():
    table = TrackTable(max_tracks=10, per_track_rate_hz=10.0, per_track_burst=2)
    assert table.allow("new", 0.0)  # unknown tracks have no budget yet
    table.put(track("a"), now=0.0)  # first message spent one token
    assert table.allow("a", 0.0)
    assert not table.allow("a", 0.0)
    assert table.allow("a", 0.1)


def test_reject_counter_logs_once_per_kind(caplog):
    counter = RejectCounter(logging.getLogger("test.mqtt"), "feed")
    with caplog.at_level(logging.WARNING, logger="test.mqtt"):
        for _ in range(50):
            counter(RejectKind.MALFORMED_JSON, "bad", "p/obstacles/x")
        counter(RejectKind.STALE, "old", "p/obstacles/y")
    assert counter.counts == {RejectKind.MALFORMED_JSON: 50, RejectKind.STALE: 1}
    assert counter.total == 51
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 2
    assert "malformed_json" in warnings[0].getMessage() and "stale" in warnings[1].getMessage()


def test_vehicle_state_validation_and_thinning():
    plan = np.column_stack([np.arange(200.0), np.zeros((200, 3))])
    thin = thin_trajectory(plan, max_points=10, horizon_s=150.0)
    assert len(thin) == 10 and thin[0, 0] == 0.0 and thin[-1, 0] == 150.0
    assert np.all(np.diff(thin[:, 0]) > 0)
    VehicleState("uav1", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.5, plan)
    with pytest.raises(ValueError, match="vehicle_id"):
        VehicleState("uav 1", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.5)
    with pytest.raises(ValueError, match="trajectory"):
        VehicleState("uav1", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.5, plan[::-1])
    with pytest.raises(ValueError, match="radius"):
        VehicleState("uav1", (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), 0.0)


def test_the_incoming_queue_drops_its_oldest_message_when_full():
    from companion.mqtt.connection import DropOldestQueue

    dropped = []
    q = DropOldestQueue(3, lambda: dropped.append(1))
    for i in range(5):
        q.put_nowait(i)
    assert [q.get_nowait() for _ in range(3)] == [2, 3, 4] and len(dropped) == 2
