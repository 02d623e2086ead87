"""``companion run``'s options for a split fleet and for MQTT: parsed and refused with a
message naming the option."""

from __future__ import annotations

import argparse

import pytest

from companion.avoidance import AvoidanceParams
from companion.cli import build_parser
from companion.fleet_run import RunConfig, _with_vehicle_accel
from companion.mqtt import parse_broker_url
from companion.run_cli import uav_list


def test_uav_lists():
    assert uav_list("4-6") == (4, 5, 6)
    assert uav_list("1,3") == (1, 3)
    assert uav_list("1-2, 5") == (1, 2, 5)
    for bad in ("0-2", "3-1", "a", "", "1-"):
        with pytest.raises(argparse.ArgumentTypeError, match="--uavs"):
            uav_list(bad)


@pytest.mark.parametrize(
    ("changes", "words"),
    [
        ({"uavs": (1, 2)}, "--uavs needs --fleet-size"),
        ({"uavs": (4, 7), "fleet_size": 6}, "--uavs 7 is not in 1..6"),
        ({"uavs": (1, 1), "fleet_size": 6}, "distinct"),
        ({"uavs": (1, 2), "fleet_size": 6, "vehicles": 3}, "--vehicles 3 differs"),
        ({"fleet_size": 0}, "--fleet-size must be at least 1"),
        ({"mqtt_id": "c1"}, "--mqtt-id needs --mqtt"),
        ({"mqtt": parse_broker_url("mqtt://h/p"), "mqtt_id": "a:b"}, "--mqtt-id must be"),
        ({"mqtt": parse_broker_url("mqtt://h/p"), "mqtt_fleet_rate_hz": 0.0}, "rate"),
        ({"fleet_start_timeout_s": 0.0}, "--fleet-start-timeout-s must be positive"),
        ({"fleet_start_timeout_s": float("nan")}, "--fleet-start-timeout-s must be positive"),
        ({"avoid_speed_factor": 0.0}, "--avoid-speed-factor must be positive"),
        ({"outrun_speed_factor": float("nan")}, "--outrun-speed-factor must be positive"),
        ({"outrun_speed_factor": -2.0}, "--outrun-speed-factor must be positive"),
    ],
)
def test_bad_split_and_mqtt_options_are_refused(changes, words):
    with pytest.raises(ValueError, match=words):
        RunConfig(connect=("udpin://0.0.0.0:14540",), scenario="paper:dynamic-1", **changes)


def test_a_split_fleet_config():
    config = RunConfig(
        connect=("udpin://0.0.0.0:14543",), scenario="paper:dynamic-1", fleet_size=6,
        uavs=(4, 5, 6), mqtt=parse_broker_url("mqtt://alice:pw@127.0.0.1:1883/site"),
        mqtt_id="c2",
    )  # fmt: skip
    assert config.mqtt.prefix == "site" and "pw" not in repr(config)


def test_plan_apart_is_an_option_off_by_default():
    base = ["run", "--connect", "udpin://127.0.0.1:14540", "--scenario", "paper:dynamic-1"]
    assert build_parser().parse_args(base).plan_apart is False
    assert build_parser().parse_args([*base, "--plan-apart"]).plan_apart is True
    assert (
        RunConfig(connect=("udpin://0.0.0.0:14540",), scenario="paper:dynamic-1").plan_apart
        is False
    )


def test_the_slowest_turning_vehicle_sets_the_escapes_acceleration() -> None:
    params = AvoidanceParams(speed=1.7, separation=2.0)
    meta: dict = {}
    said: list[str] = []
    read = _with_vehicle_accel(params, {1: 4.0, 2: 2.5}, 5.0, meta, said.append)
    # 2.5 m/s^2 at a cruise of 1.7 units/s x 5 m: 0.294 cruise speeds per second
    assert read.accel_per_speed == pytest.approx(2.5 / 8.5)
    assert read.step_binn.escape_accel == pytest.approx(2.5 / 5.0)  # units/s^2
    assert meta["accel_per_speed"]["source"] == "WPNAV_ACCEL of vehicle 2 (2.5 m/s^2)"
    assert said == ["companion: escapes judged at 0.29 cruise speeds per second "
                    "(WPNAV_ACCEL of vehicle 2 (2.5 m/s^2))"]  # fmt: skip
    unread = _with_vehicle_accel(params, {}, 5.0, meta, said.append)
    assert unread is params and meta["accel_per_speed"] == {"value": 1.5, "source": "default"}
