"""The pure parts: kinematics, the mission-transfer state machine, the referee, loss."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from mission.scenario import load_scenario
from simlink import Command, Emulator, EmulatorConfig, Limits, State, VehicleProfile, step
from simlink.mavlink_codec import mavlink
from simlink.mission_items import MissionItem
from simlink.mission_protocol import MissionProtocol, MissionStore, TransferPolicy

LIMITS = Limits(
    max_horizontal_speed=5.0,
    max_climb_rate=2.0,
    max_descent_rate=1.0,
    max_horizontal_accel=3.0,
    max_vertical_accel=2.0,
    max_yaw_rate=np.radians(90.0),
)


def flat(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.zeros(np.broadcast(x, y).shape)


def test_step_respects_limits_and_reaches_targets() -> None:
    state = State.at_rest(np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 10.0]]))
    cmd = Command.idle(2)
    cmd.powered[:] = True
    cmd.target_position[0] = [100.0, 0.0, 10.0]
    cmd.target_position[1] = [0.0, 0.0, 30.0]
    cmd.target_heading[:] = np.nan
    before = state.position.copy()
    dt, prev = 0.05, state
    for _ in range(1200):
        new, _ = step(prev, cmd, LIMITS, dt, flat)
        dv = new.velocity - prev.velocity
        assert np.all(np.hypot(dv[:, 0], dv[:, 1]) <= LIMITS.max_horizontal_accel * dt + 1e-9)
        assert np.all(np.abs(dv[:, 2]) <= LIMITS.max_vertical_accel * dt + 1e-9)
        assert np.all(
            np.hypot(new.velocity[:, 0], new.velocity[:, 1]) <= LIMITS.max_horizontal_speed + 1e-9
        )
        assert np.all(new.velocity[:, 2] <= LIMITS.max_climb_rate + 1e-9)
        turn = np.abs((new.heading - prev.heading + np.pi) % (2 * np.pi) - np.pi)
        assert np.all(turn <= LIMITS.max_yaw_rate * dt + 1e-9)
        prev = new
    assert np.allclose(prev.position, [[100.0, 0.0, 10.0], [0.0, 0.0, 30.0]], atol=0.05)
    assert prev.heading[0] == pytest.approx(np.pi / 2, abs=1e-6)  # faces east, the way it flew
    assert np.array_equal(state.position, before), "step must not modify its input"


def test_step_ground_contact_and_falling() -> None:
    state = State(np.array([[0.0, 0.0, 1.0]]), np.array([[2.0, 0.0, -0.5]]), np.zeros(1))
    cmd = Command.idle(1)  # unpowered: falls
    for _ in range(40):
        state, contact = step(state, cmd, LIMITS, 0.05, flat)
    assert contact[0] and state.position[0, 2] == 0.0
    assert np.all(state.velocity == 0.0)
    with pytest.raises(ValueError, match="dt"):
        step(state, cmd, LIMITS, 0.0, flat)
    with pytest.raises(ValueError, match="max_climb_rate"):
        Limits(1.0, -1.0, 1.0, 1.0, 1.0, 1.0)


def test_profile_scales_with_unit() -> None:
    s = load_scenario("paper:dynamic-1")
    one, km = VehicleProfile.for_scenario(s, 1.0), VehicleProfile.for_scenario(s, 1000.0)
    assert one.cruise_speed_m_s == pytest.approx(s.uavs.speed)
    assert km.cruise_speed_m_s == pytest.approx(1000.0 * s.uavs.speed)
    assert km.takeoff_altitude_m == pytest.approx(1000.0 * one.takeoff_altitude_m)
    assert one.takeoff_altitude_m == pytest.approx(5.07, abs=0.01)  # start height above ground


def _item(seq: int, frame: int = 6) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_mission_item_int_message(
        1, 1, seq, frame, 16, 0, 1, 0, 0, 0, 0, 473_977_000 + seq, 85_456_000, 10.0, 0
    )


def _from(msg: mavlink.MAVLink_message, sysid: int = 245) -> mavlink.MAVLink_message:
    msg._header = mavlink.MAVLink_header(msg.id, srcSystem=sysid, srcComponent=190)
    return msg


def _protocol(policy: TransferPolicy) -> MissionProtocol:
    home = MissionItem(0, 0, 16, 0, 1, 0, 0, 0, 0, 47.0, 8.0, 400.0)
    return MissionProtocol(
        sysid=1,
        compid=1,
        policy=policy,
        store=MissionStore(),
        home_item=lambda: home,
        timeout_s=2.0,
    )


@pytest.mark.parametrize("policy", [TransferPolicy.px4(), TransferPolicy.ardupilot()])
def test_transfer_state_machine(policy: TransferPolicy) -> None:
    p = _protocol(policy)
    out = p.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 2, 0)), "gcs", 0.0)
    req_type = "MISSION_REQUEST_INT" if policy.request_int else "MISSION_REQUEST"
    assert [(m.get_type(), m.seq, r) for m, r in out] == [(req_type, 0, "gcs")]
    # A second client is refused while the first one uploads.
    refused = p.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 1, 0), 246), "other", 0.1)
    assert refused[0][0].type == policy.busy_result and refused[0][1] == "other"
    # Out of order: PX4 ignores it, ArduPilot answers INVALID_SEQUENCE.
    ooo = p.handle(_from(_item(1)), "gcs", 0.2)
    if policy.out_of_order_ack:
        assert ooo[0][0].type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    else:
        assert ooo == []
    assert p.handle(_from(_item(0)), "gcs", 0.3)[0][0].seq == 1
    done = p.handle(_from(_item(1)), "gcs", 0.4)
    assert (
        done[0][0].get_type() == "MISSION_ACK" and done[0][0].type == mavlink.MAV_MISSION_ACCEPTED
    )
    assert len(p.store.items) == 2 and p.store.version == 1
    # A stalled upload retries, then times out, keeping the stored mission.
    p.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 5, 0)), "gcs", 10.0)
    retry = p.poll(10.0 + policy.retry_s + 0.01)
    assert retry and retry[0][0].seq == 0
    gave_up = p.poll(13.0)
    assert not p.uploading
    assert any(m.get_type() == "MISSION_ACK" for m, _ in gave_up) == policy.cancel_ack_on_timeout
    assert len(p.store.items) == 2 and p.store.version == 1
    # Fence and rally: definite answers.
    fence = p.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 3, 1)), "gcs", 20.0)
    assert fence[0][0].type == mavlink.MAV_MISSION_UNSUPPORTED
    count = p.handle(_from(mavlink.MAVLink_mission_request_list_message(1, 1, 2)), "gcs", 20.0)
    assert count[0][0].count == 0
    # Unsupported frame aborts with a proper result and keeps the mission.
    p.handle(_from(mavlink.MAVLink_mission_count_message(1, 1, 1, 0)), "gcs", 30.0)
    bad = p.handle(_from(_item(0, frame=mavlink.MAV_FRAME_BODY_FRD)), "gcs", 30.1)
    assert bad[0][0].type == mavlink.MAV_MISSION_UNSUPPORTED_FRAME and p.store.version == 1
    # Download: ArduPilot serves item 0 as home.
    first = p.handle(_from(mavlink.MAVLink_mission_request_int_message(1, 1, 0, 0)), "gcs", 40.0)[
        0
    ][0]
    assert (first.x == 470_000_000) == policy.home_is_item_zero
    wrong_target = p.handle(_from(mavlink.MAVLink_mission_count_message(7, 1, 1, 0)), "gcs", 50.0)
    assert wrong_target == []


def test_loss_is_seeded_and_drops_that_fraction() -> None:
    async def count(seed: int) -> tuple[int, int]:
        config = EmulatorConfig(
            vehicles=1, unit_m=1.0, loss=0.3, seed=seed, endpoints={0: ["udpout://127.0.0.1:9"]}
        )
        emu = Emulator(config)
        sent = 0
        for _ in range(2000):
            emu.autopilots[0].say(mavlink.MAV_SEVERITY_INFO, "x")
            sent += 1
        return emu.dropped_packets, sent

    a, n = asyncio.run(count(5))
    b, _ = asyncio.run(count(5))
    c, _ = asyncio.run(count(6))
    assert a == b and a != c
    assert 0.25 < a / n < 0.35


def test_referee_counts_threat_incursion_once() -> None:
    emu = Emulator(EmulatorConfig(vehicles=1, unit_m=1.0, endpoints={0: ["udpout://127.0.0.1:9"]}))
    ap = emu.autopilots[0]
    ap.arm()
    ap.flight.follow(np.array([40.0, 60.0, 3.0]), np.full(3, np.nan))  # into threat 2's hemisphere
    for _ in range(1200):
        emu.step()
    ap.flight.follow(np.array([10.0, 50.0, 5.0]), np.full(3, np.nan))
    for _ in range(1200):
        emu.step()
    v = emu.report()["vehicles"][0]
    threats = [c for c in v["collisions"] if c["kind"] == "threat"]
    assert threats == [threats[0]] and threats[0]["with"] == 2
    assert v["min_threat_margin_m"] == pytest.approx(3.0 - 10.0, abs=0.05)


def test_adsb_and_obstacle_distance_report_the_obstacles() -> None:
    emu = Emulator(
        EmulatorConfig(
            vehicles=1, unit_m=1.0, adsb_range_m=500.0, endpoints={0: ["udpout://127.0.0.1:9"]}
        )
    )
    ap = emu.autopilots[0]
    sent: list = []
    ap._send = lambda msg, route: sent.append(msg)
    ap.arm()
    ap.flight.follow(np.array([10.0, 50.0, 13.0]), np.full(3, np.nan))
    for _ in range(200):
        emu.step()
    obs, vel = emu.world.obstacles_m()
    assert np.linalg.norm(vel, axis=1) == pytest.approx([3.0, 3.0])  # moving since take-off
    # Put the vehicle 2 m west of obstacle 0's surface, level with its centre.
    w = emu.world
    pos = w.state.position.copy()
    pos[0] = obs[0] - [w.obstacle_radius_m[0] + 2.0, 0.0, 0.0]
    w.state = State(pos, np.zeros_like(pos), w.state.heading.copy())
    msgs = [m for _, ms in emu.telemetry.due(wall_s=1e9) for m in ms]
    adsb = sorted((m for m in msgs if m.get_type() == "ADSB_VEHICLE"), key=lambda m: m.ICAO_address)
    assert [m.ICAO_address for m in adsb] == [0xC0FFE0, 0xC0FFE1]
    lla = w.to_geodetic(obs)
    for m, (lat, lon, alt), v in zip(adsb, lla, vel, strict=True):
        assert m.lat == round(lat * 1e7) and m.lon == round(lon * 1e7)
        assert m.altitude == pytest.approx(alt * 1000, abs=1)
        assert m.hor_velocity == 300 and m.ver_velocity == 0
        assert m.heading == pytest.approx(np.degrees(np.arctan2(v[0], v[1])) % 360 * 100, abs=1)
        assert (
            m.flags & mavlink.ADSB_FLAGS_VALID_COORDS
            and m.flags & mavlink.ADSB_FLAGS_VALID_VELOCITY
        )
    (od,) = [m for m in msgs if m.get_type() == "OBSTACLE_DISTANCE"]
    assert od.frame == mavlink.MAV_FRAME_BODY_FRD and od.increment == 5
    hits = [d for d in od.distances if d <= od.max_distance]
    assert min(hits) == pytest.approx(200, abs=3)  # 2 m, in cm
    assert od.distances.count(od.max_distance + 1) > 36  # most of the circle is free


def is_fleet(msg) -> bool:
    """An ADSB_VEHICLE from a vehicle's transponder (not an obstacle)."""
    return msg.get_type() == "ADSB_VEHICLE" and msg.ICAO_address & 0xFFFF00 == 0xF1EE00


