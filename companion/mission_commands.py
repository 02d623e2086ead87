"""``mission upload``, ``mission download`` and ``mission clear``: missions to and from a vehicle.

The argument parsers live here; the handlers in :mod:`companion.mission_cli`, imported when a
command runs so that ``mission --help`` stays fast. The ``mission`` CLI finds this module
through the ``mission.commands`` entry point group (see ``pyproject.toml``), so the ``mission``
package never imports ``companion``: imports go one way, ``companion -> mission``. The same
parsers serve ``companion mission ...``.

Exit codes (also for ``companion mission ...``): 0 done; 2 bad input (unreadable or malformed
file, a mission that breaks the scenario's constraints, bad options); 3 the vehicle refused
(``MISSION_ACK`` with an error); 4 no vehicle heard, or it stopped answering (timeout).
"""

from __future__ import annotations

import argparse

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_REFUSED = 3
EXIT_TIMEOUT = 4

EPILOG = (
    "exit codes: 0 ok, 2 bad input or file, 3 refused by the vehicle, 4 timeout or no vehicle. "
    "URLs: udpin://HOST:PORT, udpout://HOST:PORT, tcpin://HOST:PORT, tcpout://HOST:PORT, "
    "serial://PATH:BAUD, or pymavlink's udpin:/udpout:/udp:/tcp:HOST:PORT."
)


def _link_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        metavar="URL",
        action="append",
        required=True,
        help="MAVLink link, e.g. udpin://0.0.0.0:14540 (PX4 SITL) or tcpout://127.0.0.1:5760 "
        "(ArduPilot SITL); repeat for several links",
    )
    p.add_argument(
        "--sysid", type=int, metavar="N", help="target system id (default: the only vehicle heard)"
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the vehicle's HEARTBEAT (default 10)",
    )
    p.add_argument(
        "--source-system",
        type=int,
        default=245,
        metavar="N",
        help="our MAVLink system id (default 245)",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=None,
        metavar="N",
        help="mission protocol retries per message (default 10)",
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "upload",
        help="upload a mission (plan.json, QGroundControl .plan or .waypoints) to a vehicle",
        description="Upload a mission to a vehicle. FILE is a plan.json from `mission plan`, a "
        "QGroundControl .plan or a 'QGC WPL 110' .waypoints file, recognised by content. Plans "
        "are converted to take-off, waypoints and land items, resampled so that straight legs "
        "keep the plan's constraints, and validated against the scenario embedded in the plan "
        "(its home, terrain and threats) before anything is sent.",
        epilog=EPILOG,
    )
    _link_options(p)
    p.add_argument("file", metavar="FILE", help="mission file")
    p.add_argument(
        "--uav",
        type=int,
        metavar="ID",
        help="plan.json: the planned UAV to upload (default: the UAV whose id is the sysid; "
        "without --sysid every planned UAV goes to the vehicle with sysid = its id)",
    )
    p.add_argument(
        "--unit-m",
        type=float,
        metavar="M",
        help="metres per scenario unit (default: the scenario's unit_m)",
    )
    p.add_argument(
        "--frame",
        choices=("relative", "amsl", "terrain"),
        default="relative",
        help="altitude reference of plan.json items: above the vehicle's home (default), "
        "above mean sea level, or above the scenario terrain",
    )
    p.add_argument(
        "--speed-m-s",
        type=float,
        metavar="V",
        help="cruise speed (default: scenario speed x unit_m)",
    )
    p.add_argument(
        "--scenario",
        metavar="S",
        help=".plan/.waypoints: check the mission against this scenario (built-in name or TOML) "
        "before uploading (a plan.json is always checked against the scenario it carries)",
    )
    p.set_defaults(func=_upload)

    p = sub.add_parser(
        "download",
        help="download a vehicle's mission to a .plan or .waypoints file",
        description="Download the vehicle's mission; the output format follows the file's "
        "extension (.plan: QGroundControl JSON; .waypoints or .txt: QGC WPL 110).",
        epilog=EPILOG,
    )
    _link_options(p)
    p.add_argument(
        "-o", "--output", required=True, metavar="FILE", help="output .plan or .waypoints file"
    )
    p.set_defaults(func=_download)

    p = sub.add_parser("clear", help="clear a vehicle's mission", epilog=EPILOG)
    _link_options(p)
    p.set_defaults(func=_clear)


def _upload(args: argparse.Namespace) -> int:
    from companion.mission_cli import upload_command

    return upload_command(args)


def _download(args: argparse.Namespace) -> int:
    from companion.mission_cli import download_command

    return download_command(args)


def _clear(args: argparse.Namespace) -> int:
    from companion.mission_cli import clear_command

    return clear_command(args)
