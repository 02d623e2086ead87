"""The ``--mqtt`` options a flying command shares, and limits scaled to the scenario."""

from __future__ import annotations

import argparse
import time

import pytest

from companion.mqtt import Frame, MqttTelemetry, RejectKind
from companion.mqtt.cli import add_mqtt_arguments, limits_for, telemetry_from_args
from companion.mqtt.schema import PayloadRejected, decode_obstacle
from mission.scenario import load_scenario
from tests.mqtt.payloads import obstacle_bytes

SCENARIO = load_scenario("paper:dynamic-1")


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_mqtt_arguments(parser)
    return parser.parse_args(argv)


def test_no_mqtt_option_means_no_telemetry():
    frame = Frame.of(SCENARIO, 1.0)
    assert (
        telemetry_from_args(
            parse(), scenario=SCENARIO, frame=frame, clock=time.monotonic, on_event=None
        )
        is None
    )


def test_options_build_the_telemetry():
    frame = Frame.of(SCENARIO, 1.0)
    args = parse(
        "--mqtt", "mqtt://u:p@127.0.0.1:1884/site", "--mqtt-id", "c7", "--mqtt-fleet-rate-hz", "2"
    )
    t = telemetry_from_args(
        args, scenario=SCENARIO, frame=frame, clock=time.monotonic, on_event=None
    )
    assert isinstance(t, MqttTelemetry) and t.companion_id == "c7"
    assert t.connection.settings.prefix == "site" and t.connection.settings.username == "u"
    assert t.connection.client_id == f"c7-{t.session}" and t.fleet.rate_hz == 2.0
    with pytest.raises(ValueError, match="need an mqtts"):
        telemetry_from_args(
            parse("--mqtt", "mqtt://127.0.0.1/x", "--mqtt-insecure"),
            scenario=SCENARIO,
            frame=frame,
            clock=time.monotonic,
            on_event=None,
        )


def test_limits_follow_the_scenario_scale():
    now = time.time()
    km_scale = obstacle_bytes(now, velocity_m_s=[3000.0, 0.0, 0.0], radius_m=5000.0)
    with pytest.raises(PayloadRejected) as info:
        decode_obstacle("r1", km_scale, now)
    assert info.value.kind is RejectKind.OUT_OF_RANGE
    limits = limits_for(SCENARIO, Frame.of(SCENARIO))  # the paper's own kilometre units
    assert decode_obstacle("r1", km_scale, now, limits).velocity_m_s == (3000.0, 0.0, 0.0)
    assert (
        limits_for(SCENARIO, Frame.of(SCENARIO, 1.0)).max_speed_m_s == 1000.0
    )  # metre scale: physical bounds
