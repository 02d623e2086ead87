"""simlink as a subprocess, driven by plain pymavlink clients (as SITL scripts drive SITL)."""

from __future__ import annotations

import json
import signal
import socket
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simlink.process import SimlinkProcess
from simlink.transport import EndpointSpec
from tests.simlink.helpers import Client, free_ports, offset

BASE = ["--unit-m", "1", "--seed", "3"]
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def _px4(port: int, *extra: str) -> list[str]:
    return [*BASE, "--vehicles", "1", "--endpoint", f"0=udpout://127.0.0.1:{port}", *extra]


def _home(client: Client) -> tuple[float, float, float]:
    hp = client.wait("HOME_POSITION", 10)
    return hp.latitude * 1e-7, hp.longitude * 1e-7, hp.altitude * 1e-3


def test_legacy_mission_item_upload_out_of_order_and_stalled_count_keep_old_mission(
    tmp_path,
) -> None:
    (port,) = free_ports(1)
    with SimlinkProcess([*_px4(port, "--speedup", "5", "--transfer-timeout-s", "1.0")]) as sim:
        c = Client(f"udpin:127.0.0.1:{port}")
        c.heartbeat()
        lat, lon, _ = _home(c)
        pts = [offset(lat, lon, 5.0 * k, 0.0) for k in range(1, 4)]
        legacy = [(3, 16, 0, 0, 0, 0, la, lo, 6.0) for la, lo in pts]
        # Legacy MISSION_ITEM: PX4 switches to MISSION_REQUEST once it sees a float item.
        assert c.upload(legacy, legacy=True) == mavlink.MAV_MISSION_ACCEPTED
        first = c.download()
        # float32 latitude of the legacy message: about 4e-6 degrees of resolution
        assert [m.x * 1e-7 for m in first] == pytest.approx([p[0] for p in pts], abs=1e-5)
        # PX4 reports items in the frame numbering of the request (MISSION_REQUEST_INT: 6)
        assert all(m.frame == 6 and m.z == pytest.approx(6.0) for m in first)

        # An out-of-order item is ignored (PX4) and the item is requested again.
        ts = c.conn.target_system
        c.mav.mission_count_send(ts, 1, 2, 0)
        req = c.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST"], 5)
        assert req.seq == 0
        la, lo = offset(lat, lon, 30.0, 30.0)
        c.mav.mission_item_int_send(
            ts, 1, 1, 6, 16, 0, 1, 0, 0, 0, 0, round(la * 1e7), round(lo * 1e7), 7.0, 0
        )
        again = c.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], 5)
        assert again.get_type() == "MISSION_REQUEST_INT" and again.seq == 0
        # Never complete it: the upload times out and the old mission stays.
        time.sleep(1.6)
        kept = c.download()
        assert len(kept) == 3
        assert [m.x for m in kept] == [m.x for m in first]
        c.close()
    assert sim.returncode == 0


def test_denied_commands_and_offboard_loss_falls_back_to_hold() -> None:
    (port,) = free_ports(1)
    with SimlinkProcess([*_px4(port, "--speedup", "2")]):
        c = Client(f"udpin:127.0.0.1:{port}")
        c.heartbeat()
        # No setpoint stream yet: PX4 refuses OFFBOARD.
        r = c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
        assert r == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        # No mission: MISSION_START is denied; a manual mode has no RC.
        assert c.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == mavlink.MAV_RESULT_DENIED
        assert (
            c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 3, 0)
            == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        )
        assert c.command(31999) == mavlink.MAV_RESULT_UNSUPPORTED

        def setpoint() -> None:
            # 6 m above the local origin (LOCAL_NED, position only, yaw ignored).
            c.mav.set_position_target_local_ned_send(
                0, c.conn.target_system, 1, 1, 0b110111111000, 0, 0, -6, 0, 0, 0, 0, 0, 0, 0, 0
            )

        for _ in range(5):
            setpoint()
            time.sleep(0.05)
        assert c.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == ACCEPTED
        assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        # Disarming in flight is refused without the force magic.
        t_end = time.monotonic() + 8
        while time.monotonic() < t_end:
            setpoint()
            lp = c.conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.1)
            if lp is not None and lp.z < -5.5:
                break
        else:
            pytest.fail("the vehicle did not climb to the offboard setpoint")
        assert (
            c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0)
            == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        )
        # Stop streaming: after COM_OF_LOSS_T (1 s simulated) the vehicle holds (AUTO.LOITER).
        text = c.wait("STATUSTEXT", 10, lambda m: "offboard" in m.text.lower())
        assert text.severity <= mavlink.MAV_SEVERITY_CRITICAL
        hold = (4 << 16) | (3 << 24)
        hb = c.wait("HEARTBEAT", 5, lambda m: m.get_srcComponent() == 1)
        assert hb.custom_mode == hold and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        lp = c.wait("LOCAL_POSITION_NED", 5)
        assert lp.z < -4.0, "holding in the air, not falling"
        c.close()


