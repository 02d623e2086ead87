"""The common start of a split fleet (companion/mqtt/start_barrier.py): the agreement rule, the
ready payload's validation, and companions agreeing through a real Mosquitto broker."""

from __future__ import annotations

import asyncio
import json
import time

import numpy as np
import pytest

from companion.mqtt import Backoff, BrokerConnection, RejectKind, TopicLayout, parse_broker_url
from companion.mqtt.schema import PayloadRejected, ReadyReport, decode_ready, encode_ready
from companion.mqtt.start_barrier import (
    FleetStartConflict,
    FleetStartTimeout,
    StartBarrier,
    agreed_start,
    plan_fingerprint,
)
from tests.mqtt.aio import run, wait_until
from tests.mqtt_broker import MosquittoBroker

FAST = Backoff(0.05, 0.4)
PLAN = "0123456789abcdef"


def ready(companion: str, uavs: tuple[int, ...], t: float, plan: str = PLAN, size: int = 6):
    return ReadyReport(companion, "s", plan, size, uavs, t)


# --- the rule ----------------------------------------------------------------------------------


def test_the_start_is_the_latest_readiness_plus_the_lead_once_every_uav_is_covered():
    a, b = ready("c1", (1, 2, 3), 100.0), ready("c2", (4, 5, 6), 104.5)
    assert agreed_start([a], plan=PLAN, fleet_size=6, lead_s=1.0) is None
    assert agreed_start([a, ready("c2", (4, 5), 101.0)], plan=PLAN, fleet_size=6, lead_s=1) is None
    assert agreed_start([a, b], plan=PLAN, fleet_size=6, lead_s=1.0) == 105.5
    assert agreed_start([b, a], plan=PLAN, fleet_size=6, lead_s=0.25) == 104.75  # order-free


@pytest.mark.parametrize(
    ("other", "words"),
    [
        (ready("c2", (4, 5, 6), 1.0, plan="ffffffffffffffff"), "another plan"),
        (ready("c2", (4, 5, 6), 1.0, size=7), r"another plan \(7 UAVs"),
        (ready("c2", (3, 4, 5, 6), 1.0), "UAV 3 is claimed by companions 'c1' and 'c2'"),
    ],
)
def test_announcements_of_another_plan_or_an_overlap_are_a_conflict(other, words):
    with pytest.raises(FleetStartConflict, match=words):
        agreed_start([ready("c1", (1, 2, 3), 0.0), other], plan=PLAN, fleet_size=6, lead_s=1)


def test_the_fingerprint_is_the_plan_to_the_bit():
    w = [np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]), np.array([[1.0, 1.0, 1.0]])]
    same = [x.copy() for x in w]
    assert plan_fingerprint(w, [0.0, 2.0]) == plan_fingerprint(same, [0.0, 2.0])
    nudged = [w[0].copy(), w[1].copy()]
    nudged[1][0, 2] = np.nextafter(1.0, 2.0)
    assert plan_fingerprint(nudged, [0.0, 2.0]) != plan_fingerprint(w, [0.0, 2.0])
    assert plan_fingerprint(w, [0.0, 2.5]) != plan_fingerprint(w, [0.0, 2.0])
    assert len(plan_fingerprint(w, [0.0, 2.0])) == 16


# --- the payload -------------------------------------------------------------------------------


def _payload(**change) -> bytes:
    sent = encode_ready(
        companion="c2", session="ab", plan=PLAN, fleet_size=6, uavs=[6, 4, 5], time_unix=12.5
    )
    body = json.loads(sent)
    body.update(change)
    return json.dumps({k: v for k, v in body.items() if v is not ...}).encode()


def test_a_ready_payload_round_trips_with_its_uavs_sorted():
    report = decode_ready("c2", _payload())
    assert report == ReadyReport("c2", "ab", PLAN, 6, (4, 5, 6), 12.5)


@pytest.mark.parametrize(
    ("change", "kind"),
    [
        ({"companion": "c3"}, RejectKind.ID_MISMATCH),
        ({"v": 2}, RejectKind.SCHEMA_VERSION),
        ({"plan": ...}, RejectKind.MISSING_FIELD),
        ({"plan": ""}, RejectKind.OUT_OF_RANGE),
        ({"plan": 7}, RejectKind.WRONG_TYPE),
        ({"fleet_size": 6.0}, RejectKind.WRONG_TYPE),
        ({"fleet_size": 0}, RejectKind.OUT_OF_RANGE),
        ({"fleet_size": 10**6}, RejectKind.OUT_OF_RANGE),
        ({"uavs": []}, RejectKind.WRONG_TYPE),
        ({"uavs": "4-6"}, RejectKind.WRONG_TYPE),
        ({"uavs": [4, True]}, RejectKind.WRONG_TYPE),
        ({"uavs": [4, 7]}, RejectKind.OUT_OF_RANGE),
        ({"uavs": [0]}, RejectKind.OUT_OF_RANGE),
        ({"uavs": [4, 4]}, RejectKind.OUT_OF_RANGE),
        ({"time": "now"}, RejectKind.WRONG_TYPE),
        ({"time": ...}, RejectKind.MISSING_FIELD),
    ],
)
def test_bad_ready_payloads_are_rejected_by_kind(change, kind):
    with pytest.raises(PayloadRejected) as err:
        decode_ready("c2", _payload(**change))
    assert err.value.kind == kind


