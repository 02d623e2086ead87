"""``companion run`` flies emulated vehicles through the paper's dynamic cases, over loopback.

For each scenario and personality the same single-vehicle mission is flown twice: blind
(``--no-avoidance``), where the emulator's referee sees the vehicle hit a moving obstacle -- so
the obstacle really was in the way -- and with avoidance, where the referee sees no collision,
the vehicle still reaches its goal and the companion reports the episodes it flew. The blind
flight runs at twice the speed-up (there is no setpoint stream to keep up).
"""

from __future__ import annotations

import pytest

from companion.protocols.modes import PX4_MODES, px4_custom_mode
from tests.integration.flights import Flight, fly, mavlogdump

SAFE_SPEEDUP = 10.0
BLIND_SPEEDUP = 20.0
CASES = [
    ("paper:dynamic-1", "px4"),
    ("paper:dynamic-1", "ardupilot"),
    ("paper:dynamic-2", "px4"),
    ("paper:dynamic-2", "ardupilot"),
]
_flights: dict[tuple[str, str, bool], Flight] = {}


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    """Each flight is flown once per test run, however many tests look at it."""

    def get(scenario: str, autopilot: str, avoidance: bool) -> Flight:
        key = (scenario, autopilot, avoidance)
        if key not in _flights:
            name = f"{scenario.split(':')[-1]}-{autopilot}-{'safe' if avoidance else 'blind'}"
            _flights[key] = fly(
                tmp_path_factory.mktemp(name),
                scenario=scenario,
                autopilot=autopilot,
                speedup=SAFE_SPEEDUP if avoidance else BLIND_SPEEDUP,
                avoidance=avoidance,
            )
        return _flights[key]

    return get


@pytest.mark.parametrize(("scenario", "autopilot"), CASES)
def test_blind_flight_hits_the_obstacle_that_avoidance_misses(flights, scenario, autopilot):
    blind = flights(scenario, autopilot, False)
    assert blind.exit_code == 0, blind.stderr  # it still lands at its goal
    hits = [c for c in blind.judged["collisions"] if c["kind"] == "obstacle"]
    assert hits, blind.judged
    assert blind.vehicle["threats_detected"] >= 1  # seen, but not acted upon
    assert blind.vehicle["avoidance_episodes"] == [] and blind.vehicle["setpoints_sent"] == 0

    safe = flights(scenario, autopilot, True)
    assert safe.exit_code == 0, safe.stdout + safe.stderr
    assert safe.judged["collisions"] == []
    assert safe.judged["reached_goal"] and safe.vehicle["reached_goal"]
    assert safe.judged["min_obstacle_distance_m"] > 0.5  # the referee's body radius
    episodes = safe.vehicle["avoidance_episodes"]
    assert episodes
    for e in episodes:
        assert e["end_s"] > e["start_s"] and e["rejoined"]
        assert e["takeover_s"] is not None and e["handback_s"] is not None
        assert e["setpoints"] and e["setpoint_count"] == len(e["setpoints"])
        assert e["resume_seq"] is not None
    texts = [t for _, _, t in safe.vehicle["statustexts"]]
    assert not any(t.startswith(("Failsafe", "Collision", "Crash")) for t in texts), texts
    # ArduPilot's GUIDED acceleration is read (the emulator's: 1.5 cruise speeds per second,
    # the default); PX4's offboard setpoints have no such parameter.
    accel = safe.report["accel_per_speed"]
    if autopilot == "ardupilot":
        assert accel["value"] == pytest.approx(1.5, rel=1e-3), accel
        assert accel["source"].startswith("WPNAV_ACCEL of vehicle 1"), accel
    else:
        assert accel == {"value": 1.5, "source": "default"}


def test_setpoints_go_out_at_twenty_hertz_or_more_of_vehicle_time(flights):
    safe = flights("paper:dynamic-1", "px4", True)
    for e in safe.vehicle["avoidance_episodes"]:
        assert e["setpoint_rate_hz"] >= 20.0  # 25 Hz asked for
        # PX4 leaves OFFBOARD after 1 s (vehicle time) without a setpoint; we never came close.
        assert e["max_setpoint_gap_s"] < 0.5


def test_tlog_is_readable_by_mavlogdump_and_holds_the_flight(flights):
    safe = flights("paper:dynamic-1", "px4", True)
    tlog = safe.tlog_dir / "vehicle-1.tlog"
    msgs = mavlogdump(tlog, "HEARTBEAT,SET_POSITION_TARGET_GLOBAL_INT,MISSION_ITEM_REACHED")
    kinds = [m["meta"]["type"] for m in msgs]
    assert kinds.count("SET_POSITION_TARGET_GLOBAL_INT") == safe.vehicle["setpoints_sent"]
    reached = {m["data"]["seq"] for m in msgs if m["meta"]["type"] == "MISSION_ITEM_REACHED"}
    last = len(safe.vehicle["route"]) + 1  # take-off, speed, the waypoints after the start, land
    assert last in reached
    offboard = px4_custom_mode(*PX4_MODES["OFFBOARD"])
    modes = [m["data"]["custom_mode"] for m in msgs if m["data"].get("autopilot") == 12]
    assert offboard in modes  # the vehicle reported the take-over
