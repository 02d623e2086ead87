"""Flight-mode encoding and the mode/arm/take-over/mission-start sequences (fake clock)."""

from __future__ import annotations

import itertools

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.protocols.base import Addressing, ProtocolTimeout
from companion.protocols.command import CommandRefused
from companion.protocols.modes import (
    ARDUPILOT,
    PX4,
    custom_mode_for,
    mode_name,
    px4_custom_mode,
    px4_main_sub,
    set_mode,
    set_mode_command,
    start_mission,
    take_over,
)
from tests.companion.wire import OWN, ack, from_vehicle, heartbeat

ADDR = Addressing(*OWN, 1, 1)
SET_MODE = mav2.MAV_CMD_DO_SET_MODE


def test_px4_custom_mode_encoding():
    assert px4_custom_mode(4, 4) == (4 << 16) | (4 << 24) == 67371008  # AUTO.MISSION
    assert px4_custom_mode(6) == 393216  # OFFBOARD
    assert px4_main_sub(67371008) == (4, 4)
    assert mode_name(PX4, px4_custom_mode(4, 3)) == "LOITER"
    assert mode_name(PX4, px4_custom_mode(6, 0)) == "OFFBOARD"
    assert mode_name(PX4, px4_custom_mode(4, 77)).startswith("UNKNOWN")
    assert mode_name(ARDUPILOT, 4) == "GUIDED" and mode_name(ARDUPILOT, 3) == "AUTO"


