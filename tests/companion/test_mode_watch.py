"""Control taken away during an episode, over a real UDP socket to a scripted vehicle: from a
failsafe hold (PX4 holds when its offboard setpoints stop for COM_OF_LOSS_T) the companion
takes the vehicle back; from any other mode (a pilot's) it lets the vehicle go and takes no
new episode until the vehicle flies its mission again."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.avoidance import AvoidanceParams, AvoidanceSupervisor, Decision, Phase
from companion.avoidance_link import VehicleAvoidance
from companion.connection import MavlinkConnection
from companion.protocols.modes import custom_mode_for
from companion.vehicle_clock import VehicleClock
from mission.binn import Obstacles
from tests.companion.peer import VehiclePeer
from tests.companion.test_hand_back import FRAME, ROUTE, SPEED, wait_until

PX4 = mav2.MAV_AUTOPILOT_PX4
AHEAD = Obstacles(np.array([[15.0, 50.0, 10.0]]), np.zeros((1, 3)), np.array([4.0]))
"""A still obstacle on the route ahead: the episode goes on for as long as the test runs."""


def set_modes(peer: VehiclePeer) -> list[tuple[float, float]]:
    """(main, sub) of every MAV_CMD_DO_SET_MODE the peer received (PX4 packing)."""
    return [
        (m.param2, m.param3)
        for m in peer.received_of("COMMAND_LONG")
        if m.command == mav2.MAV_CMD_DO_SET_MODE
    ]


async def supervised(conn, clock: VehicleClock, *, retakes: int = 5):
    """The link of vehicle 1, flying its route with ``AHEAD`` in the way, and its supervisor."""
    vehicle = await conn.wait_vehicle(1, timeout_s=5.0)
    sup = AvoidanceSupervisor(ROUTE, AvoidanceParams(speed=SPEED, separation=2.0), None)
    sup.observe(clock.now(), ROUTE[0], np.array([SPEED, 0.0, 0.0]))
    link = VehicleAvoidance(
        conn, vehicle, sup, clock, FRAME,
        obstacles=lambda t: (AHEAD, ["obstacle"], {}),
        resume_seq=lambda vertex: vertex + 1, retakes=retakes,
    )  # fmt: skip
    return link, sup


async def avoiding(conn, peer, clock: VehicleClock, *, retakes: int = 5):
    """A link whose vehicle was taken over (a HEARTBEAT shows OFFBOARD) for an episode, its
    supervisor and the task that feeds it the vehicle's HEARTBEATs."""
    link, sup = await supervised(conn, clock, retakes=retakes)
    assert link.check(clock.now()) is Decision.START
    feeder = feed_heartbeats(conn, link, clock)
    offboard = custom_mode_for(PX4, "OFFBOARD")
    await wait_until(lambda: peer.state.custom_mode == offboard, 3.0, "OFFBOARD switched")
    await wait_until(lambda: link._controlled, 2.0, "a HEARTBEAT showing OFFBOARD seen")
    return link, sup, feeder


def feed_heartbeats(conn, link: VehicleAvoidance, clock: VehicleClock) -> asyncio.Task:
    """The fleet loop's part: every HEARTBEAT of the vehicle goes to the link."""

    async def loop() -> None:
        async for msg in conn.messages("HEARTBEAT"):
            if msg.get_srcSystem() == 1:
                link.on_heartbeat(int(msg.custom_mode), clock.now())

    return asyncio.get_running_loop().create_task(loop())


