"""A companion's whole broker link: one connection, the track feed and the fleet publisher.

::

    async with MqttTelemetry(parse_broker_url(url), frame=Frame.of(scenario),
                             companion_id="c1", on_event=tracker.update) as mqtt:
        mqtt.fleet.update(VehicleState(...))     # our vehicles, for the other companions
        mqtt.feed.tracks()                       # obstacles and the other companions' vehicles
"""

from __future__ import annotations

import contextlib
import secrets
import time
from collections.abc import Callable, Iterable

import numpy as np

from companion.mqtt.connection import Backoff, BrokerConnection
from companion.mqtt.feed import FeedOptions, TrackFeed
from companion.mqtt.fleet import FleetPublisher, VehicleState, status_will
from companion.mqtt.settings import BrokerSettings
from companion.mqtt.tracks import Frame, TrackEvent


class MqttTelemetry:
    """``connection`` (:class:`BrokerConnection`), ``feed`` (:class:`TrackFeed`) and ``fleet``
    (:class:`FleetPublisher`) of one companion, entered and left together.

    ``fleet_states`` is asked for this companion's vehicles at every fleet tick (see
    :class:`FleetPublisher`). ``session`` is a fresh random nonce per process: it makes the MQTT client id unique and
    lets a companion notice another one using the same ``companion_id``.
    """

    def __init__(
        self,
        settings: BrokerSettings,
        *,
        frame: Frame,
        companion_id: str,
        clock: Callable[[], float] = time.monotonic,
        on_event: Callable[[TrackEvent], None] | None = None,
        feed_options: FeedOptions | None = None,
        fleet_rate_hz: float = 5.0,
        fleet_ttl_s: float = 2.0,
        backoff: Backoff | None = None,
        connect_timeout_s: float = 5.0,
        require_connection: bool = False,
        rng: np.random.Generator | None = None,
        fleet_states: Callable[[], Iterable[VehicleState]] | None = None,
    ) -> None:
        self.session = secrets.token_hex(4)
        self.companion_id = companion_id
        self.connection = BrokerConnection(
            settings,
            client_id=f"{companion_id}-{self.session}",
            will=status_will(settings.prefix, companion_id, self.session),
            backoff=backoff,
            connect_timeout_s=connect_timeout_s,
            require_connection=require_connection,
            rng=rng,
        )
        self.feed = TrackFeed(
            self.connection,
            frame=frame,
            companion_id=companion_id,
            session=self.session,
            options=feed_options,
            clock=clock,
            on_event=on_event,
        )
        self.fleet = FleetPublisher(
            self.connection,
            companion_id=companion_id,
            session=self.session,
            frame=frame,
            rate_hz=fleet_rate_hz,
            ttl_s=fleet_ttl_s,
            states=fleet_states,
        )
        self._stack: contextlib.AsyncExitStack | None = None

    async def __aenter__(self) -> MqttTelemetry:
        stack = contextlib.AsyncExitStack()
        try:
            await stack.enter_async_context(self.connection)
            await stack.enter_async_context(self.feed)
            await stack.enter_async_context(self.fleet)
        except BaseException:
            await stack.aclose()
            raise
        self._stack = stack
        return self

    async def __aexit__(self, *exc_info: object) -> bool | None:
        stack, self._stack = self._stack, None
        if stack is None:
            return None
        return await stack.__aexit__(*exc_info)