def test_set_mode_command_parameters():
    px4 = set_mode_command(PX4, "offboard")
    assert px4.params[:3] == (float(mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6.0, 0.0)
    mission = set_mode_command(PX4, "MISSION")
    assert mission.params[1:3] == (4.0, 4.0)
    guided = set_mode_command(ARDUPILOT, "GUIDED")
    assert guided.params[:2] == (1.0, 4.0)
    with pytest.raises(ValueError, match="unknown PX4 mode 'GUIDED'"):
        custom_mode_for(PX4, "GUIDED")
    with pytest.raises(ValueError, match="not supported"):
        custom_mode_for(mav2.MAV_AUTOPILOT_GENERIC, "AUTO")


def test_set_mode_is_done_only_when_a_heartbeat_shows_the_mode():
    m = set_mode(ARDUPILOT, "LOITER", ADDR, confirm_timeout_s=3.0)
    (cmd,) = m.start(0.0)
    assert cmd.command == SET_MODE and cmd.param2 == 5.0
    m.handle(ack(SET_MODE, 0), 0.1)
    assert not m.done
    m.handle(heartbeat(4, autopilot=ARDUPILOT), 0.5)  # still GUIDED
    assert not m.done
    m.handle(heartbeat(5, autopilot=ARDUPILOT), 1.0)
    assert m.done and not m.failed


def test_set_mode_fails_when_the_heartbeat_never_confirms():
    m = set_mode(PX4, "MISSION", ADDR, confirm_timeout_s=2.0)
    m.start(0.0)
    m.handle(ack(SET_MODE, 0), 0.1)
    m.poll(2.2)
    with pytest.raises(ProtocolTimeout, match="HEARTBEAT showing mode MISSION"):
        m.outcome()


def test_set_mode_refused():
    m = set_mode(PX4, "MISSION", ADDR)
    m.start(0.0)
    m.handle(ack(SET_MODE, mav2.MAV_RESULT_DENIED), 0.1)
    with pytest.raises(CommandRefused):
        m.outcome()


def _setpoint(now: float):
    return mav2.MAVLink_set_position_target_local_ned_message(
        int(now * 1000),
        1,
        1,
        mav2.MAV_FRAME_LOCAL_NED,
        0b110111111000,
        1,
        2,
        -3,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )


def test_px4_takeover_streams_setpoints_before_asking_for_offboard():
    m = take_over(PX4, ADDR, _setpoint, rate_hz=20.0)
    sent = [(0.0, msg) for msg in m.start(0.0)]
    t = 0.0
    offboard_hb = heartbeat(px4_custom_mode(6))
    while not m.done and t < 5:
        t = m.deadline
        for msg in m.poll(t):
            sent.append((t, msg))
            if msg.get_type() == "COMMAND_LONG":
                m.handle(ack(SET_MODE, 0), t + 0.01)
                m.handle(offboard_hb, t + 0.02)
    assert m.done and not m.failed
    kinds = [msg.get_type() for _, msg in sent]
    first_cmd = kinds.index("COMMAND_LONG")
    assert kinds[:first_cmd] == ["SET_POSITION_TARGET_LOCAL_NED"] * first_cmd
    assert first_cmd >= 10  # >= 0.5 s of a 20 Hz stream before the switch
    cmd_time = sent[first_cmd][0]
    assert cmd_time == pytest.approx(0.5)
    gaps = [
        b[0] - a[0]
        for a, b in itertools.pairwise(sent)
        if a[1].get_type() == b[1].get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    ]
    assert max(gaps) <= 0.05 + 1e-9  # the stream never pauses


def test_ardupilot_takeover_switches_to_guided_at_once():
    m = take_over(ARDUPILOT, ADDR, _setpoint)
    first = m.start(0.0)
    assert [x.get_type() for x in first] == ["SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG"]
    assert first[1].param2 == 4.0


def test_ardupilot_mission_start_order_guided_arm_takeoff_climb_auto():
    m = start_mission(ARDUPILOT, ADDR, takeoff_alt_m=10.0)
    out = m.start(0.0)
    log = []

    def step(msgs, t):
        for msg in msgs:
            log.append((msg.command, msg.param2 if msg.command == SET_MODE else msg.param7))

    step(out, 0.0)
    m.handle(ack(SET_MODE, 0), 0.1)
    step(m.handle(heartbeat(4, autopilot=ARDUPILOT), 0.2), 0.2)  # GUIDED -> arm
    step(m.handle(ack(mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0), 0.3), 0.3)
    step(m.handle(heartbeat(4, autopilot=ARDUPILOT, armed=True), 0.4), 0.4)  # armed -> takeoff
    step(m.handle(ack(mav2.MAV_CMD_NAV_TAKEOFF, 0), 0.5), 0.5)
    low = from_vehicle(mav2.MAVLink_global_position_int_message(1000, 0, 0, 0, 5000, 0, 0, 0, 0))
    high = from_vehicle(mav2.MAVLink_global_position_int_message(2000, 0, 0, 0, 9500, 0, 0, 0, 0))
    step(m.handle(low, 1.0), 1.0)
    assert len(log) == 3
    step(m.handle(high, 2.0), 2.0)  # climbed -> AUTO
    m.handle(ack(SET_MODE, 0), 2.1)
    m.handle(heartbeat(3, autopilot=ARDUPILOT, armed=True), 2.2)
    assert m.done and not m.failed
    assert log == [
        (SET_MODE, 4.0),
        (mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0),
        (mav2.MAV_CMD_NAV_TAKEOFF, 10.0),
        (SET_MODE, 3.0),
    ]


def test_px4_mission_start_arms_then_switches_to_mission():
    m = start_mission(PX4, ADDR, takeoff_alt_m=10.0)
    (arm,) = m.start(0.0)
    assert arm.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM and arm.param1 == 1.0
    m.handle(ack(arm.command, 0), 0.1)
    (mode,) = m.handle(heartbeat(px4_custom_mode(4, 3), armed=True), 0.2)
    assert mode.command == SET_MODE and (mode.param2, mode.param3) == (4.0, 4.0)
    m.handle(ack(SET_MODE, 0), 0.3)
    m.handle(heartbeat(px4_custom_mode(4, 4), armed=True), 0.4)
    assert m.done and not m.failed
