"""Robustness of the mission path against a vehicle that misbehaves: a hostile peer answering
with garbage, corrupt frames, wrong and out-of-range sequence numbers, stale and odd acks in the
middle of an upload or download (the client ends in success or a typed error, never a crash);
and Ctrl-C in the middle of ``mission upload`` / ``mission download`` (exit 130, no partial
output file)."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.connection import MavlinkConnection
from companion.items import GeoPoint, MissionItem
from companion.mission_files import write_mission_file
from companion.protocols.mission import MissionDownload, MissionTransferError, VerifiedUpload
from tests.companion.emulator import free_port, run, survey_mission
from tests.companion.peer import VehiclePeer

ROOT = Path(__file__).resolve().parents[2]
HOME = GeoPoint(47.397742, 8.545594, 488.0)
MISSION_TYPES = {"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT"}


class HostileVehicle(VehiclePeer):
    """A vehicle whose mission server, at every step, may misbehave (drawn from ``rng``):
    garbage datagrams, a valid frame with a corrupt CRC instead of its answer, requests for
    items already sent or addressed to another system, early ACCEPTED acks, silence, items
    with the wrong sequence number in downloads, and rarely a fatal move (a request beyond the
    mission, an error ack with an arbitrary result). Otherwise it follows the protocol."""

    def __init__(self, port: int, rng: np.random.Generator) -> None:
        super().__init__(port)
        self.rng = rng
        self.expected = 0
        self.count = 0
        self.incoming: list = []
        self.stored: list = []
        self.fatal_moves = 0

    def _mission_reply(self, partner, make_honest) -> None:
        r, rng = self.rng.random(), self.rng
        if r < 0.08:
            self.send_raw(
                rng.integers(0, 256, int(rng.integers(1, 300))).astype(np.uint8).tobytes()
            )
        elif r < 0.16:
            data = bytearray(self.packed(make_honest()))
            data[-1] ^= 0xFF  # bad CRC: the client must ignore it and ask again
            self.send_raw(bytes(data))
            return
        elif r < 0.22:
            return  # silence
        elif r < 0.28 and self.count:
            self.send(
                mav2.MAVLink_mission_request_int_message(
                    *partner, int(rng.integers(0, max(self.expected, 1))), 0
                )
            )
        elif r < 0.32 and self.count:
            self.send(
                mav2.MAVLink_mission_request_int_message(77, 1, int(rng.integers(0, self.count)), 0)
            )
        elif r < 0.36:
            self.send(mav2.MAVLink_mission_ack_message(*partner, mav2.MAV_MISSION_ACCEPTED, 0))
        elif r < 0.375 and self.count:
            self.fatal_moves += 1
            self.send(
                mav2.MAVLink_mission_request_int_message(
                    *partner, self.count + int(rng.integers(0, 5)), 0
                )
            )
            return
        elif r < 0.39:
            self.fatal_moves += 1
            self.send(mav2.MAVLink_mission_ack_message(*partner, int(rng.integers(1, 256)), 0))
            return
        self.send(make_honest())

    def _handle(self, msg, sysid: int) -> None:
        kind = msg.get_type()
        if kind not in MISSION_TYPES:
            super()._handle(msg, sysid)
            return
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            self.count, self.expected, self.incoming = msg.count, 0, []
        elif kind == "MISSION_ITEM_INT" and self.count:
            if msg.seq == self.expected:
                self.incoming.append(msg)
                self.expected += 1
            if self.expected == self.count:
                self.stored, self.count = list(self.incoming), 0
                self.send(mav2.MAVLink_mission_ack_message(*partner, mav2.MAV_MISSION_ACCEPTED, 0))
                return
        elif kind == "MISSION_REQUEST_LIST":
            self._mission_reply(
                partner, lambda: mav2.MAVLink_mission_count_message(*partner, len(self.stored), 0)
            )
            return
        elif kind == "MISSION_REQUEST_INT":
            if msg.seq < len(self.stored):
                seq = (
                    msg.seq
                    if self.rng.random() < 0.8
                    else int(self.rng.integers(0, len(self.stored)))
                )
                it = self.stored[seq]
                self._mission_reply(
                    partner,
                    lambda: mav2.MAVLink_mission_item_int_message(
                        *partner, seq, it.frame, it.command, 0, it.autocontinue, it.param1,
                        it.param2, it.param3, it.param4, it.x, it.y, it.z, 0,
                    ),
                )  # fmt: skip
            return
        if self.count:
            self._mission_reply(
                partner,
                lambda: mav2.MAVLink_mission_request_int_message(*partner, self.expected, 0),
            )


def test_a_hostile_vehicle_never_crashes_the_client():
    items = list(survey_mission(HOME, 10).items)
    outcomes = {"uploaded": 0, "downloaded": 0, "typed error": 0, "bad packets": 0}

    async def transfers(conn: MavlinkConnection, peer: HostileVehicle) -> None:
        vehicle = await conn.wait_vehicle(1, timeout_s=10.0)
        addr = conn.addressing(vehicle)
        await conn.run(VerifiedUpload(items, addr, timeout_s=0.3, retries=4), vehicle)
        assert [MissionItem.from_message(m) for m in peer.stored] == items
        outcomes["uploaded"] += 1
        download = MissionDownload(addr, timeout_s=0.3, item_timeout_s=0.1, retries=6)
        assert await conn.run(download, vehicle) == items
        outcomes["downloaded"] += 1

    async def one(seed: int) -> None:
        port = free_port()
        with HostileVehicle(port, np.random.default_rng(seed)) as peer:
            async with MavlinkConnection([f"udpin://127.0.0.1:{port}"]) as conn:
                try:
                    await transfers(conn, peer)
                except MissionTransferError:
                    outcomes["typed error"] += 1  # anything else fails the test
                outcomes["bad packets"] += conn.stats.bad_packets

    async def main() -> None:
        # at least 6 vehicles, then on until both endings were seen (bounded: 30)
        for seed in range(30):
            await one(seed)
            if seed >= 5 and outcomes["downloaded"] and outcomes["typed error"]:
                break

    run(main(), timeout_s=90.0)
    assert outcomes["downloaded"] > 0 and outcomes["typed error"] > 0
    assert outcomes["bad packets"] > 0  # the garbage really reached the parser


class StallingVehicle(VehiclePeer):
    """Starts every transfer and then stops answering: after the first item requested (upload)
    or the first item sent (download)."""

    def _handle(self, msg, sysid: int) -> None:
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            self.send(mav2.MAVLink_mission_request_int_message(*partner, 0, 0))
        elif kind == "MISSION_REQUEST_LIST":
            self.send(mav2.MAVLink_mission_count_message(*partner, 4, 0))
        elif kind == "MISSION_REQUEST_INT" and msg.seq == 0:
            it = survey_mission(HOME, 2).items[0]
            self.send(it.to_message(0, target_system=partner[0], target_component=partner[1]))
        elif kind not in MISSION_TYPES:
            super()._handle(msg, sysid)


def _interrupt_mid_transfer(argv: list[str], port: int, transfer_started: str) -> tuple[int, str]:
    with StallingVehicle(port) as peer:
        proc = subprocess.Popen(
            [sys.executable, "-m", "mission", *argv, "--connect", f"udpin://127.0.0.1:{port}", "--sysid", "1"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            peer.wait_for(transfer_started, timeout_s=30.0)
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
            proc.wait(timeout=10)
    return proc.returncode, err


def test_ctrl_c_during_upload_exits_130_cleanly(tmp_path):
    mission = tmp_path / "m.plan"
    write_mission_file(mission, survey_mission(HOME, 4))
    code, err = _interrupt_mid_transfer(["upload", str(mission)], free_port(), "MISSION_ITEM_INT")
    assert code == 130 and "mission: interrupted" in err and "Traceback" not in err


def test_ctrl_c_during_download_leaves_no_partial_output(tmp_path):
    existing = tmp_path / "keep.plan"
    write_mission_file(existing, survey_mission(HOME, 3))
    before = existing.read_bytes()
    for target in (existing, tmp_path / "new.waypoints"):
        code, err = _interrupt_mid_transfer(
            ["download", "-o", str(target)], free_port(), "MISSION_REQUEST_INT"
        )
        assert code == 130 and "mission: interrupted" in err and "Traceback" not in err
    assert existing.read_bytes() == before  # not replaced, not truncated
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.plan"]  # no new or temporary file
