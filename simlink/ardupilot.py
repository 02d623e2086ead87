"""The ArduPilot (ArduCopter) personality: Copter mode numbers and ArduPilot's rules.

Modes: STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4, LOITER 5, RTL 6, LAND 9, POSHOLD 16,
BRAKE 17, SMART_RTL 21 (the pilot-input modes hold position: there is no RC). Failed
commands are answered with MAV_RESULT_FAILED as ArduCopter does. Take-off needs GUIDED, armed
and landed; AUTO, RTL and LAND are not armable; the vehicle disarms by itself one second after
touching down in LAND/RTL/AUTO, and DISARM_DELAY seconds after arming or landing in any other
mode without taking off. GUIDED accepts SET_POSITION_TARGET_GLOBAL_INT (frames 5, 6, 11)
and _LOCAL_NED while flying; velocity targets time out after 3 s. Mission item 0 is home.
"""

from __future__ import annotations

import math

import numpy as np

from simlink.autopilot import (
    RESULT_ACCEPTED,
    RESULT_FAILED,
    RESULT_UNSUPPORTED,
    Autopilot,
    CommandRequest,
    Mode,
)
from simlink.flight import Phase
from simlink.mavlink_codec import MAVLinkMessage, mavlink
from simlink.mission_protocol import TransferPolicy
from simlink.params import INT32, REAL32, Param, ParamTable
from simlink.sensors import FLEET_ICAO_BASE

STABILIZE, ALT_HOLD, AUTO, GUIDED, LOITER, RTL, LAND = 0, 2, 3, 4, 5, 6, 9
POSHOLD, BRAKE, SMART_RTL = 16, 17, 21
NUMBER_TO_MODE = {
    STABILIZE: Mode.MANUAL,
    ALT_HOLD: Mode.MANUAL,
    AUTO: Mode.MISSION,
    GUIDED: Mode.OFFBOARD,
    LOITER: Mode.HOLD,
    RTL: Mode.RTL,
    LAND: Mode.LAND,
    POSHOLD: Mode.MANUAL,
    BRAKE: Mode.HOLD,
    SMART_RTL: Mode.RTL,
}
NOT_ARMABLE = frozenset({AUTO, RTL, LAND, BRAKE, SMART_RTL})
GUIDED_VELOCITY_TIMEOUT_S = 3.0
COPTER_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255  # 4.5.0, official

# Data-stream groups of REQUEST_DATA_STREAM and the messages each one carries.
STREAM_GROUPS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
    mavlink.MAV_DATA_STREAM_EXTRA3: (
        mavlink.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink.MAVLINK_MSG_ID_HOME_POSITION,
    ),
}


