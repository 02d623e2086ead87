"""``companion run`` stopped mid-flight by SIGTERM or Ctrl-C (SIGINT): it stops the vehicle as
``--on-exit`` says, writes its report and exits 143 / 130."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest

from companion.protocols.modes import PX4_MODES, px4_custom_mode
from simlink.process import SimlinkProcess
from tests.integration.flights import (
    ROOT,
    companion_args,
    lines_within,
    link,
    mavlogdump,
    simlink_args,
)

SPEEDUP = 10.0


def wait_for_line(proc: subprocess.Popen, text: str, timeout_s: float) -> str:
    seen = ""
    for line in lines_within(proc.stdout, timeout_s):
        seen += line
        if text in line:
            return seen
    raise AssertionError(f"no {text!r} within {timeout_s} s; stdout so far:\n{seen}")


@pytest.mark.parametrize(
    ("sig", "code", "action", "mode"),
    [(signal.SIGTERM, 143, "hold", "LOITER"), (signal.SIGINT, 130, "land", "LAND")],
)
def test_a_signal_stops_the_flight_cleanly(tmp_path, sig, code, action, mode):
    endpoint, url = link("px4")
    with SimlinkProcess(
        simlink_args("paper:dynamic-1", "px4", SPEEDUP, tmp_path / "referee.json", [endpoint]),
        cwd=str(ROOT),
    ):
        proc = subprocess.Popen(
            companion_args("paper:dynamic-1", [url], tmp_path, "--on-exit", action),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        try:
            wait_for_line(proc, "missions started", 60.0)
            time.sleep(1.5)  # airborne, climbing to the start of the route
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == code, err
    assert err.strip().splitlines()[-1] in (
        "companion: terminated",
        "companion: interrupted",
    )
    report = json.loads((tmp_path / "companion-report.json").read_text())
    assert report["interrupted"] and report["exit_code"] == code
    assert report["outcome"] == "interrupted"
    assert not report["vehicles"][0]["reached_goal"]
    heartbeats = [
        m["data"]
        for m in mavlogdump(tmp_path / "tlogs" / "vehicle-1.tlog", "HEARTBEAT")
        if m["data"]["autopilot"] == 12
    ]
    # The companion waited for the vehicle to confirm the mode before it exited.
    assert heartbeats[-1]["custom_mode"] == px4_custom_mode(*PX4_MODES[mode])
