"""The MAVLink mission protocol, client side: upload, download and clear.

Timeouts and retries follow the MAVLink mission protocol's recommendations (default timeout
1.5 s, mission items 250 ms) except ``retries``: the protocol recommends at most 5; we default
to 10 because on a link losing 20 % of packets each way a request/answer round trip fails 36 %
of the time, and 5 retries would lose a 30-item download about 6 % of the time (0.36**6 per item).
Link loss is detected by heartbeats, so extra retries cost little.

Upload (``MISSION_COUNT`` -> vehicle requests each item -> ``MISSION_ACK``):
- ``MISSION_COUNT`` is resent every ``timeout_s`` until the first request (``retries`` times).
- Requests are answered with ``MISSION_ITEM_INT`` whether they are ``MISSION_REQUEST_INT`` or the
  legacy ``MISSION_REQUEST`` (as the protocol says and ArduPilot accepts). Duplicate and
  out-of-order requests are answered with the item asked for: the vehicle drives the transfer.
- After sending an item we wait ``timeout_s`` for the next request or the final ack; on timeout we
  resend the last item sent (PX4 answers a repeated last item with a fresh ACCEPTED ack when its
  first ack was lost; mid-transfer the resend makes up for a lost item when the vehicle's own
  re-request was lost too). ``retries`` consecutive timeouts without progress fail the upload.
- A ``MISSION_ACK`` with an error at any point fails it with :class:`MissionTransferError`
  carrying the :class:`MavMissionResult`; the vehicle keeps its old mission. The exception is
  MAV_MISSION_INVALID_SEQUENCE, ArduPilot's answer to an item it did not expect (a resent item
  it already had, or one answering a duplicated request): its transfer goes on and it asks
  again, so that ack is ignored (counted in ``sequence_nacks``).
- One case is ambiguous: the vehicle's final ACCEPTED is lost, we repeat the last item, and
  the vehicle, whose transfer is over, answers with an error (ArduPilot: MAV_MISSION_ERROR for
  any item outside a transfer) or not at all. The error is then marked ``unconfirmed``;
  :class:`VerifiedUpload` downloads the mission and succeeds if the vehicle holds what was sent.
Download (``MISSION_REQUEST_LIST`` -> ``MISSION_COUNT`` -> we request each item -> we ack):
- the list request is resent every ``timeout_s``; each item request every ``item_timeout_s``;
  ``retries`` consecutive timeouts fail.
- items for another sequence number than the one requested (duplicates, out of order) are
  dropped and the expected one is requested again.
- legacy ``MISSION_ITEM`` answers are accepted and converted.
Clear: ``MISSION_CLEAR_ALL`` resent every ``timeout_s`` until a ``MISSION_ACK``.
"""

from __future__ import annotations

import enum
import struct
from collections.abc import Sequence
from typing import Any

from companion.dialect import Message, mavlink
from companion.framing import Packed
from companion.items import LEGACY_TO_INT_FRAME, MissionItem
from companion.protocols.base import Addressing, Machine, ProtocolError

DEFAULT_TIMEOUT_S = 1.5
DEFAULT_ITEM_TIMEOUT_S = 0.25
DEFAULT_RETRIES = 10
ALTITUDE_MATCH_M = 0.01
"""Altitude difference (m) within which a downloaded item matches the one uploaded."""


