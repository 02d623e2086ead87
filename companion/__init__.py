"""The asyncio MAVLink companion: links, protocol clients, mission files and plan conversion.

It talks to PX4 and ArduPilot only over the wire (pymavlink as the codec) and never imports the
emulator. Public API::

    from companion import MavlinkConnection, MissionUpload, MissionDownload, MissionClear

See ``docs/companion.md``.
"""

from companion.connection import LinkEvent, LinkStats, MavlinkConnection, NoVehicleError
from companion.items import GeoPoint, Mission, MissionItem, from_wire, to_wire
from companion.mission_files import read_mission_file, write_mission_file
from companion.plan_file import (
    MissionFileError,
    PlanFile,
    PlannedUav,
    load_plan_file,
    plan_uav,
)
from companion.plan_mission import (
    MissionOptions,
    MissionValidationError,
    planned_route,
    route_to_mission,
    validate_mission,
    validate_route,
)
from companion.protocols.base import (
    Addressing,
    Chain,
    Machine,
    ProtocolError,
    ProtocolTimeout,
    WaitFor,
)
from companion.protocols.command import (
    Command,
    CommandAck,
    CommandRefused,
    CommandSender,
    CommandTimeout,
    MavResult,
)
from companion.protocols.mission import (
    MavMissionResult,
    MissionClear,
    MissionDownload,
    MissionTransferError,
    MissionUpload,
    SetCurrentItem,
    VerifiedUpload,
    stored_as_sent,
)
from companion.streams import MessageStream, StreamClosed
from companion.transports import Backoff, LinkOpenError
from companion.urls import Endpoint, LinkUrlError, parse_url
from companion.vehicle import Vehicle

__all__ = [
    "Addressing",
    "Backoff",
    "Chain",
    "Command",
    "CommandAck",
    "CommandRefused",
    "CommandSender",
    "CommandTimeout",
    "Endpoint",
    "GeoPoint",
    "LinkEvent",
    "LinkOpenError",
    "LinkStats",
    "LinkUrlError",
    "Machine",
    "MavMissionResult",
    "MavResult",
    "MavlinkConnection",
    "MessageStream",
    "Mission",
    "MissionClear",
    "MissionDownload",
    "MissionFileError",
    "MissionItem",
    "MissionOptions",
    "MissionTransferError",
    "MissionUpload",
    "MissionValidationError",
    "NoVehicleError",
    "PlanFile",
    "PlannedUav",
    "ProtocolError",
    "ProtocolTimeout",
    "SetCurrentItem",
    "StreamClosed",
    "Vehicle",
    "VerifiedUpload",
    "WaitFor",
    "from_wire",
    "load_plan_file",
    "parse_url",
    "plan_uav",
    "planned_route",
    "read_mission_file",
    "route_to_mission",
    "stored_as_sent",
    "to_wire",
    "validate_mission",
    "validate_route",
    "write_mission_file",
]
