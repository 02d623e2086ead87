"""The MAVLink command protocol: ``COMMAND_LONG`` / ``COMMAND_INT`` with ``COMMAND_ACK``.

Defaults follow MAVSDK's command sender: wait ``timeout_s`` = 0.5 s for an ack, resend up to
``retries`` times (``COMMAND_LONG`` resends carry an incremented ``confirmation``; ``COMMAND_INT``
has no such field). An ack with ``MAV_RESULT_IN_PROGRESS`` proves the command arrived: the
machine stops resending (a resend would restart the operation) and waits up to
``in_progress_timeout_s`` for each further ack, which may carry progress. Any final result other
than ``MAV_RESULT_ACCEPTED`` is a :class:`CommandRefused` carrying the :class:`MavResult`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from companion.dialect import Message, mavlink
from companion.protocols.base import Addressing, Machine, ProtocolError, ProtocolTimeout


class MavResult(enum.IntEnum):
    """``MAV_RESULT``: the outcome in a ``COMMAND_ACK``."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5
    CANCELLED = 6
    COMMAND_LONG_ONLY = 7
    COMMAND_INT_ONLY = 8
    COMMAND_UNSUPPORTED_MAV_FRAME = 9

    @classmethod
    def of(cls, value: int) -> MavResult | int:
        try:
            return cls(value)
        except ValueError:
            return value


def command_name(command: int) -> str:
    """``MAV_CMD_...`` name of a command id (or the number)."""
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else str(command)


class CommandRefused(ProtocolError):
    """The vehicle answered a command with a final result other than ACCEPTED."""

    def __init__(self, command: int, result: MavResult | int, result_param2: int = 0) -> None:
        self.command = command
        self.result = result
        self.result_param2 = result_param2
        name = result.name if isinstance(result, MavResult) else str(result)
        super().__init__(f"{command_name(command)} refused by the vehicle: MAV_RESULT_{name}")


class CommandTimeout(ProtocolTimeout):
    """No (final) ack arrived within the timeouts and retries."""

    def __init__(self, command: int, detail: str) -> None:
        self.command = command
        super().__init__(f"{command_name(command)}: {detail}")


@dataclass(frozen=True)
class Command:
    """A command to send: id, seven parameters, and how to carry it.

    ``use_int=True`` sends ``COMMAND_INT`` with ``frame`` and params 5/6 as the integers ``x``/``y``
    (degE7 for global frames); otherwise ``COMMAND_LONG`` with float params 5-7.
    """

    command: int
    params: tuple[float, float, float, float, float, float, float] = (0.0,) * 7
    use_int: bool = False
    frame: int = mavlink.MAV_FRAME_GLOBAL_INT

    def __post_init__(self) -> None:
        if len(self.params) != 7:
            raise ValueError(f"params must hold 7 values, got {len(self.params)}")
        if not 0 <= self.command <= 65535:
            raise ValueError(f"command must be a uint16, got {self.command}")

    @classmethod
    def long(cls, command: int, *params: float) -> Command:
        """A ``COMMAND_LONG`` with up to seven params (missing ones are 0)."""
        if len(params) > 7:
            raise ValueError(f"at most 7 params, got {len(params)}")
        return cls(command, tuple(float(p) for p in params) + (0.0,) * (7 - len(params)))

    def to_message(self, addr: Addressing, confirmation: int) -> Message:
        p = self.params
        if self.use_int:
            x = 0 if math.isnan(p[4]) else round(p[4])
            y = 0 if math.isnan(p[5]) else round(p[5])
            return mavlink.MAVLink_command_int_message(
                addr.target_system, addr.target_component, self.frame, self.command,
                0, 0, p[0], p[1], p[2], p[3], x, y, p[6],
            )  # fmt: skip
        return mavlink.MAVLink_command_long_message(
            addr.target_system, addr.target_component, self.command, min(confirmation, 255),
            *p,
        )  # fmt: skip


@dataclass(frozen=True)
class CommandAck:
    """A successful command's final ack (and the last progress seen, 0-100 or None)."""

    command: int
    result: MavResult
    progress: int | None
    sends: int


class CommandSender(Machine[CommandAck]):
    """Sends one command and waits for its final ack (see module docstring)."""

    message_types = frozenset({"COMMAND_ACK"})

    def __init__(
        self,
        command: Command,
        addr: Addressing,
        *,
        timeout_s: float = 0.5,
        retries: int = 5,
        in_progress_timeout_s: float = 3.0,
    ) -> None:
        super().__init__()
        if timeout_s <= 0 or in_progress_timeout_s <= 0:
            raise ValueError("timeout_s and in_progress_timeout_s must be positive")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.command = command
        self.addr = addr
        self.timeout_s = timeout_s
        self.retries = retries
        self.in_progress_timeout_s = in_progress_timeout_s
        self.sends = 0
        self.in_progress = False
        self.progress: int | None = None

    def _send(self, now: float) -> list[Message]:
        msg = self.command.to_message(self.addr, confirmation=self.sends)
        self.sends += 1
        self.deadline = now + self.timeout_s
        return [msg]

    def start(self, now: float) -> list[Message]:
        return self._send(now)

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or msg.get_type() != "COMMAND_ACK" or msg.command != self.command.command:
            return []
        if not self.addr.addressed_to_us(msg):
            return []
        result = MavResult.of(msg.result)
        if result == MavResult.IN_PROGRESS:
            self.in_progress = True
            self.progress = None if msg.progress == 255 else msg.progress
            self.deadline = now + self.in_progress_timeout_s
            return []
        if result == MavResult.ACCEPTED:
            return self._finish(
                CommandAck(self.command.command, MavResult.ACCEPTED, self.progress, self.sends)
            )
        return self._fail(
            CommandRefused(self.command.command, result, getattr(msg, "result_param2", 0))
        )

    def poll(self, now: float) -> list[Message]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self.in_progress:
            return self._fail(
                CommandTimeout(
                    self.command.command,
                    f"in progress but no further ack for {self.in_progress_timeout_s:g} s",
                )
            )
        if self.sends > self.retries:
            return self._fail(
                CommandTimeout(
                    self.command.command,
                    f"no COMMAND_ACK after {self.sends} sends {self.timeout_s:g} s apart",
                )
            )
        return self._send(now)
