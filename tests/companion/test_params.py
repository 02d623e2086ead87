"""Reading a parameter by name (fake clock, messages through pymavlink's codec)."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.protocols.base import Addressing
from companion.protocols.params import ParamRead, ParamTimeout, decode_param_value
from tests.companion.wire import OWN, from_vehicle, through_wire

ADDR = Addressing(*OWN, 1, 1)
INT32 = mav2.MAV_PARAM_TYPE_INT32
REAL32 = mav2.MAV_PARAM_TYPE_REAL32


def value(name: str, raw: float, ptype: int = REAL32, *, sysid: int = 1):
    return from_vehicle(mav2.MAVLink_param_value_message(name.encode(), raw, ptype, 120, 7), sysid)


def bytewise(i: int) -> float:
    """An INT32 as PX4 sends it: its bytes in the float."""
    return struct.unpack("<f", struct.pack("<i", i))[0]


def test_the_request_names_the_parameter_and_the_answer_is_its_value() -> None:
    m = ParamRead("MPC_XY_CRUISE", ADDR, bytewise=True)
    (req,) = m.start(0.0)
    wire = through_wire(req)
    assert wire.get_type() == "PARAM_REQUEST_READ"
    assert (wire.target_system, wire.target_component) == (1, 1)
    assert wire.param_id == "MPC_XY_CRUISE" and wire.param_index == -1
    assert m.handle(value("MPC_XY_CRUISE", 8.5), 0.2) == [] and m.done
    assert m.outcome() == pytest.approx(8.5)


def test_integers_are_decoded_as_the_autopilot_encodes_them() -> None:
    icao = 0xF1EE02
    px4 = ParamRead("ADSB_ICAO_ID", ADDR, bytewise=True)
    px4.start(0.0)
    px4.handle(value("ADSB_ICAO_ID", bytewise(icao), INT32), 0.1)
    assert px4.outcome() == icao
    ardupilot = ParamRead("ADSB_ICAO_ID", ADDR, bytewise=False)
    ardupilot.start(0.0)
    ardupilot.handle(value("ADSB_ICAO_ID", float(icao), INT32), 0.1)
    assert ardupilot.outcome() == icao
    assert decode_param_value(bytewise(-1), INT32, bytewise=True) == -1
    assert decode_param_value(2.5, REAL32, bytewise=True) == 2.5


def test_other_parameters_and_other_systems_are_not_the_answer() -> None:
    m = ParamRead("ADSB_ICAO_ID", ADDR, bytewise=False)
    m.start(0.0)
    m.handle(value("ADSB_ICAO_IDX", 1.0, INT32), 0.1)
    m.handle(value("ADSB_ICAO_ID", 2.0, INT32, sysid=2), 0.2)
    assert not m.done
    m.handle(value("ADSB_ICAO_ID", 3.0, INT32), 0.3)
    assert m.outcome() == 3.0


def test_an_unanswered_request_is_resent_then_fails() -> None:
    m = ParamRead("NO_SUCH_PARAM", ADDR, bytewise=True, timeout_s=1.0, retries=2)
    m.start(0.0)
    assert m.poll(0.5) == [] and m.deadline == 1.0
    resent = m.poll(1.0) + m.poll(2.0)
    assert [msg.get_type() for msg in resent] == ["PARAM_REQUEST_READ"] * 2
    assert m.poll(3.0) == [] and m.failed
    with pytest.raises(ParamTimeout, match="no PARAM_VALUE for NO_SUCH_PARAM after 3 requests"):
        m.outcome()


def test_a_name_longer_than_sixteen_characters_is_refused() -> None:
    with pytest.raises(ValueError, match="1 to 16 characters"):
        ParamRead("A_VERY_LONG_PARAMETER", ADDR, bytewise=True)
