"""``companion demo``: six emulated PX4 vehicles through paper:dynamic-1, end to end.

The demo starts the emulator itself (``python -m simlink``), so this is the README's first
command as a user runs it: every vehicle reaches its goal, the referee sees no collision and
every pair keeps the planned separation, vehicles that block each other at the take-off move
apart instead of climbing side by side, and the outputs are all there.

When a check fails, the demo's whole output directory (both reports, the tlogs, the plot, the
emulator's log, the demo's stdout and stderr) is copied to ``build/failed-demos/`` in the
repository (ignored by git; pytest's own temporary directories are pruned after three runs)
and the assertion message names the copy, so that a rare failure can be analysed afterwards."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from tests.integration.flights import ROOT, mavlogdump

SEPARATION_UNITS = 2.0
DEMO_UNIT_M = 5.0
DEMO_TIMEOUT_S = 240.0
TAKEOFF_BLOCKED_MAX = 6
"""Most BINN updates with every candidate blocked in a vehicle's first episode when it is
against another vehicle (the take-off, where neighbours start 3 units apart, inside the
3.5-unit reach of a vehicle that avoids). Before ``BinnParams.escape_ties`` blocked vehicles
climbed side by side: 9-11 such updates in 31 of 36 demo runs; with it 2-4 in 22 of 22
(docs/companion.md)."""
KEEP_DIR = ROOT / "build" / "failed-demos"


def keep_outputs(out: Path, stdout: str, stderr: str, keep_dir: Path = KEEP_DIR) -> Path:
    """Copy the demo's output directory (and its stdout/stderr as files) to a new directory
    under ``keep_dir``; returns it."""
    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    kept = keep_dir / f"demo-{stamp}-{time.monotonic_ns() % 1_000_000:06d}"
    kept.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():
        shutil.copytree(out, kept)
    else:
        kept.mkdir()
    (kept / "demo.stdout").write_text(stdout)
    (kept / "demo.stderr").write_text(stderr)
    return kept


def check_demo(out: Path, proc: subprocess.CompletedProcess) -> None:
    """Every check of the demo's outputs (raises AssertionError)."""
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
    for flown in report["vehicles"]:
        first = flown["avoidance_episodes"][:1]
        if first and first[0]["reason"].startswith("uav"):
            blocked = [n for n in first[0]["notes"] if "every candidate blocked" in n]
            assert len(blocked) <= TAKEOFF_BLOCKED_MAX, (flown["sysid"], first[0]["notes"])
    assert report["unit_m"] == DEMO_UNIT_M and report["exit_code"] == 0
    png = (out / "flight.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 50_000
    for sysid in range(1, 7):
        tlog = out / "tlogs" / f"vehicle-{sysid}.tlog"
        heartbeats = mavlogdump(tlog, "HEARTBEAT")
        assert any(m["data"]["autopilot"] == 12 for m in heartbeats)  # the vehicle, PX4


def test_six_vehicles_reach_their_goals_without_collisions(tmp_path):
    out = tmp_path / "demo"
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "companion", "demo", "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=DEMO_TIMEOUT_S,
            cwd=ROOT,
        )
    except subprocess.TimeoutExpired as exc:
        kept = keep_outputs(out, _text(exc.stdout), _text(exc.stderr))
        raise AssertionError(
            f"the demo ran over {DEMO_TIMEOUT_S:g} s; outputs kept in {kept}"
        ) from exc
    try:
        check_demo(out, proc)
    except (AssertionError, OSError, ValueError) as exc:
        kept = keep_outputs(out, proc.stdout, proc.stderr)
        raise AssertionError(f"{exc!r}\noutputs kept in {kept}") from exc


def test_a_failed_demo_keeps_its_outputs(tmp_path):
    """The checks refuse a run whose referee saw a collision, and the copy made on failure
    holds the output tree and the demo's streams (files written here, not a demo run)."""
    out = tmp_path / "demo"
    (out / "tlogs").mkdir(parents=True)
    (out / "tlogs" / "vehicle-1.tlog").write_bytes(b"\xfd\x00")
    judged = {"sysid": 1, "collisions": [{"t_s": 95.3, "kind": "obstacle", "with": 1}]}
    (out / "simlink-report.json").write_text(json.dumps({"vehicles": [judged] * 6}))
    (out / "companion-report.json").write_text(json.dumps({"vehicles": [{"sysid": 1}] * 6}))
    done = subprocess.CompletedProcess(["companion", "demo"], 0, "demo out", "demo err")
    try:
        check_demo(out, done)
    except AssertionError as exc:
        assert "obstacle" in str(exc)
    else:
        raise AssertionError("a collision passed the demo's checks")
    kept = keep_outputs(out, done.stdout, done.stderr, keep_dir=tmp_path / "kept")
    assert kept.parent == tmp_path / "kept"
    assert (kept / "tlogs" / "vehicle-1.tlog").read_bytes() == b"\xfd\x00"
    assert (kept / "simlink-report.json").read_text() == (out / "simlink-report.json").read_text()
    assert (kept / "demo.stdout").read_text() == "demo out"
    assert (kept / "demo.stderr").read_text() == "demo err"
    again = keep_outputs(tmp_path / "missing", "", "boom", keep_dir=tmp_path / "kept")
    assert again != kept and (again / "demo.stderr").read_text() == "boom"


def _text(stream: bytes | str | None) -> str:
    if stream is None:
        return ""
    return stream.decode(errors="replace") if isinstance(stream, bytes) else stream
