"""The command protocol state machine, driven with a fake clock."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.protocols.base import Addressing
from companion.protocols.command import (
    Command,
    CommandRefused,
    CommandSender,
    CommandTimeout,
    MavResult,
)
from tests.companion.wire import OWN, ack

ADDR = Addressing(*OWN, 1, 1)
ARM = mav2.MAV_CMD_COMPONENT_ARM_DISARM


def arm_sender(**kw) -> CommandSender:
    return CommandSender(Command.long(ARM, 1), ADDR, **kw)


def test_accepted_on_first_ack():
    s = arm_sender()
    out = s.start(0.0)
    assert [m.get_type() for m in out] == ["COMMAND_LONG"]
    assert (out[0].command, out[0].param1, out[0].confirmation) == (ARM, 1.0, 0)
    assert (out[0].target_system, out[0].target_component) == (1, 1)
    assert s.handle(ack(ARM, 0), 0.1) == []
    assert s.done
    res = s.outcome()
    assert res.result == MavResult.ACCEPTED and res.sends == 1


def test_resends_with_incremented_confirmation_until_retries_are_used_up():
    s = arm_sender(timeout_s=0.5, retries=3)
    s.start(0.0)
    confirmations = []
    t = 0.0
    while not s.done:
        t = s.deadline
        out = s.poll(t)
        confirmations += [m.confirmation for m in out]
    assert confirmations == [1, 2, 3]
    assert t == pytest.approx(2.0)  # 4 sends, 0.5 s apart, then give up
    with pytest.raises(
        CommandTimeout, match="MAV_CMD_COMPONENT_ARM_DISARM: no COMMAND_ACK after 4 sends"
    ):
        s.outcome()


def test_poll_before_deadline_sends_nothing():
    s = arm_sender(timeout_s=0.5)
    s.start(0.0)
    assert s.poll(0.3) == []
    assert not s.done


def test_ack_after_a_retry_is_accepted():
    s = arm_sender(timeout_s=0.5)
    s.start(0.0)
    s.poll(0.5)
    s.handle(ack(ARM, 0), 0.6)
    assert s.outcome().sends == 2


def test_in_progress_stops_resending_and_extends_the_wait():
    s = arm_sender(timeout_s=0.5, in_progress_timeout_s=3.0)
    s.start(0.0)
    s.handle(ack(ARM, MavResult.IN_PROGRESS, progress=10), 0.2)
    assert s.in_progress and s.progress == 10
    assert s.deadline == pytest.approx(3.2)
    assert s.poll(1.0) == []  # well past the 0.5 s ack timeout: no resend
    s.handle(ack(ARM, MavResult.IN_PROGRESS, progress=60), 2.5)
    assert s.deadline == pytest.approx(5.5)
    s.handle(ack(ARM, MavResult.ACCEPTED), 4.0)
    res = s.outcome()
    assert res.sends == 1 and res.progress == 60


def test_in_progress_then_silence_times_out_without_resending():
    s = arm_sender(timeout_s=0.5, in_progress_timeout_s=3.0)
    s.start(0.0)
    s.handle(ack(ARM, MavResult.IN_PROGRESS, progress=255), 0.1)
    assert s.progress is None
    assert s.poll(3.1) == []
    with pytest.raises(CommandTimeout, match="in progress"):
        s.outcome()


@pytest.mark.parametrize(
    "result",
    [MavResult.DENIED, MavResult.FAILED, MavResult.TEMPORARILY_REJECTED, MavResult.UNSUPPORTED],
)
def test_refusal_is_a_typed_error_carrying_the_result(result):
    s = arm_sender()
    s.start(0.0)
    s.handle(ack(ARM, result), 0.1)
    with pytest.raises(CommandRefused) as err:
        s.outcome()
    assert err.value.result == result and err.value.command == ARM
    assert f"MAV_RESULT_{result.name}" in str(err.value)


def test_acks_for_other_commands_or_other_systems_are_ignored():
    s = arm_sender()
    s.start(0.0)
    s.handle(ack(mav2.MAV_CMD_NAV_TAKEOFF, 0), 0.1)  # another command
    s.handle(ack(ARM, 0, to=(99, 191)), 0.1)  # addressed to another GCS
    s.handle(ack(ARM, 0, sysid=7), 0.1)  # from another vehicle
    assert not s.done
    s.handle(ack(ARM, 0), 0.2)
    assert s.done and not s.failed


def test_command_int_carries_frame_and_integer_position():
    cmd = Command(
        mav2.MAV_CMD_DO_REPOSITION,
        (-1.0, 0.0, 0.0, math.nan, 473977420, 85455940, 500.0),
        use_int=True,
        frame=mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    )
    s = CommandSender(cmd, ADDR)
    (msg,) = s.start(0.0)
    assert msg.get_type() == "COMMAND_INT"
    assert (msg.frame, msg.x, msg.y, msg.z) == (
        mav2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        473977420,
        85455940,
        500.0,
    )
    (again,) = s.poll(0.5)
    assert again.get_type() == "COMMAND_INT"


def test_invalid_parameters_are_rejected():
    with pytest.raises(ValueError, match="retries"):
        arm_sender(retries=-1)
    with pytest.raises(ValueError, match="7 params"):
        Command.long(ARM, *range(8))
