"""``mission upload|download|clear`` (and ``companion mission ...``) end to end over UDP
against an independent pymavlink vehicle peer: formats, exit codes, refusals."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion import cli as companion_cli
from companion.items import GeoPoint, MissionItem
from companion.mission_files import read_mission_file
from companion.plan_file import load_plan_file, plan_uav
from companion.plan_mission import planned_route, route_to_mission
from mission import cli as mission_cli
from tests.companion.peer import VehiclePeer
from tests.companion.test_mission_files import EXPECTED

DATA = Path(__file__).parent / "data"
ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture
def vehicle():
    port = free_port()
    with VehiclePeer(port) as peer:
        yield peer, f"udpin://127.0.0.1:{port}"


def peer_items(peer) -> list[MissionItem]:
    return [MissionItem.from_message(m) for m in peer.state.mission]


def test_upload_then_download_a_qgc_plan_in_both_formats(vehicle, tmp_path, capsys):
    peer, url = vehicle
    assert (
        mission_cli.main(["upload", "--connect", url, "--sysid", "1", str(DATA / "golden.plan")])
        == 0
    )
    assert "vehicle 1 (PX4): uploaded 5 mission items" in capsys.readouterr().out
    assert peer_items(peer) == list(EXPECTED.items)
    for name in ("back.plan", "back.waypoints"):
        out = tmp_path / name
        assert mission_cli.main(["download", "--connect", url, "--sysid", "1", "-o", str(out)]) == 0
        back = read_mission_file(out)
        assert back.items == EXPECTED.items
        assert back.home is not None and back.home.alt_m == pytest.approx(
            488.0
        )  # from HOME_POSITION


def test_upload_a_waypoints_file_with_the_companion_console(vehicle):
    peer, url = vehicle
    assert (
        companion_cli.main(
            ["mission", "upload", "--connect", url, "--sysid", "1", str(DATA / "golden.waypoints")]
        )
        == 0
    )
    assert peer_items(peer) == list(EXPECTED.items)


def test_upload_a_plan_json_converts_and_validates(vehicle):
    peer, url = vehicle
    plan = load_plan_file(DATA / "golden-plan.json")
    route = planned_route(plan.scenario, plan_uav(plan, 1))
    peer.home = (473977420, 85455940, 488_000)
    assert (
        mission_cli.main(
            ["upload", "--connect", url, "--sysid", "1", str(DATA / "golden-plan.json")]
        )
        == 0
    )
    expected = route_to_mission(
        plan.scenario, route, vehicle_home=GeoPoint(47.397742, 8.545594, 488.0)
    )
    assert peer_items(peer) == list(expected.items)
    assert [m.command for m in peer.state.mission][:2] == [
        mav2.MAV_CMD_NAV_TAKEOFF,
        mav2.MAV_CMD_DO_CHANGE_SPEED,
    ]
    assert (
        peer.received_of("COMMAND_LONG")[0].command == mav2.MAV_CMD_REQUEST_MESSAGE
    )  # asked for home


def test_refused_upload_exits_3_and_keeps_the_old_mission(vehicle, capsys):
    peer, url = vehicle
    assert (
        mission_cli.main(["upload", "--connect", url, "--sysid", "1", str(DATA / "golden.plan")])
        == 0
    )
    peer.state.refuse_upload = mav2.MAV_MISSION_NO_SPACE
    rc = mission_cli.main(
        ["upload", "--connect", url, "--sysid", "1", str(DATA / "golden.waypoints")]
    )
    assert rc == 3
    assert "refused by the vehicle: MAV_MISSION_NO_SPACE" in capsys.readouterr().err
    assert peer_items(peer) == list(EXPECTED.items)


def test_invalid_mission_exits_2_and_sends_nothing(vehicle, tmp_path, capsys):
    peer, url = vehicle
    plan = (
        (DATA / "golden-plan.json")
        .read_text()
        .replace("[40.0, 30.0, 6.0], [70.0", "[50.0, 15.0, 4.0], [70.0", 1)
    )
    bad = tmp_path / "bad-plan.json"
    bad.write_text(plan)
    rc = mission_cli.main(["upload", "--connect", url, "--sysid", "1", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and "UAV 1's mission refused before upload" in err and "inside threat 0" in err
    assert "MISSION_COUNT" not in peer.received_types()


def test_file_mission_checked_against_a_scenario(vehicle, tmp_path, capsys):
    peer, url = vehicle
    rc = mission_cli.main(
        [
            "upload",
            "--connect",
            url,
            "--sysid",
            "1",
            "--scenario",
            "paper:dynamic-1",
            str(DATA / "golden.plan"),
        ]
    )
    assert rc == 2 and "refused before upload" in capsys.readouterr().err
    assert "MISSION_COUNT" not in peer.received_types()


def test_clear_without_sysid_finds_the_only_vehicle(vehicle, capsys):
    peer, url = vehicle
    assert (
        mission_cli.main(["upload", "--connect", url, "--sysid", "1", str(DATA / "golden.plan")])
        == 0
    )
    assert mission_cli.main(["clear", "--connect", url]) == 0
    assert "mission cleared" in capsys.readouterr().out
    assert peer.state.mission == []


def test_several_vehicles_need_a_sysid(tmp_path, capsys):
    port = free_port()
    with VehiclePeer(port, sysids=(1, 2)):
        rc = mission_cli.main(["clear", "--connect", f"udpin://127.0.0.1:{port}"])
    assert (
        rc == 2
        and "several vehicles answer (1, 2); choose one with --sysid" in capsys.readouterr().err
    )


def test_no_vehicle_exits_4(capsys):
    rc = mission_cli.main(
        ["clear", "--connect", f"udpin://127.0.0.1:{free_port()}", "--timeout", "0.3"]
    )
    assert rc == 4 and "no HEARTBEAT from any vehicle within 0.3 s" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["upload", "--connect", "udpin://127.0.0.1:1", "missing.plan"],
            "missing.plan: no such file",
        ),
        (
            ["upload", "--connect", "bogus", str(DATA / "golden.plan")],
            "'bogus': not a connection URL",
        ),
        (
            ["upload", "--connect", "udpin://127.0.0.1:1", "--uav", "1", str(DATA / "golden.plan")],
            "--uav only applies to plan.json",
        ),
        (
            [
                "upload",
                "--connect",
                "udpin://127.0.0.1:1",
                "--uav",
                "4",
                str(DATA / "golden-plan.json"),
            ],
            "the plan has no UAV 4",
        ),
        (
            [
                "upload",
                "--connect",
                "udpin://127.0.0.1:1",
                "--unit-m",
                "-3",
                str(DATA / "golden-plan.json"),
            ],
            "unit_m must be a positive number",
        ),
        (
            ["download", "--connect", "udpin://127.0.0.1:1", "-o", "out.csv"],
            "cannot tell the format from the extension '.csv'",
        ),
    ],
)
def test_bad_input_exits_2_with_one_line(argv, message, capsys):
    assert mission_cli.main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_python_dash_m_companion_runs():
    out = subprocess.run(
        [sys.executable, "-m", "companion", "mission", "download", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert out.returncode == 0 and "--output" in out.stdout and "exit codes" in out.stdout
    assert out.stderr == ""


@pytest.mark.parametrize(
    ("sig", "code", "text"),
    [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")],
)
def test_signals_stop_a_waiting_command_cleanly(sig, code, text):
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(30)
    url = f"udpout://127.0.0.1:{listener.getsockname()[1]}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission", "clear", "--connect", url, "--timeout", "60"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        listener.recvfrom(2048)  # its first HEARTBEAT: it is up and waiting for a vehicle
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        listener.close()
    assert proc.returncode == code and text in err and "Traceback" not in err
