"""``python -m companion.mqtt watch URL``: print the tracks a companion would receive.

One JSON line per event on stdout (``{"event": "track", ...}`` in scenario units, or
``{"event": "lost", ...}``), the feed's counters as one JSON line on stderr at the end. Exit 0
after ``--count`` tracks or ``--duration`` seconds, 2 for a bad URL / TLS file / refused login
(one line on stderr), 130 on Ctrl-C and 143 on SIGTERM.

:func:`add_tls_arguments` and :func:`settings_from_args` are the ``--mqtt-*`` options every
command that takes a broker URL shares.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from companion.mqtt.connection import Backoff, BrokerConnection, BrokerError
from companion.mqtt.feed import FeedOptions, TrackFeed
from companion.mqtt.schema import Limits
from companion.mqtt.settings import BrokerSettings, BrokerUrlError, TlsOptions, parse_broker_url
from companion.mqtt.telemetry import MqttTelemetry
from companion.mqtt.tracks import Frame, ObstacleTrack, TrackEvent
from companion.signals import run_until_signal
from mission.scenario import Scenario, ScenarioError, load_scenario

EXIT_BAD_INPUT = 2


def add_tls_arguments(parser: argparse.ArgumentParser) -> None:
    """``--mqtt-ca``, ``--mqtt-cert``, ``--mqtt-key``, ``--mqtt-insecure`` (for mqtts:// URLs)."""
    group = parser.add_argument_group("MQTT TLS (mqtts:// URLs)")
    group.add_argument(
        "--mqtt-ca",
        metavar="FILE",
        help="CA certificate(s) that signed the broker's certificate (PEM)",
    )
    group.add_argument("--mqtt-cert", metavar="FILE", help="client certificate (PEM)")
    group.add_argument(
        "--mqtt-key", metavar="FILE", help="client private key (PEM), if not inside --mqtt-cert"
    )
    group.add_argument(
        "--mqtt-insecure",
        action="store_true",
        help="do not check the broker's host name against its certificate (testing only)",
    )


def settings_from_args(url: str, args: argparse.Namespace) -> BrokerSettings:
    """The broker settings of ``url`` with the ``--mqtt-*`` TLS options; raises
    :class:`BrokerUrlError`."""
    given = any((args.mqtt_ca, args.mqtt_cert, args.mqtt_key, args.mqtt_insecure))
    tls = None
    if given:
        tls = TlsOptions(
            ca_file=args.mqtt_ca,
            cert_file=args.mqtt_cert,
            key_file=args.mqtt_key,
            insecure=args.mqtt_insecure,
        )
    settings = parse_broker_url(url, tls=tls)
    settings.ssl_context()  # name an unreadable TLS file now, not at the first connection
    return settings


def add_mqtt_arguments(parser: argparse.ArgumentParser) -> None:
    """``--mqtt URL``, ``--mqtt-id``, ``--mqtt-fleet-rate-hz`` and the TLS options, for a
    command that flies vehicles (``companion run``)."""
    parser.add_argument(
        "--mqtt",
        metavar="URL",
        default=None,
        help="obstacle tracks and fleet state over MQTT: mqtt://[user:pass@]host:port/prefix or mqtts://",
    )
    parser.add_argument(
        "--mqtt-id",
        default=None,
        help="this companion's id on the broker (unique per companion; default companion-PID)",
    )
    parser.add_argument(
        "--mqtt-fleet-rate-hz",
        type=float,
        default=5.0,
        help="fleet-state messages per vehicle per second",
    )
    add_tls_arguments(parser)


def limits_for(scenario: Scenario, frame: Frame) -> Limits:
    """Validation limits wide enough for ``scenario`` flown in ``frame`` (the paper's cases at
    kilometre scale have obstacles at thousands of m/s)."""
    base = Limits()
    speeds = [float(np.linalg.norm(o.velocity)) for o in scenario.obstacles] + [scenario.uavs.speed]
    radii = [o.radius for o in scenario.obstacles] or [0.0]
    return replace(
        base,
        max_speed_m_s=max(base.max_speed_m_s, 10.0 * max(speeds) * frame.unit_m),
        max_radius_m=max(base.max_radius_m, 10.0 * max(radii) * frame.unit_m),
        max_enu_m=max(base.max_enu_m, 10.0 * max(scenario.space.size) * frame.unit_m),
    )


def telemetry_from_args(
    args: argparse.Namespace,
    *,
    scenario: Scenario,
    frame: Frame,
    clock: Callable[[], float],
    on_event: Callable[[TrackEvent], None] | None,
) -> MqttTelemetry | None:
    """The :class:`MqttTelemetry` asked for by :func:`add_mqtt_arguments` (``None`` without
    ``--mqtt``); raises :class:`BrokerUrlError` or ``ValueError`` naming a bad option."""
    if args.mqtt is None:
        return None
    companion_id = args.mqtt_id or f"companion-{os.getpid()}"
    return MqttTelemetry(
        settings_from_args(args.mqtt, args),
        frame=frame,
        companion_id=companion_id,
        clock=clock,
        on_event=on_event,
        feed_options=FeedOptions(limits=limits_for(scenario, frame)),
        fleet_rate_hz=args.mqtt_fleet_rate_hz,
    )


def _event_json(event: TrackEvent) -> str:
    if isinstance(event, ObstacleTrack):
        body: dict[str, Any] = {
            "event": "track",
            "id": event.track_id,
            "source": event.source,
            "origin": event.origin.value,
            "time_s": round(event.time_s, 4),
            "position": [round(c, 6) for c in event.position],
            "velocity": [round(c, 6) for c in event.velocity],
            "radius": event.radius,
            "ttl_s": event.ttl_s,
            "trajectory_points": len(event.trajectory),
        }
    else:
        body = {
            "event": "lost",
            "id": event.track_id,
            "reason": event.reason.value,
            "time_s": round(event.time_s, 4),
        }
    return json.dumps(body)


async def watch(args: argparse.Namespace) -> int:
    settings = settings_from_args(args.url, args)
    scenario = load_scenario(args.scenario)
    frame = Frame.of(scenario, args.unit_m)
    connection = BrokerConnection(
        settings,
        client_id=f"watch-{args.client_suffix}",
        backoff=Backoff(0.2, 5.0),
        connect_timeout_s=args.connect_timeout,
    )
    feed = TrackFeed(
        connection,
        frame=frame,
        companion_id=args.id,
        options=FeedOptions(limits=limits_for(scenario, frame)),
    )
    tracks_seen = 0
    try:
        async with connection, feed:
            stream = feed.events()
            print(json.dumps({"event": "ready", "url": settings.display_url}), flush=True)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(args.duration):
                    async for event in stream:
                        print(_event_json(event), flush=True)
                        tracks_seen += isinstance(event, ObstacleTrack)
                        if args.count is not None and tracks_seen >= args.count:
                            break
    finally:
        stats = feed.stats
        print(
            json.dumps(
                {
                    "received": stats.received,
                    "accepted": stats.accepted,
                    "rejected": {k.value: v for k, v in stats.rejected.items()},
                    "connects": connection.stats.connects,
                }
            ),
            file=sys.stderr,
            flush=True,
        )
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``watch`` to a subcommand set."""
    p = sub.add_parser("watch", help="print the obstacle and fleet tracks received from a broker")
    p.add_argument("url", help="mqtt://[user:pass@]host:port/prefix or mqtts://...")
    p.add_argument(
        "--scenario", default="paper:dynamic-1", help="scenario whose frame the tracks are shown in"
    )
    p.add_argument(
        "--unit-m",
        type=float,
        default=None,
        help="metres per scenario unit (default: the scenario's)",
    )
    p.add_argument(
        "--id", default=None, help="act as this companion (its own vehicles are ignored)"
    )
    p.add_argument("--count", type=int, default=None, help="exit after this many track updates")
    p.add_argument("--duration", type=float, default=None, help="exit after this many seconds")
    p.add_argument(
        "--connect-timeout", type=float, default=5.0, help="bound on one connection attempt (s)"
    )
    add_tls_arguments(p)
    p.set_defaults(func=watch)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m companion.mqtt", description=__doc__.split("\n", 1)[0]
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.client_suffix = str(os.getpid())
    if args.count is not None and args.count < 1:
        print("companion.mqtt: error: --count must be at least 1", file=sys.stderr)
        return EXIT_BAD_INPUT
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        return run_until_signal(args.func(args))
    except (BrokerUrlError, BrokerError, ScenarioError) as exc:
        print(f"companion.mqtt: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
