"""Flying the companion against the emulator: both as real processes on 127.0.0.1.

The emulator runs as ``python -m simlink`` (:class:`simlink.process.SimlinkProcess`), the
companion as ``python -m companion run``; they meet only on UDP (PX4 personality) or TCP
(ArduPilot). Every wait is bounded. Results carry both reports and the tlog directory.
"""

from __future__ import annotations

import json
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simlink.process import SimlinkProcess

ROOT = Path(__file__).resolve().parents[2]
UNIT_M = 1.0
"""Tests fly the paper's km cases at 1 m per unit: UAVs at 1.7 m/s, obstacles of radius 8 m
at 3 m/s; the emulator's ADS-B receiver hears 50 units around each vehicle."""
ADSB_RANGE_UNITS = 50.0
FLIGHT_TIMEOUT_S = 240.0


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@dataclass
class Flight:
    exit_code: int
    stdout: str
    stderr: str
    report: dict[str, Any]
    referee: dict[str, Any]
    tlog_dir: Path

    @property
    def vehicle(self) -> dict[str, Any]:
        return self.report["vehicles"][0]

    @property
    def judged(self) -> dict[str, Any]:
        return self.referee["vehicles"][0]


def link(autopilot: str) -> tuple[str, str]:
    """(the emulator's endpoint, the companion's URL) on a free loopback port."""
    if autopilot == "px4":
        port = free_port()
        return f"udpout://127.0.0.1:{port}", f"udpin://127.0.0.1:{port}"
    port = free_port(socket.SOCK_STREAM)
    return f"tcpin://127.0.0.1:{port}", f"tcpout://127.0.0.1:{port}"


def simlink_args(
    scenario: str, autopilot: str, speedup: float, report: Path, endpoints: list[str]
) -> list[str]:
    args = [
        "--scenario", scenario, "--autopilot", autopilot, "--vehicles", str(len(endpoints)),
        "--speedup", f"{speedup:g}", "--unit-m", f"{UNIT_M:g}",
        "--adsb-range-m", f"{ADSB_RANGE_UNITS * UNIT_M:g}", "--report", str(report),
    ]  # fmt: skip
    for i, ep in enumerate(endpoints):
        args += ["--endpoint", f"{i}={ep}"]
    return args


def companion_args(scenario: str, urls: list[str], out: Path, *extra: str) -> list[str]:
    args = [sys.executable, "-m", "companion", "run", "--scenario", scenario]
    for url in urls:
        args += ["--connect", url]
    args += [
        "--unit-m", f"{UNIT_M:g}", "--vehicles", str(len(urls)),
        "--report", str(out / "companion-report.json"), "--tlog", str(out / "tlogs"),
    ]  # fmt: skip
    return args + list(extra)


def fly(
    out: Path,
    *,
    scenario: str,
    autopilot: str,
    speedup: float,
    avoidance: bool = True,
    extra: tuple[str, ...] = (),
    vehicles: int = 1,
    simlink_extra: tuple[str, ...] = (),
) -> Flight:
    """``vehicles`` vehicles (one link each) fly ``scenario`` from start to landing; ``extra``
    goes to ``companion run``, ``simlink_extra`` to the emulator."""
    out.mkdir(parents=True, exist_ok=True)
    endpoints, urls = zip(*(link(autopilot) for _ in range(vehicles)), strict=True)
    referee_path = out / "simlink-report.json"
    flags = extra if avoidance else ("--no-avoidance", *extra)
    args = simlink_args(scenario, autopilot, speedup, referee_path, list(endpoints))
    with SimlinkProcess([*args, *simlink_extra], cwd=str(ROOT)):
        proc = subprocess.run(
            companion_args(scenario, list(urls), out, *flags),
            capture_output=True,
            text=True,
            timeout=FLIGHT_TIMEOUT_S,
            cwd=ROOT,
        )
    return Flight(
        proc.returncode,
        proc.stdout,
        proc.stderr,
        json.loads((out / "companion-report.json").read_text()),
        json.loads(referee_path.read_text()),
        out / "tlogs",
    )


def lines_within(stream, timeout_s: float) -> Iterator[str]:
    """The lines of a child's text ``stream`` (its stdout or stderr pipe) as they come, until
    ``timeout_s`` (wall) has passed or the stream ends."""
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(deadline - time.monotonic(), 0.0)):
                continue
            line = stream.readline()
            if not line:
                return
            yield line
    finally:
        sel.close()


def mavlogdump(path: Path, types: str) -> list[dict[str, Any]]:
    """The messages of ``types`` in a .tlog as pymavlink's ``mavlogdump.py --format json``
    prints them (``{"meta": {"type", "timestamp"}, "data": {...}}`` per line)."""
    tool = Path(sys.executable).parent / "mavlogdump.py"
    out = subprocess.run(
        [sys.executable, str(tool), "--format", "json", "--types", types, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
