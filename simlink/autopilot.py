"""The autopilot of one emulated vehicle: modes, commands, missions, offboard setpoints.

:class:`Autopilot` holds everything both personalities share; :mod:`simlink.px4` and
:mod:`simlink.ardupilot` subclass it with their mode encodings and their rules for which
command is accepted, denied or refused. Message handling takes the received message, its
route (where replies go) and the simulated time; replies are handed to ``send(msg, route)``
(route None: all links).

Simulated time governs the vehicle (offboard loss, hold times, auto-disarm); the mission
transfer protocol runs on link (wall-clock) time, see :mod:`simlink.mission_protocol`.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass

import numpy as np

from simlink.flight import Contact, Flight, Phase
from simlink.mavlink_codec import MAVLinkMessage, mavlink
from simlink.mission_items import (
    AMSL_FRAMES,
    GLOBAL_FRAMES,
    RELATIVE_FRAMES,
    TERRAIN_FRAMES,
    MissionItem,
)
from simlink.mission_protocol import MissionProtocol, MissionStore, TransferPolicy
from simlink.params import ParamTable
from simlink.world import World

Send = Callable[[MAVLinkMessage, Hashable | None], None]

MAV_CMD = mavlink
RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
RESULT_DENIED = mavlink.MAV_RESULT_DENIED
RESULT_TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
RESULT_UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
RESULT_FAILED = mavlink.MAV_RESULT_FAILED
FORCE_MAGIC = 21196

NAV_HOLD_COMMANDS = frozenset(
    {
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_SPLINE_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_TIME,
        mavlink.MAV_CMD_NAV_LOITER_TURNS,
        mavlink.MAV_CMD_NAV_LOITER_TO_ALT,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    }
)


class Mode(enum.Enum):
    """Behaviour-level flight modes; each personality maps them to its own numbers."""

    MANUAL = "manual"  # ArduPilot STABILIZE / ALT_HOLD / POSHOLD without RC: holds
    HOLD = "hold"
    TAKEOFF = "takeoff"
    MISSION = "mission"
    RTL = "rtl"
    LAND = "land"
    OFFBOARD = "offboard"  # PX4 OFFBOARD, ArduPilot GUIDED


class MissionState(enum.IntEnum):
    """MAVLink MISSION_STATE."""

    UNKNOWN = 0
    NO_MISSION = 1
    NOT_STARTED = 2
    ACTIVE = 3
    PAUSED = 4
    COMPLETE = 5


@dataclass(frozen=True)
class CommandRequest:
    """A COMMAND_LONG or COMMAND_INT, normalized. For COMMAND_INT, ``params[4:6]`` hold the
    decoded x, y (degrees for global frames) and ``params[6]`` z."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None
    src_system: int
    src_component: int

    @classmethod
    def from_message(cls, msg: MAVLinkMessage) -> CommandRequest:
        if msg.get_type() == "COMMAND_INT":
            x, y = float(msg.x), float(msg.y)
            if msg.frame in GLOBAL_FRAMES:
                x, y = x * 1e-7, y * 1e-7
            params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
            frame = int(msg.frame)
        else:
            params = (
                msg.param1,
                msg.param2,
                msg.param3,
                msg.param4,
                msg.param5,
                msg.param6,
                msg.param7,
            )
            frame = None
        return cls(
            command=int(msg.command),
            params=tuple(float(p) for p in params),  # type: ignore[arg-type]
            frame=frame,
            src_system=msg.get_srcSystem(),
            src_component=msg.get_srcComponent(),
        )


@dataclass
class Setpoint:
    """An offboard/guided setpoint in ENU: per channel position (NaN: none) and velocity."""

    position: np.ndarray
    velocity: np.ndarray
    heading: float
    yaw_rate: float
    time_s: float