def test_with_adsb_out_each_receiver_hears_the_other_vehicles_not_itself() -> None:
    emu = Emulator(
        EmulatorConfig(
            vehicles=3, unit_m=1.0, adsb_range_m=500.0, adsb_out=True,
            endpoints={k: [f"udpout://127.0.0.1:{9 + k}"] for k in range(3)},
        )
    )  # fmt: skip
    w = emu.world
    pos = w.state.position.copy()
    pos[1] = pos[0] + [40.0, 30.0, 5.0]  # 50 m from vehicle 1, in range
    pos[2] = pos[0] + [600.0, 0.0, 0.0]  # out of vehicle 1's range
    vel = np.zeros_like(pos)
    vel[1] = [3.0, 4.0, -0.5]
    w.state = State(pos, vel, w.state.heading.copy())
    heard: dict[int, list] = {1: [], 2: [], 3: []}
    for k, ms in emu.telemetry.due(wall_s=1e9):
        heard[k + 1] += [m for m in ms if m.get_type() == "ADSB_VEHICLE" and is_fleet(m)]
    assert [m.ICAO_address for m in heard[1]] == [0xF1EE02]
    (uav2,) = heard[1]
    lat, lon, alt = w.to_geodetic(pos[1:2])[0]
    assert uav2.lat == round(lat * 1e7) and uav2.lon == round(lon * 1e7)
    assert uav2.altitude == pytest.approx(alt * 1000, abs=1)
    assert uav2.hor_velocity == 500 and uav2.ver_velocity == -50
    assert uav2.heading == pytest.approx(np.degrees(np.arctan2(3.0, 4.0)) * 100, abs=1)
    assert uav2.callsign == "UAV2" and uav2.emitter_type == mavlink.ADSB_EMITTER_TYPE_UAV
    assert sorted(m.ICAO_address for m in heard[2]) == [0xF1EE01]
    assert heard[3] == []
    # Without ADS-B Out no receiver hears a vehicle.
    quiet = Emulator(
        EmulatorConfig(
            vehicles=3,
            unit_m=1.0,
            adsb_range_m=500.0,
            endpoints={k: [f"udpout://127.0.0.1:{9 + k}"] for k in range(3)},
        )
    )
    quiet.world.state = State(pos, vel, w.state.heading.copy())
    msgs = [m for _, ms in quiet.telemetry.due(wall_s=1e9) for m in ms]
    assert [m for m in msgs if m.get_type() == "ADSB_VEHICLE"] and not any(map(is_fleet, msgs))


