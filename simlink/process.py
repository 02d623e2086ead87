"""Run ``python -m simlink`` as a subprocess and wait until its endpoints are bound.

For tests and tools in this repository (the companion cannot import simlink; it starts the
same command itself and reads the same ``SIMLINK READY {json}`` line)::

    with SimlinkProcess(["--vehicles", "1", "--endpoint", "0=udpout://127.0.0.1:40540"]) as sim:
        url = sim.vehicles[0]["client_urls"][0]
        ...
    print(sim.returncode)
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

from simlink.cli import READY_PREFIX


class SimlinkStartError(RuntimeError):
    """The subprocess exited or stayed silent before printing its ready line."""


class SimlinkProcess:
    """A ``python -m simlink`` child process; a context manager that stops it with SIGTERM."""

    def __init__(
        self, args: Sequence[str], *, ready_timeout_s: float = 30.0, cwd: str | None = None
    ) -> None:
        self.args = list(args)
        self.ready_timeout_s = ready_timeout_s
        self.cwd = cwd
        self.proc: subprocess.Popen[str] | None = None
        self.ready: dict[str, Any] = {}
        self.stderr = ""
        self.returncode: int | None = None

    @property
    def vehicles(self) -> list[dict[str, Any]]:
        return self.ready.get("vehicles", [])

    def start(self) -> SimlinkProcess:
        env = dict(os.environ)
        env.setdefault("PYTHONUNBUFFERED", "1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "simlink", *self.args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=self.cwd,
            env=env,
        )
        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(deadline - time.monotonic(), 0.0)):
                continue
            line = self.proc.stdout.readline()
            if not line:
                break
            if line.startswith(READY_PREFIX):
                self.ready = json.loads(line[len(READY_PREFIX) :])
                sel.close()
                return self
        sel.close()
        self.stop()
        raise SimlinkStartError(
            f"simlink did not become ready (exit {self.returncode}): {self.stderr.strip()}"
        )

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int | None:
        if self.proc is None:
            return self.returncode
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            _, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        self.stderr += err or ""
        self.returncode = self.proc.returncode
        self.proc = None
        return self.returncode

    def __enter__(self) -> SimlinkProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
