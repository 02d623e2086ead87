"""A fleet in flight: one message loop feeding the clock, the obstacle tracker, every vehicle's
observed state and its avoidance supervisor.

One task reads the connection's telemetry and obstacle reports in arrival order and handles each
message at once (no queues between a report and the decision it triggers):

- the reference vehicle's (lowest system id) ``time_boot_ms`` drives the
  :class:`~companion.vehicle_clock.VehicleClock` that every time here is on (vehicle seconds;
  the vehicles of one companion are assumed to run at the same rate);
- ``ADSB_VEHICLE`` from any system and ``OBSTACLE_DISTANCE`` from a fleet vehicle refresh the
  :class:`~companion.tracker.ObstacleTracker` (:mod:`companion.obstacle_feeds`), after which every
  following vehicle checks for threats;
- a vehicle's ``GLOBAL_POSITION_INT`` updates its :class:`~companion.vehicle_track.VehicleTrack`
  and lets its supervisor decide (:class:`~companion.avoidance_link.VehicleAvoidance`);
- a vehicle that flew and is disarmed again (landed and auto-disarmed, or crashed) is finished.

Every vehicle avoids the tracked obstacles and the other airborne vehicles of the fleet (spheres
of :attr:`~companion.avoidance.AvoidanceParams.uav_radius`, at their last reported position
extrapolated with their velocity -- for a vehicle that avoids, both the velocity of the
setpoints streamed to it, its intention for the next second, and the one it reports: it lags
its setpoints by a second or more while each BINN step may turn them). Whether another
vehicle that flies its mission threatens is judged on its planned track (its supervisor's
:meth:`~companion.avoidance.AvoidanceSupervisor.planned_track`), which the companion knows:
predicting it at constant velocity would raise false alarms wherever routes bend. Right of way
follows the planner's priorities (UAV 1 planned first): between two vehicles that both fly
their plans, only the one with the higher system id starts an episode, so they never dodge each
other at the same time; a vehicle taking off or landing is judged on its climb to its route or
its way down to its goal (:meth:`FleetFlight.known_track`) and gives way to nobody; a vehicle
off its plan (avoiding), or one somebody else took from us (a pilot, see
:attr:`~companion.avoidance_link.VehicleAvoidance.released`), is everybody's obstacle at
constant velocity.

Other sources feed the same flight: :meth:`FleetFlight.add_observation` takes obstacle
observations (an MQTT feed's tracks go into the same tracker as the MAVLink ones, so one id from
two sources is one obstacle) and :meth:`FleetFlight.set_remote_vehicle` the vehicles of other
companions (:mod:`companion.remote_fleet`: avoided like this companion's own, with the same
right-of-way rule on their planned UAV numbers).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Hashable, Sequence

import numpy as np

from companion.avoidance import AvoidanceParams, AvoidanceSupervisor, Phase
from companion.avoidance_link import VehicleAvoidance
from companion.connection import MavlinkConnection
from companion.dialect import Message
from companion.fleet_setup import VehicleMission
from companion.fleet_transponders import FleetTransponders, VehicleStates
from companion.local_frame import LocalFrame
from companion.obstacle_feeds import RangeScanTracks, adsb_observation
from companion.prediction import with_reflections
from companion.remote_fleet import RemoteVehicle
from companion.tracker import Observation, ObstacleTracker
from companion.vehicle import Vehicle
from companion.vehicle_clock import VehicleClock
from companion.vehicle_track import VehicleTrack
from mission.binn import Obstacles, StaticWorld
from mission.scenario import Space

log = logging.getLogger(__name__)

ALIGN_TOLERANCE_S = 0.1
"""Vehicle seconds within which two vehicles' BINN updates count as aligned (a setpoint period
is 0.04 s: a pulled update runs within one)."""

MESSAGE_TYPES = (
    "GLOBAL_POSITION_INT",
    "ATTITUDE",
    "HEARTBEAT",
    "EXTENDED_SYS_STATE",
    "MISSION_ITEM_REACHED",
    "ADSB_VEHICLE",
    "OBSTACLE_DISTANCE",
    "STATUSTEXT",
)
OBSTACLE_SAMPLE_S = 0.5
"""Interval (vehicle s) of the obstacle tracks kept for the report and the plots."""
POSITION_CHECK_S = 0.25
"""A following vehicle re-checks for threats on its own position reports at most this often
(vehicle s); every obstacle report still triggers a check at once."""
REMOTE_SOURCE = "fleet"
"""The source name under which other companions' vehicles appear in the report."""
STATUSTEXT_KEPT = 200
"""STATUSTEXTs kept per vehicle for the report."""


