"""``companion run --mqtt``: a fleet in flight on an MQTT broker as well as on MAVLink.

:class:`FleetMqtt` joins a :class:`~companion.mqtt.MqttTelemetry` to a
:class:`~companion.fleet_flight.FleetFlight`:

- **Decisions.** Both hand their news over with ``defer=True``: the following vehicles decide
  in one event-loop callback after the connection has handed over what it had queued, so a
  burst of messages costs one decision, not one per message.
- **Obstacles in.** Every validated obstacle track of the feed becomes an
  :class:`~companion.tracker.Observation` with source ``"mqtt"`` for the flight's tracker
  (:meth:`FleetFlight.add_observation`), the same tracker the ADS-B and range-sensor tracks go to:
  an id heard both as ``ADSB_VEHICLE`` and over MQTT (``adsb:{ICAO}``) is one obstacle, its newest
  observation wins. A track the feed declares lost (its time-to-live ran out: the source fell
  silent or the broker went away) leaves the tracker unless another source refreshed it since:
  tracks go stale, never frozen.
- **Other companions' vehicles in.** Fleet tracks become
  :class:`~companion.remote_fleet.RemoteVehicle` s of the flight
  (:meth:`FleetFlight.set_remote_vehicle`), avoided like its own vehicles; they leave when they
  go stale or their companion goes offline.
- **Our vehicles out.** At every fleet tick (``--mqtt-fleet-rate-hz``, 5 per wall second by
  default) each airborne vehicle is published on ``P/fleet/{companion}/uav{N}`` (``N`` its
  planned UAV number, also its right-of-way ``priority``): its position and velocity (the
  velocity of the setpoints streamed while it avoids: its intention), the keep-out radius (the
  fleet's separation), and, unless it avoids, where it will fly over :data:`HORIZON_S`
  (:meth:`FleetFlight.known_track`: the route from where it is at the cruise speed, the climb
  to the route while it takes off, the way down to its goal while it lands). While it takes
  off or lands the priority is left out: it gives way to nobody, so the receivers judge it on
  that trajectory, as this companion's own vehicles do. Vehicles on the ground or lost are not
  published, so they go stale at the receivers.

Before the flight exists (discovery, planning, upload), events are kept only by the feed; from
:meth:`FleetMqtt.attach` on they go to the flight. Times: the feed runs on the flight's
:class:`~companion.vehicle_clock.VehicleClock` (vehicle seconds); tracks heard before it was
synced are not handed over (their times would be on another clock).
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import asdict
from typing import Any

import numpy as np

from companion.fleet_flight import FleetFlight
from companion.mqtt import (
    BrokerSettings,
    FeedOptions,
    Frame,
    MqttTelemetry,
    ObstacleTrack,
    TrackEvent,
    TrackLost,
    TrackOrigin,
    VehicleState,
)
from companion.mqtt.cli import limits_for
from companion.mqtt.start_barrier import StartBarrier
from companion.remote_fleet import RemoteVehicle
from companion.tracker import Observation
from companion.vehicle_clock import VehicleClock
from mission.scenario import Scenario

log = logging.getLogger(__name__)

MQTT_SOURCE = "mqtt"
"""Tracker source of obstacle tracks heard over MQTT."""
MQTT_STALE_AFTER_S = 60.0
"""The tracker's own staleness timeout for MQTT tracks (vehicle s), a backstop only: the feed
drops a track after its time-to-live in wall seconds and the tracker follows."""
HORIZON_S = 120.0
"""Remaining planned trajectory published (vehicle seconds ahead)."""
LOSSES_KEPT = 200


def vehicle_name(uav_id: int) -> str:
    """The vehicle's name on the broker: ``uav{N}`` for planned UAV ``N``."""
    return f"uav{uav_id}"


