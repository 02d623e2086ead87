"""The emulator: N vehicles of one personality on their own MAVLink endpoints, in one process.

Usage (in-process, e.g. from a test)::

    async with Emulator(EmulatorConfig(vehicles=1, speedup=20, unit_m=1.0,
                                       endpoints={0: ["udpout://127.0.0.1:40540"]})) as emu:
        ...  # connect a client to emu.vehicles[0].client_urls[0]
    report = emu.report()

Simulated time advances in fixed physics steps of ``physics_dt_s`` at ``speedup`` times real
time (or as fast as the machine allows); every random choice (packet loss) comes from one
``numpy.random.Generator`` seeded with ``seed``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import time
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mission.fleet import landing_points
from mission.scenario import Home, Scenario, load_scenario
from simlink.ardupilot import ArduPilotAutopilot
from simlink.autopilot import Autopilot
from simlink.flight import Contact
from simlink.kinematics import VehicleProfile
from simlink.mavlink_codec import MAVLinkMessage, Packer, mavlink
from simlink.mqtt import BrokerTarget, TruthPublisher
from simlink.mqtt import stop as stop_mqtt
from simlink.px4 import PX4Autopilot
from simlink.referee import Referee
from simlink.telemetry import Telemetry
from simlink.transport import EndpointSpec, Link, default_endpoints, make_link
from simlink.world import World

log = logging.getLogger(__name__)

PERSONALITIES: dict[str, type[Autopilot]] = {"px4": PX4Autopilot, "ardupilot": ArduPilotAutopilot}
TICK_S = 0.004
MAX_TICK_WORK_S = 0.03


@dataclass(frozen=True)
class EmulatorConfig:
    """Everything that defines an emulator run. Lengths in metres unless named ``_units``.

    ``endpoints`` maps an instance index (0-based; sysid = index + 1) to its endpoint URLs;
    instances not listed get the SITL defaults of :func:`simlink.transport.default_endpoints`.
    ``adsb_range_m`` and ``obstacle_distance_range_m`` default to 30 and 10 scenario units.
    A rate of 0 switches a sensor off.
    """

    scenario: str | Scenario = "paper:dynamic-1"
    vehicles: int | None = None
    autopilot: str = "px4"
    speedup: float = 1.0
    home: Home | None = None
    unit_m: float | None = None
    report_path: str | Path | None = None
    loss: float = 0.0
    seed: int = 0
    endpoints: Mapping[int, Sequence[str]] = field(default_factory=dict)
    physics_dt_s: float = 0.05
    max_wall_rate_hz: float = 30.0
    adsb_rate_hz: float = 2.0
    adsb_range_m: float | None = None
    adsb_out: bool = False
    """Every vehicle carries an ADS-B Out transponder: the others' receivers hear it (ICAO
    ``simlink.sensors.FLEET_ICAO_BASE + sysid``), as a real fleet's would."""
    obstacle_distance_rate_hz: float = 5.0
    obstacle_distance_range_m: float | None = None
    body_radius_m: float = 0.5
    transfer_timeout_s: float = 5.0
    track_interval_s: float = 0.5
    mqtt_url: str | None = None
    """Publish ground-truth obstacle tracks to this broker (see :mod:`simlink.mqtt`)."""
    mqtt_rate_hz: float = 5.0
    mqtt_ca_file: str | None = None
    mqtt_insecure: bool = False

    def __post_init__(self) -> None:
        if self.autopilot not in PERSONALITIES:
            raise ValueError(
                f"autopilot must be one of {sorted(PERSONALITIES)}, got {self.autopilot!r}"
            )
        if self.vehicles is not None and not 1 <= self.vehicles <= 250:
            raise ValueError(f"vehicles must be in 1..250, got {self.vehicles}")
        for name in (
            "speedup",
            "physics_dt_s",
            "max_wall_rate_hz",
            "body_radius_m",
            "transfer_timeout_s",
            "track_interval_s",
            "mqtt_rate_hz",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v}")
        if self.unit_m is not None and not (math.isfinite(self.unit_m) and self.unit_m > 0):
            raise ValueError(f"unit_m must be positive, got {self.unit_m}")
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f"loss must be in [0, 1), got {self.loss}")
        for name in ("adsb_rate_hz", "obstacle_distance_rate_hz"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must not be negative")
        for name in ("adsb_range_m", "obstacle_distance_range_m"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"{name} must be positive, got {v}")


@dataclass(frozen=True)
class VehicleInfo:
    """Where a vehicle can be reached: its endpoints and the URLs a client connects to."""

    sysid: int
    endpoints: tuple[str, ...]
    client_urls: tuple[str, ...]


class Emulator:
    """An async context manager that runs the emulator in the current event loop."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        scenario = (
            config.scenario
            if isinstance(config.scenario, Scenario)
            else load_scenario(config.scenario)
        )
        n = config.vehicles or scenario.uavs.count
        unit_m = config.unit_m if config.unit_m is not None else scenario.unit_m
        home = config.home or scenario.home
        profile = VehicleProfile.for_scenario(scenario, unit_m)
        self.world = World(scenario, unit_m=unit_m, home=home, vehicles=n, profile=profile)
        self.rng = np.random.default_rng(config.seed)
        cls = PERSONALITIES[config.autopilot]
        self.packers = [Packer(i + 1) for i in range(n)]
        self.autopilots: list[Autopilot] = [
            cls(
                world=self.world,
                index=i,
                sysid=i + 1,
                send=self._sender(i),
                transfer_timeout_s=config.transfer_timeout_s,
            )
            for i in range(n)
        ]
        for ap in self.autopilots:
            ap.wall_time = time.monotonic  # type: ignore[method-assign]
        u = unit_m
        self.telemetry = Telemetry(
            self.world,
            self.autopilots,
            max_wall_rate_hz=config.max_wall_rate_hz,
            adsb_interval_s=1.0 / config.adsb_rate_hz if config.adsb_rate_hz > 0 else -1.0,
            adsb_range_m=config.adsb_range_m or 30.0 * u,
            obstacle_distance_interval_s=(1.0 / config.obstacle_distance_rate_hz)
            if config.obstacle_distance_rate_hz > 0
            else None,
            obstacle_distance_range_m=min(config.obstacle_distance_range_m or 10.0 * u, 655.34),
            body_radius_m=config.body_radius_m,
            adsb_out=config.adsb_out,
        )
        goals = landing_points(self.world.scenario) * u
        self.referee = Referee(
            self.world,
            [ap.sysid for ap in self.autopilots],
            body_radius_m=config.body_radius_m,
            track_interval_s=config.track_interval_s,
            goal_points_m=goals,
            goal_radius_m=profile.acceptance_radius_m,
        )
        self.specs: list[list[EndpointSpec]] = []
        for i in range(n):
            urls = config.endpoints.get(i) or default_endpoints(config.autopilot, i)
            self.specs.append([EndpointSpec.parse(u_) for u_ in urls])
        self.links: list[list[Link]] = [[] for _ in range(n)]
        self._task: asyncio.Task[None] | None = None
        self._started_wall: float | None = None
        self._stopped_wall: float | None = None
        self.steps = 0
        self.dropped_packets = 0
        self.mqtt: TruthPublisher | None = None
        self._mqtt_task: asyncio.Task[None] | None = None
        if config.mqtt_url is not None:
            target = BrokerTarget.parse(
                config.mqtt_url, ca_file=config.mqtt_ca_file, insecure=config.mqtt_insecure
            )
            self.mqtt = TruthPublisher(
                self.world,
                target,
                rate_hz=config.mqtt_rate_hz,
                rng=np.random.default_rng([config.seed, 0x6D717474]),
                client_id=f"simlink-{os.getpid()}-{id(self) & 0xFFFF:04x}",
            )

    # -- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> Emulator:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        if self.mqtt is not None:
            await self.mqtt.check()
        try:
            for i, specs in enumerate(self.specs):
                for j, spec in enumerate(specs):
                    link = make_link(spec, j, self._receiver(i))
                    await link.start()
                    self.links[i].append(link)
        except Exception:
            self._close_links()
            raise
        self._started_wall = time.monotonic()
        self._task = asyncio.create_task(self._run(), name="simlink")
        if self.mqtt is not None:
            self._mqtt_task = asyncio.create_task(self.mqtt.run(), name="simlink mqtt")

    async def stop(self) -> None:
        if self._mqtt_task is not None:
            await stop_mqtt(self._mqtt_task)
            self._mqtt_task = None
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._stopped_wall = time.monotonic()
        self._close_links()
        if self.config.report_path is not None:
            self.write_report(self.config.report_path)

    def _close_links(self) -> None:
        for links in self.links:
            for link in links:
                link.close()

    @property
    def vehicles(self) -> list[VehicleInfo]:
        out = []
        for ap, specs, links in zip(self.autopilots, self.specs, self.links, strict=True):
            urls = []
            for spec, link in zip(specs, links, strict=False):
                if (
                    spec.scheme == "udpout"
                    and spec.local_port is None
                    and hasattr(link, "local_port")
                ):
                    spec = EndpointSpec(spec.scheme, spec.host, spec.port, link.local_port)  # type: ignore[attr-defined]
                urls.append(spec)
            out.append(
                VehicleInfo(ap.sysid, tuple(s.url for s in urls), tuple(s.client_url for s in urls))
            )
        return out

    @property
    def sim_time_s(self) -> float:
        return self.world.time_s

    @property
    def wall_time_s(self) -> float:
        if self._started_wall is None:
            return 0.0
        return (self._stopped_wall or time.monotonic()) - self._started_wall

    # -- report ------------------------------------------------------------------------------

    def report(self) -> dict[str, Any]:
        rep = self.referee.report([ap.reached_last_item for ap in self.autopilots])
        rep.update(
            {
                "autopilot": self.config.autopilot,
                "seed": self.config.seed,
                "speedup": self.config.speedup,
                "wall_time_s": round(self.wall_time_s, 3),
                "dropped_packets": self.dropped_packets,
                "bad_packets": sum(link.bad_packets for links in self.links for link in links),
            }
        )
        return rep

    def write_report(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_suffix(p.suffix + ".tmp")
        tmp.write_text(json.dumps(self.report(), indent=1))
        tmp.replace(p)
        return p

    # -- messaging ---------------------------------------------------------------------------

    def _lost(self) -> bool:
        return self.config.loss > 0 and self.rng.random() < self.config.loss

    def _sender(self, i: int):
        def send(msg: MAVLinkMessage, route: Hashable | None) -> None:
            if self._lost():
                self.dropped_packets += 1
                return
            data = self.packers[i].pack(msg)
            links = self.links[i]
            if route is None:
                for link in links:
                    link.broadcast(data)
            else:
                link_id, peer = route  # type: ignore[misc]
                if link_id < len(links):
                    links[link_id].send_to(peer, data)

        return send

    def _receiver(self, i: int):
        ap = self.autopilots[i]

        def receive(msgs: list[MAVLinkMessage], route: Hashable) -> None:
            for msg in msgs:
                log.debug("vehicle %d <- %s from %s", ap.sysid, msg.get_type(), route)
                if self._lost():
                    self.dropped_packets += 1
                    continue
                try:
                    ap.handle(msg, route)
                except Exception:
                    log.exception("vehicle %d: error handling %s", ap.sysid, msg.get_type())

        return receive

    # -- simulation loop ---------------------------------------------------------------------

    def step(self) -> None:
        """One physics step of ``physics_dt_s`` simulated seconds (also usable without the loop)."""
        dt = self.config.physics_dt_s
        w = self.world
        ev = w.step(dt)
        self.steps += 1
        for i in np.flatnonzero(ev.any).tolist():
            ap = self.autopilots[i]
            try:
                if ev.contact[i] and ap.on_contact() is Contact.CRASH:
                    self.referee.record_crash(i)
                if ev.arrived[i]:
                    ap.on_arrival()
                if ev.timer_due[i]:
                    ap.on_timers()
            except Exception:
                log.exception("vehicle %d: error in event handling", ap.sysid)
        airborne = ~w.landed
        collisions = self.referee.sample(dt, airborne, airborne & ~w.in_transition)
        for i, kind, other in collisions:
            what = f"{kind} {other}" if other is not None else kind
            self.autopilots[i].say(mavlink.MAV_SEVERITY_CRITICAL, f"Collision: {what}")

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        dt = self.config.physics_dt_s
        speedup = self.config.speedup
        last = loop.time()
        debt = 0.0
        while True:
            await asyncio.sleep(TICK_S)
            now = loop.time()
            debt += (now - last) * speedup
            last = now
            deadline = time.monotonic() + MAX_TICK_WORK_S
            while debt >= dt:
                self.step()
                debt -= dt
                if time.monotonic() > deadline:
                    debt = 0.0  # cannot keep up: run slower than requested instead of bursting
                    break
            wall = time.monotonic()
            for ap in self.autopilots:
                if ap.protocol.uploading:
                    for msg, route in ap.protocol.poll(wall):
                        ap.send(msg, route)
            for i, msgs in self.telemetry.due(wall):
                send = self.autopilots[i].send
                for m in msgs:
                    send(m)