class MavMissionResult(enum.IntEnum):
    """``MAV_MISSION_RESULT``: the ``type`` of a ``MISSION_ACK``."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_PARAM1 = 6
    INVALID_PARAM2 = 7
    INVALID_PARAM3 = 8
    INVALID_PARAM4 = 9
    INVALID_PARAM5_X = 10
    INVALID_PARAM6_Y = 11
    INVALID_PARAM7 = 12
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15

    @classmethod
    def of(cls, value: int) -> MavMissionResult | int:
        try:
            return cls(value)
        except ValueError:
            return value


class MissionTransferError(ProtocolError):
    """A mission upload, download or clear failed.

    ``result`` is the vehicle's :class:`MavMissionResult` when it refused, ``None`` when the
    transfer timed out (then ``timed_out`` is True) or broke the protocol. ``unconfirmed`` (uploads
    only): every item had been requested and sent, and only the vehicle's final ACCEPTED is in
    doubt (it was lost, and the repeated last item was answered with an error or not at all), so
    the vehicle may hold the new mission; :class:`VerifiedUpload` settles it by downloading.
    """

    def __init__(
        self,
        operation: str,
        detail: str,
        *,
        result: MavMissionResult | int | None = None,
        timed_out: bool = False,
        unconfirmed: bool = False,
    ) -> None:
        self.operation = operation
        self.result = result
        self.timed_out = timed_out
        self.unconfirmed = unconfirmed
        if result is not None:
            name = result.name if isinstance(result, MavMissionResult) else str(result)
            text = f"mission {operation} refused by the vehicle: MAV_MISSION_{name}"
            if detail:
                text += f" ({detail})"
        else:
            text = f"mission {operation} failed: {detail}"
        super().__init__(text)


class _MissionMachine(Machine[object]):
    operation = ""

    def __init__(
        self,
        addr: Addressing,
        *,
        mission_type: int,
        timeout_s: float,
        item_timeout_s: float,
        retries: int,
    ) -> None:
        super().__init__()
        if timeout_s <= 0 or item_timeout_s <= 0:
            raise ValueError("timeout_s and item_timeout_s must be positive")
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.addr = addr
        self.mission_type = mission_type
        self.timeout_s = timeout_s
        self.item_timeout_s = item_timeout_s
        self.retries = retries
        self.retries_done = 0
        """Consecutive timeouts without progress so far."""
        self.resends = 0
        """Total messages resent after a timeout."""

    def _ours(self, msg: Message) -> bool:
        """From the target, addressed to us, about our mission type."""
        return (
            self.addr.addressed_to_us(msg) and getattr(msg, "mission_type", 0) == self.mission_type
        )

    def _ours_raw(
        self, src_system: int, target_system: int, target_component: int, mission_type: int
    ) -> bool:
        """:meth:`_ours` for a message read from its payload."""
        addr = self.addr
        return (
            src_system == addr.target_system
            and target_system in (0, addr.own_system)
            and target_component in (0, addr.own_component)
            and mission_type == self.mission_type
        )

    def _ack(self, result: int) -> Message:
        return mavlink.MAVLink_mission_ack_message(
            self.addr.target_system, self.addr.target_component, result, self.mission_type
        )

    def _timeout(self, detail: str) -> list[Message]:
        return self._fail(MissionTransferError(self.operation, detail, timed_out=True))

    def _refused(self, result: int, detail: str = "") -> list[Message]:
        return self._fail(
            MissionTransferError(self.operation, detail, result=MavMissionResult.of(result))
        )

    def _retry(self, now: float, wait_s: float, what: str) -> bool:
        """Account for one timeout; False (and the machine failed) when retries are used up."""
        if self.retries_done >= self.retries:
            self._timeout(f"no {what} after {self.retries_done + 1} attempts {wait_s:g} s apart")
            return False
        self.retries_done += 1
        self.resends += 1
        self.deadline = now + wait_s
        return True


_ITEM_INT = mavlink.MAVLink_mission_item_int_message
_ITEM_INT_WIRE = struct.Struct("<ffffiifHHBBBBBB")
"""MISSION_ITEM_INT's payload: param1-4, x, y, z, seq, command, target_system,
target_component, frame, current, autocontinue, mission_type (checked against pymavlink's
class below and, byte for byte, in the tests)."""
_REQUEST_WIRE = struct.Struct("<HBBB")
"""MISSION_REQUEST_INT's and MISSION_REQUEST's payload: seq, target_system, target_component,
mission_type."""
_REQUEST_INT = mavlink.MAVLink_mission_request_int_message
_REQUESTS = (_REQUEST_INT, mavlink.MAVLink_mission_request_message)
if _ITEM_INT.unpacker.format != _ITEM_INT_WIRE.format or _ITEM_INT.ordered_fieldnames != [
    "param1", "param2", "param3", "param4", "x", "y", "z", "seq", "command", "target_system",
    "target_component", "frame", "current", "autocontinue", "mission_type",
] or any(c.unpacker.format != _REQUEST_WIRE.format for c in _REQUESTS):  # fmt: skip
    raise ImportError("pymavlink's mission message layout is not the one this module packs")


class MissionUpload(_MissionMachine):
    """Uploads ``items`` (item i gets ``seq`` i; the first is marked current).

    Requests also take the fast path of :meth:`handle_payload`: their payload is read without
    a pymavlink message, and the item goes out as a :class:`~companion.framing.Packed`
    MISSION_ITEM_INT (what :meth:`handle` answers, as bytes)."""

    operation = "upload"
    message_types = frozenset({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"})
    frame_ids = frozenset(c.id for c in _REQUESTS)

    def __init__(
        self,
        items: Sequence[MissionItem],
        addr: Addressing,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        super().__init__(addr, mission_type=mission_type, timeout_s=timeout_s,
                         item_timeout_s=item_timeout_s, retries=retries)  # fmt: skip
        self.items = list(items)
        if len(self.items) > 65535:
            raise ValueError(f"at most 65535 mission items, got {len(self.items)}")
        self._n_items = len(self.items)
        self._target_system = addr.target_system
        self._packed = self._pack_items()
        """Every item as the MISSION_ITEM_INT :meth:`handle_payload` answers with, encoded
        once (the bytes of :meth:`_item`)."""
        own = (0, addr.own_system), (0, addr.own_component)
        self._to_us = frozenset(bytes((ts, tc, mission_type)) for ts in own[0] for tc in own[1])
        """The ends of a request's payload (target system and component, mission type) that
        :meth:`_ours_raw` accepts."""
        self.requested: set[int] = set()
        """Sequence numbers the vehicle has asked for so far."""
        self._last_sent: int | None = None
        self.stall_timeout_s = timeout_s * (retries + 1)
        """Longest time without a request for a new item before the upload fails, however
        often the vehicle repeats its requests."""
        self._stall_deadline = 0.0
        self.last_item_resent = False
        """The last item was sent again after every item had been requested (its ack was late
        or lost)."""
        self.sequence_nacks = 0
        """MAV_MISSION_INVALID_SEQUENCE acks received (and ignored)."""

    def _all_requested(self) -> bool:
        return len(self.requested) == len(self.items)

    def _timeout(self, detail: str) -> list[Message]:
        return self._fail(
            MissionTransferError(
                "upload", detail, timed_out=True, unconfirmed=self._all_requested()
            )
        )

    def _count(self) -> Message:
        return mavlink.MAVLink_mission_count_message(
            self.addr.target_system, self.addr.target_component, len(self.items), self.mission_type
        )

    def _item(self, seq: int) -> Message:
        self._last_sent = seq
        return self.items[seq].to_message(
            seq,
            target_system=self.addr.target_system,
            target_component=self.addr.target_component,
            current=seq == 0,
            mission_type=self.mission_type,
        )

    def _pack_items(self) -> list[Packed]:
        pack, new, ids = _ITEM_INT_WIRE.pack, tuple.__new__, (_ITEM_INT.id, _ITEM_INT.crc_extra)
        ts, tc, mt = self.addr.target_system, self.addr.target_component, self.mission_type
        # the payload is never empty (MAVLink 2 keeps one byte): target_system is at least 1
        return [
            new(Packed, (*ids, pack(
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, seq, it.command,
                ts, tc, it.frame, seq == 0, it.autocontinue, mt,
            ).rstrip(b"\x00")))
            for seq, it in enumerate(self.items)
        ]  # fmt: skip

    def start(self, now: float) -> list[Message]:
        self.deadline = now + self.timeout_s
        self._stall_deadline = now + self.stall_timeout_s
        return [self._count()]

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or not self._ours(msg):
            return []
        kind = msg.get_type()
        if kind == "MISSION_ACK":
            if msg.type == mavlink.MAV_MISSION_INVALID_SEQUENCE:
                # ArduPilot's answer to an item it did not expect (a late or duplicate copy of
                # one we sent twice); its transfer goes on and it asks again.
                self.sequence_nacks += 1
                return []
            if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                # After a repeated last item an error may only mean "no transfer in progress"
                # (ArduPilot answers any item outside a transfer with MAV_MISSION_ERROR).
                return self._fail(
                    MissionTransferError(
                        "upload",
                        "",
                        result=MavMissionResult.of(msg.type),
                        unconfirmed=self.last_item_resent,
                    )
                )
            if self._all_requested():
                return self._finish(len(self.items))
            # An ACCEPTED ack before all items were requested is a stale ack of an earlier
            # transaction (or a confused peer): ignore it; timeouts bound the wait.
            return []
        return [self._item(msg.seq)] if self._requested(msg.seq, now) else []

    def handle_payload(
        self, msgid: int, src_system: int, payload: bytes, now: float
    ) -> list[Message | Packed] | None:
        """A MISSION_REQUEST_INT or MISSION_REQUEST as its payload (see :meth:`handle`)."""
        # the payload's last three bytes: target_system, target_component, mission_type
        if src_system != self._target_system or payload[2:] not in self._to_us or self.done:
            return None  # handle() ignores it
        seq = payload[0] | payload[1] << 8
        requested = self.requested
        if seq in requested or seq >= self._n_items:
            if not self._requested(seq, now):
                return []
        else:  # the common case, _requested() in a few steps: a new item asked for
            requested.add(seq)
            self.retries_done = 0
            self._stall_deadline = stall = now + self.stall_timeout_s
            self.deadline = min(now + self.timeout_s, stall)
        self._last_sent = seq
        return [self._packed[seq]]

    def _requested(self, seq: int, now: float) -> bool:
        """The vehicle asked for item ``seq``: True when it is to be sent, False when the
        request failed the upload (an item beyond the mission)."""
        if not 0 <= seq < self._n_items:
            self._fail(
                MissionTransferError(
                    "upload", f"vehicle requested item {seq} of a {self._n_items}-item mission"
                )
            )
            return False
        if seq not in self.requested:
            self.requested.add(seq)
            self.retries_done = 0
            self._stall_deadline = now + self.stall_timeout_s
        self.deadline = min(now + self.timeout_s, self._stall_deadline)
        return True

    def poll(self, now: float) -> list[Message]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self._last_sent is not None and now >= self._stall_deadline:
            return self._timeout(
                f"no request for a new item for {self.stall_timeout_s:g} s "
                f"({len(self.requested)} of {len(self.items)} items requested)"
            )
        if self._last_sent is None:
            if not self._retry(now, self.timeout_s, "MISSION_REQUEST after MISSION_COUNT"):
                return []
            return [self._count()]
        if not self._retry(now, self.timeout_s, f"request or ack after item {self._last_sent}"):
            return []
        self.deadline = min(self.deadline, self._stall_deadline)
        if self._all_requested() and self._last_sent == len(self.items) - 1:
            self.last_item_resent = True  # only the final ack can be missing; PX4 re-acks
        # Both our item and the vehicle's next request may have been lost: sending the item
        # again helps in the first case and draws a harmless INVALID_SEQUENCE in the second.
        return [self._item(self._last_sent)]


class MissionDownload(_MissionMachine):
    """Downloads the vehicle's mission; the outcome is the list of :class:`MissionItem`.

    MISSION_ITEM_INT also takes the fast path of :meth:`handle_payload` (read without a
    pymavlink message; the next request goes out as a :class:`~companion.framing.Packed`
    MISSION_REQUEST_INT)."""

    operation = "download"
    message_types = frozenset({"MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"})
    frame_ids = frozenset({_ITEM_INT.id})

    def __init__(
        self,
        addr: Addressing,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        super().__init__(addr, mission_type=mission_type, timeout_s=timeout_s,
                         item_timeout_s=item_timeout_s, retries=retries)  # fmt: skip
        self.count: int | None = None
        self.items: list[MissionItem] = []
        self.current_seq: int | None = None
        """The item the vehicle flagged as current, if any."""
        self.dropped_items = 0
        """Items received for a sequence number other than the one requested."""

    def _request_list(self) -> Message:
        return mavlink.MAVLink_mission_request_list_message(
            self.addr.target_system, self.addr.target_component, self.mission_type
        )

    def _request(self, seq: int) -> Message:
        return mavlink.MAVLink_mission_request_int_message(
            self.addr.target_system, self.addr.target_component, seq, self.mission_type
        )

    def start(self, now: float) -> list[Message]:
        self.deadline = now + self.timeout_s
        return [self._request_list()]

    def _next(self, now: float, packed: bool = False) -> list[Message | Packed]:
        """The ack when every item is in, else the request for the next one (``packed``: as
        bytes)."""
        assert self.count is not None
        seq = len(self.items)
        if seq == self.count:
            self._finish(list(self.items))
            return [self._ack(mavlink.MAV_MISSION_ACCEPTED)]
        self.deadline = now + self.item_timeout_s
        if not packed:
            return [self._request(seq)]
        addr = self.addr
        payload = _REQUEST_WIRE.pack(seq, addr.target_system, addr.target_component,
                                     self.mission_type).rstrip(b"\x00")  # fmt: skip
        return [Packed(_REQUEST_INT.id, _REQUEST_INT.crc_extra, payload)]  # never empty

    def _expected(self, seq: int) -> bool:
        """An item numbered ``seq`` arrived: True when it is the one requested."""
        if self.count is None:
            return False
        if seq != len(self.items):
            self.dropped_items += 1  # the expected item is re-requested when its timeout expires
            return False
        return True

    def _append(self, item: MissionItem, current: int) -> None:
        if current:
            self.current_seq = len(self.items)
        self.items.append(item)
        self.retries_done = 0

    def handle_payload(
        self, msgid: int, src_system: int, payload: bytes, now: float
    ) -> list[Message | Packed] | None:
        """A MISSION_ITEM_INT as its payload (see :meth:`handle`)."""
        p1, p2, p3, p4, x, y, z, seq, command, ts, tc, frame, current, autocontinue, mtype = (
            _ITEM_INT_WIRE.unpack(payload)
        )
        if self.done or not self._ours_raw(src_system, ts, tc, mtype):
            return None  # handle() ignores it
        if not self._expected(seq):
            return []
        item = MissionItem.from_wire(command, frame, p1, p2, p3, p4, x, y, z, autocontinue)
        self._append(item, current)
        return self._next(now, packed=True)

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or not self._ours(msg):
            return []
        kind = msg.get_type()
        if kind == "MISSION_ACK":
            if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                return self._refused(msg.type)
            return []
        if kind == "MISSION_COUNT":
            if self.count is not None:
                return []  # a duplicate answer to a resent list request
            self.count = msg.count
            self.retries_done = 0
            return self._next(now)
        if not self._expected(msg.seq):
            return []
        self._append(MissionItem.from_message(msg), msg.current)
        return self._next(now)

    def poll(self, now: float) -> list[Message]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if self.count is None:
            if not self._retry(now, self.timeout_s, "MISSION_COUNT after MISSION_REQUEST_LIST"):
                return []
            return [self._request_list()]
        seq = len(self.items)
        if not self._retry(now, self.item_timeout_s, f"MISSION_ITEM_INT {seq}"):
            return []
        return [self._request(seq)]


def stored_as_sent(
    sent: Sequence[MissionItem], stored: Sequence[MissionItem], *, skip_first: bool = False
) -> bool:
    """True when a downloaded mission ``stored`` is the uploaded ``sent``, as autopilots store
    items: same count, and per item the same command, global frame (float and ``_INT``
    numbering alike), latitude/longitude (degE7) and altitude within 1 cm (ArduPilot keeps
    centimetres). Parameters are not compared: autopilots keep only those a command uses.
    ``skip_first``: ignore item 0 (ArduPilot's home, which it overwrites)."""
    if len(sent) != len(stored):
        return False
    start = 1 if skip_first else 0
    for a, b in zip(sent[start:], stored[start:], strict=True):
        if (
            a.command != b.command
            or LEGACY_TO_INT_FRAME.get(a.frame, a.frame)
            != LEGACY_TO_INT_FRAME.get(b.frame, b.frame)
            or (a.x, a.y) != (b.x, b.y)
            or not abs(a.z - b.z) <= ALTITUDE_MATCH_M
        ):
            return False
    return True


class VerifiedUpload(Machine[int]):
    """:class:`MissionUpload`, and when it ends :attr:`~MissionTransferError.unconfirmed` (the
    final ack was lost and the vehicle answered the repeated last item with an error, as
    ArduPilot does, or not at all), a :class:`MissionDownload` that decides: if the vehicle
    holds the items sent (:func:`stored_as_sent`) the upload succeeded, else the upload's
    error stands. The outcome is the number of items, like MissionUpload's.

    ``skip_first``: item 0 is ArduPilot's home, which the vehicle replaces with its own.
    """

    message_types = MissionUpload.message_types | MissionDownload.message_types
    frame_ids = MissionUpload.frame_ids | MissionDownload.frame_ids

    def __init__(
        self,
        items: Sequence[MissionItem],
        addr: Addressing,
        *,
        skip_first: bool = False,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        item_timeout_s: float = DEFAULT_ITEM_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        super().__init__()
        self.upload = MissionUpload(items, addr, mission_type=mission_type, timeout_s=timeout_s,
                                    item_timeout_s=item_timeout_s, retries=retries)  # fmt: skip
        self._download_args = {
            "mission_type": mission_type,
            "timeout_s": timeout_s,
            "item_timeout_s": item_timeout_s,
            "retries": retries,
        }
        self.addr = addr
        self.skip_first = skip_first
        self.download: MissionDownload | None = None
        """The checking download, if the upload ended unconfirmed."""
        self._doubt: MissionTransferError | None = None

    @property
    def verified_by_download(self) -> bool:
        """True when the upload's success was established by the checking download."""
        return self.done and not self.failed and self.download is not None

    def _current(self) -> Machine[Any]:
        return self.download if self.download is not None else self.upload

    def start(self, now: float) -> list[Message]:
        out = self.upload.start(now)
        self.deadline = self.upload.deadline
        return out

    def handle(self, msg: Message, now: float) -> list[Message]:
        cur = self._current()
        if self.done or not cur.wants(msg):
            return []
        return cur.handle(msg, now) + self._settle(now)

    def handle_payload(
        self, msgid: int, src_system: int, payload: bytes, now: float
    ) -> list[Message | Packed] | None:
        cur = self.upload if self.download is None else self.download  # _current()
        if self.done or msgid not in cur.frame_ids:
            return None
        out = cur.handle_payload(msgid, src_system, payload, now)
        if out is None or not cur.done:
            self.deadline = cur.deadline
            return out
        return out + self._settle(now)  # type: ignore[operator]

    def poll(self, now: float) -> list[Message]:
        if self.done:
            return []
        return self._current().poll(now) + self._settle(now)

    def _settle(self, now: float) -> list[Message]:
        cur = self._current()
        if not cur.done:
            self.deadline = cur.deadline
            return []
        if self.download is None:
            try:
                return self._finish(self.upload.outcome())
            except MissionTransferError as exc:
                if not exc.unconfirmed:
                    return self._fail(exc)
                self._doubt = exc
            self.download = MissionDownload(self.addr, **self._download_args)
            out = self.download.start(now)
            self.deadline = self.download.deadline
            return out
        assert self._doubt is not None
        try:
            stored = self.download.outcome()
        except MissionTransferError:
            return self._fail(self._doubt)
        if stored_as_sent(self.upload.items, stored, skip_first=self.skip_first):
            return self._finish(len(self.upload.items))
        return self._fail(self._doubt)


class _Resending(_MissionMachine):
    """One request resent every ``timeout_s`` until a reply settles it (``retries`` times)."""

    awaiting = ""
    """What the reply is, for the timeout message."""

    def _request(self) -> Message:
        raise NotImplementedError

    def start(self, now: float) -> list[Message]:
        self.deadline = now + self.timeout_s
        return [self._request()]

    def poll(self, now: float) -> list[Message]:
        if self.done or self.deadline is None or now < self.deadline:
            return []
        if not self._retry(now, self.timeout_s, self.awaiting):
            return []
        return [self._request()]


class MissionClear(_Resending):
    """Clears the vehicle's mission (``MISSION_CLEAR_ALL`` until ``MISSION_ACK``)."""

    operation = "clear"
    message_types = frozenset({"MISSION_ACK"})
    awaiting = "MISSION_ACK after MISSION_CLEAR_ALL"

    def __init__(
        self,
        addr: Addressing,
        *,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        super().__init__(addr, mission_type=mission_type, timeout_s=timeout_s,
                         item_timeout_s=timeout_s, retries=retries)  # fmt: skip

    def _request(self) -> Message:
        return mavlink.MAVLink_mission_clear_all_message(
            self.addr.target_system, self.addr.target_component, self.mission_type
        )

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or not self._ours(msg) or msg.get_type() != "MISSION_ACK":
            return []
        if msg.type != mavlink.MAV_MISSION_ACCEPTED:
            return self._refused(msg.type)
        return self._finish(None)


class SetCurrentItem(_Resending):
    """Makes ``seq`` the current mission item (``MISSION_SET_CURRENT``, confirmed by a
    ``MISSION_CURRENT`` showing it; resent every ``timeout_s``). PX4 and ArduPilot both
    implement this message; the newer ``MAV_CMD_DO_SET_MISSION_CURRENT`` is not everywhere yet."""

    operation = "set current item"
    message_types = frozenset({"MISSION_CURRENT"})

    def __init__(
        self,
        seq: int,
        addr: Addressing,
        *,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        super().__init__(addr, mission_type=mavlink.MAV_MISSION_TYPE_MISSION, timeout_s=timeout_s,
                         item_timeout_s=timeout_s, retries=retries)  # fmt: skip
        if not 0 <= seq <= 65535:
            raise ValueError(f"seq must be a uint16, got {seq}")
        self.seq = seq
        self.awaiting = f"MISSION_CURRENT showing item {seq}"

    def _request(self) -> Message:
        return mavlink.MAVLink_mission_set_current_message(
            self.addr.target_system, self.addr.target_component, self.seq
        )

    def handle(self, msg: Message, now: float) -> list[Message]:
        if self.done or not self.addr.from_target(msg) or msg.get_type() != "MISSION_CURRENT":
            return []
        if msg.seq == self.seq:
            return self._finish(self.seq)
        return []