def test_non_json_and_non_finite_ready_payloads_are_rejected():
    for payload, kind in [
        (b"\xff\xfe", RejectKind.MALFORMED_JSON),
        (b"[1, 2]", RejectKind.WRONG_TYPE),
        (_payload().replace(b"12.5", b"NaN"), RejectKind.NON_FINITE),
    ]:
        with pytest.raises(PayloadRejected) as err:
            decode_ready("c2", payload)
        assert err.value.kind == kind


# --- through a broker --------------------------------------------------------------------------


def _barrier(broker: MosquittoBroker, name: str) -> StartBarrier:
    settings = parse_broker_url(broker.url())
    conn = BrokerConnection(settings, client_id=f"{name}-x", backoff=FAST)
    return StartBarrier(conn, prefix=settings.prefix, companion_id=name, session=name + "s")


def test_two_companions_start_at_the_same_instant_after_the_later_one_is_ready(
    broker: MosquittoBroker,
):
    """c1 is ready 1.2 s before c2: both return the same start, c2's readiness + 1 s lead, and
    neither returns before it. A bad announcement and a stale one (an old run of c9 claiming
    UAV 4 of another plan) on the topic change nothing."""
    settings = parse_broker_url(broker.url())
    layout = TopicLayout(settings.prefix)

    async def main():
        setup = BrokerConnection(settings, client_id="setup", backoff=FAST)
        async with setup:
            stale = encode_ready(companion="c9", session="old", plan="ffffffffffffffff",
                                 fleet_size=6, uavs=[4], time_unix=time.time() - 3600)  # fmt: skip
            await setup.publish(layout.ready("c9"), stale, qos=1, retain=True)
            await setup.publish(layout.ready("c8"), b"{not json", qos=1, retain=True)
        c1, c2 = _barrier(broker, "c1"), _barrier(broker, "c2")
        async with c1.connection, c2.connection:
            await c1.connection.wait_connected(5.0)
            await c2.connection.wait_connected(5.0)

            async def late_c2() -> tuple[float, float]:
                await asyncio.sleep(1.2)
                asked = time.time()
                start = await c2.wait(plan=PLAN, fleet_size=6, uavs=(4, 5, 6), timeout_s=10)
                return asked, start

            t1 = time.time()
            s1, (t2, s2) = await asyncio.gather(
                c1.wait(plan=PLAN, fleet_size=6, uavs=(1, 2, 3), timeout_s=10), late_c2()
            )
            returned = time.time()
            await c1.withdraw()
            await c2.withdraw()
        return t1, s1, t2, s2, returned, c1.rejected

    t1, s1, t2, s2, returned, rejected = run(main())
    assert s1 == s2  # the same instant, to the bit
    assert t2 + 1.0 <= s1 <= t2 + 2.0  # c2's readiness (read just after t2) + the 1 s lead
    assert s1 <= returned < s1 + 5.0  # not before the start; well before the 10 s timeout
    assert rejected == 1  # the malformed announcement of c8; c9's is too old to count
    assert t1 < t2


def test_a_missing_share_times_out_naming_its_uavs_and_a_conflict_stops_the_wait(
    broker: MosquittoBroker,
):
    async def main():
        c1, c2 = _barrier(broker, "c1"), _barrier(broker, "c2")
        async with c1.connection, c2.connection:
            await c1.connection.wait_connected(5.0)
            await c2.connection.wait_connected(5.0)
            started = time.monotonic()
            with pytest.raises(FleetStartTimeout, match=r"UAV\(s\) \[4, 5, 6\]") as err:
                await c1.wait(plan=PLAN, fleet_size=6, uavs=(1, 2, 3), timeout_s=0.8)
            assert err.value.missing == (4, 5, 6)
            assert 0.8 <= time.monotonic() - started < 3.0
            # c2 planned something else: c1's announcement (still retained) is a conflict
            with pytest.raises(FleetStartConflict, match="another plan"):
                await c2.wait(plan="ffffffffffffffff", fleet_size=6, uavs=(4, 5, 6), timeout_s=5)
            await c1.withdraw()
            await c2.withdraw()
        # withdrawn: a newcomer hears no announcement at all
        c3 = _barrier(broker, "c3")
        async with c3.connection:
            await c3.connection.wait_connected(5.0)
            await asyncio.sleep(0.5)
            heard = dict(c3._heard)
        return heard

    assert run(main()) == {}


def test_a_companion_ignores_what_an_earlier_run_under_its_own_name_left(broker: MosquittoBroker):
    """A retained announcement of c1's crashed run (UAVs 1-6) must not complete c1's own fleet."""
    settings = parse_broker_url(broker.url())

    async def main():
        setup = BrokerConnection(settings, client_id="setup", backoff=FAST)
        async with setup:
            old = encode_ready(companion="c1", session="old", plan=PLAN, fleet_size=6,
                               uavs=[1, 2, 3, 4, 5, 6], time_unix=time.time())  # fmt: skip
            await setup.publish(TopicLayout(settings.prefix).ready("c1"), old, qos=1, retain=True)
        c1 = _barrier(broker, "c1")
        async with c1.connection:
            await c1.connection.wait_connected(5.0)
            await wait_until(lambda: c1.connection.stats.received >= 1, 5.0, "the retained one")
            with pytest.raises(FleetStartTimeout):
                await c1.wait(plan=PLAN, fleet_size=6, uavs=(1, 2, 3), timeout_s=0.5)

    run(main())
