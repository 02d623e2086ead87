"""Telemetry streams: which message each vehicle sends when, and how it is built.

Rates are in simulated time (a 10 Hz stream sends every 0.1 simulated seconds) and bounded in
wall-clock time: no stream of a vehicle is sent more often than ``max_wall_rate_hz`` real
times per second, so a high speed-up cannot flood the link. HEARTBEAT is also sent at least
once per wall-clock second, so clients do not time out when the emulator runs slower than
real time. ``time_boot_ms`` is simulated time since the emulator started.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from simlink.autopilot import Autopilot
from simlink.flight import Phase
from simlink.mavlink_codec import MAVLinkMessage, mavlink
from simlink.world import World

M = mavlink
STREAMS_DEFAULT_S: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 0.5,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
    M.MAVLINK_MSG_ID_ADSB_VEHICLE: 0.5,
    M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE: 0.2,
}
STREAM_IDS = tuple(STREAMS_DEFAULT_S)
SENSOR_BITS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


def _landed_state(ap: Autopilot) -> int:
    if ap.landed:
        return M.MAV_LANDED_STATE_ON_GROUND
    if ap.flight.phase is Phase.TAKEOFF:
        return M.MAV_LANDED_STATE_TAKEOFF
    if ap.flight.phase is Phase.LAND:
        return M.MAV_LANDED_STATE_LANDING
    return M.MAV_LANDED_STATE_IN_AIR


class Telemetry:
    """Builds and schedules every vehicle's telemetry (one instance per emulator)."""

    def __init__(
        self,
        world: World,
        autopilots: Sequence[Autopilot],
        *,
        max_wall_rate_hz: float,
        adsb_interval_s: float,
        adsb_range_m: float,
        obstacle_distance_interval_s: float | None,
        obstacle_distance_range_m: float,
        body_radius_m: float,
        adsb_out: bool = False,
    ) -> None:
        self.world = world
        self.aps = list(autopilots)
        n, s = len(self.aps), len(STREAM_IDS)
        self.min_wall_gap_s = 1.0 / max_wall_rate_hz
        self.adsb_range_m = adsb_range_m
        self.adsb_out = adsb_out
        self.od_range_m = obstacle_distance_range_m
        self.body_radius_m = body_radius_m
        defaults = dict(STREAMS_DEFAULT_S)
        defaults[M.MAVLINK_MSG_ID_ADSB_VEHICLE] = adsb_interval_s if adsb_interval_s > 0 else -1.0
        defaults[M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE] = obstacle_distance_interval_s or -1.0
        if world.obstacle_count == 0 and not (adsb_out and n > 1):
            defaults[M.MAVLINK_MSG_ID_ADSB_VEHICLE] = -1.0
        self.defaults = defaults
        self._default_row = np.array([defaults[m] for m in STREAM_IDS])
        self.interval = np.tile(self._default_row, (n, 1))
        for k, ap in enumerate(self.aps):
            if ap.personality != "ardupilot":
                self.interval[k, STREAM_IDS.index(M.MAVLINK_MSG_ID_EKF_STATUS_REPORT)] = -1.0
        self._base_interval = self.interval.copy()
        self._versions = [-1] * n
        self.next_due = np.zeros((n, s))
        self.last_wall = np.full((n, s), -math.inf)
        self._hb = STREAM_IDS.index(M.MAVLINK_MSG_ID_HEARTBEAT)
        self._builders: dict[int, Callable[[int], list[MAVLinkMessage]]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: lambda k: [self.aps[k].heartbeat()],
            M.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            M.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            M.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda k: [
                M.MAVLink_extended_sys_state_message(
                    M.MAV_VTOL_STATE_UNDEFINED, _landed_state(self.aps[k])
                )
            ],
            M.MAVLINK_MSG_ID_HOME_POSITION: lambda k: [self.home_position(k)],
            M.MAVLINK_MSG_ID_MISSION_CURRENT: lambda k: [self.aps[k].mission_current_message()],
            M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: lambda k: [self.aps[k].ekf_status()],  # type: ignore[attr-defined]
            M.MAVLINK_MSG_ID_ADSB_VEHICLE: self.adsb,
            M.MAVLINK_MSG_ID_OBSTACLE_DISTANCE: self.obstacle_distance,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda k: [self.autopilot_version(k)],
            M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: lambda k: [self.gps_origin(k)],
        }
        self._lla: np.ndarray | None = None
        self._obstacles: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        for ap in self.aps:
            ap.streamable_ids = self.streamable_ids  # type: ignore[method-assign]
            ap.default_interval = self.default_interval  # type: ignore[method-assign]
            ap.build_on_request = self._request_builder(ap.i)  # type: ignore[method-assign]

    # -- scheduling -------------------------------------------------------------------------

    def streamable_ids(self) -> frozenset[int]:
        return frozenset(STREAM_IDS)

    def default_interval(self, msg_id: int) -> float:
        return max(self.defaults.get(msg_id, 1.0), 0.0)

    def _request_builder(self, k: int) -> Callable[[int], MAVLinkMessage | None]:
        def build(msg_id: int) -> MAVLinkMessage | None:
            if (
                msg_id == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT
                and self.aps[k].personality != "ardupilot"
            ):
                return None
            fn = self._builders.get(msg_id)
            if fn is None:
                return None
            self._lla = None
            self._obstacles = None
            msgs = fn(k)
            return msgs[0] if msgs else None

        return build

    def _refresh_intervals(self) -> None:
        for k, ap in enumerate(self.aps):
            if ap.intervals_version != self._versions[k]:
                self._versions[k] = ap.intervals_version
                row = self._base_interval[k].copy()
                for msg_id, interval in ap.message_intervals.items():
                    if msg_id in STREAM_IDS:
                        row[STREAM_IDS.index(msg_id)] = interval
                self.interval[k] = row
                self.next_due[k] = np.minimum(
                    self.next_due[k], self.world.time_s + np.maximum(row, 0)
                )

    def due(self, wall_s: float) -> list[tuple[int, list[MAVLinkMessage]]]:
        """Messages due now, as (vehicle index, messages) pairs."""
        self._refresh_intervals()
        t = self.world.time_s
        enabled = self.interval > 0
        due = enabled & (t >= self.next_due) & (wall_s >= self.last_wall + self.min_wall_gap_s)
        due[:, self._hb] |= wall_s >= self.last_wall[:, self._hb] + 1.0
        if not due.any():
            return []
        self._lla = None
        self._obstacles = None
        rows, cols = np.nonzero(due)
        self.next_due[rows, cols] = t + self.interval[rows, cols]
        self.last_wall[rows, cols] = wall_s
        out = []
        for k, col in zip(rows.tolist(), cols.tolist(), strict=True):
            msgs = self._builders[STREAM_IDS[col]](k)
            if msgs:
                out.append((k, msgs))
        return out

    # -- shared data -------------------------------------------------------------------------

    def lla(self) -> np.ndarray:
        if self._lla is None:
            self._lla = self.world.to_geodetic(self.world.state.position)
        return self._lla

    def obstacles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._obstacles is None:
            pos, vel = self.world.obstacles_m()
            lla = self.world.to_geodetic(pos) if len(pos) else np.zeros((0, 3))
            self._obstacles = (pos, vel, lla)
        return self._obstacles

    def time_boot_ms(self) -> int:
        return int(self.world.time_s * 1000) & 0xFFFFFFFF

    # -- builders ----------------------------------------------------------------------------

    def sys_status(self, k: int) -> list[MAVLinkMessage]:
        ap = self.aps[k]
        health = SENSOR_BITS if not ap.crashed else SENSOR_BITS & ~M.MAV_SYS_STATUS_PREARM_CHECK
        return [
            M.MAVLink_sys_status_message(
                SENSOR_BITS, SENSOR_BITS, health, 250, 16200, 1000, 95, 0, 0, 0, 0, 0, 0
            )
        ]

    def gps_raw(self, k: int) -> list[MAVLinkMessage]:
        lat, lon, alt = self.lla()[k]
        v = self.world.state.velocity[k]
        gs = math.hypot(v[0], v[1])
        cog = int((math.degrees(math.atan2(v[0], v[1])) % 360) * 100) if gs > 0.1 else 65535
        return [
            M.MAVLink_gps_raw_int_message(
                int(self.world.time_s * 1e6),
                M.GPS_FIX_TYPE_3D_FIX,
                _int(lat * 1e7),
                _int(lon * 1e7),
                _int(alt * 1000),
                80,
                120,
                int(min(gs * 100, 65534)),
                cog,
                12,
            )
        ]

    def global_position(self, k: int) -> list[MAVLinkMessage]:
        ap = self.aps[k]
        lat, lon, alt = self.lla()[k]
        v = self.world.state.velocity[k]
        hdg = int(math.degrees(ap.flight.heading) * 100) % 36000
        rel = alt - ap.home_geodetic[2]
        return [
            M.MAVLink_global_position_int_message(
                self.time_boot_ms(),
                _int(lat * 1e7),
                _int(lon * 1e7),
                _int(alt * 1000),
                _int(rel * 1000),
                _cm(v[1]),
                _cm(v[0]),
                _cm(-v[2]),
                hdg,
            )
        ]

    def local_position(self, k: int) -> list[MAVLinkMessage]:
        ap = self.aps[k]
        p = self.world.state.position[k] - ap.origin_m
        v = self.world.state.velocity[k]
        return [
            M.MAVLink_local_position_ned_message(
                self.time_boot_ms(), p[1], p[0], -p[2], v[1], v[0], -v[2]
            )
        ]

    def attitude(self, k: int) -> list[MAVLinkMessage]:
        ap = self.aps[k]
        v = self.world.state.velocity[k]
        h = ap.flight.heading
        # A small tilt toward the direction of travel, as a multirotor flies.
        fwd = v[0] * math.sin(h) + v[1] * math.cos(h)
        right = v[0] * math.cos(h) - v[1] * math.sin(h)
        vmax = max(self.world.profile.limits.max_horizontal_speed, 1e-9)
        pitch = -0.35 * fwd / vmax
        roll = 0.35 * right / vmax
        yaw = (h + math.pi) % (2 * math.pi) - math.pi
        return [M.MAVLink_attitude_message(self.time_boot_ms(), roll, pitch, yaw, 0.0, 0.0, 0.0)]

    def vfr_hud(self, k: int) -> list[MAVLinkMessage]:
        ap = self.aps[k]
        v = self.world.state.velocity[k]
        gs = math.hypot(v[0], v[1])
        throttle = 0 if not ap.armed else (10 if ap.landed else 50)
        heading = _int(math.degrees(ap.flight.heading)) % 360
        return [
            M.MAVLink_vfr_hud_message(
                gs, gs, heading, throttle, float(self.lla()[k][2]), float(v[2])
            )
        ]

    def home_position(self, k: int) -> MAVLinkMessage:
        ap = self.aps[k]
        lat, lon, alt = ap.home_geodetic
        local = ap.home_m - ap.origin_m
        return M.MAVLink_home_position_message(
            _int(lat * 1e7),
            _int(lon * 1e7),
            _int(alt * 1000),
            float(local[1]),
            float(local[0]),
            float(-local[2]),
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(self.world.time_s * 1e6),
        )

    def gps_origin(self, k: int) -> MAVLinkMessage:
        lat, lon, alt = self.world.to_geodetic(self.aps[k].origin_m)
        return M.MAVLink_gps_global_origin_message(
            _int(lat * 1e7),
            _int(lon * 1e7),
            _int(alt * 1000),
            int(self.world.time_s * 1e6),
        )

    def autopilot_version(self, k: int) -> MAVLinkMessage:
        ap = self.aps[k]
        caps = CAPABILITIES | (
            M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
            if ap.bytewise_params
            else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        )
        version = ap.flight_sw_version
        uid = 0x51_4D_00_00_00_00_00_00 | ap.sysid
        return M.MAVLink_autopilot_version_message(
            caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0x1209, 0x5741, uid, [0] * 18
        )

    def adsb(self, k: int) -> list[MAVLinkMessage]:
        """What vehicle ``k``'s ADS-B receiver hears: the obstacles in range and, with ADS-B
        Out, the transponders of the other vehicles in range (not its own)."""
        from simlink.sensors import FLEET_ICAO_BASE, adsb_messages

        here = self.world.state.position[k]
        out: list[MAVLinkMessage] = []
        pos, vel, lla = self.obstacles()
        if len(pos):
            out += adsb_messages(lla, vel, np.linalg.norm(pos - here, axis=1) <= self.adsb_range_m)
        if self.adsb_out:
            fleet = self.world.state.position
            heard = np.linalg.norm(fleet - here, axis=1) <= self.adsb_range_m
            heard[k] = False
            sysids = np.array([ap.sysid for ap in self.aps])
            out += adsb_messages(
                self.lla(), self.world.state.velocity, heard,
                numbers=sysids, icao_base=FLEET_ICAO_BASE, callsign="UAV",
            )  # fmt: skip
        return out

    def obstacle_distance(self, k: int) -> list[MAVLinkMessage]:
        from simlink.sensors import obstacle_distance_message, range_scan

        pos, _, _ = self.obstacles()
        others = np.delete(self.world.state.position, k, axis=0)
        centers = np.concatenate([pos, others]) if len(others) else pos
        radii = np.concatenate(
            [self.world.obstacle_radius_m, np.full(len(others), self.body_radius_m)]
        )
        d = range_scan(
            self.world.state.position[k],
            self.aps[k].flight.heading,
            centers,
            radii,
            self.od_range_m,
        )
        return [obstacle_distance_message(d, int(self.world.time_s * 1e6), self.od_range_m)]


def _cm(v: float) -> int:
    return int(np.clip(round(v * 100), -32768, 32767))


def _int(x: float) -> int:
    """Nearest integer of a Python or numpy float."""
    return int(np.rint(x))
