"""simlink: a kinematic MAVLink vehicle emulator with PX4 and ArduPilot personalities.

It flies the scenario's world (terrain, threats, moving obstacles) with N vehicles that speak
MAVLink 2 over UDP/TCP like PX4 SITL or ArduCopter SITL, and referees every flight. Start it
in-process with :class:`Emulator` or as a subprocess with ``python -m simlink`` (see
:mod:`simlink.cli`, :mod:`simlink.process`).
"""

from simlink.emulator import Emulator, EmulatorConfig, VehicleInfo
from simlink.kinematics import Command, Limits, State, VehicleProfile, step
from simlink.transport import EndpointError, EndpointSpec

__all__ = [
    "Command",
    "Emulator",
    "EmulatorConfig",
    "EndpointError",
    "EndpointSpec",
    "Limits",
    "State",
    "VehicleInfo",
    "VehicleProfile",
    "step",
]
