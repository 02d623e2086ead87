"""``companion demo``: six emulated PX4 vehicles through paper:dynamic-1, end to end.

The demo starts the emulator itself (``python -m simlink``), so this is the README's first
command as a user runs it: every vehicle reaches its goal, the referee sees no collision and
every pair keeps the planned separation, and the outputs are all there."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.integration.flights import ROOT, mavlogdump

SEPARATION_UNITS = 2.0
DEMO_UNIT_M = 5.0
DEMO_TIMEOUT_S = 240.0


def test_six_vehicles_reach_their_goals_without_collisions(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "companion", "demo", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=DEMO_TIMEOUT_S,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    referee = json.loads((out / "simlink-report.json").read_text())
    report = json.loads((out / "companion-report.json").read_text())
    assert len(referee["vehicles"]) == len(report["vehicles"]) == 6
    for judged, flown in zip(referee["vehicles"], report["vehicles"], strict=True):
        assert judged["sysid"] == flown["sysid"]
        assert judged["collisions"] == [], (judged["sysid"], judged["collisions"])
        assert judged["reached_goal"] and flown["reached_goal"]
        assert judged["min_vehicle_distance_m"] >= SEPARATION_UNITS * DEMO_UNIT_M
        assert judged["min_threat_margin_m"] > 0 and judged["min_terrain_clearance_m"] > 0
    assert sum(len(v["avoidance_episodes"]) for v in report["vehicles"]) >= 1
    assert report["unit_m"] == DEMO_UNIT_M and report["exit_code"] == 0
    png = (out / "flight.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 50_000
    for sysid in range(1, 7):
        tlog = out / "tlogs" / f"vehicle-{sysid}.tlog"
        heartbeats = mavlogdump(tlog, "HEARTBEAT")
        assert any(m["data"]["autopilot"] == 12 for m in heartbeats)  # the vehicle, PX4
