"""Ctrl-C and SIGTERM for the companion's commands: both cancel the running task cleanly.

The handlers are installed on the event loop explicitly, so Ctrl-C works even when the process
inherited SIGINT as ignored (a command started from a non-interactive shell's background job).
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Coroutine, Iterator
from typing import Any, TypeVar

T = TypeVar("T")

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_SIGINT = 128 + signal.SIGINT
EXIT_SIGTERM = 128 + signal.SIGTERM


@contextlib.contextmanager
def signals_cancel_task(received: list[int] | None = None) -> Iterator[list[int]]:
    """While inside, SIGINT and SIGTERM cancel the current task; every signal is appended to
    ``received`` (returned) before the cancellation. Must be entered from a running task."""
    task = asyncio.current_task()
    if task is None:
        raise RuntimeError("signals_cancel_task needs a running asyncio task")
    loop = asyncio.get_running_loop()
    got = [] if received is None else received

    def on_signal(sig: int) -> None:
        got.append(sig)
        task.cancel()

    installed = []
    for sig in STOP_SIGNALS:
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, on_signal, int(sig))
            installed.append(sig)
    try:
        yield got
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


def exit_code_for(received: list[int]) -> int:
    """130 when the last signal was SIGINT, else 143 (SIGTERM)."""
    return EXIT_SIGINT if received and received[-1] == signal.SIGINT else EXIT_SIGTERM


def describe(code: int) -> str:
    """The one-word message for an exit by signal."""
    return "interrupted" if code == EXIT_SIGINT else "terminated"


def run_until_signal(main: Coroutine[Any, Any, T]) -> T | int:
    """``asyncio.run(main)`` with SIGINT / SIGTERM cancelling it cleanly: returns ``main``'s
    result, or 130 / 143 (:func:`exit_code_for`) when a signal stopped it. For commands whose
    coroutine returns an exit code (``python -m companion.mqtt watch``)."""
    received: list[int] = []

    async def runner() -> T | int:
        try:
            with signals_cancel_task(received):
                return await main
        except asyncio.CancelledError:
            if received:
                return exit_code_for(received)
            raise

    return asyncio.run(runner())