class FleetMqtt:
    """See the module docstring. ``settings``: the broker; ``companion_id``: ours on the
    broker; ``frame``: the planning frame; ``clock``: the flight's clock (vehicle seconds);
    :meth:`for_scenario` builds one for a scenario."""

    def __init__(
        self,
        settings: BrokerSettings,
        *,
        companion_id: str,
        frame: Frame,
        clock: VehicleClock,
        feed_options: FeedOptions | None = None,
        fleet_rate_hz: float = 5.0,
        connect_timeout_s: float = 5.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.clock = clock
        self.flight: FleetFlight | None = None
        self.counts: Counter[str] = Counter()
        self.losses: list[list[Any]] = []
        """``[monotonic_s, vehicle_s, track id, reason]`` of the first lost tracks
        (``monotonic_s``: ``time.monotonic()``, the machine's clock shared by its processes)."""
        self.telemetry = MqttTelemetry(
            settings,
            frame=frame,
            companion_id=companion_id,
            clock=clock.now,
            on_event=self.on_event,
            feed_options=feed_options,
            fleet_rate_hz=fleet_rate_hz,
            connect_timeout_s=connect_timeout_s,
            require_connection=True,
            rng=rng,
            fleet_states=self.vehicle_states,
        )
        self.start_barrier = StartBarrier(
            self.telemetry.connection,
            prefix=settings.prefix,
            companion_id=companion_id,
            session=self.telemetry.session,
        )
        """The common start of a fleet split between companions."""

    @classmethod
    def for_scenario(
        cls, settings: BrokerSettings, *, scenario: Scenario, unit_m: float, **kw: Any
    ) -> FleetMqtt:
        """The bridge for ``scenario`` flown at ``unit_m`` metres per unit: its frame, and the
        feed's validation limits widened to its speeds and sizes
        (:func:`companion.mqtt.cli.limits_for`)."""
        frame = Frame.of(scenario, unit_m)
        options = FeedOptions(limits=limits_for(scenario, frame))
        return cls(settings, frame=frame, feed_options=options, **kw)

    @property
    def settings(self) -> BrokerSettings:
        return self.telemetry.connection.settings

    async def __aenter__(self) -> FleetMqtt:
        """Connect (bounded); raises :class:`~companion.mqtt.BrokerError` when the broker
        refuses us, the TLS handshake fails, or the broker cannot be reached."""
        await self.telemetry.__aenter__()
        return self

    async def __aexit__(self, *exc: object) -> None:
        try:
            await self.start_barrier.withdraw()
        finally:
            await self.telemetry.__aexit__(*exc)

    # -- the flight ----------------------------------------------------------------------------

    def attach(self, flight: FleetFlight) -> None:
        """From now on, events go to ``flight``. Tracks heard before are not handed over: their
        times were taken before the vehicle clock was synced (they are refreshed within their
        time-to-live anyway)."""
        flight.tracker.source_stale_after_s.setdefault(MQTT_SOURCE, MQTT_STALE_AFTER_S)
        self.flight = flight

    def detach(self) -> None:
        self.flight = None

    def on_event(self, event: TrackEvent) -> None:
        """The feed's callback (runs in the broker connection's reader task)."""
        flight = self.flight
        if isinstance(event, TrackLost):
            self.counts[f"lost_{event.reason.value}"] += 1
            if len(self.losses) < LOSSES_KEPT:
                self.losses.append(
                    [
                        round(time.monotonic(), 3),
                        round(event.time_s, 3),
                        event.track_id,
                        event.reason.value,
                    ]
                )
            if flight is not None:
                flight.remove_remote_vehicle(event.track_id)
                flight.drop_observation(event.track_id, MQTT_SOURCE)
            return
        if flight is None or not self.clock.synced:
            return
        if event.origin is TrackOrigin.FLEET:
            self.counts["fleet_updates"] += 1
            flight.set_remote_vehicle(_remote(event), defer=True)
        else:
            taken = flight.add_observation(_observation(event), defer=True)
            self.counts["obstacle_updates" if taken else "obstacle_ignored"] += 1

    # -- our vehicles --------------------------------------------------------------------------

    def vehicle_states(self) -> Iterator[VehicleState]:
        """The airborne vehicles of the flight, for the fleet publisher."""
        flight = self.flight
        if flight is None or not self.clock.synced:
            return
        now = self.clock.now()
        keep_out = flight.params.separation
        for sysid, track in flight.tracks.items():
            if (
                track.position is None
                or not track.airborne
                or track.finished
                or not flight.vehicles[sysid].connected
            ):
                continue
            position = track.position_at(now)
            velocity = flight.intended_velocity(sysid, track, now)
            plan = np.zeros((0, 4))
            ahead = flight.known_track(sysid, now, HORIZON_S)
            if ahead is not None:
                plan = np.vstack([[0.0, *position], ahead[ahead[:, 0] > 0.0]])
            uav_id = flight.missions[sysid].uav_id
            yield VehicleState(
                vehicle_name(uav_id),
                tuple(float(c) for c in position),
                tuple(float(c) for c in velocity),
                keep_out,
                plan,
                priority=None if flight.gives_way_to_nobody(sysid) else uav_id,
                flown_velocity=tuple(float(c) for c in track.velocity)
                if flight.off_plan(sysid)
                else None,
                icao=flight.transponders.addresses.get(sysid),
            )

    # -- the report ----------------------------------------------------------------------------

    def report(self) -> dict[str, Any]:
        """The ``mqtt`` section of the flight report."""
        t = self.telemetry
        feed = t.feed.stats
        conn = asdict(t.connection.stats)
        conn["retry_delays_s"] = [round(d, 3) for d in conn["retry_delays_s"]]
        return {
            "broker": t.connection.settings.display_url,
            "companion_id": t.companion_id,
            "session": t.session,
            "fleet_rate_hz": t.fleet.rate_hz,
            "connection": conn,
            "feed": {
                "received": feed.received,
                "accepted": feed.accepted,
                "own_ignored": feed.own_ignored,
                "status": feed.status,
                "lost_stale": feed.lost_stale,
                "lost_offline": feed.lost_offline,
                "companion_id_clashes": feed.companion_id_clashes,
                "rejected": {k.value: v for k, v in sorted(feed.rejected.items())},
            },
            "fleet": {"published": t.fleet.published, "dropped": t.fleet.dropped},
            "bridge": dict(sorted(self.counts.items())),
            "losses": self.losses,
        }


def _observation(track: ObstacleTrack) -> Observation:
    return Observation(
        track.track_id,
        MQTT_SOURCE,
        track.time_s,
        np.array(track.position, dtype=float),
        np.array(track.velocity, dtype=float),
        float(track.radius),
    )


def _remote(track: ObstacleTrack) -> RemoteVehicle:
    return RemoteVehicle(
        track_id=track.track_id,
        companion=track.source,
        time_s=track.time_s,
        position=np.array(track.position, dtype=float),
        velocity=np.array(track.velocity, dtype=float),
        radius=float(track.radius),
        trajectory=np.array(track.trajectory, dtype=float).reshape(-1, 4),
        priority=track.priority,
        flown_velocity=None if track.flown_velocity is None else np.array(track.flown_velocity),
        icao=track.icao,
    )
