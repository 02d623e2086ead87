"""An independent MAVLink peer for socket tests: plain blocking sockets in a thread and
pymavlink's own codec; nothing from ``companion``.

It plays a minimal vehicle: HEARTBEATs from one or more system ids, HOME_POSITION, a mission
server (MISSION_COUNT/REQUEST_INT/ITEM_INT/ACK, REQUEST_LIST, CLEAR_ALL, SET_CURRENT) that can be
told to refuse uploads, and COMMAND_ACK for every command. Its HEARTBEATs show custom mode 0
unless ``state.show_modes``, when they show the last ``MAV_CMD_DO_SET_MODE``'s (PX4 packing). It
records everything it receives.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mav2


@dataclass
class PeerState:
    received: list = field(default_factory=list)
    mission: list = field(default_factory=list)
    refuse_upload: int | None = None
    heartbeats: bool = True
    show_modes: bool = False
    custom_mode: int = 0


class VehiclePeer(threading.Thread):
    """A UDP vehicle that sends to ``(host, port)`` (our udpin) from its own socket.

    ``sysids``: the systems it speaks for (all from one socket). ``autopilot``: MAV_AUTOPILOT.
    """

    def __init__(
        self,
        port: int,
        *,
        host: str = "127.0.0.1",
        sysids: tuple[int, ...] = (1,),
        autopilot: int = mav2.MAV_AUTOPILOT_PX4,
        heartbeat_period_s: float = 0.2,
        home=(473977420, 85455940, 488000),
    ) -> None:
        super().__init__(daemon=True)
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.sysids = sysids
        self.autopilot = autopilot
        self.period = heartbeat_period_s
        self.home = home
        self.state = PeerState()
        self.codecs = {s: mav2.MAVLink(None, s, 1) for s in sysids}
        self.parser = mav2.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.stop_event = threading.Event()
        self.lock = threading.Lock()
        self._upload: dict | None = None
        self.reply_to = self.addr

    # sending
    def send(self, msg, sysid: int | None = None) -> None:
        codec = self.codecs[sysid or self.sysids[0]]
        self.sock.sendto(msg.pack(codec), self.reply_to)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.reply_to)

    def packed(self, msg, sysid: int | None = None) -> bytes:
        return bytes(msg.pack(self.codecs[sysid or self.sysids[0]]))

    def heartbeat(self, sysid: int) -> None:
        hb = mav2.MAVLink_heartbeat_message(
            mav2.MAV_TYPE_QUADROTOR,
            self.autopilot,
            mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            self.state.custom_mode,
            mav2.MAV_STATE_STANDBY,
            3,
        )
        self.send(hb, sysid)

    # receiving
    def received_types(self) -> list[str]:
        with self.lock:
            return [m.get_type() for m in self.state.received]

    def received_of(self, kind: str) -> list:
        with self.lock:
            return [m for m in self.state.received if m.get_type() == kind]

    def wait_for(self, kind: str, count: int = 1, timeout_s: float = 5.0) -> list:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            got = self.received_of(kind)
            if len(got) >= count:
                return got
            time.sleep(0.01)
        raise AssertionError(f"peer did not receive {count} {kind} within {timeout_s} s")

    def _handle(self, msg, sysid: int) -> None:
        kind = msg.get_type()
        st = self.state
        if kind == "MISSION_COUNT":
            if st.refuse_upload is not None:
                self.send(
                    mav2.MAVLink_mission_ack_message(
                        msg.get_srcSystem(), msg.get_srcComponent(), st.refuse_upload, 0
                    ),
                    sysid,
                )
                return
            self._upload = {
                "count": msg.count,
                "items": [],
                "partner": (msg.get_srcSystem(), msg.get_srcComponent()),
            }
            if msg.count == 0:
                st.mission = []
                self.send(mav2.MAVLink_mission_ack_message(*self._upload["partner"], 0, 0), sysid)
                self._upload = None
            else:
                self.send(
                    mav2.MAVLink_mission_request_int_message(*self._upload["partner"], 0, 0), sysid
                )
        elif kind == "MISSION_ITEM_INT" and self._upload is not None:
            up = self._upload
            if msg.seq == len(up["items"]):
                up["items"].append(msg)
            if len(up["items"]) == up["count"]:
                st.mission = up["items"]
                self._upload = None
                self.send(mav2.MAVLink_mission_ack_message(*up["partner"], 0, 0), sysid)
            else:
                self.send(
                    mav2.MAVLink_mission_request_int_message(*up["partner"], len(up["items"]), 0),
                    sysid,
                )
        elif kind == "MISSION_REQUEST_LIST":
            self.send(
                mav2.MAVLink_mission_count_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), len(st.mission), 0
                ),
                sysid,
            )
        elif kind == "MISSION_REQUEST_INT":
            it = st.mission[msg.seq]
            self.send(
                mav2.MAVLink_mission_item_int_message(
                    msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, 0, it.autocontinue,
                    it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0,
                ),
                sysid,
            )  # fmt: skip
        elif kind == "MISSION_CLEAR_ALL":
            st.mission = []
            self.send(
                mav2.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, 0),
                sysid,
            )
        elif kind == "MISSION_SET_CURRENT":
            self.send(mav2.MAVLink_mission_current_message(msg.seq), sysid)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command == mav2.MAV_CMD_DO_SET_MODE and st.show_modes:
                st.custom_mode = (int(msg.param2) << 16) | (int(msg.param3) << 24)
            self.send(
                mav2.MAVLink_command_ack_message(
                    msg.command, 0, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                ),
                sysid,
            )
            if (
                msg.command == mav2.MAV_CMD_REQUEST_MESSAGE
                and int(msg.param1) == mav2.MAVLINK_MSG_ID_HOME_POSITION
            ):
                lat, lon, alt = self.home
                self.send(
                    mav2.MAVLink_home_position_message(
                        lat, lon, alt, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0
                    ),
                    sysid,
                )

    def run(self) -> None:
        last_hb = 0.0
        while not self.stop_event.is_set():
            now = time.monotonic()
            if self.state.heartbeats and now - last_hb >= self.period:
                for s in self.sysids:
                    self.heartbeat(s)
                last_hb = now
            try:
                data, addr = self.sock.recvfrom(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            self.reply_to = addr
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                with self.lock:
                    self.state.received.append(msg)
                target = getattr(msg, "target_system", 0)
                for s in self.sysids:
                    if target in (0, s) and msg.get_type() != "HEARTBEAT":
                        self._handle(msg, s)

    def close(self) -> None:
        self.stop_event.set()
        self.join(timeout=2.0)
        self.sock.close()

    def __enter__(self) -> VehiclePeer:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
