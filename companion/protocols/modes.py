"""Flight modes and the sequences that change them, for PX4 and ArduPilot Copter.

PX4 packs its mode into ``HEARTBEAT.custom_mode`` as ``main << 16 | sub << 24`` (main modes
MANUAL 1, ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7; AUTO sub modes READY 1,
TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6, FOLLOW_TARGET 8, PRECLAND 9). ArduPilot Copter
uses plain mode numbers (STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9,
BRAKE 17, ...). Both are set with ``MAV_CMD_DO_SET_MODE`` (param1 =
``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED``; PX4: param2 main, param3 sub; ArduPilot: param2 mode) and a
switch counts as done only when a HEARTBEAT shows the new mode.

PX4 refuses OFFBOARD unless position setpoints are already streaming (and falls back when they
stop), so :func:`take_over` streams setpoints for ``prestream_s`` before asking for the switch and
keeps streaming while it waits. ArduPilot Copter cannot arm in AUTO, so a mission starts with
GUIDED, arm, ``MAV_CMD_NAV_TAKEOFF``, climb, then AUTO (:func:`start_mission`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.dialect import Message, mavlink
from companion.protocols.base import Addressing, Chain, Machine, WaitFor
from companion.protocols.command import Command, CommandSender

PX4 = mavlink.MAV_AUTOPILOT_PX4
ARDUPILOT = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA

PX4_MAIN = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
}
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "READY": (4, 1),
    "TAKEOFF": (4, 2),
    "LOITER": (4, 3),
    "MISSION": (4, 4),
    "RTL": (4, 5),
    "LAND": (4, 6),
    "FOLLOW_TARGET": (4, 8),
    "PRECLAND": (4, 9),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
"""PX4 mode names (as MAVSDK and QGroundControl show them; LOITER is PX4's Hold) -> (main, sub)."""

COPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "POSHOLD": 16,
    "BRAKE": 17,
    "SMART_RTL": 21,
}
"""ArduPilot Copter mode names -> custom_mode numbers."""

ROLE_MODES = {
    PX4: {
        "mission": "MISSION",
        "takeover": "OFFBOARD",
        "hold": "LOITER",
        "rtl": "RTL",
        "land": "LAND",
    },
    ARDUPILOT: {
        "mission": "AUTO",
        "takeover": "GUIDED",
        "hold": "LOITER",
        "rtl": "RTL",
        "land": "LAND",
    },
}
"""The mode each autopilot uses for a role: flying the mission, external control, holding."""


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's ``custom_mode`` for a main/sub mode pair."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"PX4 main and sub modes are bytes, got {main}, {sub}")
    return (main << 16) | (sub << 24)


