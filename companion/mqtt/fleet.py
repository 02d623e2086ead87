"""Fleet state: this companion's vehicles on the broker, for the other companions to avoid.

::

    publisher = FleetPublisher(conn, companion_id="c1", session=session, frame=frame)
    async with conn, publisher:
        publisher.update(VehicleState("uav1", position, velocity, radius, trajectory))

Every ``1 / rate_hz`` seconds (default 5 Hz) each vehicle's latest state goes to
``P/fleet/{companion}/{vehicle}`` (QoS 0, not retained) in the ``wgs84`` frame, so that companions
with different scenario origins still agree: position, velocity, keep-out radius, ``ttl_s``, and
the remaining planned trajectory (at most ``max_points`` points within ``horizon_s``, evenly
thinned). A vehicle whose state was not updated within ``ttl_s`` is no longer published (it goes
stale at the receivers instead of standing frozen). ``P/status/{companion}`` is retained: online
after every (re)connection, offline on a clean exit, and offline as the connection's last will.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from companion.mqtt.connection import BrokerConnection, WillMessage, stop_task
from companion.mqtt.schema import MAX_PRIORITY, NAME, TopicLayout, encode_fleet, encode_status
from companion.mqtt.tracks import Frame
from mission.geo import enu_to_geodetic

log = logging.getLogger("companion.mqtt")
Vec3 = tuple[float, float, float]
_NO_PLAN = np.zeros((0, 4))
_NO_PLAN.flags.writeable = False


@dataclass(frozen=True)
class VehicleState:
    """One vehicle as its companion sees it, in the planning frame (ENU, scenario units).

    ``radius``: the keep-out radius others must respect (units). ``trajectory``: ``(N, 4)``
    rows ``[dt_s, x, y, z]``, the remaining planned path, ``dt_s`` seconds from now (>= 0,
    increasing). ``priority``: optional right-of-way rank (lower goes first; the companion
    sends its planned UAV number). ``flown_velocity`` (units/s): the velocity the vehicle
    reports, given while ``velocity`` is its intention (it avoids). ``icao``: its ADS-B Out
    address, when known.
    """

    vehicle_id: str
    position: Vec3
    velocity: Vec3
    radius: float
    trajectory: np.ndarray = field(default_factory=lambda: _NO_PLAN, compare=False, repr=False)
    priority: int | None = None
    flown_velocity: Vec3 | None = None
    icao: int | None = None

    def __post_init__(self) -> None:
        if not NAME.fullmatch(self.vehicle_id):
            raise ValueError(
                f"VehicleState.vehicle_id must be 1-32 of [A-Za-z0-9_.-], got {self.vehicle_id!r}"
            )
        for name in ("position", "velocity", "flown_velocity"):
            v = getattr(self, name)
            if v is None and name == "flown_velocity":
                continue
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ValueError(f"VehicleState.{name} must be 3 finite numbers, got {v!r}")
        if not (math.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"VehicleState.radius must be positive, got {self.radius!r}")
        if self.icao is not None and not 0 < self.icao <= 0xFFFFFF:
            raise ValueError(f"VehicleState.icao must be a 24-bit address, got {self.icao!r}")
        t = np.asarray(self.trajectory, dtype=float)
        if t.ndim != 2 or t.shape[1] != 4 or not np.isfinite(t).all():
            raise ValueError(
                f"VehicleState.trajectory must be a finite (N, 4) array, got shape {t.shape}"
            )
        if len(t) and (t[0, 0] < 0 or np.any(np.diff(t[:, 0]) <= 0)):
            raise ValueError("VehicleState.trajectory dt_s must start >= 0 and increase")
        if self.priority is not None and not (
            isinstance(self.priority, int) and not isinstance(self.priority, bool)
            and 0 <= self.priority <= MAX_PRIORITY
        ):  # fmt: skip
            raise ValueError(
                f"VehicleState.priority must be an int in 0..{MAX_PRIORITY}, got {self.priority!r}"
            )
        object.__setattr__(self, "trajectory", t)


def status_will(prefix: str, companion_id: str, session: str) -> WillMessage:
    """The last will that marks ``companion_id`` offline (give it to the connection)."""
    payload = encode_status(companion=companion_id, online=False, session=session, time_unix=0.0)
    return WillMessage(TopicLayout(prefix).status(companion_id), payload, qos=1, retain=True)


def thin_trajectory(trajectory: np.ndarray, *, max_points: int, horizon_s: float) -> np.ndarray:
    """The rows within ``horizon_s``, evenly thinned to at most ``max_points`` (first and last
    kept)."""
    rows = trajectory[trajectory[:, 0] <= horizon_s]
    if len(rows) <= max_points:
        return rows
    keep = np.unique(np.round(np.linspace(0, len(rows) - 1, max_points)).astype(int))
    return rows[keep]


class FleetPublisher:
    """Publishes :class:`VehicleState` updates (see the module docstring).

    ``states``: optional callable asked for the current states at every tick, just before
    publishing (a companion in flight passes one, so each message is as fresh as the tick); it
    replaces what :meth:`update` recorded, so a vehicle it leaves out is not published again
    and goes stale at the receivers at once.
    """

    def __init__(
        self,
        connection: BrokerConnection,
        *,
        companion_id: str,
        session: str,
        frame: Frame,
        rate_hz: float = 5.0,
        ttl_s: float = 2.0,
        max_points: int = 64,
        horizon_s: float = 120.0,
        states: Callable[[], Iterable[VehicleState]] | None = None,
        wall_clock=time.time,
        monotonic=time.monotonic,
    ) -> None:
        if not NAME.fullmatch(companion_id):
            raise ValueError(f"companion_id must be 1-32 of [A-Za-z0-9_.-], got {companion_id!r}")
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 100):
            raise ValueError(f"rate_hz must be in (0, 100], got {rate_hz!r}")
        if not (math.isfinite(ttl_s) and 0 < ttl_s <= 60):
            raise ValueError(f"ttl_s must be in (0, 60], got {ttl_s!r}")
        if not (isinstance(max_points, int) and 1 <= max_points <= 256):
            raise ValueError(f"max_points must be in 1..256, got {max_points!r}")
        if not (math.isfinite(horizon_s) and horizon_s > 0):
            raise ValueError(f"horizon_s must be positive, got {horizon_s!r}")
        self.connection = connection
        self.companion_id = companion_id
        self.session = session
        self.frame = frame
        self.rate_hz = rate_hz
        self.ttl_s = ttl_s
        self.max_points = max_points
        self.horizon_s = horizon_s
        self.layout = TopicLayout(connection.settings.prefix)
        self.published = 0
        self.dropped = 0
        self._provider = states
        self._provider_failed = False
        self._wall = wall_clock
        self._mono = monotonic
        self._states: dict[str, tuple[VehicleState, float, float]] = {}
        self._stack: contextlib.AsyncExitStack | None = None
        self._online_for = -1
        """``connection.stats.connects`` when we last said we are online."""
        connection.add_connect_hook(self._announce_online)

    def update(self, state: VehicleState) -> None:
        """Record a vehicle's latest state (published at the next tick)."""
        self._states[state.vehicle_id] = (state, self._wall(), self._mono())

    def remove(self, vehicle_id: str) -> None:
        self._states.pop(vehicle_id, None)

    def payload(self, state: VehicleState, time_unix: float) -> bytes:
        """The wire message for ``state`` observed at ``time_unix``."""
        f = self.frame
        plan = thin_trajectory(
            state.trajectory, max_points=self.max_points, horizon_s=self.horizon_s
        )
        points = np.vstack([np.asarray(state.position, dtype=float)[None, :], plan[:, 1:]])
        lla = enu_to_geodetic(points, f.home, f.unit_m)
        rows = np.column_stack([plan[:, 0], lla[1:]])
        return encode_fleet(
            companion=self.companion_id,
            vehicle=state.vehicle_id,
            time_unix=time_unix,
            frame="wgs84",
            position=lla[0],
            velocity_m_s=np.asarray(state.velocity, dtype=float) * f.unit_m,
            radius_m=state.radius * f.unit_m,
            ttl_s=self.ttl_s,
            trajectory=rows.tolist(),
            priority=state.priority,
            flown_velocity_m_s=None
            if state.flown_velocity is None
            else np.asarray(state.flown_velocity, dtype=float) * f.unit_m,
            icao=state.icao,
        )

    async def publish_once(self) -> int:
        """Publish every fresh vehicle state once (after asking ``states``, if given); returns
        how many went out."""
        if self._provider is not None:
            try:
                fresh = list(self._provider())
                self._states.clear()  # a vehicle it no longer gives is not published again
                for state in fresh:
                    self.update(state)
            except Exception:
                if not self._provider_failed:
                    self._provider_failed = True
                    log.exception(
                        "MQTT fleet: the states callback failed (further failures are silent)"
                    )
        now = self._mono()
        sent = 0
        for vehicle_id, (state, stamp_unix, stamp_mono) in list(self._states.items()):
            if now - stamp_mono > self.ttl_s:
                continue
            ok = await self.connection.publish(
                self.layout.fleet(self.companion_id, vehicle_id), self.payload(state, stamp_unix)
            )
            sent += ok
            self.published += ok
            self.dropped += not ok
        return sent

    async def _announce_online(self) -> None:
        self._online_for = self.connection.stats.connects
        payload = encode_status(
            companion=self.companion_id, online=True, session=self.session, time_unix=self._wall()
        )
        await self.connection.publish(
            self.layout.status(self.companion_id), payload, qos=1, retain=True
        )

    async def _loop(self) -> None:
        period = 1.0 / self.rate_hz
        next_tick = self._mono()
        while True:
            await self.publish_once()
            next_tick += period
            delay = next_tick - self._mono()
            if delay < 0:  # fell behind: skip the missed ticks rather than bursting
                next_tick = self._mono()
                delay = 0.0
            await asyncio.sleep(delay)

    async def __aenter__(self) -> FleetPublisher:
        if self._stack is not None:
            raise RuntimeError("FleetPublisher is not reentrant")
        stack = contextlib.AsyncExitStack()
        group = await stack.enter_async_context(asyncio.TaskGroup())
        self._task = group.create_task(self._loop(), name="mqtt fleet publisher")
        self._stack = stack
        if self.connection.connected and self._online_for != self.connection.stats.connects:
            await self._announce_online()
        return self

    async def __aexit__(self, *exc_info: object) -> bool | None:
        stack, self._stack = self._stack, None
        if stack is None:
            return None
        try:
            await stop_task(self._task)
            # The owner's exception is not handed to our TaskGroup (its tasks are stopped
            # already): a TaskGroup would wrap it in an ExceptionGroup.
            await stack.__aexit__(None, None, None)
            return None
        finally:
            payload = encode_status(
                companion=self.companion_id,
                online=False,
                session=self.session,
                time_unix=self._wall(),
            )
            await self.connection.publish(
                self.layout.status(self.companion_id), payload, qos=1, retain=True
            )
