"""A companion that stalls mid-episode (stopped by SIGSTOP, as a starved event loop would be)
lets its setpoints lapse; the emulated PX4 holds (its COM_OF_LOSS_T failsafe), and the
companion, running again, takes the vehicle back and flies on to the goal. Before the
companion watched the mode, the vehicle held until the episode gave up (120 s) -- in a sped-up
fleet flight on a loaded machine, in the sweep of an obstacle that hit it four times."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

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

SPEEDUP = 5.0
STALL_WALL_S = 0.3
"""1.5 vehicle seconds at the speed-up: past PX4's COM_OF_LOSS_T (1 s)."""
HEARTBEAT_WALL_S = 0.25
"""More than a HEARTBEAT period (1 vehicle second) at the speed-up."""


def stall_episodes(proc: subprocess.Popen, timeout_s: float, attempts: int = 3) -> str:
    """Stop the companion for ``STALL_WALL_S`` shortly after each take-over until it logs a
    take-back (an episode may also end on the first update after the stall: then the next
    episode is stalled, at most ``attempts`` times); returns stderr so far."""
    seen = ""
    stalls = 0
    for line in lines_within(proc.stderr, timeout_s):
        seen += line
        if "taking it back" in line:
            return seen
        if "vehicle 1: in OFFBOARD" in line and stalls < attempts:
            stalls += 1
            time.sleep(HEARTBEAT_WALL_S)  # a HEARTBEAT has shown OFFBOARD
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(STALL_WALL_S)
            os.kill(proc.pid, signal.SIGCONT)
    raise AssertionError(f"no take-back after {stalls} stalls; stderr so far:\n{seen}")


def test_a_stalled_companion_takes_its_vehicle_back_from_the_failsafe_hold(tmp_path):
    endpoint, url = link("px4")
    args = companion_args("paper:dynamic-1", [url], tmp_path, "--log-level", "INFO")
    with SimlinkProcess(
        simlink_args("paper:dynamic-1", "px4", SPEEDUP, tmp_path / "referee.json", [endpoint]),
        cwd=str(ROOT),
    ):
        proc = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT
        )
        try:
            seen = stall_episodes(proc, 150.0)
            out, err = proc.communicate(timeout=150)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 0, out + seen + err
    report = json.loads((tmp_path / "companion-report.json").read_text())
    vehicle = report["vehicles"][0]
    assert vehicle["reached_goal"]
    taken_back = [
        e
        for e in vehicle["avoidance_episodes"]
        if any("left OFFBOARD for LOITER; taking it back" in n for n in e["notes"])
    ]
    assert len(taken_back) == 1, vehicle["avoidance_episodes"]
    assert taken_back[0]["rejoined"], taken_back[0]["notes"]  # it ended as episodes do
    # On the wire: the failsafe, then OFFBOARD again before the hand-back to MISSION.
    tlog = tmp_path / "tlogs" / "vehicle-1.tlog"
    said = [
        m["meta"]["timestamp"]
        for m in mavlogdump(tlog, "STATUSTEXT")
        if "offboard setpoints lost" in m["data"]["text"]
    ]
    assert said, "the emulator never saw the setpoints lapse"
    modes = [
        (m["meta"]["timestamp"], m["data"]["custom_mode"])
        for m in mavlogdump(tlog, "HEARTBEAT")
        if m["data"]["autopilot"] == 12
    ]
    offboard = px4_custom_mode(*PX4_MODES["OFFBOARD"])
    mission = px4_custom_mode(*PX4_MODES["MISSION"])
    after = [mode for t, mode in modes if t > said[0]]
    assert offboard in after, after
    assert after.index(offboard) < after.index(mission)