class ArduPilotAutopilot(Autopilot):
    personality = "ardupilot"
    autopilot_type = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    transfer_policy = TransferPolicy.ardupilot
    bytewise_params = False
    boot_mode = Mode.MANUAL
    mission_first_seq = 1
    flight_sw_version = COPTER_VERSION

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self.mode_number = STABILIZE

    def make_params(self) -> ParamTable:
        prof = self.world.profile
        lim = prof.limits
        params = [
            Param("SYSID_THISMAV", self.sysid, INT32),
            Param("FRAME_CLASS", 1, INT32),
            Param("WPNAV_SPEED", prof.cruise_speed_m_s * 100, REAL32),
            Param("WPNAV_SPEED_UP", lim.max_climb_rate * 100, REAL32),
            Param("WPNAV_SPEED_DN", lim.max_descent_rate * 100, REAL32),
            Param("WPNAV_ACCEL", lim.max_horizontal_accel * 100, REAL32),
            Param("WPNAV_RADIUS", prof.acceptance_radius_m * 100, REAL32),
            Param("LAND_SPEED", prof.land_speed_m_s * 100, REAL32),
            Param("RTL_ALT", prof.rtl_altitude_m * 100, REAL32),
            Param("DISARM_DELAY", 10, INT32),
            Param("ADSB_ICAO_ID", FLEET_ICAO_BASE + self.sysid, INT32),
            Param("COMPASS_OFS_X", 5.0, REAL32),
            Param("COMPASS_OFS_Y", 13.0, REAL32),
            Param("COMPASS_OFS_Z", -18.0, REAL32),
            Param("INS_ACCOFFS_X", 0.001, REAL32),
            Param("INS_ACCOFFS_Y", 0.001, REAL32),
            Param("INS_ACCOFFS_Z", 0.001, REAL32),
            Param("INS_GYROFFS_X", 0.001, REAL32),
            Param("INS_GYROFFS_Y", 0.001, REAL32),
            Param("INS_GYROFFS_Z", 0.001, REAL32),
        ]
        return ParamTable(params, bytewise=False, on_change=self._param_changed)

    def _param_changed(self, name: str, value: float) -> None:
        if name == "WPNAV_SPEED" and value > 0:
            self.flight.cruise_speed_m_s = value / 100
        elif name == "LAND_SPEED" and value > 0:
            self.flight.land_speed_m_s = value / 100

    def rtl_altitude_m(self) -> float:
        return self.params["RTL_ALT"] / 100

    def acceptance_radius_m(self) -> float:
        return max(self.params["WPNAV_RADIUS"] / 100, 1e-3)

    def preflight_disarm_s(self) -> float:
        value = self.params["DISARM_DELAY"]
        return value if value > 0 else math.inf

    def landed_disarm_s(self) -> float:
        if self.mode in (Mode.LAND, Mode.RTL, Mode.MISSION):
            return 1.0
        return self.preflight_disarm_s()

    # -- heartbeat --------------------------------------------------------------------------------

    def custom_mode(self) -> int:
        return self.mode_number

    def mode_flags(self) -> int:
        base = (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        if self.mode in (Mode.OFFBOARD, Mode.MISSION, Mode.RTL, Mode.LAND, Mode.HOLD):
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode is Mode.MISSION:
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        return base

    def ekf_status(self) -> MAVLinkMessage:
        flags = (
            mavlink.EKF_ATTITUDE
            | mavlink.EKF_VELOCITY_HORIZ
            | mavlink.EKF_VELOCITY_VERT
            | mavlink.EKF_POS_HORIZ_REL
            | mavlink.EKF_POS_HORIZ_ABS
            | mavlink.EKF_POS_VERT_ABS
            | mavlink.EKF_POS_VERT_AGL
            | mavlink.EKF_PRED_POS_HORIZ_REL
            | mavlink.EKF_PRED_POS_HORIZ_ABS
        )
        return mavlink.MAVLink_ekf_status_report_message(flags, 0.02, 0.02, 0.03, 0.01, 0.0, 0.0)

    # -- setpoints ------------------------------------------------------------------------------

    def apply_setpoint_now(self) -> bool:
        if self.mode is not Mode.OFFBOARD or self.landed or not self.armed:
            return False
        sp = self.setpoint
        if sp is not None and not np.isnan(sp.velocity).all() and np.isnan(sp.position).all():
            self.set_timer("guided_velocity", GUIDED_VELOCITY_TIMEOUT_S)
        else:
            self.cancel_timer("guided_velocity")
        return True

    def on_timer(self, name: str) -> None:
        if name == "guided_velocity":
            if self.mode is Mode.OFFBOARD and self.flight.phase is Phase.SETPOINT:
                self.flight.hold()
            return
        super().on_timer(name)

    def on_takeoff_complete(self) -> None:
        if self.mode is Mode.OFFBOARD:
            self.flight.hold()
            return
        super().on_takeoff_complete()

    # -- modes and commands -------------------------------------------------------------------------

    def request_mode_number(self, number: int) -> int:
        mode = NUMBER_TO_MODE.get(number)
        if mode is None:
            self.say(
                mavlink.MAV_SEVERITY_WARNING,
                f"Mode change to {number} failed: unsupported in simlink",
            )
            return RESULT_FAILED
        if mode is Mode.MISSION:
            if not self.has_mission():
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Mode change to AUTO failed: no mission")
                return RESULT_FAILED
            first = self.store.items[self.mission_first_seq]
            if self.armed and self.landed and first.command != mavlink.MAV_CMD_NAV_TAKEOFF:
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Auto: Missing Takeoff Cmd")
                return RESULT_FAILED
        self.mode_number = number
        if mode is not self.mode or mode is Mode.MISSION:
            self.enter_mode(mode)
        if mode is Mode.OFFBOARD and not self.landed:
            self.flight.hold()
        return RESULT_ACCEPTED

    def on_set_mode_message(self, msg: MAVLinkMessage, route: object) -> None:
        result = RESULT_FAILED
        if int(msg.base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self.request_mode_number(int(msg.custom_mode))
        ack = mavlink.MAVLink_command_ack_message(
            mavlink.MAVLINK_MSG_ID_SET_MODE,
            result,
            0,
            0,
            msg.get_srcSystem(),
            msg.get_srcComponent(),
        )
        self.send(ack, route)

    def enter_mode(self, mode: Mode) -> None:
        for number, m in NUMBER_TO_MODE.items():
            if m is mode and NUMBER_TO_MODE.get(self.mode_number) is not mode:
                self.mode_number = number
                break
        super().enter_mode(mode)

    def handle_command(self, req: CommandRequest) -> int:
        c, p = req.command, req.params
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not (
                int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            ):
                return RESULT_UNSUPPORTED
            if not math.isfinite(p[1]):
                return RESULT_FAILED
            return self.request_mode_number(int(p[1]))
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self.arm_disarm_command(p)
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            if self.mode is not Mode.OFFBOARD:
                self.say(mavlink.MAV_SEVERITY_WARNING, "Takeoff: mode must be GUIDED")
                return RESULT_FAILED
            if not self.armed:
                self.say(mavlink.MAV_SEVERITY_WARNING, "Takeoff: not armed")
                return RESULT_FAILED
            if not self.landed:
                return RESULT_FAILED
            height = p[6] if math.isfinite(p[6]) and p[6] > 0 else self.takeoff_altitude_m()
            self._takeoff_to(self.home_m[2] + height)
            return RESULT_ACCEPTED
        if c == mavlink.MAV_CMD_NAV_LAND:
            return self.request_mode_number(LAND)
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.request_mode_number(RTL)
        if c == mavlink.MAV_CMD_MISSION_START:
            if not self.armed or not self.has_mission():
                return RESULT_FAILED
            result = self.request_mode_number(AUTO)
            return result
        if c == mavlink.MAV_CMD_DO_REPOSITION:
            change = math.isfinite(p[1]) and (int(p[1]) & 1)
            if not self.armed or self.landed:
                return RESULT_FAILED
            if self.mode is not Mode.OFFBOARD:
                if not change:
                    return RESULT_FAILED
                self.request_mode_number(GUIDED)
            target = self.command_target(req)
            if target is None:
                return RESULT_FAILED
            self.flight.goto(target, radius_m=self.acceptance_radius_m())
            return RESULT_ACCEPTED
        if c == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p[0]) or not self.set_mission_current(int(p[0])):
                return RESULT_FAILED
            return RESULT_ACCEPTED
        return RESULT_UNSUPPORTED

    refusal_result = RESULT_FAILED

    def arm_refusal(self, forced: bool) -> str | None:
        if self.crashed:
            return "Arm: vehicle crashed"
        if self.mode_number in NOT_ARMABLE and not forced:
            return "Arm: Mode not armable"
        return None

    def on_request_data_stream(self, msg: MAVLinkMessage) -> None:
        if msg.target_system not in (0, self.sysid):
            return
        stream, rate, start = int(msg.req_stream_id), int(msg.req_message_rate), int(msg.start_stop)
        groups = STREAM_GROUPS.keys() if stream == mavlink.MAV_DATA_STREAM_ALL else (stream,)
        for g in groups:
            for msg_id in STREAM_GROUPS.get(g, ()):
                if start == 0 or rate <= 0:
                    self.message_intervals[msg_id] = -1.0
                else:
                    self.message_intervals[msg_id] = 1.0 / rate
        self.intervals_version += 1
