"""The PX4 personality: PX4 custom modes, PX4's command results and OFFBOARD rules.

custom_mode = main_mode << 16 | sub_mode << 24 (PX4's px4_custom_mode). Mode switches that
PX4 refuses (no RC for manual modes, no mission, no offboard setpoint stream) are answered
with MAV_RESULT_TEMPORARILY_REJECTED, as PX4's commander does; MISSION_START without a
mission is DENIED. OFFBOARD needs a setpoint received within COM_OF_LOSS_T (simulated
seconds) and falls back to Hold (COM_OBL_ACT = 1) when setpoints stop for that long.
"""

from __future__ import annotations

import math

from simlink.autopilot import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMP_REJECTED,
    RESULT_UNSUPPORTED,
    Autopilot,
    CommandRequest,
    Mode,
)
from simlink.mavlink_codec import mavlink
from simlink.mission_protocol import TransferPolicy
from simlink.params import INT32, REAL32, Param, ParamTable
from simlink.sensors import FLEET_ICAO_BASE

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
MAIN_STABILIZED, MAIN_RATTITUDE = 7, 8
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6

MODE_TO_CUSTOM = {
    Mode.HOLD: (MAIN_AUTO, SUB_LOITER),
    Mode.MANUAL: (MAIN_AUTO, SUB_LOITER),
    Mode.TAKEOFF: (MAIN_AUTO, SUB_TAKEOFF),
    Mode.MISSION: (MAIN_AUTO, SUB_MISSION),
    Mode.RTL: (MAIN_AUTO, SUB_RTL),
    Mode.LAND: (MAIN_AUTO, SUB_LAND),
    Mode.OFFBOARD: (MAIN_OFFBOARD, 0),
}
AUTO_SUB_TO_MODE = {
    SUB_READY: Mode.HOLD,
    SUB_TAKEOFF: Mode.TAKEOFF,
    SUB_LOITER: Mode.HOLD,
    SUB_MISSION: Mode.MISSION,
    SUB_RTL: Mode.RTL,
    SUB_LAND: Mode.LAND,
}

PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0, official


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class PX4Autopilot(Autopilot):
    personality = "px4"
    autopilot_type = mavlink.MAV_AUTOPILOT_PX4
    transfer_policy = TransferPolicy.px4
    bytewise_params = True
    boot_mode = Mode.HOLD
    mission_first_seq = 0
    flight_sw_version = PX4_VERSION

    def make_params(self) -> ParamTable:
        prof = self.world.profile
        lim = prof.limits
        params = [
            Param("MAV_SYS_ID", self.sysid, INT32),
            Param("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, INT32),
            Param("SYS_AUTOSTART", 4001, INT32),
            Param("SYS_HITL", 0, INT32),
            Param("CAL_GYRO0_ID", 1310988, INT32),
            Param("CAL_ACC0_ID", 1310988, INT32),
            Param("CAL_MAG0_ID", 197388, INT32),
            Param("MIS_TAKEOFF_ALT", prof.takeoff_altitude_m, REAL32),
            Param("MPC_XY_CRUISE", prof.cruise_speed_m_s, REAL32),
            Param("MPC_XY_VEL_MAX", lim.max_horizontal_speed, REAL32),
            Param("MPC_Z_VEL_MAX_UP", lim.max_climb_rate, REAL32),
            Param("MPC_Z_VEL_MAX_DN", lim.max_descent_rate, REAL32),
            Param("MPC_ACC_HOR", lim.max_horizontal_accel, REAL32),
            Param("MPC_LAND_SPEED", prof.land_speed_m_s, REAL32),
            Param("MPC_TKO_SPEED", prof.takeoff_speed_m_s, REAL32),
            Param("MPC_YAWRAUTO_MAX", math.degrees(lim.max_yaw_rate), REAL32),
            Param("NAV_ACC_RAD", prof.acceptance_radius_m, REAL32),
            Param("RTL_RETURN_ALT", prof.rtl_altitude_m, REAL32),
            Param("COM_OF_LOSS_T", 1.0, REAL32),
            Param("ADSB_ICAO_ID", FLEET_ICAO_BASE + self.sysid, INT32),
            Param("COM_OBL_ACT", 1, INT32),
            Param("COM_DISARM_LAND", 2.0, REAL32),
            Param("COM_DISARM_PRFLT", 10.0, REAL32),
        ]
        return ParamTable(params, bytewise=True, on_change=self._param_changed)

    def _param_changed(self, name: str, value: float) -> None:
        if name == "MPC_XY_CRUISE" and value > 0:
            self.flight.cruise_speed_m_s = value
        elif name == "MPC_LAND_SPEED" and value > 0:
            self.flight.land_speed_m_s = value
        elif name == "MPC_TKO_SPEED" and value > 0:
            self.flight.takeoff_speed_m_s = value

    def takeoff_altitude_m(self) -> float:
        return max(self.params["MIS_TAKEOFF_ALT"], 0.1)

    def rtl_altitude_m(self) -> float:
        return self.params["RTL_RETURN_ALT"]

    def acceptance_radius_m(self) -> float:
        return max(self.params["NAV_ACC_RAD"], 1e-3)

    def preflight_disarm_s(self) -> float:
        value = self.params["COM_DISARM_PRFLT"]
        return value if value > 0 else math.inf

    def landed_disarm_s(self) -> float:
        value = self.params["COM_DISARM_LAND"]
        return value if value > 0 else math.inf

    # -- heartbeat ---------------------------------------------------------------------------

    def custom_mode(self) -> int:
        main, sub = MODE_TO_CUSTOM[self.mode]
        return px4_custom_mode(main, sub)

    def mode_flags(self) -> int:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.mode is not Mode.MANUAL:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.mode not in (Mode.OFFBOARD, Mode.MANUAL):
            base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        return base

    def offboard_stream_alive(self) -> bool:
        sp = self.setpoint
        return sp is not None and self.now_s - sp.time_s <= self.params["COM_OF_LOSS_T"]

    def apply_setpoint_now(self) -> bool:
        if self.mode is Mode.OFFBOARD:
            self.set_timer("offboard_loss", self.params["COM_OF_LOSS_T"])
            return True
        return False

    def after_setpoint_applied(self) -> None:
        if self.flight.landed and not self.armed:
            self.flight.on_ground()

    def on_setpoint_loss(self) -> None:
        if self.mode is Mode.OFFBOARD:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard setpoints lost, holding")
            self.enter_mode(Mode.HOLD)

    def on_takeoff_complete(self) -> None:
        if self.mode is Mode.TAKEOFF:
            self.enter_mode(Mode.HOLD)
            return
        super().on_takeoff_complete()

    # -- commands -----------------------------------------------------------------------------

    def request_mode(self, mode: Mode) -> int:
        """Switch to ``mode`` if PX4 would allow it now; returns the MAV_RESULT."""
        if mode is Mode.MISSION and not self.has_mission():
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Mode switch rejected: no valid mission")
            return RESULT_TEMP_REJECTED
        if mode is Mode.OFFBOARD and not self.offboard_stream_alive():
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Mode switch rejected: no offboard signal")
            return RESULT_TEMP_REJECTED
        if mode is Mode.OFFBOARD:
            self.enter_mode(mode)
            self.set_timer("offboard_loss", self.params["COM_OF_LOSS_T"])
            return RESULT_ACCEPTED
        if mode is not self.mode:
            self.enter_mode(mode)
        return RESULT_ACCEPTED

    def handle_command(self, req: CommandRequest) -> int:
        c, p = req.command, req.params
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(p)
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return self.arm_disarm_command(p)
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            z = math.nan
            if math.isfinite(p[6]):
                z = float(self.world.to_enu([*self.home_geodetic[:2].tolist(), p[6]])[2])
            self._takeoff_target_z = z
            result = self.request_mode(Mode.TAKEOFF)
            if result == RESULT_ACCEPTED and self.armed and not self.landed:
                self._takeoff_to(self._takeoff_target_z)
            return result
        if c == mavlink.MAV_CMD_NAV_LAND:
            return self.request_mode(Mode.LAND)
        if c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self.request_mode(Mode.RTL)
        if c == mavlink.MAV_CMD_MISSION_START:
            if not self.has_mission():
                self.say(mavlink.MAV_SEVERITY_CRITICAL, "Mission start denied! No valid mission")
                return RESULT_DENIED
            first = p[0]
            if math.isfinite(first) and first >= 0 and not self.set_mission_current(int(first)):
                return RESULT_DENIED
            result = self.request_mode(Mode.MISSION)
            if result != RESULT_ACCEPTED:
                return result
            if not self.armed:
                if self.crashed:
                    return RESULT_TEMP_REJECTED
                self.arm()
            return RESULT_ACCEPTED
        if c == mavlink.MAV_CMD_DO_REPOSITION:
            if self.landed:
                return RESULT_TEMP_REJECTED
            target = self.command_target(req)
            if target is None:
                return RESULT_DENIED
            if int(p[1]) & 1:
                self.enter_mode(Mode.HOLD)
            elif self.mode is not Mode.HOLD:
                return RESULT_ACCEPTED
            speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
            heading = p[3] if math.isfinite(p[3]) else math.nan
            self.flight.goto(
                target, radius_m=self.acceptance_radius_m(), speed_m_s=speed, heading=heading
            )
            return RESULT_ACCEPTED
        if c == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            if not math.isfinite(p[0]) or not self.set_mission_current(int(p[0])):
                return RESULT_DENIED
            return RESULT_ACCEPTED
        if c == mavlink.MAV_CMD_DO_SET_HOME:
            return self._set_home(req)
        return RESULT_UNSUPPORTED

    def _do_set_mode(self, p: tuple[float, ...]) -> int:
        if not math.isfinite(p[0]) or not (int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return RESULT_UNSUPPORTED
        main = int(p[1]) if math.isfinite(p[1]) else -1
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        if main == MAIN_AUTO:
            mode = AUTO_SUB_TO_MODE.get(sub)
            if mode is None:
                return RESULT_TEMP_REJECTED
            return self.request_mode(mode)
        if main == MAIN_OFFBOARD:
            return self.request_mode(Mode.OFFBOARD)
        if main in (
            MAIN_MANUAL,
            MAIN_ALTCTL,
            MAIN_POSCTL,
            MAIN_ACRO,
            MAIN_STABILIZED,
            MAIN_RATTITUDE,
        ):
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Mode switch rejected: no manual control input")
            return RESULT_TEMP_REJECTED
        return RESULT_TEMP_REJECTED

    def arm_refusal(self, forced: bool) -> str | None:
        if self.crashed:
            return "Arming denied: vehicle crashed"
        if self.mode in (Mode.RTL, Mode.LAND):
            return "Arming denied: mode not armable"
        if self.mode is Mode.OFFBOARD and not self.offboard_stream_alive():
            return "Arming denied: no offboard signal"
        return None

    def _set_home(self, req: CommandRequest) -> int:
        p = req.params
        if p[0] > 0.5:
            self.home_m = self.flight.position.copy()
        else:
            target = self.command_target(req) if req.frame is not None else None
            if target is None:
                if not (math.isfinite(p[4]) and math.isfinite(p[5]) and math.isfinite(p[6])):
                    return RESULT_DENIED
                target = self.world.to_enu([p[4], p[5], p[6]])
            self.home_m = target
        self.home_geodetic = self.world.to_geodetic(self.home_m)
        return RESULT_ACCEPTED
