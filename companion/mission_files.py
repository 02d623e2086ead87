"""Mission files: QGroundControl ``.plan`` (JSON) and ``QGC WPL 110`` ``.waypoints`` text, plus
detection of those and of ``plan.json`` by content.

``.plan`` (QGroundControl plan format, overall ``version`` 1, ``mission.version`` 2): mission
items are ``SimpleItem`` objects with ``command``, ``frame``, ``autoContinue``, ``doJumpId`` and
``params`` (seven values, ``null`` for NaN; params 5 and 6 are latitude/longitude in degrees
for every frame except ``MAV_FRAME_MISSION``, as MAVSDK's importer reads them);
global frames are written as QGroundControl writes them, in their float form (0, 3, 10), and
read back as the ``_INT`` frames (5, 6, 11) that ``MISSION_ITEM_INT`` carries;
``mission.plannedHomePosition`` is [lat, lon, alt AMSL]. We write empty ``geoFence`` and
``rallyPoints`` sections so QGroundControl and MAVSDK accept the file; ``ComplexItem`` (surveys)
cannot be read.

``.waypoints`` (``QGC WPL 110``): one tab-separated line per item: ``INDEX CURRENT FRAME COMMAND
P1 P2 P3 P4 X/LAT Y/LON Z/ALT AUTOCONTINUE``. Line 0 is the home position (QGroundControl and
MAVProxy convention); mission items start at line 1.

Latitudes/longitudes are written with 7 decimals and parameters with Python's shortest
round-trip float repr, so a file read back gives identical :class:`~companion.items.MissionItem`s.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from companion.dialect import mavlink
from companion.items import LEGACY_TO_INT_FRAME, GeoPoint, Mission, MissionItem
from companion.plan_file import MissionFileError, plan_from_dict
from mission.planning import Plan

WPL_HEADER = "QGC WPL 110"
QGC_FIRMWARE = {mavlink.MAV_AUTOPILOT_PX4: 12, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA: 3}
QGC_VEHICLE_QUADROTOR = 2
WAYPOINT_SUFFIXES = (".waypoints", ".txt")
PLAN_SUFFIXES = (".plan",)


INT_TO_LEGACY_FRAME = {v: k for k, v in LEGACY_TO_INT_FRAME.items()}


def _frame_in(frame: int) -> int:
    """File frame -> item frame: QGroundControl files use the float global frames (0, 3, 10)
    for what goes on the wire as their ``_INT`` twins (5, 6, 11)."""
    return LEGACY_TO_INT_FRAME.get(frame, frame)


def _frame_out(frame: int) -> int:
    return INT_TO_LEGACY_FRAME.get(frame, frame)


def _scaled_coordinate(frame: int) -> bool:
    return frame != mavlink.MAV_FRAME_MISSION


def _coord_out(value: int, frame: int) -> float | int:
    return round(value / 1e7, 7) if _scaled_coordinate(frame) else value


def _coord_in(value: float, frame: int) -> int:
    return round(value * 1e7) if _scaled_coordinate(frame) else round(value)


def _float_out(value: float) -> float | None:
    return None if math.isnan(value) else value


# -- detection -----------------------------------------------------------------------------------


def read_mission_file(path: str | Path) -> Plan | Mission:
    """Read a plan.json (-> :class:`mission.planning.Plan`), a QGroundControl ``.plan`` or a ``QGC WPL``
    ``.waypoints`` file (-> :class:`Mission`), recognised by content, not by name."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise MissionFileError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise MissionFileError(f"{p}: is a directory, not a mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"{p}: cannot read: {exc}") from None
    return parse_mission_text(text, origin=str(p))


def parse_mission_text(text: str, *, origin: str) -> Plan | Mission:
    """Parse mission-file ``text`` of any supported format (see :func:`read_mission_file`)."""
    stripped = text.lstrip()
    if stripped.startswith("QGC WPL"):
        return parse_waypoints(text, origin=origin)
    if stripped.startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise MissionFileError(f"{origin}: not valid JSON: {exc}") from None
        if isinstance(data, Mapping) and data.get("fileType") == "Plan":
            return qgc_plan_from_dict(data, origin=origin)
        if isinstance(data, Mapping) and "uavs" in data:
            return plan_from_dict(data, origin=origin)
        raise MissionFileError(
            f'{origin}: JSON that is neither a QGroundControl plan ("fileType": "Plan") nor a '
            'plan.json from `mission plan` (keys "scenario" and "uavs")'
        )
    if not stripped:
        raise MissionFileError(f"{origin}: the file is empty")
    raise MissionFileError(
        f"{origin}: not a mission file: expected a QGroundControl .plan (JSON), a plan.json "
        "from `mission plan`, or a 'QGC WPL 110' .waypoints file"
    )


# -- QGroundControl .plan -----------------------------------------------------------------------