class Autopilot:
    """State and behaviour shared by the PX4 and ArduPilot personalities."""

    personality = "generic"
    autopilot_type = mavlink.MAV_AUTOPILOT_GENERIC
    transfer_policy: Callable[[], TransferPolicy] = TransferPolicy.px4
    bytewise_params = True
    boot_mode = Mode.HOLD
    mission_first_seq = 0
    flight_sw_version = 0

    def __init__(
        self,
        *,
        world: World,
        index: int,
        sysid: int,
        send: Send,
        transfer_timeout_s: float = 5.0,
        on_collision_text: Callable[[int, str], None] | None = None,
    ) -> None:
        self.world = world
        self.i = index
        self.sysid = sysid
        self.compid = mavlink.MAV_COMP_ID_AUTOPILOT1
        self._send = send
        self.flight = Flight(world, index)
        self.mode = self.boot_mode
        self.crashed = False
        self.home_m = world.spawn_m[index].copy()
        self.origin_m = world.spawn_m[index].copy()  # local NED origin (EKF origin)
        self.home_geodetic = world.spawn_geodetic[index].copy()
        self.timers: dict[str, float] = {}
        self.setpoint: Setpoint | None = None
        self.store = MissionStore()
        self.protocol = MissionProtocol(
            sysid=sysid,
            compid=self.compid,
            policy=type(self).transfer_policy(),
            store=self.store,
            home_item=self.home_item,
            timeout_s=transfer_timeout_s,
            statustext=self.statustext_message,
        )
        self.mission_version = self.store.version
        self.mission_current = 0
        self.mission_state = MissionState.NO_MISSION
        self.mission_reached_seq = -1
        self.reached_last_item = False
        self._jump_counts: dict[int, int] = {}
        self._item_waiting: str | None = None  # what the current item waits for
        self.params = self.make_params()
        self.message_intervals: dict[int, float] = {}  # msg id -> interval s (sim); <0 off
        self.intervals_version = 0
        self._rtl_stage: str | None = None

    # -- personality hooks ---------------------------------------------------------------

    def make_params(self) -> ParamTable:
        raise NotImplementedError

    def custom_mode(self) -> int:
        raise NotImplementedError

    def mode_flags(self) -> int:
        """HEARTBEAT base_mode flags of the current mode (without the armed flag)."""
        raise NotImplementedError

    def heartbeat(self) -> MAVLinkMessage:
        base = self.mode_flags() | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        if self.crashed:
            status = mavlink.MAV_STATE_EMERGENCY
        else:
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, self.autopilot_type, base, self.custom_mode(), status, 3
        )

    def handle_command(self, req: CommandRequest) -> int:
        raise NotImplementedError

    def apply_setpoint_now(self) -> bool:
        """Whether a received setpoint takes effect in the current mode."""
        raise NotImplementedError

    # -- basic facts -------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return self.flight.armed

    @property
    def landed(self) -> bool:
        return self.flight.landed

    @property
    def now_s(self) -> float:
        return self.world.time_s

    def in_transition(self) -> bool:
        """Taking off or landing (the referee ignores terrain clearance then)."""
        return self.flight.phase in (Phase.TAKEOFF, Phase.LAND)

    def send(self, msg: MAVLinkMessage, route: Hashable | None = None) -> None:
        self._send(msg, route)

    def statustext_message(self, severity: int, text: str) -> MAVLinkMessage:
        return mavlink.MAVLink_statustext_message(severity, text.encode()[:50])

    def say(self, severity: int, text: str) -> None:
        self.send(self.statustext_message(severity, text))

    # -- timers (simulated time) -------------------------------------------------------------

    def set_timer(self, name: str, delay_s: float) -> None:
        self.timers[name] = self.now_s + delay_s
        self._sync_deadline()

    def cancel_timer(self, name: str) -> None:
        if self.timers.pop(name, None) is not None:
            self._sync_deadline()

    def _sync_deadline(self) -> None:
        self.world.next_deadline[self.i] = min(self.timers.values(), default=math.inf)

    def on_timers(self) -> None:
        now = self.now_s
        due = sorted((t, name) for name, t in self.timers.items() if t <= now)
        for _, name in due:
            self.timers.pop(name, None)
        self._sync_deadline()
        for _, name in due:
            self.on_timer(name)

    def on_timer(self, name: str) -> None:
        if name == "disarm":
            if self.armed and self.landed:
                self.disarm(reason="auto-disarm")
        elif name == "item_hold":
            self._complete_item()
        elif name == "offboard_loss":
            self.on_setpoint_loss()

    def on_setpoint_loss(self) -> None:
        """Setpoints stopped arriving (personality decides)."""

    # -- arming --------------------------------------------------------------------------------

    def arm(self) -> None:
        if self.armed:
            return
        self.flight.set_armed(True)
        self.say(mavlink.MAV_SEVERITY_INFO, "Armed")
        if self.landed:
            self.set_timer("disarm", self.preflight_disarm_s())
        if self.mode is Mode.MISSION:
            self._start_mission()
        elif self.mode is Mode.TAKEOFF and self.landed:
            self._takeoff_to(self._takeoff_target_z)

    def disarm(self, reason: str = "") -> None:
        if not self.armed:
            return
        self.flight.set_armed(False)
        self.cancel_timer("disarm")
        self.say(mavlink.MAV_SEVERITY_INFO, f"Disarmed{': ' + reason if reason else ''}")
        if not self.landed:
            self.flight.phase = Phase.GROUND  # unpowered: falls until it hits the ground

    refusal_result = RESULT_TEMP_REJECTED
    """MAV_RESULT of a refused arm/disarm (PX4: TEMPORARILY_REJECTED, ArduPilot: FAILED)."""

    def arm_refusal(self, forced: bool) -> str | None:
        """Why arming is refused now (a STATUSTEXT), or None (personality rules)."""
        return "Arming denied: vehicle crashed" if self.crashed else None

    def arm_disarm_command(self, p: tuple[float, ...]) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arm / 0 disarm, param2 21196 forces."""
        action = round(p[0]) if math.isfinite(p[0]) else -1
        forced = math.isfinite(p[1]) and round(p[1]) == FORCE_MAGIC
        if action == 1:
            if self.armed:
                return RESULT_ACCEPTED
            reason = self.arm_refusal(forced)
            if reason is not None:
                self.say(mavlink.MAV_SEVERITY_CRITICAL, reason)
                return self.refusal_result
            self.arm()
            return RESULT_ACCEPTED
        if action == 0:
            if not self.armed:
                return RESULT_ACCEPTED
            if not self.landed and not forced:
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: vehicle is flying")
                return self.refusal_result
            self.disarm(reason="command")
            return RESULT_ACCEPTED
        return RESULT_UNSUPPORTED

    def preflight_disarm_s(self) -> float:
        return 10.0

    def landed_disarm_s(self) -> float:
        return 2.0

    # -- world events ----------------------------------------------------------------------------

    def on_arrival(self) -> None:
        phase = self.flight.phase
        self.world.arrival_radius[self.i] = np.nan
        if phase is Phase.TAKEOFF:
            self.on_takeoff_complete()
        elif phase is Phase.GOTO:
            self.on_goto_complete()

    def on_contact(self) -> Contact:
        kind = self.flight.classify_contact(self.world.prev_velocity[self.i])
        if kind is Contact.CRASH:
            self.crashed = True
            self.flight.set_armed(False)
            self.flight.on_ground()
            self.timers.clear()
            self._sync_deadline()
            self.say(mavlink.MAV_SEVERITY_EMERGENCY, "Crash: vehicle hit the terrain")
            return kind
        self.flight.on_ground()
        self.on_touchdown()
        return kind

    def on_touchdown(self) -> None:
        self.say(mavlink.MAV_SEVERITY_INFO, "Landing detected")
        if self.mode is Mode.MISSION and self._item_waiting == "touchdown":
            self._complete_item()
        if self.mode is Mode.RTL:
            self._rtl_stage = None
        if self.armed:
            self.set_timer("disarm", self.landed_disarm_s())

    def on_takeoff_complete(self) -> None:
        if self.mode is Mode.MISSION and self._item_waiting == "takeoff":
            self._complete_item()
            return
        if self.mode is Mode.MISSION and self._item_waiting == "implicit_takeoff":
            self._item_waiting = None
            self._run_item(self.mission_current)
            return
        self.flight.hold()

    def on_goto_complete(self) -> None:
        if self._rtl_stage is not None and self.mode in (Mode.RTL, Mode.MISSION):
            self._rtl_next()
            return
        if self.mode is Mode.MISSION and self._item_waiting in ("arrival", "land_approach"):
            self._arrived_at_item()
            return
        self.flight.hold()

    # -- frames ---------------------------------------------------------------------------------

    def global_to_enu(self, lat: float, lon: float, alt: float, frame: int) -> np.ndarray:
        """A global-frame coordinate (degrees, metres in ``frame``'s reference) -> ENU m."""
        if frame in RELATIVE_FRAMES:
            amsl = self.home_geodetic[2] + alt
            return self.world.to_enu(np.array([lat, lon, amsl]))
        if frame in TERRAIN_FRAMES:
            p = self.world.to_enu(np.array([lat, lon, self.home_geodetic[2]]))
            p[2] = float(self.world.ground(p[0], p[1])) + alt
            return p
        return self.world.to_enu(np.array([lat, lon, alt]))

    def item_target(self, item: MissionItem) -> np.ndarray:
        """ENU target of a navigation item; latitude and longitude 0 mean "here"."""
        p = self.flight.position
        if item.frame in GLOBAL_FRAMES:
            lat, lon = item.x, item.y
            if lat == 0.0 and lon == 0.0:
                here = self.world.to_geodetic(p)
                lat, lon = float(here[0]), float(here[1])
            return self.global_to_enu(lat, lon, item.z, item.frame)
        if item.frame == mavlink.MAV_FRAME_LOCAL_NED:
            return self.origin_m + np.array([item.y, item.x, -item.z])
        return p.copy()

    def home_item(self) -> MissionItem:
        lat, lon, alt = (float(v) for v in self.home_geodetic)
        return MissionItem(
            0,
            mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            0,
            0,
            0,
            lat,
            lon,
            alt,
        )

    # -- modes ----------------------------------------------------------------------------------

    def enter_mode(self, mode: Mode) -> None:
        """Switch to ``mode`` and start its behaviour (rules were checked by the caller)."""
        previous = self.mode
        self.mode = mode
        if previous is Mode.OFFBOARD and mode is not Mode.OFFBOARD:
            self.cancel_timer("offboard_loss")
        if previous is Mode.MISSION and mode is not Mode.MISSION:
            self.cancel_timer("item_hold")
            if self.mission_state is MissionState.ACTIVE:
                self.mission_state = MissionState.PAUSED
            self._item_waiting = None
        if mode is not Mode.RTL:
            self._rtl_stage = None
        if mode in (Mode.HOLD, Mode.MANUAL):
            self.flight.hold()
        elif mode is Mode.LAND:
            self.flight.land()
        elif mode is Mode.RTL:
            self._start_rtl()
        elif mode is Mode.MISSION:
            if self.armed:
                self._start_mission()
        elif mode is Mode.TAKEOFF:
            if self.armed:
                self._takeoff_to(self._takeoff_target_z)
        elif mode is Mode.OFFBOARD:
            self._apply_setpoint()

    _takeoff_target_z: float = math.nan

    def default_takeoff_z(self) -> float:
        return self.home_m[2] + self.takeoff_altitude_m()

    def takeoff_altitude_m(self) -> float:
        return self.world.profile.takeoff_altitude_m

    def _takeoff_to(self, z: float) -> None:
        if math.isnan(z):
            z = self.default_takeoff_z()
        self.cancel_timer("disarm")
        ground = self.flight.ground_below() if self.landed else self.flight.position[2]
        tol = max(0.05 * self.world.profile.acceptance_radius_m, 0.02 * abs(z - ground), 1e-3)
        if not self.landed and self.flight.position[2] >= z - tol:
            self.on_takeoff_complete()
            return
        self.flight.takeoff(z, tolerance_m=tol)

    # -- RTL ------------------------------------------------------------------------------------

    def rtl_altitude_m(self) -> float:
        return self.world.profile.rtl_altitude_m

    def _start_rtl(self) -> None:
        if self.landed:
            self.flight.on_ground()
            return
        self._rtl_stage = "climb"
        p = self.flight.position
        z = max(p[2], self.home_m[2] + self.rtl_altitude_m())
        self.flight.goto(np.array([p[0], p[1], z]), radius_m=self.world.profile.acceptance_radius_m)

    def _rtl_next(self) -> None:
        if self._rtl_stage == "climb":
            self._rtl_stage = "return"
            z = self.flight.position[2]
            target = np.array([self.home_m[0], self.home_m[1], z])
            self.flight.goto(target, radius_m=0.5 * self.world.profile.acceptance_radius_m)
        elif self._rtl_stage == "return":
            self._rtl_stage = "land"
            self.flight.land(self.home_m)

    # -- missions -------------------------------------------------------------------------------

    def sync_mission(self) -> None:
        """Reset execution state after the stored mission was replaced."""
        if self.store.version == self.mission_version:
            return
        self.mission_version = self.store.version
        self._jump_counts.clear()
        self.mission_reached_seq = -1
        if self.executable_count() == 0:
            self.mission_state = MissionState.NO_MISSION
            self.mission_current = 0
        else:
            self.mission_state = MissionState.NOT_STARTED
            self.mission_current = self.mission_first_seq
        if self.mode is Mode.MISSION:
            self._item_waiting = None
            self.cancel_timer("item_hold")
            self.flight.hold()
        self.send_mission_current()

    def executable_count(self) -> int:
        return max(len(self.store.items) - self.mission_first_seq, 0)

    def has_mission(self) -> bool:
        return self.executable_count() > 0

    def mission_total(self) -> int:
        return len(self.protocol.served_items())

    def send_mission_current(self, route: Hashable | None = None) -> None:
        self.send(self.mission_current_message(), route)

    def mission_current_message(self) -> MAVLinkMessage:
        total = self.mission_total()
        mode = 1 if self.mode is Mode.MISSION else 2
        return mavlink.MAVLink_mission_current_message(
            self.mission_current, total if total else 65535, int(self.mission_state), mode
        )

    def set_mission_current(self, seq: int) -> bool:
        if not (self.mission_first_seq <= seq < len(self.store.items)):
            return False
        self.mission_current = seq
        if self.mission_state is MissionState.COMPLETE:
            self.mission_state = MissionState.PAUSED
        if self.mode is Mode.MISSION and self.armed:
            self._run_item(seq)
        self.send_mission_current()
        return True

    def _start_mission(self) -> None:
        self.sync_mission()
        if not self.has_mission():
            self.flight.hold()
            return
        if self.mission_state is MissionState.COMPLETE:
            self.mission_current = self.mission_first_seq
            self.mission_reached_seq = -1
            self._jump_counts.clear()
        self.mission_state = MissionState.ACTIVE
        self.send_mission_current()
        self._run_item(self.mission_current)

    def _run_item(self, seq: int) -> None:
        """Start executing item ``seq`` (skipping through non-navigation items)."""
        self.cancel_timer("item_hold")
        self._item_waiting = None
        for _ in range(len(self.store.items) + 64):
            if seq >= len(self.store.items):
                self._finish_mission()
                return
            self.mission_current = seq
            item = self.store.items[seq]
            nxt = self._start_item(item)
            if nxt is None:
                self.send_mission_current()
                return
            self._send_reached(seq)
            seq = nxt
        self._finish_mission()

    def _start_item(self, item: MissionItem) -> int | None:
        """Begin ``item``; returns the next seq if the item completed at once, else None."""
        cmd = item.command
        f = self.flight
        radius = (
            item.param2
            if (cmd == mavlink.MAV_CMD_NAV_WAYPOINT and item.param2 > 0)
            else self.acceptance_radius_m()
        )
        if cmd == mavlink.MAV_CMD_DO_JUMP:
            target, repeat = int(item.param1), int(item.param2)
            done = self._jump_counts.get(item.seq, 0)
            if repeat < 0 or done < repeat:
                self._jump_counts[item.seq] = done + 1
                if self.mission_first_seq <= target < len(self.store.items):
                    return target
            return item.seq + 1
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if item.param2 > 0:
                f.cruise_speed_m_s = item.param2
            return item.seq + 1
        if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
            z = self.item_target(item)[2]
            if not self.landed and f.position[2] >= z - 0.5 * self.acceptance_radius_m():
                return item.seq + 1
            self._item_waiting = "takeoff"
            self._takeoff_to(z)
            return None
        if cmd == mavlink.MAV_CMD_NAV_LAND:
            if self.landed:
                return item.seq + 1
            target = self.item_target(item)
            here = f.position
            if np.hypot(*(target[:2] - here[:2])) > self.acceptance_radius_m():
                self._item_waiting = "land_approach"
                self._land_target = target
                f.goto(
                    np.array([target[0], target[1], here[2]]),
                    radius_m=0.5 * self.acceptance_radius_m(),
                )
                return None
            self._item_waiting = "touchdown"
            f.land(target)
            return None
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self.landed:
                return item.seq + 1
            self._item_waiting = "touchdown"
            self._rtl_in_mission()
            return None
        if cmd in NAV_HOLD_COMMANDS:
            if self.landed:
                self._item_waiting = "implicit_takeoff"
                self._takeoff_to(math.nan)
                return None
            heading = (
                math.radians(item.param4)
                if cmd == mavlink.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param4)
                else math.nan
            )
            self._item_waiting = "arrival"
            f.goto(self.item_target(item), radius_m=radius, heading=heading)
            return None
        return item.seq + 1  # DO_/CONDITION_ and unknown commands: accepted and skipped

    def _rtl_in_mission(self) -> None:
        self._rtl_stage = "climb"
        p = self.flight.position
        z = max(p[2], self.home_m[2] + self.rtl_altitude_m())
        self.flight.goto(np.array([p[0], p[1], z]), radius_m=self.acceptance_radius_m())

    def acceptance_radius_m(self) -> float:
        return self.world.profile.acceptance_radius_m

    def _arrived_at_item(self) -> None:
        item = self.store.items[self.mission_current]
        if self._item_waiting == "land_approach":
            self._item_waiting = "touchdown"
            self.flight.land(self._land_target)
            return
        self.flight.hold(self.flight.position.copy())
        if item.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            self._send_reached(item.seq)
            self._item_waiting = "forever"
            return
        hold_s = (
            item.param1
            if item.command in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME)
            else 0.0
        )
        if hold_s > 0 and math.isfinite(hold_s):
            self._item_waiting = "hold"
            self.set_timer("item_hold", hold_s)
            return
        self._complete_item()

    def _complete_item(self) -> None:
        seq = self.mission_current
        self._item_waiting = None
        self._send_reached(seq)
        self._run_item(seq + 1)

    def _send_reached(self, seq: int) -> None:
        self.mission_reached_seq = seq
        if seq == len(self.store.items) - 1:
            self.reached_last_item = True
        self.send(mavlink.MAVLink_mission_item_reached_message(seq))

    def _finish_mission(self) -> None:
        self.mission_state = MissionState.COMPLETE
        self.mission_current = max(len(self.store.items) - 1, 0)
        self._item_waiting = None
        self.send_mission_current()
        self.say(mavlink.MAV_SEVERITY_INFO, "Mission finished")
        if not self.landed:
            self.flight.hold()

    # -- message entry ---------------------------------------------------------------------------

    def handle(self, msg: MAVLinkMessage, route: Hashable) -> None:
        """Process one received message (already checked to be well formed)."""
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            return  # our own echo
        kind = msg.get_type()
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(msg, route)
        elif kind.startswith("MISSION_") and kind != "MISSION_SET_CURRENT":
            for out, r in self.protocol.handle(msg, route, self.wall_time()):
                self.send(out, r)
            self.sync_mission()
        elif kind == "MISSION_SET_CURRENT":
            if msg.target_system in (0, self.sysid) and not self.set_mission_current(int(msg.seq)):
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "WPM: WP CURR CMD: Not in list")
        elif kind.startswith("PARAM_"):
            for out, r in self.params.handle(msg, route, self.sysid):
                self.send(out, r)
        elif kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            if msg.target_system in (0, self.sysid):
                self._on_setpoint(msg)
        elif kind == "SET_MODE":
            if msg.target_system == self.sysid:
                self.on_set_mode_message(msg, route)
        elif kind == "PING":
            if msg.target_system == 0:
                reply = mavlink.MAVLink_ping_message(
                    msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                )
                self.send(reply, route)
        elif kind == "TIMESYNC":
            if msg.tc1 == 0:
                self.send(mavlink.MAVLink_timesync_message(int(self.now_s * 1e9), msg.ts1), route)
        elif kind == "REQUEST_DATA_STREAM":
            self.on_request_data_stream(msg)

    wall_time: Callable[[], float] = staticmethod(lambda: 0.0)  # replaced by the emulator

    def on_set_mode_message(self, msg: MAVLinkMessage, route: Hashable) -> None:
        req = CommandRequest(
            mavlink.MAV_CMD_DO_SET_MODE,
            (float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0),
            None,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        self.handle_command(req)

    def on_request_data_stream(self, msg: MAVLinkMessage) -> None:
        """ArduPilot only (see :mod:`simlink.ardupilot`)."""

    def _on_command(self, msg: MAVLinkMessage, route: Hashable) -> None:
        if msg.target_system != self.sysid or msg.target_component not in (0, self.compid):
            return
        req = CommandRequest.from_message(msg)
        extra: list[MAVLinkMessage] = []
        result = self._common_command(req, extra)
        if result is None:
            result = self.handle_command(req)
        ack = mavlink.MAVLink_command_ack_message(
            req.command, result, 0, 0, req.src_system, req.src_component
        )
        self.send(ack, route)
        for m in extra:
            self.send(m, route)

    def _common_command(self, req: CommandRequest, extra: list[MAVLinkMessage]) -> int | None:
        """Commands that behave the same in both personalities; None: not handled here."""
        c, p = req.command, req.params
        if c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, interval_us = int(p[0]), p[1]
            if msg_id not in self.streamable_ids() or not math.isfinite(interval_us):
                return RESULT_UNSUPPORTED
            if interval_us == 0:
                self.message_intervals.pop(msg_id, None)
            else:
                self.message_intervals[msg_id] = -1.0 if interval_us < 0 else interval_us * 1e-6
            self.intervals_version += 1
            return RESULT_ACCEPTED
        if c == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = int(p[0])
            interval = self.message_intervals.get(msg_id)
            us = (
                0
                if msg_id not in self.streamable_ids()
                else (
                    -1
                    if interval is not None and interval < 0
                    else int((interval or self.default_interval(msg_id)) * 1e6)
                )
            )
            extra.append(mavlink.MAVLink_message_interval_message(msg_id, us))
            return RESULT_ACCEPTED
        if c in (
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
            mavlink.MAV_CMD_GET_HOME_POSITION,
        ):
            msg_id = {
                mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                mavlink.MAV_CMD_GET_HOME_POSITION: mavlink.MAVLINK_MSG_ID_HOME_POSITION,
            }.get(c, int(p[0]) if math.isfinite(p[0]) else -1)
            built = self.build_on_request(msg_id)
            if built is None:
                return RESULT_UNSUPPORTED
            extra.append(built)
            return RESULT_ACCEPTED
        if c == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                self.flight.cruise_speed_m_s = p[1]
                self.world.command.speed_limit[self.i] = (
                    p[1]
                    if self.flight.phase is Phase.GOTO
                    else self.world.command.speed_limit[self.i]
                )
                return RESULT_ACCEPTED
            return RESULT_DENIED
        return None

    # supplied by the emulator's telemetry module
    streamable_ids: Callable[[], frozenset[int]] = staticmethod(lambda: frozenset())
    default_interval: Callable[[int], float] = staticmethod(lambda msg_id: 1.0)
    build_on_request: Callable[[int], MAVLinkMessage | None] = staticmethod(lambda msg_id: None)

    # -- setpoints --------------------------------------------------------------------------------

    def _on_setpoint(self, msg: MAVLinkMessage) -> None:
        sp = self.parse_setpoint(msg)
        if sp is None:
            return
        self.setpoint = sp
        if self.apply_setpoint_now():
            self._apply_setpoint()

    def _apply_setpoint(self) -> None:
        sp = self.setpoint
        if sp is None:
            self.flight.hold()
            return
        self.flight.follow(sp.position, sp.velocity, sp.heading, sp.yaw_rate)
        self.cancel_timer("disarm")
        self.after_setpoint_applied()

    def after_setpoint_applied(self) -> None:
        """Personality hook (loss timers)."""

    def parse_setpoint(self, msg: MAVLinkMessage) -> Setpoint | None:
        """SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT -> ENU setpoint, or None if unusable."""
        mask = int(msg.type_mask)
        use_pos_xy = not (mask & 0b11)
        use_pos_z = not (mask & 0b100)
        use_vel_xy = not (mask & 0b11000)
        use_vel_z = not (mask & 0b100000)
        here = self.flight.position
        heading_now = self.flight.heading
        pos = np.full(3, np.nan)
        vel = np.full(3, np.nan)
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            frame = int(msg.coordinate_frame)
            n, e, d = float(msg.x), float(msg.y), float(msg.z)
            vn, ve, vd = float(msg.vx), float(msg.vy), float(msg.vz)
            if frame in (
                mavlink.MAV_FRAME_BODY_NED,
                mavlink.MAV_FRAME_BODY_OFFSET_NED,
                mavlink.MAV_FRAME_BODY_FRD,
            ):
                c, s = math.cos(heading_now), math.sin(heading_now)
                n, e = c * n - s * e, s * n + c * e
                vn, ve = c * vn - s * ve, s * vn + c * ve
            if frame == mavlink.MAV_FRAME_LOCAL_NED:
                origin = self.origin_m
            elif frame in (
                mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
                mavlink.MAV_FRAME_BODY_OFFSET_NED,
                mavlink.MAV_FRAME_BODY_NED,
                mavlink.MAV_FRAME_BODY_FRD,
            ):
                origin = here
            else:
                return None
            enu = origin + np.array([e, n, -d])
        else:
            frame = int(msg.coordinate_frame)
            if frame not in (
                mavlink.MAV_FRAME_GLOBAL_INT,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
            ):
                return None
            lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, float(msg.alt)
            if use_pos_xy or use_pos_z:
                if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
                    return None
                enu = self.global_to_enu(lat, lon, alt, frame)
            else:
                enu = np.full(3, np.nan)
            vn, ve, vd = float(msg.vx), float(msg.vy), float(msg.vz)
        if use_pos_xy:
            pos[:2] = enu[:2]
        if use_pos_z:
            pos[2] = enu[2]
        if use_vel_xy:
            vel[:2] = [ve, vn]
        if use_vel_z:
            vel[2] = -vd
        pos[~np.isfinite(pos)] = np.nan
        vel[~np.isfinite(vel)] = np.nan
        if np.isnan(pos).all() and np.isnan(vel).all():
            pos = here.copy()  # acceleration-only or empty: hold position
        yaw = float(msg.yaw) if not (mask & 1024) and math.isfinite(msg.yaw) else math.nan
        yaw_rate = (
            float(msg.yaw_rate) if not (mask & 2048) and math.isfinite(msg.yaw_rate) else math.nan
        )
        return Setpoint(pos, vel, yaw, yaw_rate, self.now_s)

    # -- helpers for personalities ----------------------------------------------------------------

    def command_target(self, req: CommandRequest) -> np.ndarray | None:
        """ENU target of a positional command (DO_REPOSITION), or None if invalid."""
        lat, lon, alt = req.params[4], req.params[5], req.params[6]
        frame = req.frame if req.frame is not None else mavlink.MAV_FRAME_GLOBAL
        here = self.flight.position
        here_geo = self.world.to_geodetic(here)
        if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0):
            lat, lon = float(here_geo[0]), float(here_geo[1])
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return None
        if not math.isfinite(alt):
            frame = mavlink.MAV_FRAME_GLOBAL
            alt = float(here_geo[2])
        if frame not in GLOBAL_FRAMES:
            return None
        if frame in AMSL_FRAMES or frame in RELATIVE_FRAMES or frame in TERRAIN_FRAMES:
            return self.global_to_enu(lat, lon, alt, frame)
        return None
