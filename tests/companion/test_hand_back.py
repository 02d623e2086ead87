"""The hand-back over a real UDP socket to a scripted vehicle: the supervisor follows again (and
so watches for threats) from the autopilot's ACK of the mission mode, not from the HEARTBEAT
that shows it up to a second later; a HEARTBEAT that never shows it is noted in the episode."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.avoidance import AvoidanceParams, AvoidanceSupervisor, Decision, Phase
from companion.avoidance_link import VehicleAvoidance
from companion.connection import MavlinkConnection
from companion.local_frame import LocalFrame
from companion.vehicle_clock import VehicleClock
from mission.binn import Obstacles
from mission.scenario import Home
from tests.companion.peer import VehiclePeer

FRAME = LocalFrame(Home(47.397742, 8.545594, 488.0), unit_m=1.0)
ROUTE = np.array([[0.0, 50.0, 10.0], [40.0, 50.0, 10.0], [80.0, 50.0, 10.0]])
SPEED = 1.7


def resuming_supervisor() -> AvoidanceSupervisor:
    """A supervisor whose episode (an obstacle ahead on the route) has just ended at 12 s."""
    sup = AvoidanceSupervisor(ROUTE, AvoidanceParams(speed=SPEED, separation=2.0), None)
    ahead = Obstacles(np.array([[20.0, 50.0, 10.0]]), np.array([[-3.0, 0.0, 0.0]]), np.array([4.0]))
    sup.observe(0.0, ROUTE[0], np.array([SPEED, 0.0, 0.0]))
    sup.observe(1.0, ROUTE[0] + [SPEED, 0.0, 0.0], np.array([SPEED, 0.0, 0.0]))
    assert sup.check(1.0, ahead, ["obstacle"]) is Decision.START
    sup.observe(12.0, np.array([18.0, 50.0, 10.0]), np.array([SPEED, 0.0, 0.0]))
    assert sup.update(12.0, Obstacles.none()) is Decision.END
    assert sup.phase is Phase.RESUMING
    return sup


async def wait_until(predicate, timeout_s: float, what: str) -> float:
    """Polls ``predicate`` every 5 ms; returns the wall time it first held."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return time.monotonic()
        await asyncio.sleep(0.005)
    raise AssertionError(f"not within {timeout_s} s: {what}")


@pytest.mark.parametrize("shows_mode", [False, True])
def test_the_vehicle_is_followed_again_from_the_mode_ack(shows_mode: bool) -> None:
    async def main() -> None:
        async with MavlinkConnection("udpin://127.0.0.1:0", heartbeat_period_s=0.1) as conn:
            # HEARTBEATs every 1.5 s: far behind the ACK, so the two moments are told apart.
            with VehiclePeer(conn.local_address()[1], heartbeat_period_s=1.5) as peer:
                peer.state.show_modes = shows_mode
                vehicle = await conn.wait_vehicle(1, timeout_s=5.0)
                sup = resuming_supervisor()
                episode = sup.episodes[-1]
                link = VehicleAvoidance(
                    conn, vehicle, sup, VehicleClock(), FRAME,
                    obstacles=lambda now: (Obstacles.none(), [], {}),
                    resume_seq=lambda vertex: vertex + 1,
                )  # fmt: skip
                link._act(Decision.END, 12.0)
                await wait_until(lambda: sup.phase is Phase.FOLLOW, 1.0, "following again")
                # Followed again once the mode command was ACKed, before any HEARTBEAT showed it.
                assert peer.state.custom_mode == (0x04040000 if shows_mode else 0)
                set_current = peer.received_of("MISSION_SET_CURRENT")
                assert [m.seq for m in set_current] == [episode.resume_vertex + 1]
                modes = [
                    m for m in peer.received_of("COMMAND_LONG")
                    if m.command == mav2.MAV_CMD_DO_SET_MODE
                ]  # fmt: skip
                assert [(m.param2, m.param3) for m in modes] == [(4.0, 4.0)]  # PX4 MISSION
                assert episode.handback_s is not None
                if shows_mode:
                    # The hand-back's task ends when a HEARTBEAT shows MISSION (or notes none).
                    await wait_until(lambda: not link._tasks, 5.0, "the hand-back done")
                    assert not any("HEARTBEAT" in note for note in episode.notes)
                else:
                    await wait_until(
                        lambda: any("no HEARTBEAT showed it" in n for n in episode.notes),
                        5.0, "the missing HEARTBEAT noted",
                    )  # fmt: skip
                    assert sup.phase is Phase.FOLLOW  # no retry took the vehicle back
                assert len(peer.received_of("MISSION_SET_CURRENT")) == 1
                await link.close()

    asyncio.run(asyncio.wait_for(main(), timeout=20.0))
