"""The avoidance supervisor of one vehicle on a MAVLink connection: take-over, setpoint stream,
hand-back.

:class:`VehicleAvoidance` acts on the :class:`~companion.avoidance.Decision` of its
:class:`~companion.avoidance.AvoidanceSupervisor`:

- ``START``: the first setpoint is sent at once (in the same event-loop turn as the report that
  revealed the threat: that is the reaction latency ``bench/bench_reaction.py`` measures), then a
  task streams setpoints every ``1 / setpoint_rate_hz`` vehicle seconds, running the BINN update
  whenever it is due, and another one switches the vehicle to external control after
  ``prestream_s`` vehicle seconds of setpoints (PX4 OFFBOARD, which refuses the switch without a
  stream; ArduPilot GUIDED).
- ``END``: the current mission item becomes the one of the resume vertex
  (``MISSION_SET_CURRENT``), then the mission mode (PX4 MISSION, ArduPilot AUTO) is commanded; the
  stream continues along the route until the autopilot ACKs the command as ACCEPTED, which is when
  it has switched. The supervisor follows (and watches for threats) again from that ACK, not from
  the next HEARTBEAT, which only shows the mode up to a second later; that HEARTBEAT is still
  awaited, and its absence noted in the episode.

While it avoids, the vehicle's HEARTBEATs are watched (:meth:`VehicleAvoidance.on_heartbeat`):
once one has shown the external-control mode, a later one showing another mode means control
was taken away. The hold mode (PX4 Hold, ArduPilot LOITER) is where an autopilot's failsafe
puts a vehicle whose setpoints stopped coming for a moment (PX4's COM_OF_LOSS_T: a stalled
event loop or a lossy link is enough); the stream goes on, so control is taken back, at most
``retakes`` times per episode. Any other mode is somebody else's choice (a pilot's, an RTL or
land failsafe): the episode ends without a hand-back and the vehicle is left alone -- no new
take-over -- until a HEARTBEAT shows it in its mission mode again. Both are noted in the
episode.

Mode switches of one vehicle never overlap (a lock). A refused or unanswered switch is retried
(``mode_retries`` times, while still relevant) and noted in the episode. Waits are in vehicle
time through :class:`~companion.vehicle_clock.VehicleClock`: at ``S`` times real time the stream
sends ``S`` times as many setpoints per wall second.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

import numpy as np

from companion.avoidance import AvoidanceSupervisor, Decision, Phase
from companion.connection import MavlinkConnection
from companion.local_frame import Linearization, LocalFrame
from companion.protocols.base import ProtocolError
from companion.protocols.command import CommandRefused, CommandSender
from companion.protocols.mission import MissionTransferError, SetCurrentItem
from companion.protocols.modes import (
    ROLE_MODES,
    mode_name,
    mode_shown,
    set_mode_command,
)
from companion.setpoints import position_target
from companion.vehicle import Vehicle
from companion.vehicle_clock import VehicleClock
from mission.binn import Obstacles

log = logging.getLogger(__name__)

RELINEARIZE_UNITS = 2.0
"""Setpoints farther than this (units) from the linearization point get a new one."""

ObstacleSource = Callable[[float], tuple[Obstacles, list[str], dict[int, np.ndarray | None]]]
"""``obstacles(now_s)``: what the vehicle must avoid now, a label per obstacle, and the known
future tracks of some of them (see :meth:`AvoidanceSupervisor.check`)."""


class VehicleAvoidance:
    """Runs ``supervisor``'s decisions against ``vehicle`` on ``conn`` (module docstring).

    ``resume_seq(vertex)`` maps a route vertex to its mission sequence number on the wire;
    ``obstacles(now_s)`` gives the obstacles to avoid (tracks and the other vehicles);
    ``on_step(sysid, now_s)`` is called after every local step the supervisor chose.
    """

    def __init__(
        self,
        conn: MavlinkConnection,
        vehicle: Vehicle,
        supervisor: AvoidanceSupervisor,
        clock: VehicleClock,
        frame: LocalFrame,
        *,
        obstacles: ObstacleSource,
        resume_seq: Callable[[int], int],
        mode_retries: int = 3,
        retakes: int = 5,
        on_step: Callable[[int, float], None] | None = None,
    ) -> None:
        self.conn = conn
        self.vehicle = vehicle
        self.supervisor = supervisor
        self.clock = clock
        self.frame = frame
        self.obstacles = obstacles
        self.resume_seq = resume_seq
        self.mode_retries = mode_retries
        self.retakes = retakes
        self.on_step = on_step
        self.modes = ROLE_MODES[vehicle.autopilot]
        self._controlled = False
        """A HEARTBEAT has shown the external-control mode in the running episode."""
        self._retaken = 0
        """Take-backs after a failsafe hold in the running episode."""
        self.released = False
        """Control was taken away (not by a failsafe hold): no take-over until the vehicle is
        seen in its mission mode again."""
        self.setpoints_sent = 0
        self.first_setpoint_wall_s: list[float] = []
        """Wall time (``time.monotonic``) of each episode's first setpoint (for benchmarks)."""
        self._linear: Linearization | None = None
        self._mode_lock = asyncio.Lock()
        self._tasks: set[asyncio.Task] = set()

    @property
    def sysid(self) -> int:
        return self.vehicle.sysid

    # -- decisions ---------------------------------------------------------------------------

    def check(self, now_s: float) -> Decision:
        """Let the supervisor look at the newest information and act on its decision."""
        if self.supervisor.phase not in (Phase.FOLLOW, Phase.AVOIDING) or self.released:
            return Decision.NONE
        obstacles, labels, futures = self.obstacles(now_s)
        stepped = self.supervisor.last_step_s
        decision = self.supervisor.check(now_s, obstacles, labels, futures)
        self._act(decision, now_s)
        self._stepped(stepped, now_s)
        return decision

    def _stepped(self, before_s: float, now_s: float) -> None:
        """Tell ``on_step`` when the supervisor chose a step since ``last_step_s`` was
        ``before_s``."""
        sup = self.supervisor
        if self.on_step is not None and sup.last_step_s != before_s and sup.phase is Phase.AVOIDING:
            self.on_step(self.sysid, now_s)

    def _act(self, decision: Decision, now_s: float) -> None:
        if decision is Decision.START:
            episode = self.supervisor.episodes[-1]
            log.info(
                "vehicle %d: avoidance episode %d at t=%.2f s (%s)",
                self.sysid, episode.index, now_s, episode.reason,
            )  # fmt: skip
            self._controlled = False
            self._retaken = 0
            self._send_setpoint(now_s)
            self.first_setpoint_wall_s.append(self.clock.wall())
            self._spawn(self._stream(), "setpoints")
            self._spawn(self._take_over(), "take-over")
        elif decision is Decision.END:
            episode = self.supervisor.episodes[-1]
            log.info(
                "vehicle %d: episode %d ends at t=%.2f s (%s), resuming at route vertex %s",
                self.sysid, episode.index, now_s,
                "rejoined" if episode.rejoined else "not rejoined", episode.resume_vertex,
            )  # fmt: skip
            self._spawn(self._hand_back(), "hand-back")

    def _spawn(self, coro, what: str) -> None:
        task = asyncio.get_running_loop().create_task(coro, name=f"vehicle {self.sysid} {what}")
        self._tasks.add(task)
        task.add_done_callback(self._task_done)

    def _task_done(self, task: asyncio.Task) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("vehicle %d: %s failed: %r", self.sysid, task.get_name(), task.exception())

    # -- setpoints ---------------------------------------------------------------------------

    def _send_setpoint(self, now_s: float) -> None:
        point = self.supervisor.setpoint(now_s)
        if self._linear is None or self._linear.distance(point) > RELINEARIZE_UNITS:
            self._linear = self.frame.linearized(point)
        msg = position_target(
            point,
            self._linear,
            target_system=self.vehicle.sysid,
            target_component=self.vehicle.compid,
            time_s=now_s,
            velocity=self.supervisor.setpoint_velocity(now_s),
            unit_m=self.frame.unit_m,
        )
        self.conn.send(msg, self.vehicle)
        self.supervisor.record_setpoint(now_s, point)
        self.setpoints_sent += 1

    async def _stream(self) -> None:
        period = 1.0 / self.supervisor.params.setpoint_rate_hz
        next_s = self.clock.now() + period
        while self.supervisor.phase in (Phase.AVOIDING, Phase.RESUMING):
            await asyncio.sleep(self.clock.wall_delay(next_s - self.clock.now()))
            now = self.clock.now()
            if self.supervisor.phase is Phase.AVOIDING and now >= self.supervisor.next_update_s:
                obstacles, _, futures = self.obstacles(now)
                stepped = self.supervisor.last_step_s
                self._act(self.supervisor.update(now, obstacles, futures=futures), now)
                self._stepped(stepped, now)
            if self.supervisor.phase not in (Phase.AVOIDING, Phase.RESUMING):
                break
            self._send_setpoint(now)
            next_s += period
            if next_s < now - period:
                next_s = now + period  # fell behind by more than a slot: no burst of stale ones

    # -- the vehicle's mode --------------------------------------------------------------------

    def on_heartbeat(self, custom_mode: int, now_s: float) -> None:
        """Watch the mode a HEARTBEAT of the vehicle shows (module docstring): take control back
        from a failsafe hold, or let the vehicle go when somebody else took it."""
        shown = mode_name(self.vehicle.autopilot, custom_mode)
        if self.released:
            if shown == self.modes["mission"]:
                self.released = False
            return
        if self.supervisor.phase is not Phase.AVOIDING or self._mode_lock.locked():
            return
        takeover = self.modes["takeover"]
        if shown == takeover:
            self._controlled = True
            return
        if not self._controlled:
            return  # not switched yet (or a HEARTBEAT from before the switch)
        self._controlled = False
        episode = self.supervisor.episodes[-1]
        if shown == self.modes["hold"] and self._retaken < self.retakes:
            self._retaken += 1
            note = f"t={now_s:.2f}: the vehicle left {takeover} for {shown}; taking it back"
            log.warning("vehicle %d: %s", self.sysid, note)
            episode.notes.append(note)
            self._spawn(self._take_over(wait=False), "take-back")
            return
        note = f"t={now_s:.2f}: the vehicle left {takeover} for {shown}; left to it"
        log.warning("vehicle %d: %s", self.sysid, note)
        episode.notes.append(note)
        self.released = True
        self.supervisor.release(now_s)

    # -- mode switches -----------------------------------------------------------------------

    async def _sleep_vehicle(self, seconds: float) -> None:
        await asyncio.sleep(self.clock.wall_delay(seconds))

    async def _switch(self, mode: str, what: str) -> float | None:
        """Command ``mode`` and wait for a HEARTBEAT showing it. Returns the vehicle time of the
        ACK (when the autopilot switched; the HEARTBEAT comes up to a second later), None when
        the switch was refused or not confirmed (noted in the running episode)."""
        addr = self.conn.addressing(self.vehicle)
        try:
            command = set_mode_command(self.vehicle.autopilot, mode)
            await self.conn.run(CommandSender(command, addr), self.vehicle)
            accepted_s = self.clock.now()
            await self.conn.run(mode_shown(self.vehicle.autopilot, mode, addr), self.vehicle)
            return accepted_s
        except (CommandRefused, ProtocolError, MissionTransferError) as exc:
            episode = self.supervisor.episodes[-1] if self.supervisor.episodes else None
            note = f"{what}: {mode} failed ({exc})"
            log.warning("vehicle %d: %s", self.sysid, note)
            if episode is not None:
                episode.notes.append(note)
            return None

    async def _take_over(self, *, wait: bool = True) -> None:
        """Switch to external control, after ``prestream_s`` of setpoints when ``wait``."""
        if wait:
            await self._sleep_vehicle(self.supervisor.params.prestream_s)
        async with self._mode_lock:
            for _ in range(self.mode_retries + 1):
                if self.supervisor.phase is not Phase.AVOIDING:
                    return
                accepted_s = await self._switch(self.modes["takeover"], "take-over")
                if accepted_s is not None:
                    episode = self.supervisor.episodes[-1]
                    if episode.takeover_s is None:  # a take-back keeps the first take-over
                        episode.takeover_s = accepted_s
                    log.info(
                        "vehicle %d: in %s at t=%.2f s (episode %d)",
                        self.sysid, self.modes["takeover"], accepted_s, episode.index,
                    )  # fmt: skip
                    return

    async def _hand_back(self) -> None:
        episode = self.supervisor.episodes[-1]
        vertex = episode.resume_vertex if episode.resume_vertex is not None else 1
        seq = self.resume_seq(max(vertex, 1))
        addr = self.conn.addressing(self.vehicle)
        mode = self.modes["mission"]
        async with self._mode_lock:
            for _ in range(self.mode_retries + 1):
                if self.supervisor.phase is not Phase.RESUMING:
                    return
                try:
                    await self.conn.run(SetCurrentItem(seq, addr), self.vehicle)
                except (ProtocolError, MissionTransferError, CommandRefused) as exc:
                    episode.notes.append(f"hand-back: set current item {seq} failed ({exc})")
                    continue
                try:
                    command = set_mode_command(self.vehicle.autopilot, mode)
                    await self.conn.run(CommandSender(command, addr), self.vehicle)
                except (ProtocolError, CommandRefused) as exc:
                    note = f"hand-back: {mode} failed ({exc})"
                    log.warning("vehicle %d: %s", self.sysid, note)
                    episode.notes.append(note)
                    continue
                self.supervisor.handed_back(self.clock.now())
                break
            else:
                episode.notes.append("hand-back failed; the vehicle was left to its autopilot")
                self.supervisor.handed_back(self.clock.now())
                return
        # Outside the lock: a new episode's take-over must not wait for this HEARTBEAT.
        try:
            await self.conn.run(mode_shown(self.vehicle.autopilot, mode, addr), self.vehicle)
        except ProtocolError as exc:
            if self.supervisor.episodes[-1] is not episode:
                return  # a new episode took the vehicle over meanwhile
            note = f"hand-back: {mode} was accepted but no HEARTBEAT showed it ({exc})"
            log.warning("vehicle %d: %s", self.sysid, note)
            episode.notes.append(note)

    # -- shutdown ----------------------------------------------------------------------------

    async def close(self) -> None:
        """Stop streaming and cancel pending mode switches."""
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        self._tasks.clear()

    async def stop_vehicle(self, action: str) -> None:
        """After :meth:`close`: ``"hold"`` or ``"land"`` the vehicle if it is flying;
        ``"continue"`` leaves a mission running (a vehicle under our control holds)."""
        if action == "continue" and self.supervisor.phase not in (Phase.AVOIDING, Phase.RESUMING):
            return
        mode = self.modes["land"] if action == "land" else self.modes["hold"]
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self._switch(mode, "stop"), timeout=5.0)