def test_flight_into_terrain_is_a_collision_and_sigint_writes_report(tmp_path) -> None:
    (port,) = free_ports(1)
    report = tmp_path / "report.json"
    sim = SimlinkProcess([*_px4(port, "--speedup", "20", "--report", str(report))])
    with sim:
        c = Client(f"udpin:127.0.0.1:{port}")
        c.heartbeat()
        lat, lon, _ = _home(c)
        # The hill at (30, 20) rises 9 m above the 0.5 m base; fly through it 2 m above home.
        hill = offset(lat, lon, 20.0 - 50.0, 30.0 - 10.0)
        items = [(6, 22, 0, 0, 0, 0, lat, lon, 2.0), (6, 16, 0, 0, 0, 0, hill[0], hill[1], 2.0)]
        assert c.upload(items) == mavlink.MAV_MISSION_ACCEPTED
        assert c.command(mavlink.MAV_CMD_MISSION_START, 0, 0) == ACCEPTED
        crash = c.wait("STATUSTEXT", 30, lambda m: "crash" in m.text.lower())
        assert crash.severity == mavlink.MAV_SEVERITY_EMERGENCY
        hb = c.wait("HEARTBEAT", 5, lambda m: m.get_srcComponent() == 1)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        c.close()
        sim.stop(signal.SIGINT)
    assert sim.returncode == 0
    rep = json.loads(report.read_text())
    v = rep["vehicles"][0]
    kinds = [col["kind"] for col in v["collisions"]]
    assert "terrain" in kinds
    assert v["min_terrain_clearance_m"] == 0.0
    assert len(v["track"]) >= 2 and v["track"][-1][0] >= v["track"][0][0]
    assert v["distance_m"] > 5.0


ARDUCOPTER_MODES = {"GUIDED": 4, "AUTO": 3, "LAND": 9}


def test_arducopter_sitl_script_runs_unchanged() -> None:
    """The classic pymavlink ArduCopter SITL script: heartbeat, upload, GUIDED, arm, takeoff,
    AUTO, LAND, wait for the automatic disarm."""
    (port,) = free_ports(1, socket.SOCK_STREAM)
    args = [
        *BASE,
        "--autopilot",
        "ardupilot",
        "--vehicles",
        "1",
        "--speedup",
        "10",
        "--endpoint",
        f"0=tcpin://127.0.0.1:{port}",
    ]
    with SimlinkProcess(args):
        master = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}")
        master.wait_heartbeat(timeout=10)
        assert master.mode_mapping()["GUIDED"] == ARDUCOPTER_MODES["GUIDED"]
        master.mav.request_data_stream_send(
            master.target_system, master.target_component, mavlink.MAV_DATA_STREAM_ALL, 10, 1
        )
        ekf = master.recv_match(type="EKF_STATUS_REPORT", blocking=True, timeout=10)
        assert ekf is not None and ekf.flags & mavlink.EKF_POS_HORIZ_ABS
        gps = master.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=10)
        lat, lon = gps.lat * 1e-7, gps.lon * 1e-7
        wps = [(0, 16, lat, lon, 0.0)]  # item 0: home
        wps += [(3, 22, lat, lon, 5.0)]
        for k in range(1, 4):
            la, lo = offset(lat, lon, 4.0 * k, 2.0 * k)
            wps.append((3, 16, la, lo, 5.0))
        master.mav.mission_count_send(master.target_system, master.target_component, len(wps))
        while True:
            msg = master.recv_match(
                type=["MISSION_REQUEST", "MISSION_ACK"], blocking=True, timeout=10
            )
            assert msg is not None, "no mission request"
            if msg.get_type() == "MISSION_ACK":
                assert msg.type == mavlink.MAV_MISSION_ACCEPTED
                break
            frame, cmd, la, lo, alt = wps[msg.seq]
            master.mav.mission_item_send(
                master.target_system,
                master.target_component,
                msg.seq,
                frame,
                cmd,
                0,
                1,
                0,
                0,
                0,
                0,
                la,
                lo,
                alt,
            )
        master.set_mode("GUIDED")
        master.arducopter_arm()
        master.motors_armed_wait()
        master.mav.command_long_send(
            master.target_system,
            master.target_component,
            mavlink.MAV_CMD_NAV_TAKEOFF,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            5,
        )
        ack = master.recv_match(
            type="COMMAND_ACK", blocking=True, timeout=5, condition="COMMAND_ACK.command==22"
        )
        assert ack.result == ACCEPTED
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            m = master.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=1)
            if m is not None and m.relative_alt > 4500:
                break
        else:
            pytest.fail("take-off did not reach 4.5 m")
        master.set_mode("AUTO")
        reached = master.recv_match(
            type="MISSION_ITEM_REACHED",
            blocking=True,
            timeout=30,
            condition="MISSION_ITEM_REACHED.seq==4",
        )
        assert reached is not None
        master.set_mode("LAND")
        deadline = time.monotonic() + 40
        while time.monotonic() < deadline and master.motors_armed():
            master.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        assert not master.motors_armed(), "ArduCopter disarms by itself after landing"
        # Item 0 downloads as the current home position.
        master.mav.mission_request_list_send(master.target_system, master.target_component)
        count = master.recv_match(type="MISSION_COUNT", blocking=True, timeout=5)
        assert count.count == len(wps)
        master.close()


