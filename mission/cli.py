"""The ``mission`` command line: one subcommand per module in :mod:`mission.commands`, plus the
modules other installed packages declare in the ``mission.commands`` entry point group (the
``companion`` package adds ``upload``, ``download`` and ``clear`` that way, so that ``mission``
never imports the networking code).

Each command module exposes ``register(subparsers)``, which adds its parser and sets
``func(args) -> int`` as the handler. Expected failures (a malformed scenario, a refused
upload) are raised as :class:`CommandError` or :class:`~mission.scenario.ScenarioError` and
printed as one line on stderr, exit code 2; no traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import signal
import sys
from collections.abc import Iterator, Sequence
from importlib.metadata import entry_points

from mission import __version__
from mission.scenario import ScenarioError

COMMAND_MODULES = (
    "mission.commands.scenarios",
    "mission.commands.plan",
    "mission.commands.fly",
    "mission.commands.bench",
)

PLUGIN_GROUP = "mission.commands"
"""Entry point group of command modules contributed by other installed packages."""

EXIT_USAGE = 2
EXIT_SIGINT = 130
EXIT_SIGTERM = 143


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised by a command's handler so that it unwinds like Ctrl-C (temporary files
    removed, workers stopped) and :func:`main` exits 143 with ``mission: terminated``."""


@contextlib.contextmanager
def sigterm_unwinds() -> Iterator[None]:
    """While inside, SIGTERM raises :class:`Terminated` in the main thread."""

    def handler(signum: int, frame: object) -> None:
        raise Terminated

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class CommandError(Exception):
    """An expected failure of a command; the message is shown to the user as is."""

    def __init__(self, message: str, exit_code: int = EXIT_USAGE, *, is_error: bool = True) -> None:
        super().__init__(message)
        self.exit_code = exit_code
        self.is_error = is_error

    def line(self, prog: str) -> str:
        """The line shown on stderr: ``prog: error: message``, or ``prog: message`` for an
        ending that is not an error (Ctrl-C, SIGTERM)."""
        return f"{prog}: error: {self}" if self.is_error else f"{prog}: {self}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mission",
        description="Plan multi-UAV missions over terrain with HHO-PD and fly them with BINN avoidance.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for plugin in sorted(entry_points(group=PLUGIN_GROUP), key=lambda ep: ep.name):
        try:
            module = plugin.load()
        except ImportError as exc:
            print(
                f"mission: warning: commands from {plugin.value!r} are unavailable: {exc}",
                file=sys.stderr,
            )
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"mission: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except CommandError as exc:
        print(exc.line("mission"), file=sys.stderr)
        return exc.exit_code
    except Terminated:
        print("mission: terminated", file=sys.stderr)
        return EXIT_SIGTERM
    except KeyboardInterrupt:
        print("mission: interrupted", file=sys.stderr)
        return EXIT_SIGINT