def px4_main_sub(custom_mode: int) -> tuple[int, int]:
    """(main, sub) from PX4's ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def autopilot_name(autopilot: int) -> str:
    return {PX4: "PX4", ARDUPILOT: "ArduPilot"}.get(autopilot, f"autopilot {autopilot}")


def custom_mode_for(autopilot: int, mode: str) -> int:
    """The ``custom_mode`` value of ``mode`` (a name from :data:`PX4_MODES` or
    :data:`COPTER_MODES`, case-insensitive) on ``autopilot``; ValueError names the choices."""
    key = mode.upper()
    if autopilot == PX4:
        if key not in PX4_MODES:
            raise ValueError(f"unknown PX4 mode {mode!r}; choose one of {', '.join(PX4_MODES)}")
        return px4_custom_mode(*PX4_MODES[key])
    if autopilot == ARDUPILOT:
        if key not in COPTER_MODES:
            raise ValueError(
                f"unknown ArduPilot Copter mode {mode!r}; choose one of {', '.join(COPTER_MODES)}"
            )
        return COPTER_MODES[key]
    raise ValueError(
        f"flight modes of {autopilot_name(autopilot)} are not supported (PX4 and ArduPilot are)"
    )


def mode_name(autopilot: int, custom_mode: int) -> str:
    """The name of the mode a HEARTBEAT reports (``"UNKNOWN(n)"`` when not in the tables)."""
    if autopilot == PX4:
        main, sub = px4_main_sub(custom_mode)
        for name, (m, s) in PX4_MODES.items():
            if m == main and (s == sub or m != 4):
                return name
    elif autopilot == ARDUPILOT:
        for name, number in COPTER_MODES.items():
            if number == custom_mode:
                return name
    return f"UNKNOWN({custom_mode})"


def in_mode(autopilot: int, custom_mode: int, mode: str) -> bool:
    """True when a HEARTBEAT's ``custom_mode`` is ``mode`` (PX4 ignores the sub mode byte for
    main modes other than AUTO)."""
    return mode_name(autopilot, custom_mode) == mode.upper()


def is_armed(heartbeat: Message) -> bool:
    return bool(heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def set_mode_command(autopilot: int, mode: str) -> Command:
    """``MAV_CMD_DO_SET_MODE`` for ``mode`` on ``autopilot``."""
    custom = custom_mode_for(autopilot, mode)
    flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if autopilot == PX4:
        main, sub = px4_main_sub(custom)
        return Command.long(mavlink.MAV_CMD_DO_SET_MODE, flag, main, sub)
    return Command.long(mavlink.MAV_CMD_DO_SET_MODE, flag, custom)


def _heartbeat_from(
    addr: Addressing, predicate: Callable[[Message], bool]
) -> Callable[[Message], bool]:
    def check(msg: Message) -> bool:
        return (
            msg.get_type() == "HEARTBEAT"
            and msg.get_srcSystem() == addr.target_system
            and msg.get_srcComponent() == addr.target_component
            and predicate(msg)
        )

    return check


def set_mode(
    autopilot: int,
    mode: str,
    addr: Addressing,
    *,
    confirm_timeout_s: float = 3.0,
    **command_options: Any,
) -> Chain:
    """Command the mode, then wait for a HEARTBEAT showing it (at most ``confirm_timeout_s``)."""
    command = set_mode_command(autopilot, mode)
    return Chain(
        [
            lambda _: CommandSender(command, addr, **command_options),
            lambda _: mode_shown(autopilot, mode, addr, timeout_s=confirm_timeout_s),
        ]
    )


def mode_shown(autopilot: int, mode: str, addr: Addressing, *, timeout_s: float = 3.0) -> WaitFor:
    """Waits for a HEARTBEAT of ``addr`` showing ``mode`` (at most ``timeout_s``). The
    autopilot has switched when it ACKs ``MAV_CMD_DO_SET_MODE`` as ACCEPTED; its next
    HEARTBEAT (1 Hz) only shows it."""
    shown = _heartbeat_from(addr, lambda hb: in_mode(autopilot, hb.custom_mode, mode))
    return WaitFor(
        {"HEARTBEAT"}, shown, timeout_s=timeout_s, what=f"HEARTBEAT showing mode {mode.upper()}"
    )


def arm(addr: Addressing, *, confirm_timeout_s: float = 3.0, **command_options: Any) -> Chain:
    """``MAV_CMD_COMPONENT_ARM_DISARM`` (arm), confirmed by an armed HEARTBEAT."""
    command = Command.long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    armed = _heartbeat_from(addr, is_armed)
    return Chain(
        [
            lambda _: CommandSender(command, addr, **command_options),
            lambda _: WaitFor(
                {"HEARTBEAT"}, armed, timeout_s=confirm_timeout_s, what="an armed HEARTBEAT"
            ),
        ]
    )


class WithSetpointStream(Machine[Any]):
    """Streams ``setpoint(now)`` at ``rate_hz`` while running ``inner``, which is started only
    after ``prestream_s`` seconds of streaming. Done when ``inner`` is done (the caller keeps
    streaming afterwards); the outcome is ``inner``'s."""

    def __init__(
        self,
        inner: Machine[Any],
        setpoint: Callable[[float], Message],
        *,
        rate_hz: float = 20.0,
        prestream_s: float = 0.5,
    ) -> None:
        super().__init__()
        if rate_hz <= 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        if prestream_s < 0:
            raise ValueError(f"prestream_s must be >= 0, got {prestream_s}")
        self.inner = inner
        self.setpoint = setpoint
        self.period_s = 1.0 / rate_hz
        self.prestream_s = prestream_s
        self.setpoints_sent = 0
        self._next_setpoint = 0.0
        self._inner_start = 0.0
        self._inner_started = False

    @property
    def message_types(self) -> frozenset[str]:  # type: ignore[override]
        return self.inner.message_types

    def wants(self, msg: Message) -> bool:
        return self._inner_started and self.inner.wants(msg)

    def _update_deadline(self) -> None:
        d = self._next_setpoint
        target = self.inner.deadline if self._inner_started else self._inner_start
        if target is not None:
            d = min(d, target)
        self.deadline = d

    def _setpoints(self, now: float) -> list[Message]:
        out: list[Message] = []
        if now >= self._next_setpoint:
            out.append(self.setpoint(now))
            self.setpoints_sent += 1
            self._next_setpoint = max(self._next_setpoint + self.period_s, now)
        return out

    def _after_inner(self, out: list[Message]) -> list[Message]:
        if self.inner.done:
            try:
                return out + self._finish(self.inner.outcome())
            except BaseException as exc:
                return out + self._fail(exc)
        self._update_deadline()
        return out

    def start(self, now: float) -> list[Message]:
        self._next_setpoint = now
        self._inner_start = now + self.prestream_s
        out = self._setpoints(now)
        if self.prestream_s == 0:
            self._inner_started = True
            out += self.inner.start(now)
            return self._after_inner(out)
        self._update_deadline()
        return out

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or not self._inner_started:
            return []
        return self._after_inner(self.inner.handle(msg, now))

    def poll(self, now: float) -> list[Message]:
        if self.done:
            return []
        out = self._setpoints(now)
        if not self._inner_started:
            if now >= self._inner_start:
                self._inner_started = True
                out += self.inner.start(now)
            else:
                self._update_deadline()
                return out
        elif self.inner.deadline is not None and now >= self.inner.deadline:
            out += self.inner.poll(now)
        return self._after_inner(out)


