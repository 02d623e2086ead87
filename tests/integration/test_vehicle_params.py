"""What ``companion run`` reads from the vehicles' parameters before it flies them: an ArduPilot
vehicle's GUIDED acceleration (``WPNAV_ACCEL``), set here by a pymavlink client as a ground
station would, becomes the acceleration the flight judges blocked escapes with."""

from __future__ import annotations

import json
import subprocess

import pytest
from pymavlink import mavutil

from simlink.process import SimlinkProcess
from tests.integration.flights import ROOT, UNIT_M, companion_args, link, simlink_args

CRUISE_M_S = 1.7 * UNIT_M
"""paper:dynamic-1's cruise speed at the tests' scale."""


def set_param(url: str, name: str, value: float) -> float:
    """Set ``name`` over its own MAVLink connection (pymavlink); returns the value echoed."""
    gcs = mavutil.mavlink_connection(url, source_system=250, source_component=190)
    try:
        assert gcs.wait_heartbeat(timeout=10) is not None
        gcs.param_set_send(name, value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        echo = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert echo is not None and echo.param_id == name, echo
        return echo.param_value
    finally:
        gcs.close()


def test_an_ardupilot_vehicles_wpnav_accel_sets_the_escapes_acceleration(tmp_path):
    endpoint, url = link("ardupilot")
    port = url.rsplit(":", 1)[1]
    referee = tmp_path / "simlink-report.json"
    args = simlink_args("paper:dynamic-1", "ardupilot", 20.0, referee, [endpoint])
    with SimlinkProcess(args, cwd=str(ROOT)):
        # 1.275 m/s^2: half the emulator's envelope, 0.75 cruise speeds per second
        assert set_param(f"tcp:127.0.0.1:{port}", "WPNAV_ACCEL", 127.5) == 127.5
        proc = subprocess.run(
            companion_args("paper:dynamic-1", [url], tmp_path, "--time-limit", "5"),
            capture_output=True, text=True, timeout=120, cwd=ROOT,
        )  # fmt: skip
    report = json.loads((tmp_path / "companion-report.json").read_text())
    accel = report["accel_per_speed"]
    assert accel["value"] == pytest.approx(1.275 / CRUISE_M_S, abs=1e-4), (accel, proc.stdout)
    assert accel["source"] == "WPNAV_ACCEL of vehicle 1 (1.275 m/s^2)"
    assert "escapes judged at 0.75 cruise speeds per second" in proc.stdout