def test_corrupt_and_hostile_packets_do_not_crash_it(tmp_path) -> None:
    (port,) = free_ports(1)
    report = tmp_path / "r.json"
    with SimlinkProcess([*_px4(port, "--speedup", "5", "--report", str(report))]) as sim:
        c = Client(f"udpin:127.0.0.1:{port}")
        c.heartbeat()
        vehicle_port = EndpointSpec.parse(sim.vehicles[0]["endpoints"][0]).local_port
        vehicle_addr = ("127.0.0.1", vehicle_port)
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        good = mavlink.MAVLink(None, 245, 190)
        good.robust_parsing = True
        frame = mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1).pack(good)
        bad_crc = frame[:-2] + bytes([frame[-2] ^ 0xFF, frame[-1]])
        unknown = bytearray(frame)
        unknown[7:10] = (60000).to_bytes(3, "little")
        hostile = [
            b"\x00" * 300,
            bytes(range(256)) * 4,
            bad_crc,
            frame[:9],
            bytes(unknown),
            b"\xfd\xff" + b"\xff" * 400,
            struct.pack("<B", 0xFE) * 1000,
            mavlink.MAVLink_mission_count_message(99, 1, 65535, 0).pack(good),  # wrong target
            mavlink.MAVLink_command_long_message(1, 1, 176, 0, *([float("nan")] * 7)).pack(good),
            mavlink.MAVLink_set_position_target_global_int_message(
                0, 1, 1, 6, 0, 10**9, -(10**9), float("inf"), 0, 0, 0, 0, 0, 0, 0, 0
            ).pack(good),
        ]
        for _ in range(20):
            for pkt in hostile:
                raw.sendto(pkt, vehicle_addr)
        raw.close()
        # Still alive and answering (UDP may drop what arrived while the flood was queued,
        # so ask again, as a real client would).
        for _ in range(20):
            c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
            try:
                pv = c.wait("PARAM_VALUE", 0.5, lambda m: m.param_id == "MIS_TAKEOFF_ALT")
                break
            except TimeoutError:
                continue
        else:
            pytest.fail("the vehicle stopped answering after the flood")
        assert pv.param_value > 0
        c.mav.mission_count_send(1, 1, 65535, 0)  # far too many items
        no_space = c.wait("MISSION_ACK", 5)
        assert no_space.type == mavlink.MAV_MISSION_NO_SPACE
        c.wait("HEARTBEAT", 5)
        c.close()
    assert sim.returncode == 0
    assert json.loads(report.read_text())["bad_packets"] > 0


def test_bad_arguments_exit_2_with_one_line() -> None:
    for args in (
        ["--autopilot", "px4", "--endpoint", "0=http://x:1"],
        ["--scenario", "nope.toml"],
        ["--loss", "1.5"],
    ):
        sim = SimlinkProcess(args, ready_timeout_s=20)
        with pytest.raises(Exception, match="did not become ready"):
            sim.start()
        assert sim.returncode == 2
        assert len(sim.stderr.strip().splitlines()) == 1 and "simlink: error" in sim.stderr