class FleetFlight:
    """Supervises ``vehicles`` flying ``missions`` on ``conn`` (see the module docstring).

    Use as an async context manager (starts and stops the message loop); :meth:`wait` returns
    when every vehicle finished or the time limit passed. ``obstacle_radius`` (units) is the
    radius given to ADS-B reports, which carry none. ``reflect_in``: the space in which the
    obstacles sweep (their reflections at its walls are predicted, :mod:`companion.prediction`);
    None predicts them at constant velocity only.
    """

    def __init__(
        self,
        conn: MavlinkConnection,
        vehicles: Sequence[Vehicle],
        missions: Sequence[VehicleMission],
        *,
        frame: LocalFrame,
        params: AvoidanceParams,
        world: StaticWorld | None,
        obstacle_radius: float,
        tracker: ObstacleTracker | None = None,
        clock: VehicleClock | None = None,
        use_range_sensor: bool = True,
        reflect_in: Space | None = None,
    ) -> None:
        if len(vehicles) != len(missions) or not vehicles:
            raise ValueError("need one mission per vehicle, and at least one vehicle")
        if not (math.isfinite(obstacle_radius) and obstacle_radius > 0):
            raise ValueError(f"obstacle_radius must be positive, got {obstacle_radius!r}")
        self.conn = conn
        self.frame = frame
        self.params = params
        self.obstacle_radius = obstacle_radius
        self.tracker = tracker or ObstacleTracker()
        self.clock = clock or VehicleClock()
        self.use_range_sensor = use_range_sensor
        self.reflect_in = reflect_in
        binn = params.binn
        self.prediction_horizon_s = max(
            binn.threat_horizon_s, 2.0 * binn.period_s + binn.reference_horizon_s
        )
        self.vehicles = {v.sysid: v for v in vehicles}
        self.missions = {m.sysid: m for m in missions}
        self.reference_sysid = min(self.vehicles)
        self.tracks = {s: VehicleTrack(s, frame) for s in self.vehicles}
        self.supervisors = {
            s: AvoidanceSupervisor(self.missions[s].route, params, world) for s in self.vehicles
        }
        self.links = {
            s: VehicleAvoidance(
                conn,
                self.vehicles[s],
                self.supervisors[s],
                self.clock,
                frame,
                obstacles=self._obstacle_source(s),
                resume_seq=self.missions[s].resume_seq,
                on_step=self.align_updates if params.align_updates else None,
            )
            for s in self.vehicles
        }
        self.range_tracks = {s: RangeScanTracks(s) for s in self.vehicles}
        self.obstacle_log: dict[str, list[list[float]]] = {}
        self.obstacle_radii: dict[str, float] = {}
        self.obstacle_sources: dict[str, set[str]] = {}
        self.statustexts: dict[int, list[list]] = {s: [] for s in self.vehicles}
        self.messages_handled = 0
        self.remote: dict[str, RemoteVehicle] = {}
        """Other companions' vehicles by track id (:meth:`set_remote_vehicle`)."""
        self.transponders = FleetTransponders(frame.unit_m)
        """ADS-B reports of the fleet's own transponders, which are no obstacles."""
        self._last_obstacle_sample: dict[str, float] = {}
        latest = self.vehicles[self.reference_sysid].latest.get("GLOBAL_POSITION_INT")
        if latest is not None and not self.clock.synced:
            self.clock.observe(latest.time_boot_ms)
        self._dirty: set[int] = set()
        self._checked: dict[int, float] = {}
        self._planned_cache: dict[tuple[int, float, Phase, bool], np.ndarray | None] = {}
        self._finished = asyncio.Event()
        self._decision_scheduled = False
        self._task: asyncio.Task | None = None

    # -- lifecycle ---------------------------------------------------------------------------

    async def __aenter__(self) -> FleetFlight:
        self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def start(self) -> None:
        if self._task is None:
            self._stream = self.conn.messages(MESSAGE_TYPES, maxsize=20000)
            self._task = asyncio.get_running_loop().create_task(self._loop(), name="fleet flight")

    async def close(self) -> None:
        """Stop the message loop and every vehicle's streams and pending switches."""
        for link in self.links.values():
            await link.close()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
            self._task = None
            self._stream.close()

    async def _loop(self) -> None:
        async for msg in self._stream:
            self._handle_logged(msg)
            # Whatever arrived in the same burst is taken in before deciding, so that a burst of
            # reports (the same obstacles heard through several vehicles) costs one check.
            for _ in range(len(self._stream)):
                queued = self._stream.get_nowait()
                if queued is None:
                    break
                self._handle_logged(queued)
            self.decide()

    def _handle_logged(self, msg: Message) -> None:
        try:
            self.handle(msg)
        except Exception:
            log.exception("error handling %s from %d", msg.get_type(), msg.get_srcSystem())

    @property
    def all_finished(self) -> bool:
        return all(t.finished for t in self.tracks.values())

    async def wait(self, *, time_limit_s: float, wall_guard_s: float = 30.0) -> bool:
        """Until every vehicle finished (True) or ``time_limit_s`` vehicle seconds have passed
        since the clock's first sample (False). Also False when every vehicle has been lost
        (no HEARTBEAT, :class:`~companion.connection.MavlinkConnection`'s link loss) for
        ``wall_guard_s`` wall seconds: their time no longer tells us anything."""
        last_heard = time.monotonic()
        while not self.all_finished:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.5):
                    await self._finished.wait()
            if self.all_finished:
                break
            if self.clock.synced and self.clock.now() >= time_limit_s:
                log.warning("time limit of %.0f vehicle seconds reached", time_limit_s)
                return False
            if any(v.connected for v in self.vehicles.values()):
                last_heard = time.monotonic()
            elif time.monotonic() - last_heard > wall_guard_s:
                log.warning("every vehicle has been lost for %.0f s", wall_guard_s)
                return False
        return True

    async def stop_vehicles(self, action: str) -> None:
        """Stop streaming, then ``hold``/``land`` every vehicle still flying (or
        ``continue``: leave missions running, hold vehicles we control)."""
        flying = [s for s, t in self.tracks.items() if not t.finished and t.airborne_seen]
        controlled = {
            s
            for s, sup in self.supervisors.items()
            if sup.phase in (Phase.AVOIDING, Phase.RESUMING)
        }
        for link in self.links.values():
            await link.close()
        targets = [s for s in flying if action != "continue" or s in controlled]
        await asyncio.gather(
            *(
                self.links[s].stop_vehicle(action if action != "continue" else "hold")
                for s in targets
            )
        )

    # -- obstacles -----------------------------------------------------------------------------

    def _obstacle_source(self, sysid: int):
        def obstacles(now_s: float) -> tuple[Obstacles, list[str], dict[int, np.ndarray | None]]:
            found, labels = self.tracker.obstacles(now_s)
            if self.reflect_in is not None and len(found):
                found, index = with_reflections(found, self.reflect_in, self.prediction_horizon_s)
                labels = [
                    labels[i] if k < len(labels) else f"{labels[i]} (reflected)"
                    for k, i in enumerate(index)
                ]
            others = [
                (s, t)
                for s, t in self.tracks.items()
                if s != sysid and t.position is not None and t.airborne
            ]
            futures: dict[int, np.ndarray | None] = {}
            if others:
                pos = np.array([t.position_at(now_s) for _, t in others])
                vel = np.array([self.intended_velocity(s, t, now_s) for s, t in others])
                fleet = Obstacles(pos, vel, np.full(len(others), self.params.uav_radius))
                for k, (s, _) in enumerate(others):
                    planned = self._planned_track(s, now_s)
                    if planned is None:
                        continue  # off its plan (avoiding, handing back): constant velocity
                    # On its plan: a lower-priority vehicle gives way to us; we give way to a
                    # higher-priority one, judged on where its plan takes it. One that takes
                    # off or lands gives way to nobody.
                    bound = self.gives_way_to_nobody(s)
                    futures[len(found) + k] = None if s > sysid and not bound else planned
                found = found.concat(fleet)
                labels = labels + [f"uav {s}" for s, _ in others]
                # Off its plan a vehicle lags its setpoints by a second or more, and a BINN
                # step may turn them by a right angle: it is avoided where its setpoints take
                # it and where it is flying now, both at constant velocity.
                lagging = [k for k, (s, _) in enumerate(others) if self.off_plan(s)]
                if lagging:
                    found = found.concat(
                        Obstacles(
                            pos[lagging],
                            np.array([others[k][1].velocity for k in lagging]),
                            np.full(len(lagging), self.params.uav_radius),
                        )
                    )
                    labels = labels + [f"uav {others[k][0]}" for k in lagging]
            if self.remote:
                found, labels = self._with_remote(sysid, now_s, found, labels, futures)
            return found, labels, futures

        return obstacles

    def _with_remote(
        self,
        sysid: int,
        now_s: float,
        found: Obstacles,
        labels: list[str],
        futures: dict[int, np.ndarray | None],
    ) -> tuple[Obstacles, list[str]]:
        """Append the other companions' vehicles (:mod:`companion.remote_fleet`) to ``found``,
        with the known futures of those on their plans (``futures`` is filled in place)."""
        remote = list(self.remote.values())
        ours = self.missions[sysid].uav_id
        base = len(found)
        for k, rv in enumerate(remote):
            if rv.on_plan:
                futures[base + k] = None if rv.gives_way_to(ours) else rv.future(now_s)
        # One that avoids is avoided where its setpoints take it and where it flies (see the
        # lagging twins in _obstacle_source), when its companion sends both.
        spheres = [(rv, rv.velocity) for rv in remote]
        spheres += [(rv, rv.flown_velocity) for rv in remote if rv.flown_velocity is not None]
        extra = Obstacles(
            np.array([rv.position_at(now_s) for rv, _ in spheres]),
            np.array([velocity for _, velocity in spheres]),
            np.array([max(rv.radius, self.params.uav_radius) for rv, _ in spheres]),
        )
        return found.concat(extra), labels + [rv.track_id for rv, _ in spheres]

    def align_updates(self, sysid: int, now_s: float) -> None:
        """Vehicle ``sysid`` chose a local step at ``now_s``: every other vehicle that avoids
        and is out of step with it (its next update more than ``ALIGN_TOLERANCE_S`` from
        ``sysid``'s) chooses its next step at once, on ``sysid``'s newest intention, and from
        then on both decide in the same instants. With their own phases, one of two vehicles
        avoiding each other acts on the other's intention of up to a period ago: on
        ``bench/pair_encounters.py`` the separation broke in 28 of 800 encounters that way,
        11 with the updates aligned (17 fixed, none broken)."""
        due = now_s + self.params.binn.period_s
        for s, sup in self.supervisors.items():
            if s == sysid or sup.phase is not Phase.AVOIDING:
                continue
            if abs(sup.next_update_s - due) > ALIGN_TOLERANCE_S:
                sup.bring_update_forward(now_s)

    def off_plan(self, sysid: int) -> bool:
        """Does vehicle ``sysid`` fly our setpoints (it avoids, or hands back)?"""
        return self.supervisors[sysid].phase in (Phase.AVOIDING, Phase.RESUMING)

    def intended_velocity(self, sysid: int, track: VehicleTrack, now_s: float) -> np.ndarray:
        """Where a vehicle is going: the velocity of the setpoints we stream to it while it
        avoids (its next second), else the velocity it reports."""
        if self.off_plan(sysid):
            return self.supervisors[sysid].setpoint_velocity(now_s)
        return track.velocity

    def _planned_track(self, sysid: int, now_s: float) -> np.ndarray | None:
        """:meth:`known_track` over the threat horizon, computed once per vehicle and time."""
        # With the phase: a vehicle that starts an episode at this very time is off its plan.
        key = (sysid, now_s, self.supervisors[sysid].phase, self.links[sysid].released)
        if key not in self._planned_cache:
            if len(self._planned_cache) > 64:
                self._planned_cache.clear()
            horizon = self.params.binn.threat_horizon_s
            self._planned_cache[key] = self.known_track(sysid, now_s, horizon)
        return self._planned_cache[key]

    def known_track(self, sysid: int, now_s: float, horizon_s: float) -> np.ndarray | None:
        """Where vehicle ``sysid`` will fly over ``horizon_s`` (vehicle s) if it follows its
        plan, takes off (up to the start of its route, then along it) or lands at its goal
        (:func:`landing_track`): rows ``[t, x, y, z]``, t from ``now_s``, scenario units.
        None while it avoids or hands back (its future is then the setpoints we stream), and
        while somebody else flies it (a pilot took it during an episode): nobody knows its future."""
        sup = self.supervisors[sysid]
        track = self.tracks[sysid]
        if self.links[sysid].released:
            return None
        if sup.phase in (Phase.FOLLOW, Phase.WAITING) and sup.position is not None:
            planned = sup.planned_track(horizon_s)
            planned[:, 0] -= now_s - sup.state_time_s  # from its last report to now
            return planned
        if sup.phase is Phase.DONE and track.position is not None:
            return landing_track(sup, track.position_at(now_s), track.velocity, horizon_s)
        return None

    def gives_way_to_nobody(self, sysid: int) -> bool:
        """Does vehicle ``sysid`` take off or land, or fly under somebody else's control (it then
        gives way to no other vehicle)?"""
        if self.links[sysid].released:
            return True
        return self.supervisors[sysid].phase in (Phase.WAITING, Phase.DONE)

    def _record_obstacle(self, track_id: str, source: str, now_s: float) -> None:
        self.obstacle_sources.setdefault(track_id, set()).add(source)
        track = self.tracker.get(track_id)
        if track is None:
            return
        self.obstacle_radii[track_id] = track.radius
        self._sample_obstacle(track_id, track.position_at(now_s), now_s)

    def _sample_obstacle(self, track_id: str, position: np.ndarray, now_s: float) -> None:
        last = self._last_obstacle_sample.get(track_id, -math.inf)
        if now_s - last >= OBSTACLE_SAMPLE_S:
            self._last_obstacle_sample[track_id] = now_s
            self.obstacle_log.setdefault(track_id, []).append(
                [float(now_s), *(float(v) for v in position)]
            )

    def set_remote_vehicle(self, vehicle: RemoteVehicle, *, defer: bool = False) -> None:
        """Insert or refresh another companion's vehicle (see :mod:`companion.remote_fleet`) and
        let the following vehicles decide (at once, or with ``defer`` as soon as the caller
        yields: see :meth:`add_observation`). An update older than the one known is ignored."""
        old = self.remote.get(vehicle.track_id)
        if old is not None and vehicle.time_s < old.time_s:
            return
        self.remote[vehicle.track_id] = vehicle
        if vehicle.icao is None:
            self.transponders.forget(vehicle.track_id)
        else:
            self.transponders.set_address(vehicle.track_id, vehicle.icao)
        if self.clock.synced:
            now = self.clock.now()
            self.obstacle_sources.setdefault(vehicle.track_id, set()).add(REMOTE_SOURCE)
            self.obstacle_radii[vehicle.track_id] = vehicle.radius
            self._sample_obstacle(vehicle.track_id, vehicle.position_at(now), now)
            self._check_following()
            self._decide_now_or_soon(defer)

    def remove_remote_vehicle(self, track_id: str) -> bool:
        """Forget another companion's vehicle (its updates stopped, or its companion left)."""
        self.transponders.forget(track_id)
        return self.remote.pop(track_id, None) is not None

    def drop_observation(self, track_id: str, source: str) -> bool:
        """Remove ``track_id`` from the tracker if ``source`` gave its newest observation (a
        feed that lost a track must not remove what another source still reports)."""
        track = self.tracker.get(track_id)
        if track is None or track.source != source:
            return False
        return self.tracker.remove(track_id)

    def add_observation(self, obs: Observation, *, defer: bool = False) -> bool:
        """Feed one obstacle observation from any source (an MQTT feed, say) and let the
        following vehicles decide; returns whether the tracker took it.

        The decision is made at once, or with ``defer`` in a callback scheduled on the event
        loop (once, however many observations come before it runs): a source that hands over a
        burst of messages without yielding (a broker connection draining its queue) then costs
        one decision per burst, as a burst of MAVLink reports does, instead of one per message.
        Without a backlog the callback runs right after the message."""
        if not self.clock.synced or self._is_transponder(obs) or not self.tracker.observe(obs):
            return False
        self._record_obstacle(obs.track_id, obs.source, self.clock.now())
        self._check_following()
        self._decide_now_or_soon(defer)
        return True

    def _is_transponder(self, obs: Observation) -> bool:
        """Is ``obs`` the ADS-B of one of the fleet's vehicles? Then it is no obstacle, and a
        track the tracker had under its id goes."""
        if not self.transponders.claims(obs.track_id):
            return False
        if self.transponders.owner(obs, self._vehicle_states(obs.time_s)) is None:
            return False
        self.tracker.remove(obs.track_id)
        return True

    def _vehicle_states(self, t_s: float) -> VehicleStates:
        """Where every vehicle of the fleet is at ``t_s`` (as far as known), and its velocity."""
        states: dict[Hashable, tuple[np.ndarray, np.ndarray]] = {
            s: (track.position_at(t_s), track.velocity)
            for s, track in self.tracks.items()
            if track.position is not None
        }
        for track_id, rv in self.remote.items():
            flown = rv.velocity if rv.flown_velocity is None else rv.flown_velocity
            states[track_id] = (rv.position_at(t_s), flown)
        return states

    def _decide_now_or_soon(self, defer: bool) -> None:
        if not defer:
            self.decide()
        elif not self._decision_scheduled:
            self._decision_scheduled = True
            asyncio.get_running_loop().call_soon(self._deferred_decide)

    def _deferred_decide(self) -> None:
        self._decision_scheduled = False
        try:
            self.decide()
        except Exception:
            log.exception("error in a deferred avoidance decision")

    def _check_following(self) -> None:
        self._dirty.update(s for s, sup in self.supervisors.items() if sup.phase is Phase.FOLLOW)

    def decide(self) -> None:
        """Let every vehicle with news since the last call decide (public for tests)."""
        if not self._dirty or not self.clock.synced:
            return
        now = self.clock.now()
        dirty, self._dirty = self._dirty, set()
        for sysid in sorted(dirty):
            self._checked[sysid] = now
            try:
                self.links[sysid].check(now)
            except Exception:
                log.exception("vehicle %d: error in the avoidance decision", sysid)

    # -- messages ------------------------------------------------------------------------------

    def handle(self, msg: Message) -> None:
        """Take in one message (called in arrival order by the loop; public for tests)."""
        self.messages_handled += 1
        kind = msg.get_type()
        src = msg.get_srcSystem()
        if kind == "ADSB_VEHICLE":
            if not self.clock.synced:
                return  # no time to put on it yet
            now = self.clock.now()
            obs = adsb_observation(msg, self.frame, radius=self.obstacle_radius, received_s=now)
            if obs is not None and not self._is_transponder(obs) and self.tracker.observe(obs):
                self._record_obstacle(obs.track_id, obs.source, now)
                self._check_following()
            return
        track = self.tracks.get(src)
        vehicle = self.vehicles.get(src)
        if track is None or vehicle is None:
            return
        if kind == "GLOBAL_POSITION_INT":
            if src == self.reference_sysid:
                self.clock.observe(msg.time_boot_ms)
            if not self.clock.synced:
                return
            now = self.clock.now()
            track.on_position(msg, now)
            sup = self.supervisors[src]
            if track.position is not None and sup.phase is not Phase.DONE:
                sup.observe(now, track.position, track.velocity)
                if sup.phase is not Phase.FOLLOW or now - self._checked.get(src, -1e9) >= (
                    POSITION_CHECK_S
                ):
                    self._dirty.add(src)
        elif kind == "ATTITUDE":
            if src == self.reference_sysid:
                self.clock.observe(msg.time_boot_ms)
            track.on_attitude(msg)
        elif kind == "HEARTBEAT":
            if msg.get_srcComponent() != vehicle.compid:
                return
            track.on_heartbeat(msg)
            if self.clock.synced:
                self.links[src].on_heartbeat(int(msg.custom_mode), self.clock.now())
            if track.finished:
                self.supervisors[src].finish()
                if self.all_finished:
                    self._finished.set()
        elif kind == "EXTENDED_SYS_STATE":
            track.on_extended_sys_state(msg)
        elif kind == "MISSION_ITEM_REACHED":
            track.on_item_reached(msg)
        elif kind == "OBSTACLE_DISTANCE":
            if self.use_range_sensor and track.position is not None and self.clock.synced:
                self._on_range_scan(src, msg, track)
        elif kind == "STATUSTEXT":
            text = (
                msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            )
            text = text.rstrip("\x00")
            kept = self.statustexts[src]
            if len(kept) < STATUSTEXT_KEPT:
                kept.append([round(self.clock.now(), 3), int(msg.severity), text])
            log.info("vehicle %d says: %s", src, text)

    def _on_range_scan(self, sysid: int, msg: Message, track: VehicleTrack) -> None:
        if all(d > msg.max_distance or d < msg.min_distance for d in msg.distances):
            return  # nothing seen (the usual case): no work
        now = self.clock.now()
        known, _ = self.tracker.obstacles(now)
        known_ids = {t.track_id for t in self.tracker.tracks(now)}
        mine = self.range_tracks[sysid]
        own = mine.track_ids
        keep = [i for i, tid in enumerate(sorted(known_ids)) if tid not in own]
        centers = known.positions[keep]
        radii = known.radii[keep]
        others = [
            t.position_at(now)
            for s, t in self.tracks.items()
            if s != sysid and t.position is not None
        ] + [rv.position_at(now) for rv in self.remote.values()]
        if others:
            centers = np.vstack([centers, np.array(others)])
            radii = np.concatenate([radii, np.full(len(others), self.frame.units(0.5))])
        observations = mine.observe(
            msg,
            position=track.position_at(now),
            heading_rad=track.heading_rad,
            frame=self.frame,
            known_centers=centers,
            known_radii=radii,
            time_s=now,
        )
        changed = False
        for obs in observations:
            if self.tracker.observe(obs):
                self._record_obstacle(obs.track_id, obs.source, now)
                changed = True
        if changed:
            self._check_following()


def landing_track(
    supervisor: AvoidanceSupervisor, position: np.ndarray, velocity: np.ndarray, horizon_s: float
) -> np.ndarray:
    """Rows ``[t, x, y, z]`` (t from now, units) of a vehicle past its last route vertex (its
    supervisor done) over ``horizon_s``: from ``position`` straight to its goal at the cruise
    speed, then over it, sinking all along at the rate ``velocity`` shows (units/s; none while
    it climbs or holds)."""
    track = supervisor.planned_track(horizon_s, position=position)
    if track[-1, 0] < horizon_s:
        track = np.vstack([track, [horizon_s, *track[-1, 1:]]])
    sink = min(float(velocity[2]), 0.0)
    track[:, 3] += sink * track[:, 0]
    return track
