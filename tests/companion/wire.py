"""Helpers for pure protocol tests: messages as they arrive from a vehicle (packed and decoded
with the vehicle's ids by pymavlink, so source ids and fields are real)."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav2

OWN = (245, 191)
VEHICLE = (1, 1)


def from_vehicle(msg, sysid: int = VEHICLE[0], compid: int = VEHICLE[1]):
    """``msg`` after a trip over the wire from (sysid, compid)."""
    codec = mav2.MAVLink(None, sysid, compid)
    return codec.decode(bytearray(msg.pack(codec)))


def through_wire(msg, sysid: int = OWN[0], compid: int = OWN[1]):
    """One of our outgoing messages after a trip over the wire (as the vehicle sees it)."""
    return from_vehicle(msg, sysid, compid)


def ack(command: int, result: int, progress: int = 0, *, to=OWN, sysid: int = 1):
    return from_vehicle(
        mav2.MAVLink_command_ack_message(command, result, progress, 0, to[0], to[1]), sysid
    )


def mission_ack(result: int, *, to=OWN, sysid: int = 1, mission_type: int = 0):
    return from_vehicle(mav2.MAVLink_mission_ack_message(to[0], to[1], result, mission_type), sysid)


def request_int(seq: int, *, to=OWN, sysid: int = 1):
    return from_vehicle(mav2.MAVLink_mission_request_int_message(to[0], to[1], seq, 0), sysid)


def request_legacy(seq: int, *, to=OWN, sysid: int = 1):
    return from_vehicle(mav2.MAVLink_mission_request_message(to[0], to[1], seq, 0), sysid)


def heartbeat(custom_mode: int, *, autopilot=mav2.MAV_AUTOPILOT_PX4, armed=False, sysid: int = 1):
    base = mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
        mav2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0
    )
    hb = mav2.MAVLink_heartbeat_message(
        mav2.MAV_TYPE_QUADROTOR, autopilot, base, custom_mode, mav2.MAV_STATE_STANDBY, 3
    )
    return from_vehicle(hb, sysid)
