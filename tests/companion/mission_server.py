"""A pure, PX4-like mission server for fake-clock simulations of the mission client.

Behaviour taken from PX4's mavlink_mission.cpp: on MISSION_COUNT it requests item 0 and
re-requests the expected item every 250 ms; out-of-sequence items are ignored; after the last
item it stores the mission and acks ACCEPTED; a repeated last item while idle is acked ACCEPTED
again (``reack_last_item``; ArduPilot answers MAV_MISSION_ERROR instead, as it does for any item
outside a transfer); it gives up after 5 s without items. A refused upload keeps the stored
mission. ``nack_out_of_order`` and ``retry_s=1.0`` make it ArduPilot-like in the middle of a
transfer too: an unexpected item gets MAV_MISSION_INVALID_SEQUENCE and the transfer goes on.
Download: MISSION_COUNT on MISSION_REQUEST_LIST, MISSION_ITEM_INT for each request.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mav2

from tests.companion.wire import OWN, from_vehicle

RETRY_S = 0.25
PROTOCOL_TIMEOUT_S = 5.0


class MissionServer:
    def __init__(
        self,
        stored=(),
        *,
        refuse: int | None = None,
        sysid: int = 1,
        reack_last_item: bool = True,
        nack_out_of_order: bool = False,
        retry_s: float = RETRY_S,
    ) -> None:
        self.stored = list(stored)
        self.refuse = refuse
        self.reack_last_item = reack_last_item
        self.nack_out_of_order = nack_out_of_order
        self.retry_s = retry_s
        self.sysid = sysid
        self.state = "idle"
        self.incoming: list = []
        self.expected = 0
        self.count = 0
        self.deadline: float | None = None
        self.last_recv = 0.0
        self.just_finished_count = -1

    def _out(self, msg):
        return from_vehicle(msg, self.sysid, 1)

    def _request(self, seq):
        return self._out(mav2.MAVLink_mission_request_int_message(*OWN, seq, 0))

    def _ack(self, result):
        return self._out(mav2.MAVLink_mission_ack_message(*OWN, result, 0))

    def on(self, msg, now: float) -> list:
        kind = msg.get_type()
        if kind == "MISSION_COUNT":
            if self.refuse is not None:
                return [self._ack(self.refuse)]
            if msg.count == 0:
                self.stored = []
                return [self._ack(0)]
            if self.state == "getlist" and msg.count == self.count:
                return [self._request(self.expected)]
            self.state, self.count, self.expected, self.incoming = "getlist", msg.count, 0, []
            self.last_recv = now
            self.deadline = now + self.retry_s
            return [self._request(0)]
        if kind == "MISSION_ITEM_INT":
            if self.state != "getlist":
                if self.reack_last_item and msg.seq == self.just_finished_count - 1:
                    return [self._ack(0)]
                return [self._ack(mav2.MAV_MISSION_ERROR)]
            if msg.seq != self.expected:
                if self.nack_out_of_order:  # ArduPilot: a NACK, the transfer goes on
                    return [self._ack(mav2.MAV_MISSION_INVALID_SEQUENCE)]
                return []
            self.incoming.append(msg)
            self.expected += 1
            self.last_recv = now
            if self.expected == self.count:
                self.stored = self.incoming
                self.state = "idle"
                self.deadline = None
                self.just_finished_count = self.count
                return [self._ack(0)]
            self.deadline = now + self.retry_s
            return [self._request(self.expected)]
        if kind == "MISSION_REQUEST_LIST":
            return [self._out(mav2.MAVLink_mission_count_message(*OWN, len(self.stored), 0))]
        if kind == "MISSION_REQUEST_INT":
            if msg.seq >= len(self.stored):
                return [self._ack(mav2.MAV_MISSION_INVALID_SEQUENCE)]
            it = self.stored[msg.seq]
            return [
                self._out(
                    mav2.MAVLink_mission_item_int_message(
                        *OWN, msg.seq, it.frame, it.command, int(msg.seq == 0), it.autocontinue,
                        it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0,
                    )
                )
            ]  # fmt: skip
        if kind == "MISSION_CLEAR_ALL":
            self.stored = []
            return [self._ack(0)]
        return []

    def poll(self, now: float) -> list:
        if self.deadline is None or now < self.deadline:
            return []
        if now - self.last_recv > PROTOCOL_TIMEOUT_S:
            self.state, self.deadline = "idle", None
            return []
        self.deadline = now + self.retry_s
        return [self._request(self.expected)]
