"""Position setpoints on the wire: ``SET_POSITION_TARGET_GLOBAL_INT``.

The avoidance supervisor's setpoints are ENU points in scenario units; they are sent as WGS84
latitude/longitude (degE7) and altitude in metres AMSL (``MAV_FRAME_GLOBAL_INT``: the same
reference the vehicle reports in ``GLOBAL_POSITION_INT.alt``, so no home altitude is needed),
with a velocity feed-forward in m/s NED when one is given. Acceleration, yaw and yaw rate are
marked ignored: PX4 (OFFBOARD) and ArduPilot (GUIDED) then track the moving point with their own
position controller and keep their yaw.
"""

from __future__ import annotations

import numpy as np

from companion.dialect import Message, mavlink
from companion.local_frame import Linearization, LocalFrame

VELOCITY_IGNORED = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
POSITION_ONLY_MASK = (
    mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)


def position_target(
    point: np.ndarray,
    frame: LocalFrame | Linearization,
    *,
    target_system: int,
    target_component: int,
    time_s: float,
    velocity: np.ndarray | None = None,
    unit_m: float = 1.0,
) -> Message:
    """``SET_POSITION_TARGET_GLOBAL_INT`` to the ENU ``point`` (units), converted with ``frame``
    (exact) or a :class:`~companion.local_frame.Linearization` near it; ``time_s`` (vehicle
    seconds) fills ``time_boot_ms``. ``velocity`` (3,) ENU units/s, times ``unit_m``, is the
    feed-forward (None: position only)."""
    lat, lon, alt = (float(v) for v in frame.to_geodetic(point))
    mask = POSITION_ONLY_MASK
    vn = ve = vd = 0.0
    if velocity is not None:
        mask &= ~VELOCITY_IGNORED
        ve, vn, vu = (float(c) * unit_m for c in velocity)
        vd = -vu
    return mavlink.MAVLink_set_position_target_global_int_message(
        int(max(time_s, 0.0) * 1000.0) & 0xFFFFFFFF,
        target_system,
        target_component,
        mavlink.MAV_FRAME_GLOBAL_INT,
        mask,
        round(lat * 1e7),
        round(lon * 1e7),
        alt,
        vn,
        ve,
        vd,
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
    )
