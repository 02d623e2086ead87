"""The ``companion`` command line (also ``python -m companion``).

``companion mission upload|download|clear`` are the same commands as ``mission upload|download|
clear`` (one parser definition, :mod:`companion.mission_commands`). ``companion run`` flies a
fleet with obstacle avoidance and ``companion demo`` does it against the built-in emulator
(:mod:`companion.run_cli`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from companion import mission_commands as link
from companion import run_cli
from mission import __version__
from mission.cli import CommandError
from mission.scenario import ScenarioError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="MAVLink companion computer: missions to and from PX4 and ArduPilot vehicles.",
        epilog=link.EPILOG,
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    mission = sub.add_parser("mission", help="upload, download or clear a vehicle's mission")
    inner = mission.add_subparsers(dest="mission_command", required=True, metavar="ACTION")
    link.register(inner)
    run_cli.register_run(sub)
    run_cli.register_demo(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(exc.line("companion"), file=sys.stderr)
        return exc.exit_code
    except ScenarioError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return link.EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return 130
