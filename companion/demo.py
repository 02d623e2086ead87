"""``companion demo``: the whole loop on one machine with nothing else installed.

Starts the built-in emulator as a subprocess (``python -m simlink``: the companion never imports
it), waits for its ``SIMLINK READY {json}`` line, flies the fleet against it over UDP loopback
with :func:`companion.fleet_run.run_fleet`, stops the emulator (SIGTERM: it writes its referee
report), and writes into ``--out``:

- ``companion-report.json``: the companion's flight report (:mod:`companion.flight_log`);
- ``simlink-report.json``: the emulator's referee report (collisions, distances, goals);
- ``tlogs/vehicle-<sysid>.tlog``: every vehicle's MAVLink traffic;
- ``flight.png``: planned (dashed) versus flown (solid) tracks over the terrain and threat zones,
  avoidance episodes in red, the obstacles' tracks dotted, referee collisions as crosses;
- ``simlink.log``: the emulator's stderr.

Defaults (``DEMO_*``): PX4 personality, ``paper:dynamic-1``, 6 vehicles, ``--unit-m 5`` (the
150 x 100 x 20 km case flown as 750 x 500 x 100 m: cruise 8.5 m/s, obstacles of radius 40 m at
15 m/s) at ``--speedup 4``. Exit 0 when every vehicle reached its goal and the referee saw no
collision, 5 otherwise (other codes as ``companion run``).
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import json
import os
import random
import signal
import socket
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.fleet_run import EXIT_NOT_REACHED, EXIT_OK, RunConfig, run_fleet
from companion.mission_commands import EXIT_TIMEOUT
from mission.cli import CommandError
from mission.scenario import load_scenario

READY_PREFIX = "SIMLINK READY "
DEMO_SCENARIO = "paper:dynamic-1"
DEMO_VEHICLES = 6
DEMO_UNIT_M = 5.0
DEMO_SPEEDUP = 4.0
ADSB_RANGE_UNITS = 50.0
"""The emulated ADS-B receiver's range (units): beyond the supervisor's 40-unit sensor range
plus the obstacle radius, so that every obstacle the BINN may see is reported."""


@dataclass(frozen=True)
class DemoConfig:
    out: Path
    scenario: str = DEMO_SCENARIO
    vehicles: int = DEMO_VEHICLES
    autopilot: str = "px4"
    unit_m: float = DEMO_UNIT_M
    speedup: float = DEMO_SPEEDUP
    seed: int = 1
    algorithm: str = "hho-pd"
    iterations: int | None = None
    avoidance: bool = True
    plots: bool = True
    ready_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if self.vehicles < 1:
            raise ValueError(f"--vehicles must be at least 1, got {self.vehicles}")
        for name in ("unit_m", "speedup"):
            if not getattr(self, name) > 0:
                raise ValueError(f"--{name.replace('_', '-')} must be positive")
        if self.autopilot not in ("px4", "ardupilot"):
            raise ValueError(f"--autopilot must be px4 or ardupilot, got {self.autopilot!r}")


EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
"""Where Linux keeps the range it draws ephemeral (client) ports from."""


def ephemeral_port_range() -> tuple[int, int]:
    """The kernel's ephemeral port range, inclusive (Linux's default where it cannot be read)."""
    try:
        low, high = (int(v) for v in EPHEMERAL_RANGE_FILE.read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999


def free_udp_ports(count: int, *, rng: random.Random | None = None) -> list[int]:
    """``count`` distinct UDP ports free on 127.0.0.1 right now, below the ephemeral range.

    The companion binds them a moment after the emulator has opened its own client sockets;
    a port from the ephemeral range could meanwhile be handed to one of those (seen once in
    about 200 demo runs: "cannot bind UDP port: Address already in use")."""
    rng = rng or random.Random()
    low, _ = ephemeral_port_range()
    pool = range(10000, low) if low > 10000 + 4 * count else range(1024, 65536)
    socks: list[socket.socket] = []
    try:
        for port in rng.sample(pool, min(len(pool), 50 * count)):
            if len(socks) == count:
                break
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                s.close()
                continue
            socks.append(s)
        if len(socks) < count:
            raise OSError(f"found only {len(socks)} of {count} free UDP ports on 127.0.0.1")
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def simlink_command(config: DemoConfig, ports: list[int], report: Path) -> list[str]:
    """The emulator's command line for the demo."""
    args = [
        sys.executable,
        "-m",
        "simlink",
        "--scenario",
        config.scenario,
        "--vehicles",
        str(config.vehicles),
        "--autopilot",
        config.autopilot,
        "--speedup",
        f"{config.speedup:g}",
        "--unit-m",
        f"{config.unit_m:g}",
        "--adsb-range-m",
        f"{ADSB_RANGE_UNITS * config.unit_m:g}",
        "--report",
        str(report),
    ]
    for i, port in enumerate(ports):
        if config.autopilot == "px4":
            args += ["--endpoint", f"{i}=udpout://127.0.0.1:{port}"]
        else:
            args += ["--endpoint", f"{i}=tcpin://127.0.0.1:{port}"]
    return args


