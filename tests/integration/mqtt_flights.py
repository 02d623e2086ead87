"""Flights whose obstacles and fleet state travel through a real Mosquitto broker.

The emulator (``python -m simlink --mqtt URL``, ADS-B and the range sensor off) publishes its
ground-truth obstacles to the broker; one or more ``python -m companion run --mqtt URL``
processes fly its vehicles, each over its own UDP links. Every process is real, every wait is
bounded, everything is on 127.0.0.1. :class:`CompanionProcess` lets a test act while a
companion flies (restart the broker, publish bad payloads) once it has printed a given line.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from simlink.process import SimlinkProcess
from tests.integration.flights import ROOT, free_port

MISSIONS_STARTED = "companion: missions started"
COMPANION_TIMEOUT_S = 150.0


def simlink_mqtt_args(
    *,
    scenario: str,
    vehicles: int,
    speedup: float,
    unit_m: float,
    report: Path,
    endpoints: Sequence[str],
    mqtt_url: str | None,
    mqtt_rate_hz: float = 10.0,
    adsb_range_m: float | None = None,
) -> list[str]:
    """The emulator with OBSTACLE_DISTANCE off and ADS-B off too unless ``adsb_range_m`` is
    given: obstacles only over ``mqtt_url``."""
    adsb = ["--adsb-rate-hz", "0"]
    if adsb_range_m is not None:
        adsb = ["--adsb-rate-hz", "2", "--adsb-range-m", f"{adsb_range_m:g}"]
    args = [
        "--scenario", scenario, "--vehicles", str(vehicles), "--speedup", f"{speedup:g}",
        "--unit-m", f"{unit_m:g}", "--report", str(report),
        *adsb, "--obstacle-distance-rate-hz", "0",
    ]  # fmt: skip
    if mqtt_url is not None:
        args += ["--mqtt", mqtt_url, "--mqtt-rate-hz", f"{mqtt_rate_hz:g}"]
    for i, ep in enumerate(endpoints):
        args += ["--endpoint", f"{i}={ep}"]
    return args


class CompanionProcess:
    """``python -m companion run ARGS`` with its stdout read line by line in a thread."""

    def __init__(self, args: Sequence[str], out: Path) -> None:
        self.args = [sys.executable, "-m", "companion", "run", *args]
        self.out = out
        self.lines: list[str] = []
        self._new_line = threading.Condition()
        self._stderr_path = out / "companion.stderr"
        self.proc: subprocess.Popen[str] | None = None
        self.returncode: int | None = None

    def start(self) -> CompanionProcess:
        self.out.mkdir(parents=True, exist_ok=True)
        self._stderr = self._stderr_path.open("w")
        self.proc = subprocess.Popen(
            self.args,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
            cwd=ROOT,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._new_line:
                self.lines.append(line.rstrip("\n"))
                self._new_line.notify_all()
        with self._new_line:
            self._new_line.notify_all()

    def wait_for(self, prefix: str, timeout_s: float) -> str:
        """The first stdout line starting with ``prefix``; AssertionError after ``timeout_s``
        or when the process ends without it."""
        deadline = time.monotonic() + timeout_s
        with self._new_line:
            while True:
                found = next((ln for ln in self.lines if ln.startswith(prefix)), None)
                if found is not None:
                    return found
                assert self.proc is not None
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    raise AssertionError(
                        f"no line {prefix!r} from the companion within {timeout_s} s: "
                        f"{self.stdout[-2000:]}{self.stderr[-2000:]}"
                    )
                self._new_line.wait(min(left, 0.2))

    def wait(self, timeout_s: float = COMPANION_TIMEOUT_S) -> int:
        assert self.proc is not None
        try:
            self.returncode = self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.returncode = self.proc.wait(timeout=10)
            raise
        finally:
            self._reader.join(timeout=10)
            self._stderr.close()
        return self.returncode

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        if not self._stderr.closed:
            self._reader.join(timeout=10)
            self._stderr.close()

    @property
    def stdout(self) -> str:
        return "\n".join(self.lines)

    @property
    def stderr(self) -> str:
        return self._stderr_path.read_text() if self._stderr_path.exists() else ""

    @property
    def report(self) -> dict[str, Any]:
        return json.loads((self.out / "companion-report.json").read_text())


def companion_run_args(
    *,
    scenario: str,
    urls: Sequence[str],
    out: Path,
    unit_m: float,
    mqtt_url: str | None,
    extra: Sequence[str] = (),
) -> list[str]:
    args = ["--scenario", scenario, "--unit-m", f"{unit_m:g}"]
    for url in urls:
        args += ["--connect", url]
    args += ["--report", str(out / "companion-report.json")]
    if mqtt_url is not None:
        args += ["--mqtt", mqtt_url]
    return args + list(extra)


@dataclass
class BrokerFlight:
    """The companions (finished) and the emulator's referee report."""

    companions: list[CompanionProcess]
    referee: dict[str, Any]
    simlink_stderr: str
    extra: dict[str, Any] = field(default_factory=dict)


def fly_over_broker(
    out: Path,
    *,
    scenario: str,
    mqtt_url: str,
    speedup: float,
    unit_m: float,
    companions: Sequence[tuple[Sequence[int], Sequence[str]]],
    simlink_mqtt_url: str | None = None,
    during: Callable[[list[CompanionProcess]], dict[str, Any] | None] | None = None,
    timeout_s: float = COMPANION_TIMEOUT_S,
    adsb_range_m: float | None = None,
) -> BrokerFlight:
    """Start the emulator with ``sum(len(vehicles))`` PX4 vehicles publishing its obstacles to
    ``simlink_mqtt_url`` (default ``mqtt_url``), then one companion per ``(vehicle indices,
    extra args)``, each on its own vehicles' links; ``during(companions)`` runs once they all
    started; returns when every companion exited (the emulator is stopped after them).
    ``adsb_range_m``: also broadcast ADS-B (off by default)."""
    count = sum(len(v) for v, _ in companions)
    ports = [free_port() for _ in range(count)]
    referee_path = out / "simlink-report.json"
    out.mkdir(parents=True, exist_ok=True)
    sim_args = simlink_mqtt_args(
        scenario=scenario,
        vehicles=count,
        speedup=speedup,
        unit_m=unit_m,
        report=referee_path,
        endpoints=[f"udpout://127.0.0.1:{p}" for p in ports],
        mqtt_url=simlink_mqtt_url or mqtt_url,
        adsb_range_m=adsb_range_m,
    )
    procs: list[CompanionProcess] = []
    extra: dict[str, Any] = {}
    with SimlinkProcess(sim_args, cwd=str(ROOT)) as sim:
        try:
            for k, (indices, args) in enumerate(companions):
                sub = out / f"companion-{k + 1}"
                urls = [f"udpin://127.0.0.1:{ports[i]}" for i in indices]
                run_args = companion_run_args(
                    scenario=scenario, urls=urls, out=sub, unit_m=unit_m, mqtt_url=mqtt_url,
                    extra=["--vehicles", str(len(indices)), *args],
                )  # fmt: skip
                procs.append(CompanionProcess(run_args, sub).start())
            if during is not None:
                extra = during(procs) or {}
            deadline = time.monotonic() + timeout_s
            for p in procs:
                p.wait(max(deadline - time.monotonic(), 1.0))
        finally:
            for p in procs:
                p.stop()
    return BrokerFlight(procs, json.loads(referee_path.read_text()), sim.stderr, extra)
