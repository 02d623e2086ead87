"""Obstacle and fleet telemetry over MQTT (aiomqtt), see ``docs/mqtt.md``.

Public API::

    from companion.mqtt import (
        parse_broker_url, BrokerSettings, TlsOptions,           # where the broker is
        BrokerConnection, Backoff,                              # one resilient connection
        TrackFeed, FeedOptions, ObstacleTrack, TrackLost,       # tracks in, as typed records
        FleetPublisher, VehicleState,                           # our vehicles out
        MqttTelemetry,                                          # all three together
    )
"""

from companion.mqtt.connection import (
    Backoff,
    BrokerConnection,
    BrokerError,
    BrokerRefusedError,
    BrokerTlsError,
    BrokerUnavailableError,
    ConnectionStats,
    WillMessage,
)
from companion.mqtt.feed import FeedOptions, FeedStats, TrackFeed, TrackStream
from companion.mqtt.fleet import FleetPublisher, VehicleState, status_will
from companion.mqtt.schema import (
    SCHEMA_VERSION,
    Limits,
    PayloadRejected,
    RejectKind,
    TopicLayout,
    encode_fleet,
    encode_obstacle,
    encode_status,
    fleet_track_id,
)
from companion.mqtt.settings import (
    DEFAULT_PREFIX,
    BrokerSettings,
    BrokerUrlError,
    TlsOptions,
    parse_broker_url,
)
from companion.mqtt.telemetry import MqttTelemetry
from companion.mqtt.tracks import (
    Frame,
    LossReason,
    ObstacleTrack,
    TrackEvent,
    TrackLost,
    TrackOrigin,
)

__all__ = [
    "DEFAULT_PREFIX",
    "SCHEMA_VERSION",
    "Backoff",
    "BrokerConnection",
    "BrokerError",
    "BrokerRefusedError",
    "BrokerSettings",
    "BrokerTlsError",
    "BrokerUnavailableError",
    "BrokerUrlError",
    "ConnectionStats",
    "FeedOptions",
    "FeedStats",
    "FleetPublisher",
    "Frame",
    "Limits",
    "LossReason",
    "MqttTelemetry",
    "ObstacleTrack",
    "PayloadRejected",
    "RejectKind",
    "TlsOptions",
    "TopicLayout",
    "TrackEvent",
    "TrackFeed",
    "TrackLost",
    "TrackOrigin",
    "TrackStream",
    "VehicleState",
    "WillMessage",
    "encode_fleet",
    "encode_obstacle",
    "encode_status",
    "fleet_track_id",
    "parse_broker_url",
    "status_will",
]