def _child_env() -> dict[str, str]:
    """The environment for ``python -m simlink``: the directory holding the ``simlink``
    package goes first on PYTHONPATH (found without importing it)."""
    env = dict(os.environ)
    spec = importlib.util.find_spec("simlink")
    if spec is None or spec.origin is None:
        raise CommandError("the emulator (package simlink) is not installed", EXIT_TIMEOUT)
    root = str(Path(spec.origin).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


async def _read_ready(proc: asyncio.subprocess.Process, timeout_s: float) -> dict[str, Any]:
    assert proc.stdout is not None
    async with asyncio.timeout(timeout_s):
        while True:
            line = await proc.stdout.readline()
            if not line:
                raise CommandError("the emulator exited before it was ready", EXIT_TIMEOUT)
            text = line.decode(errors="replace")
            if text.startswith(READY_PREFIX):
                return json.loads(text[len(READY_PREFIX) :])


async def _drain(stream: asyncio.StreamReader | None, sink: Path | None) -> None:
    if stream is None:
        return
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(sink.open("ab")) if sink is not None else None
        while chunk := await stream.read(65536):
            if f is not None:
                f.write(chunk)


async def _stop(proc: asyncio.subprocess.Process, timeout_s: float = 20.0) -> None:
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGTERM)
    try:
        await asyncio.wait_for(proc.wait(), timeout_s)
    except TimeoutError:
        with contextlib.suppress(ProcessLookupError):
            proc.kill()
        await proc.wait()


async def run_demo(
    config: DemoConfig,
    *,
    say: Callable[[str], None],
    signals: list[int] | None = None,
) -> int:
    """Run the demo (module docstring); returns the exit code."""
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    simlink_report = out / "simlink-report.json"
    companion_report = out / "companion-report.json"
    for stale in (simlink_report, companion_report):
        stale.unlink(missing_ok=True)
    ports = free_udp_ports(config.vehicles)
    cmd = simlink_command(config, ports, simlink_report)
    (out / "simlink.log").write_bytes(b"")
    proc = await asyncio.create_subprocess_exec(
        *cmd,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
        env=_child_env(),
        start_new_session=True,
    )
    drains = [asyncio.ensure_future(_drain(proc.stderr, out / "simlink.log"))]
    try:
        try:
            ready = await _read_ready(proc, config.ready_timeout_s)
        except TimeoutError:
            raise CommandError(
                f"the emulator did not become ready within {config.ready_timeout_s:g} s",
                EXIT_TIMEOUT,
            ) from None
        drains.append(asyncio.ensure_future(_drain(proc.stdout, None)))
        urls = tuple(v["client_urls"][0] for v in ready["vehicles"])
        say(
            f"companion demo: simlink ({config.autopilot}, {config.scenario}, {config.vehicles} "
            f"vehicles, speed-up {config.speedup:g}, {config.unit_m:g} m per unit) is up"
        )
        run = RunConfig(
            connect=urls,
            scenario=config.scenario,
            algorithm=config.algorithm,
            seed=config.seed,
            iterations=config.iterations,
            unit_m=config.unit_m,
            vehicles=config.vehicles,
            avoidance=config.avoidance,
            report=companion_report,
            tlog_dir=out / "tlogs",
            extra_meta={"demo": {"speedup": config.speedup, "autopilot": config.autopilot}},
        )
        code = await run_fleet(run, say=say, signals=signals)
    finally:
        await asyncio.shield(_stop(proc))
        for d in drains:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(d, 5.0)
    referee = json.loads(simlink_report.read_text()) if simlink_report.exists() else None
    report = json.loads(companion_report.read_text()) if companion_report.exists() else None
    collisions = _referee_summary(referee, say)
    if config.plots and report is not None:
        from companion.flight_plot import plot_companion_flight

        png = out / "flight.png"
        plot_companion_flight(report, load_scenario(config.scenario), png, referee=referee)
        say(f"companion demo: plot {png}")
    say(f"companion demo: reports in {out}")
    if code == EXIT_OK and collisions:
        return EXIT_NOT_REACHED
    return code


def _referee_summary(referee: dict[str, Any] | None, say: Callable[[str], None]) -> int:
    if referee is None:
        say("companion demo: the emulator wrote no referee report")
        return 0
    total = 0
    for v in referee.get("vehicles", []):
        hits = v.get("collisions", [])
        total += len(hits)
        obst = v.get("min_obstacle_distance_m")
        other = v.get("min_vehicle_distance_m")
        say(
            f"referee: vehicle {v['sysid']}: reached goal {v.get('reached_goal')}, "
            f"{len(hits)} collision(s), closest obstacle "
            f"{'-' if obst is None else f'{obst:.1f} m'}, closest vehicle "
            f"{'-' if other is None else f'{other:.1f} m'}"
        )
    return total