def test_a_failsafe_hold_is_taken_back_and_the_episode_goes_on() -> None:
    async def main() -> None:
        async with MavlinkConnection("udpin://127.0.0.1:0", heartbeat_period_s=0.1) as conn:
            with VehiclePeer(conn.local_address()[1], heartbeat_period_s=0.1) as peer:
                peer.state.show_modes = True
                clock = VehicleClock()
                link, sup, feeder = await avoiding(conn, peer, clock, retakes=1)
                try:
                    assert set_modes(peer) == [(6.0, 0.0)]
                    # PX4's failsafe: no setpoint for COM_OF_LOSS_T, the vehicle holds.
                    peer.state.custom_mode = custom_mode_for(PX4, "LOITER")
                    await wait_until(lambda: len(set_modes(peer)) == 2, 3.0, "a take-back")
                    assert set_modes(peer) == [(6.0, 0.0), (6.0, 0.0)]
                    episode = sup.episodes[-1]
                    assert any(
                        "left OFFBOARD for LOITER; taking it back" in n for n in episode.notes
                    )
                    assert sup.phase is Phase.AVOIDING and not link.released
                    await wait_until(lambda: link._controlled, 2.0, "OFFBOARD shown again")
                    # One take-back allowed: a second hold leaves the vehicle to its autopilot.
                    peer.state.custom_mode = custom_mode_for(PX4, "LOITER")
                    await wait_until(lambda: link.released, 3.0, "the vehicle let go")
                    assert len(set_modes(peer)) == 2
                    assert sup.phase is Phase.FOLLOW and episode.end_s is not None
                    assert not episode.rejoined and episode.handback_s is None
                    assert any("left to it" in n for n in episode.notes)
                    setpoints = len(peer.received_of("SET_POSITION_TARGET_GLOBAL_INT"))
                    await asyncio.sleep(0.3)
                    assert len(peer.received_of("SET_POSITION_TARGET_GLOBAL_INT")) == setpoints
                finally:
                    feeder.cancel()
                await link.close()

    asyncio.run(asyncio.wait_for(main(), timeout=20.0))


def test_a_mode_somebody_else_chose_ends_the_episode_until_the_mission_flies_again() -> None:
    async def main() -> None:
        async with MavlinkConnection("udpin://127.0.0.1:0", heartbeat_period_s=0.1) as conn:
            with VehiclePeer(conn.local_address()[1], heartbeat_period_s=0.1) as peer:
                peer.state.show_modes = True
                clock = VehicleClock()
                link, sup, feeder = await avoiding(conn, peer, clock)
                try:
                    peer.state.custom_mode = custom_mode_for(PX4, "POSCTL")  # the pilot's sticks
                    await wait_until(lambda: link.released, 3.0, "the vehicle let go")
                    episode = sup.episodes[-1]
                    assert any("left OFFBOARD for POSCTL; left to it" in n for n in episode.notes)
                    assert sup.phase is Phase.FOLLOW and episode.handback_s is None
                    # No take-back, no hand-back: neither a mode command nor a current item.
                    await asyncio.sleep(0.5)
                    assert set_modes(peer) == [(6.0, 0.0)]
                    assert peer.received_of("MISSION_SET_CURRENT") == []
                    # The threat is still there, but the pilot has the vehicle.
                    now = clock.now()
                    sup.observe(now, ROUTE[0], np.array([SPEED, 0.0, 0.0]))
                    assert link.check(now) is Decision.NONE and len(sup.episodes) == 1
                    # Back in its mission, the vehicle is supervised again.
                    peer.state.custom_mode = custom_mode_for(PX4, "MISSION")
                    await wait_until(lambda: not link.released, 2.0, "MISSION seen")
                    now = clock.now()
                    sup.observe(now, ROUTE[0], np.array([SPEED, 0.0, 0.0]))
                    assert link.check(now) is Decision.START and len(sup.episodes) == 2
                finally:
                    feeder.cancel()
                await link.close()

    asyncio.run(asyncio.wait_for(main(), timeout=20.0))


def test_the_take_over_is_stamped_when_the_autopilot_acks_not_when_a_heartbeat_shows_it() -> None:
    async def main() -> None:
        async with MavlinkConnection("udpin://127.0.0.1:0", heartbeat_period_s=0.1) as conn:
            with VehiclePeer(conn.local_address()[1], heartbeat_period_s=0.1) as peer:
                peer.state.show_modes = True
                clock = VehicleClock()
                link, sup = await supervised(conn, clock)
                peer.state.heartbeats = False  # the mode is shown only when the test says so
                assert link.check(clock.now()) is Decision.START
                await wait_until(lambda: set_modes(peer), 3.0, "OFFBOARD commanded")
                acked_s = clock.now()  # the peer ACKs as it receives the command
                await asyncio.sleep(0.6)
                episode = sup.episodes[-1]
                assert episode.takeover_s is None  # not confirmed yet
                peer.heartbeat(1)  # shows OFFBOARD, 0.6 s after the ACK
                await wait_until(lambda: episode.takeover_s is not None, 2.0, "take-over")
                assert episode.takeover_s == pytest.approx(acked_s, abs=0.15)
                assert clock.now() - episode.takeover_s > 0.5
                await link.close()

    asyncio.run(asyncio.wait_for(main(), timeout=20.0))