def test_a_leg_is_flown_along_the_straight_line_in_3d() -> None:
    """With a leg start, climb and horizontal motion stay in proportion (PX4 and ArduPilot fly
    the line between waypoints); without one, the channels are independent."""
    start = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 10.0]])
    target = np.array([40.0, 0.0, 20.0])
    state = State.at_rest(start)
    cmd = Command.idle(2)
    cmd.powered[:] = True
    cmd.target_position[:] = target
    cmd.speed_limit[:] = 4.0
    cmd.track_start[0] = start[0]  # vehicle 0 flies the leg, vehicle 1 has none
    worst = [0.0, 0.0]
    for _ in range(600):
        state, _ = step(state, cmd, LIMITS, 0.05, flat)
        for i in range(2):
            p = state.position[i]
            off_line = abs(p[2] - (10.0 + 10.0 * p[0] / 40.0))  # height above the line at x
            worst[i] = max(worst[i], off_line)
    assert np.allclose(state.position, target, atol=0.1)
    assert worst[0] < 0.3  # on the line (within the cross-track correction's lag)
    assert worst[1] > 3.0  # climbs first, then flies level: far off the line


def test_ardupilot_guided_follows_a_stream_of_setpoints_with_feed_forward() -> None:
    emu = Emulator(
        EmulatorConfig(
            vehicles=1, autopilot="ardupilot", unit_m=1.0, endpoints={0: ["tcpin://127.0.0.1:9"]}
        )
    )
    ap = emu.autopilots[0]
    ap._send = lambda msg, route: None
    ap.arm()
    ap.flight.takeoff(ap.flight.position[2] + 10.0, tolerance_m=0.1)
    for _ in range(400):
        emu.step()
    assert ap.request_mode_number(4) == mavlink.MAV_RESULT_ACCEPTED  # GUIDED
    here = ap.flight.position.copy()
    lla = emu.world.to_geodetic
    mask = 0b0000110111000000  # position and velocity, no acceleration, no yaw
    for k in range(40):  # 2 s of setpoints at 20 Hz moving east at 2 m/s
        target = here + np.array([2.0 * 0.05 * k, 0.0, 0.0])
        lat, lon, alt = lla(target)
        msg = mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, mavlink.MAV_FRAME_GLOBAL_INT, mask, round(lat * 1e7), round(lon * 1e7),
            alt, 0.0, 2.0, 0.0, 0, 0, 0, 0, 0,
        )  # fmt: skip
        ap.handle(msg, (0, None))
        emu.step()
    assert np.allclose(emu.world.command.target_position[0], target, atol=0.01)
    assert emu.world.command.target_velocity[0, 0] == pytest.approx(2.0)  # east, feed-forward
    assert ap.flight.velocity[0] > 1.0  # moving with the stream, not holding the first point