def _number(value: Any, where: str, origin: str, *, allow_null: bool = False) -> float:
    if value is None and allow_null:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MissionFileError(f"{origin}: {where}: must be a finite number, got {value!r}")
    return float(value)


def _integer(value: Any, where: str, origin: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MissionFileError(f"{origin}: {where}: must be an integer, got {value!r}")
    return value


def _home_from(value: Any, where: str, origin: str) -> GeoPoint | None:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != 3:
        raise MissionFileError(f"{origin}: {where}: must be [lat, lon, alt], got {value!r}")
    lat, lon, alt = (_number(v, where, origin) for v in value)
    if lat == 0.0 and lon == 0.0:
        return None
    try:
        return GeoPoint(lat, lon, alt)
    except ValueError as exc:
        raise MissionFileError(f"{origin}: {where}: {exc}") from None


def qgc_plan_from_dict(data: Mapping[str, Any], *, origin: str = "<plan>") -> Mission:
    """A :class:`Mission` from a parsed QGroundControl plan (see the module docstring)."""
    if data.get("version") != 1:
        raise MissionFileError(
            f"{origin}: version: only QGroundControl plan version 1 is supported, got {data.get('version')!r}"
        )
    mission = data.get("mission")
    if not isinstance(mission, Mapping):
        raise MissionFileError(f"{origin}: mission: missing or not an object")
    if mission.get("version") != 2:
        raise MissionFileError(
            f"{origin}: mission.version: only version 2 is supported, got {mission.get('version')!r}"
        )
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise MissionFileError(f"{origin}: mission.items: missing or not a list")
    items = []
    for i, it in enumerate(raw_items):
        where = f"mission.items[{i}]"
        if not isinstance(it, Mapping):
            raise MissionFileError(f"{origin}: {where}: must be an object")
        kind = it.get("type")
        if kind != "SimpleItem":
            raise MissionFileError(
                f"{origin}: {where}: type {kind!r} is not supported; only SimpleItem items can be read"
            )
        for key in ("command", "frame", "params", "autoContinue"):
            if key not in it:
                raise MissionFileError(f"{origin}: {where}.{key}: missing")
        params = it["params"]
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFileError(
                f"{origin}: {where}.params: must be a list of 7 numbers or nulls"
            )
        p = [
            _number(v, f"{where}.params[{k}]", origin, allow_null=True)
            for k, v in enumerate(params)
        ]
        frame = _frame_in(_integer(it["frame"], f"{where}.frame", origin))
        command = _integer(it["command"], f"{where}.command", origin)
        x = 0 if math.isnan(p[4]) else _coord_in(p[4], frame)
        y = 0 if math.isnan(p[5]) else _coord_in(p[5], frame)
        try:
            items.append(
                MissionItem(
                    command=command, frame=frame, param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                    x=x, y=y, z=p[6], autocontinue=bool(it["autoContinue"]),
                )
            )  # fmt: skip
        except ValueError as exc:
            raise MissionFileError(f"{origin}: {where}: {exc}") from None
    home = _home_from(mission.get("plannedHomePosition"), "mission.plannedHomePosition", origin)
    return Mission(tuple(items), home)


def qgc_plan_dict(
    mission: Mission,
    *,
    autopilot: int = mavlink.MAV_AUTOPILOT_PX4,
    cruise_speed_m_s: float = 15.0,
    hover_speed_m_s: float = 5.0,
) -> dict[str, Any]:
    """``mission`` as a QGroundControl plan (JSON-ready)."""
    items = []
    for i, it in enumerate(mission.items):
        items.append(
            {
                "autoContinue": it.autocontinue,
                "command": it.command,
                "doJumpId": i + 1,
                "frame": _frame_out(it.frame),
                "params": [
                    _float_out(it.param1),
                    _float_out(it.param2),
                    _float_out(it.param3),
                    _float_out(it.param4),
                    _coord_out(it.x, it.frame),
                    _coord_out(it.y, it.frame),
                    _float_out(it.z),
                ],
                "type": "SimpleItem",
            }
        )
    home = mission.home
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": cruise_speed_m_s,
            "firmwareType": QGC_FIRMWARE.get(autopilot, 0),
            "hoverSpeed": hover_speed_m_s,
            "items": items,
            "plannedHomePosition": [home.lat_deg, home.lon_deg, home.alt_m] if home else [0, 0, 0],
            "vehicleType": QGC_VEHICLE_QUADROTOR,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


# -- QGC WPL 110 --------------------------------------------------------------------------------


def parse_waypoints(text: str, *, origin: str = "<waypoints>") -> Mission:
    """A :class:`Mission` from ``QGC WPL 110`` text (line 0 is home)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    header = lines[0].strip() if lines else ""
    if header != WPL_HEADER:
        raise MissionFileError(
            f"{origin}: line 1: expected the header {WPL_HEADER!r}, got {header!r}"
        )
    home: GeoPoint | None = None
    items = []
    for n, line in enumerate(lines[1:]):
        where = f"item line {n} ({line.strip()[:40]!r})"
        fields = line.split()
        if len(fields) != 12:
            raise MissionFileError(
                f"{origin}: {where}: expected 12 tab-separated fields, got {len(fields)}"
            )
        try:
            index, _current, frame, command = (int(f) for f in fields[:4])
            values = [float(f) for f in fields[4:11]]
            autocontinue = int(fields[11])
        except ValueError:
            raise MissionFileError(f"{origin}: {where}: fields must be numbers") from None
        if index != n:
            raise MissionFileError(
                f"{origin}: {where}: index {index} out of sequence (expected {n})"
            )
        if any(math.isinf(v) for v in values):
            raise MissionFileError(f"{origin}: {where}: infinite values are not allowed")
        if n == 0:
            try:
                home = (
                    None
                    if values[4] == 0.0 and values[5] == 0.0
                    else GeoPoint(values[4], values[5], values[6])
                )
            except ValueError as exc:
                raise MissionFileError(f"{origin}: {where} (home): {exc}") from None
            continue
        frame = _frame_in(frame)
        x = 0 if math.isnan(values[4]) else _coord_in(values[4], frame)
        y = 0 if math.isnan(values[5]) else _coord_in(values[5], frame)
        try:
            items.append(
                MissionItem(
                    command=command, frame=frame, param1=values[0], param2=values[1],
                    param3=values[2], param4=values[3], x=x, y=y, z=values[6],
                    autocontinue=bool(autocontinue),
                )
            )  # fmt: skip
        except ValueError as exc:
            raise MissionFileError(f"{origin}: {where}: {exc}") from None
    if not lines:
        raise MissionFileError(f"{origin}: the file is empty")
    return Mission(tuple(items), home)


def _num_text(value: float | int) -> str:
    if isinstance(value, int):
        return str(value)
    if math.isnan(value):
        return "nan"
    return repr(float(value))


def waypoints_text(mission: Mission) -> str:
    """``mission`` as ``QGC WPL 110`` text (home on line 0)."""
    h = mission.home
    home_vals = (
        (f"{h.lat_deg:.7f}", f"{h.lon_deg:.7f}", _num_text(float(h.alt_m)))
        if h
        else ("0", "0", "0")
    )
    rows = [
        WPL_HEADER,
        "\t".join(
            [
                "0",
                "1",
                str(mavlink.MAV_FRAME_GLOBAL),
                str(mavlink.MAV_CMD_NAV_WAYPOINT),
                "0",
                "0",
                "0",
                "0",
                *home_vals,
                "1",
            ]
        ),
    ]
    for i, it in enumerate(mission.items, start=1):
        if _scaled_coordinate(it.frame):
            xy = (f"{it.x / 1e7:.7f}", f"{it.y / 1e7:.7f}")
        else:
            xy = (str(it.x), str(it.y))
        fields = [
            str(i),
            "0",
            str(_frame_out(it.frame)),
            str(it.command),
            *(_num_text(p) for p in it.params),
            *xy,
            _num_text(it.z),
            "1" if it.autocontinue else "0",
        ]
        rows.append("\t".join(fields))
    return "\n".join(rows) + "\n"


# -- writing by extension -----------------------------------------------------------------------


def mission_format_for(path: str | Path) -> str:
    """``"plan"`` or ``"waypoints"`` from ``path``'s extension; MissionFileError otherwise."""
    suffix = Path(path).suffix.lower()
    if suffix in PLAN_SUFFIXES:
        return "plan"
    if suffix in WAYPOINT_SUFFIXES:
        return "waypoints"
    raise MissionFileError(
        f"{path}: cannot tell the format from the extension {suffix or '(none)'!r}; use .plan "
        "(QGroundControl) or .waypoints (QGC WPL 110)"
    )


def write_mission_file(
    path: str | Path, mission: Mission, *, autopilot: int = mavlink.MAV_AUTOPILOT_PX4
) -> str:
    """Write ``mission`` in the format of ``path``'s extension, atomically (a temporary file
    renamed over the target, so an existing file is never half-replaced). Returns the format."""
    fmt = mission_format_for(path)
    text = (
        json.dumps(qgc_plan_dict(mission, autopilot=autopilot), indent=4, allow_nan=False) + "\n"
        if fmt == "plan"
        else waypoints_text(mission)
    )
    p = Path(path)
    tmp = p.with_name(f".{p.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(p)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise MissionFileError(f"{p}: cannot write: {exc}") from None
    except BaseException:  # Ctrl-C or cancellation mid-write: leave no temporary file behind
        tmp.unlink(missing_ok=True)
        raise
    return fmt
