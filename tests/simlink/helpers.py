"""Shared helpers for the simlink tests: free ports and a small blocking pymavlink client."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink


def free_ports(count: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``count`` distinct ports on 127.0.0.1 that were free a moment ago (high, OS-chosen)."""
    socks, ports = [], []
    for _ in range(count):
        s = socket.socket(socket.AF_INET, kind)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
        ports.append(s.getsockname()[1])
    for s in socks:
        s.close()
    return ports


class Client:
    """A pymavlink ground station (sysid 245) with bounded waits."""

    def __init__(self, url: str, *, source_system: int = 245) -> None:
        self.conn = mavutil.mavlink_connection(
            url, source_system=source_system, source_component=190
        )
        self.mav = self.conn.mav

    def close(self) -> None:
        self.conn.close()

    def wait(
        self,
        kind: str | list[str],
        timeout_s: float = 10.0,
        cond: Callable[[object], bool] | None = None,
    ):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(
                type=kind, blocking=True, timeout=max(deadline - time.monotonic(), 0.01)
            )
            if m is not None and (cond is None or cond(m)):
                return m
        raise TimeoutError(f"no {kind} within {timeout_s} s")

    def heartbeat(self, timeout_s: float = 10.0):
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = self.wait("HEARTBEAT", timeout_s, lambda m: m.get_srcComponent() == 1)
        self.conn.target_system = hb.get_srcSystem()
        self.conn.target_component = 1
        return hb

    def command(self, command: int, *params: float, timeout_s: float = 5.0) -> int:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.mav.command_long_send(self.conn.target_system, 1, command, 0, *p)
        ack = self.wait("COMMAND_ACK", timeout_s, lambda m: m.command == command)
        return ack.result

    def upload(self, items: list[tuple], *, legacy: bool = False, timeout_s: float = 10.0) -> int:
        """Upload ``(frame, command, p1, p2, p3, p4, x, y, z)`` items; returns the ACK type."""
        ts = self.conn.target_system
        self.mav.mission_count_send(ts, 1, len(items), 0)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.wait(
                ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                deadline - time.monotonic(),
            )
            if m.get_type() == "MISSION_ACK":
                return m.type
            frame, cmd, p1, p2, p3, p4, x, y, z = items[m.seq]
            if legacy:
                self.mav.mission_item_send(
                    ts, 1, m.seq, frame, cmd, 0, 1, p1, p2, p3, p4, x, y, z, 0
                )
            else:
                self.mav.mission_item_int_send(
                    ts,
                    1,
                    m.seq,
                    frame,
                    cmd,
                    0,
                    1,
                    p1,
                    p2,
                    p3,
                    p4,
                    round(x * 1e7),
                    round(y * 1e7),
                    z,
                    0,
                )
        raise TimeoutError("mission upload did not finish")

    def download(self, timeout_s: float = 10.0) -> list:
        ts = self.conn.target_system
        self.mav.mission_request_list_send(ts, 1, 0)
        count = self.wait("MISSION_COUNT", timeout_s).count
        items = []
        for seq in range(count):
            self.mav.mission_request_int_send(ts, 1, seq, 0)
            items.append(self.wait("MISSION_ITEM_INT", timeout_s, lambda m, s=seq: m.seq == s))
        self.mav.mission_ack_send(ts, 1, 0, 0)
        return items


def offset(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """A point ``north_m``, ``east_m`` metres from lat, lon (small distances)."""
    return lat + north_m / 111_320.0, lon + east_m / (111_320.0 * math.cos(math.radians(lat)))
