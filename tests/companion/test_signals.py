"""``companion.signals.run_until_signal``: a signal cancels the coroutine and gives its exit code."""

from __future__ import annotations

import asyncio
import os
import signal

from companion.signals import run_until_signal


async def _wait_for(sig: signal.Signals | None) -> int:
    if sig is not None:
        asyncio.get_running_loop().call_later(0.05, os.kill, os.getpid(), sig)
        await asyncio.sleep(10.0)
    return 7


def test_the_result_without_a_signal_and_130_or_143_with_one():
    assert run_until_signal(_wait_for(None)) == 7
    assert run_until_signal(_wait_for(signal.SIGTERM)) == 143
    assert run_until_signal(_wait_for(signal.SIGINT)) == 130
    # the handlers are gone afterwards: the defaults are back
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