def take_over(
    autopilot: int,
    addr: Addressing,
    setpoint: Callable[[float], Message],
    *,
    rate_hz: float = 20.0,
    prestream_s: float | None = None,
    **mode_options: Any,
) -> WithSetpointStream:
    """Switch to external position control with the setpoint stream already running: PX4
    OFFBOARD after ``prestream_s`` (default 0.5 s) of setpoints; ArduPilot GUIDED (default no
    pre-stream: GUIDED accepts the switch and holds until setpoints come)."""
    mode = ROLE_MODES.get(autopilot, {}).get("takeover")
    if mode is None:
        raise ValueError(f"take-over is not supported for {autopilot_name(autopilot)}")
    if prestream_s is None:
        prestream_s = 0.5 if autopilot == PX4 else 0.0
    return WithSetpointStream(
        set_mode(autopilot, mode, addr, **mode_options),
        setpoint,
        rate_hz=rate_hz,
        prestream_s=prestream_s,
    )


def start_mission(
    autopilot: int,
    addr: Addressing,
    *,
    takeoff_alt_m: float,
    climb_timeout_s: float = 60.0,
    **mode_options: Any,
) -> Chain:
    """Arm and start the uploaded mission.

    PX4: arm, then MISSION mode (the mission's own takeoff item climbs). ArduPilot Copter:
    GUIDED, arm, ``MAV_CMD_NAV_TAKEOFF`` to ``takeoff_alt_m`` (metres above home), wait until
    ``GLOBAL_POSITION_INT.relative_alt`` reaches 90 % of it, then AUTO.
    """
    if autopilot == PX4:
        return Chain(
            [
                lambda _: arm(addr, **mode_options),
                lambda _: set_mode(PX4, "MISSION", addr, **mode_options),
            ]
        )
    if autopilot != ARDUPILOT:
        raise ValueError(f"starting missions is not supported for {autopilot_name(autopilot)}")
    if takeoff_alt_m <= 0:
        raise ValueError(f"takeoff_alt_m must be positive, got {takeoff_alt_m}")
    takeoff = Command.long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, takeoff_alt_m)
    reach_mm = 0.9 * takeoff_alt_m * 1000.0

    def climbed(msg: Message) -> bool:
        return msg.get_srcSystem() == addr.target_system and msg.relative_alt >= reach_mm

    return Chain(
        [
            lambda _: set_mode(ARDUPILOT, "GUIDED", addr, **mode_options),
            lambda _: arm(addr, **mode_options),
            lambda _: CommandSender(takeoff, addr),
            lambda _: WaitFor({"GLOBAL_POSITION_INT"}, climbed, timeout_s=climb_timeout_s,
                              what=f"climb to {0.9 * takeoff_alt_m:.1f} m above home"),
            lambda _: set_mode(ARDUPILOT, "AUTO", addr, **mode_options),
        ]
    )  # fmt: skip
