"""The MAVLink mission-item protocol, vehicle side, as a small state machine without sockets.

:meth:`MissionProtocol.handle` takes one received message, who sent it (a hashable ``route``
that the caller uses to address replies) and the current time, and returns the messages to
send back. :meth:`MissionProtocol.poll` drives retries and time-outs. Time is link time
(wall-clock seconds): transfer retries and time-outs are about the link, not the vehicle.

Only ``mission_type`` MISSION is stored. Fence and rally transfers get definite answers: an
upload is refused with MAV_MISSION_UNSUPPORTED, a download reports zero items, a clear is
accepted. The stored mission is replaced only when an upload completes; a partial upload times
out and leaves the previous mission in place.

The two personalities differ as the real autopilots do (see :class:`TransferPolicy`):
PX4 requests items with MISSION_REQUEST_INT (falling back to MISSION_REQUEST when the client
sends legacy MISSION_ITEMs), silently ignores out-of-order items and re-requests, and acks a
repeated last item again after an upload completed (its final ack may have been lost);
ArduPilot requests with MISSION_REQUEST, answers an out-of-order item with
MAV_MISSION_INVALID_SEQUENCE and any item outside a transfer (a repeated last item included)
with MAV_MISSION_ERROR, serves item 0 as the home position and cancels a stalled upload with an
ACK. Downloads report global frames as the real autopilots do: PX4 in the numbering of the
request (``_INT`` frames 5/6 for MISSION_REQUEST_INT, float frames 0/3 for MISSION_REQUEST),
ArduPilot always in the float numbering 0/3/10 (its ``mission_cmd_to_mavlink_int``), with
degE7 coordinates in MISSION_ITEM_INT either way.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass, field

from simlink.mavlink_codec import MAVLinkMessage, mavlink
from simlink.mission_items import GLOBAL_FRAMES, MissionItem, mission_crc

Outbound = tuple[MAVLinkMessage, Hashable]
"""A message to send and the route (peer) to send it to."""

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
ALL = mavlink.MAV_MISSION_TYPE_ALL


@dataclass(frozen=True)
class TransferPolicy:
    """How a personality behaves on the edges of the protocol."""

    name: str
    request_int: bool
    out_of_order_ack: bool
    home_is_item_zero: bool
    cancel_ack_on_timeout: bool
    accepted_frames: frozenset[int]
    retry_s: float
    busy_result: int
    reack_repeated_last_item: bool
    download_int_frames: bool | None
    """Frame numbering of downloaded global items: True ``_INT`` (5/6/11), False float (0/3/10),
    None that of the request message (MISSION_REQUEST_INT: ``_INT``)."""

    @classmethod
    def px4(cls, retry_s: float = 0.25) -> TransferPolicy:
        return cls(
            name="px4",
            request_int=True,
            out_of_order_ack=False,
            home_is_item_zero=False,
            cancel_ack_on_timeout=False,
            accepted_frames=frozenset(
                {
                    mavlink.MAV_FRAME_GLOBAL,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    mavlink.MAV_FRAME_GLOBAL_INT,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    mavlink.MAV_FRAME_MISSION,
                }
            ),
            retry_s=retry_s,
            busy_result=mavlink.MAV_MISSION_ERROR,
            reack_repeated_last_item=True,
            download_int_frames=None,
        )

    @classmethod
    def ardupilot(cls, retry_s: float = 1.0) -> TransferPolicy:
        return cls(
            name="ardupilot",
            request_int=False,
            out_of_order_ack=True,
            home_is_item_zero=True,
            cancel_ack_on_timeout=True,
            accepted_frames=frozenset(GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}),
            retry_s=retry_s,
            busy_result=mavlink.MAV_MISSION_DENIED,
            reack_repeated_last_item=False,
            download_int_frames=False,
        )


@dataclass
class MissionStore:
    """The vehicle's stored mission. ``version`` increases whenever the items are replaced."""

    items: tuple[MissionItem, ...] = ()
    version: int = 0
    mission_id: int = 0

    def replace(self, items: tuple[MissionItem, ...]) -> None:
        self.items = tuple(it.as_seq(i, it.current) for i, it in enumerate(items))
        self.version += 1
        self.mission_id = mission_crc(self.items) if self.items else 0


@dataclass
class _Upload:
    route: Hashable
    sysid: int
    compid: int
    count: int
    received: list[MissionItem] = field(default_factory=list)
    int_mode: bool = True
    last_receive_s: float = 0.0
    last_request_s: float = 0.0

    @property
    def expected(self) -> int:
        return len(self.received)


class MissionProtocol:
    """Vehicle side of mission upload, download and clear for one system."""

    def __init__(
        self,
        *,
        sysid: int,
        compid: int,
        policy: TransferPolicy,
        store: MissionStore,
        home_item: Callable[[], MissionItem],
        timeout_s: float = 5.0,
        max_items: int = 1000,
        statustext: Callable[[int, str], MAVLinkMessage] | None = None,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.policy = policy
        self.store = store
        self._home_item = home_item
        self.timeout_s = timeout_s
        self.max_items = max_items
        self._statustext = statustext
        self._upload: _Upload | None = None
        self._last_done: tuple[int, int, int] | None = None  # partner sysid, compid, count

    # -- queries -------------------------------------------------------------------------

    @property
    def uploading(self) -> bool:
        return self._upload is not None

    def served_items(self) -> tuple[MissionItem, ...]:
        """The items a download returns (ArduPilot: item 0 is always the current home)."""
        items = self.store.items
        if not self.policy.home_is_item_zero:
            return items
        home = self._home_item().as_seq(0)
        return (home, *items[1:])

    # -- message handling ----------------------------------------------------------------

    def handle(self, msg: MAVLinkMessage, route: Hashable, now_s: float) -> list[Outbound]:
        kind = msg.get_type()
        if getattr(msg, "target_system", self.sysid) not in (0, self.sysid):
            return []
        if getattr(msg, "target_component", self.compid) not in (
            0,
            self.compid,
            mavlink.MAV_COMP_ID_MISSIONPLANNER,
        ):
            return []
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_ACK": self._on_ack,
        }.get(kind)
        if handler is None:
            return []
        return handler(msg, route, now_s)

    def poll(self, now_s: float) -> list[Outbound]:
        up = self._upload
        if up is None:
            return []
        if now_s - up.last_receive_s > self.timeout_s:
            self._upload = None
            out: list[Outbound] = []
            if self.policy.cancel_ack_on_timeout:
                out.append(
                    self._ack(
                        up.sysid,
                        up.compid,
                        mavlink.MAV_MISSION_OPERATION_CANCELLED,
                        MISSION,
                        up.route,
                    )
                )
            out.extend(
                self._text(mavlink.MAV_SEVERITY_WARNING, "Mission upload timed out", up.route)
            )
            return out
        if now_s - up.last_request_s > self.policy.retry_s:
            up.last_request_s = now_s
            return [self._request(up)]
        return []

    # -- upload ----------------------------------------------------------------------------

    def _on_count(self, msg: MAVLinkMessage, route: Hashable, now_s: float) -> list[Outbound]:
        mtype = int(getattr(msg, "mission_type", MISSION))
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if mtype != MISSION:
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_UNSUPPORTED, mtype, route)]
        up = self._upload
        if up is not None:
            same_partner = (up.sysid, up.compid) == (src_sys, src_comp)
            if not same_partner:
                return [self._ack(src_sys, src_comp, self.policy.busy_result, mtype, route)]
            if self.policy.name == "px4" and up.expected > 0:
                return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ERROR, mtype, route)]
            self._upload = None  # same partner restarts (or repeats a lost count)
        count = int(msg.count)
        if count > self.max_items:
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_NO_SPACE, mtype, route)]
        if count == 0:
            self.store.replace(())
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ACCEPTED, mtype, route)]
        up = _Upload(
            route=route,
            sysid=src_sys,
            compid=src_comp,
            count=count,
            int_mode=self.policy.request_int,
            last_receive_s=now_s,
            last_request_s=now_s,
        )
        self._upload = up
        return [self._request(up)]

    def _on_item(self, msg: MAVLinkMessage, route: Hashable, now_s: float) -> list[Outbound]:
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", MISSION))
        up = self._upload
        if up is None:
            if self.policy.reack_repeated_last_item and self._last_done == (
                src_sys,
                src_comp,
                int(msg.seq) + 1,
            ):
                # The client did not get our final ACK and repeated the last item (PX4 re-ACKs).
                return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ACCEPTED, mtype, route)]
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ERROR, mtype, route)]
        if (up.sysid, up.compid) != (src_sys, src_comp):
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_DENIED, mtype, route)]
        if mtype != MISSION:
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ERROR, mtype, route)]
        if self.policy.name == "px4":
            up.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        seq = int(msg.seq)
        if seq != up.expected:
            up.last_receive_s = now_s
            if self.policy.out_of_order_ack:
                return [
                    self._ack(src_sys, src_comp, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype, route)
                ]
            return []
        item = MissionItem.from_message(msg)
        problem = None
        if item.frame not in self.policy.accepted_frames:
            problem = mavlink.MAV_MISSION_UNSUPPORTED_FRAME
        elif not (self.policy.home_is_item_zero and seq == 0):
            problem = item.coordinate_problem()
        if problem is not None:
            self._upload = None
            return [self._ack(src_sys, src_comp, problem, mtype, route)]
        up.received.append(item)
        up.last_receive_s = now_s
        if up.expected == up.count:
            self._upload = None
            self._last_done = (up.sysid, up.compid, up.count)
            self.store.replace(tuple(up.received))
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ACCEPTED, mtype, route)]
        up.last_request_s = now_s
        return [self._request(up)]

    def _request(self, up: _Upload) -> Outbound:
        if up.int_mode:
            msg = mavlink.MAVLink_mission_request_int_message(
                up.sysid, up.compid, up.expected, MISSION
            )
        else:
            msg = mavlink.MAVLink_mission_request_message(up.sysid, up.compid, up.expected, MISSION)
        return msg, up.route

    # -- download --------------------------------------------------------------------------

    def _refuse_while_uploading(
        self, msg: MAVLinkMessage, route: Hashable
    ) -> list[Outbound] | None:
        if self._upload is None:
            return None
        if self.policy.name == "px4":
            return []  # PX4 ignores download requests while it is receiving
        mtype = int(getattr(msg, "mission_type", MISSION))
        return [
            self._ack(
                msg.get_srcSystem(),
                msg.get_srcComponent(),
                mavlink.MAV_MISSION_DENIED,
                mtype,
                route,
            )
        ]

    def _on_request_list(
        self, msg: MAVLinkMessage, route: Hashable, now_s: float
    ) -> list[Outbound]:
        refused = self._refuse_while_uploading(msg, route)
        if refused is not None:
            return refused
        mtype = int(getattr(msg, "mission_type", MISSION))
        count = len(self.served_items()) if mtype == MISSION else 0
        reply = mavlink.MAVLink_mission_count_message(
            msg.get_srcSystem(), msg.get_srcComponent(), count, mtype
        )
        return [(reply, route)]

    def _on_request(self, msg: MAVLinkMessage, route: Hashable, now_s: float) -> list[Outbound]:
        refused = self._refuse_while_uploading(msg, route)
        if refused is not None:
            return refused
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", MISSION))
        items = self.served_items() if mtype == MISSION else ()
        seq = int(msg.seq)
        if seq >= len(items):
            code = (
                mavlink.MAV_MISSION_INVALID_SEQUENCE
                if self.policy.name == "ardupilot"
                else mavlink.MAV_MISSION_ERROR
            )
            return [self._ack(src_sys, src_comp, code, mtype, route)]
        int_request = msg.get_type() == "MISSION_REQUEST_INT"
        item = items[seq].reported_in(
            int_request
            if self.policy.download_int_frames is None
            else self.policy.download_int_frames
        )
        if int_request:
            return [(item.to_item_int(src_sys, src_comp), route)]
        return [(item.to_item_float(src_sys, src_comp), route)]

    def _on_ack(self, msg: MAVLinkMessage, route: Hashable, now_s: float) -> list[Outbound]:
        up = self._upload
        if (
            up is not None
            and (up.sysid, up.compid) == (msg.get_srcSystem(), msg.get_srcComponent())
            and int(msg.type) == mavlink.MAV_MISSION_OPERATION_CANCELLED
        ):
            self._upload = None  # the client gave up its upload
        return []

    # -- clear ------------------------------------------------------------------------------

    def _on_clear(self, msg: MAVLinkMessage, route: Hashable, now_s: float) -> list[Outbound]:
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        mtype = int(getattr(msg, "mission_type", MISSION))
        if self._upload is not None:
            if self.policy.name == "px4":
                return self._text(mavlink.MAV_SEVERITY_CRITICAL, "WPM: IGN CLEAR CMD: Busy", route)
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ERROR, mtype, route)]
        if mtype in (MISSION, ALL):
            self.store.replace(())
        elif mtype not in (FENCE, RALLY):
            return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_UNSUPPORTED, mtype, route)]
        return [self._ack(src_sys, src_comp, mavlink.MAV_MISSION_ACCEPTED, mtype, route)]

    # -- helpers ----------------------------------------------------------------------------

    def _ack(self, sysid: int, compid: int, result: int, mtype: int, route: Hashable) -> Outbound:
        return mavlink.MAVLink_mission_ack_message(sysid, compid, result, mtype), route

    def _text(self, severity: int, text: str, route: Hashable) -> list[Outbound]:
        if self._statustext is None:
            return []
        return [(self._statustext(severity, text), route)]
