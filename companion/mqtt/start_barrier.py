"""A common start for a fleet split between companions, agreed over the broker.

``companion run --fleet-size N --uavs LIST --mqtt URL`` flies some UAVs of one N-UAV plan that
every companion computes alike. The plan keeps the UAVs apart in time as well as in space
(:mod:`mission.fleet`), which holds only if every UAV leaves when the plan says; companions that
finish discovery, planning and upload at different moments would start their halves seconds
apart. So each companion, once its missions are uploaded:

1. publishes on ``P/ready/{companion}`` (retained, QoS 1) the plan's fingerprint
   (:func:`plan_fingerprint`), the fleet size, the UAVs it flies and when it became ready (Unix
   seconds);
2. waits until the announcements it has heard cover every UAV of the fleet, each exactly once;
3. starts at ``max(ready times) + lead_s``: every companion computes the same instant from the
   same announcements, so the halves start together to within the clocks' agreement (one
   machine in the tests; GPS-disciplined clocks on real companions).

An announcement for another plan or fleet size, or a UAV claimed by two companions, stops the
wait with :class:`FleetStartConflict` naming them (different ``--scenario``, ``--algorithm``,
``--seed`` or ``--fleet-size``, or overlapping ``--uavs``). Announcements older than
``max_age_s`` before our own (left retained by a run that crashed) are ignored. When the fleet is
not complete within the timeout, :class:`FleetStartTimeout` names the UAVs nobody announced.
On leaving, the companion clears its retained announcement.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import time
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from companion.mqtt.schema import (
    PayloadRejected,
    ReadyReport,
    TopicLayout,
    decode_ready,
    encode_ready,
)

if TYPE_CHECKING:
    from companion.mqtt.connection import BrokerConnection

log = logging.getLogger("companion.mqtt")

DEFAULT_LEAD_S = 1.0
"""Wall seconds between the last companion's readiness and the common start."""


class FleetStartError(RuntimeError):
    """The split fleet could not agree on a start."""


class FleetStartConflict(FleetStartError):
    """Announcements that cannot belong to our fleet: another plan, or a UAV claimed twice."""


class FleetStartTimeout(FleetStartError):
    """Some UAVs of the fleet were announced by no companion within the timeout."""

    def __init__(self, message: str, missing: tuple[int, ...]) -> None:
        super().__init__(message)
        self.missing = missing


def plan_fingerprint(waypoints: Sequence[np.ndarray], departures_s: Sequence[float]) -> str:
    """16 hex digits identifying a fleet plan: its UAVs' waypoints (float64 bytes, in UAV
    order) and departure times. Companions that planned alike (same scenario, algorithm, seed,
    fleet size) get the same digits, to the bit."""
    digest = hashlib.sha256()
    for w, d in zip(waypoints, departures_s, strict=True):
        digest.update(np.ascontiguousarray(w, dtype="<f8").tobytes())
        digest.update(np.float64(d).astype("<f8").tobytes())
    return digest.hexdigest()[:16]


def agreed_start(
    announcements: Iterable[ReadyReport], *, plan: str, fleet_size: int, lead_s: float
) -> float | None:
    """The common start (Unix seconds) once ``announcements`` cover UAVs ``1..fleet_size``,
    else ``None``.

    Raises:
        FleetStartConflict: an announcement for another plan or fleet size, or a UAV claimed
            by two companions.
    """
    owner: dict[int, str] = {}
    latest = -float("inf")
    for a in announcements:
        if a.plan != plan or a.fleet_size != fleet_size:
            raise FleetStartConflict(
                f"companion {a.companion!r} is ready to fly UAV(s) {list(a.uavs)} of another "
                f"plan ({a.fleet_size} UAVs, plan {a.plan}; ours: {fleet_size} UAVs, plan "
                f"{plan}): give every companion the same --scenario, --algorithm, --seed and "
                "--fleet-size"
            )
        for u in a.uavs:
            if u in owner:
                raise FleetStartConflict(
                    f"UAV {u} is claimed by companions {owner[u]!r} and {a.companion!r}: "
                    "their --uavs overlap"
                )
            owner[u] = a.companion
        latest = max(latest, a.time_unix)
    if len(owner) < fleet_size:
        return None
    return latest + lead_s


class StartBarrier:
    """The wait for the common start of one companion's share of a split fleet (see the module
    docstring). Create it before the connection is entered (it subscribes to
    ``P/ready/+``, whose retained announcements arrive on subscription); :meth:`wait` once the
    missions are uploaded; :meth:`withdraw` when leaving.
    """

    def __init__(
        self,
        connection: BrokerConnection,
        *,
        prefix: str,
        companion_id: str,
        session: str,
        wall: Callable[[], float] = time.time,
    ) -> None:
        self.connection = connection
        self.layout = TopicLayout(prefix)
        self.companion_id = companion_id
        self.session = session
        self._wall = wall
        self._heard: dict[str, ReadyReport] = {}
        self._news = asyncio.Event()
        self._announced = False
        self.rejected = 0
        connection.subscribe(self.layout.ready_filter, self._on_ready)

    def _on_ready(self, topic: str, payload: bytes) -> None:
        try:
            (companion,) = self.layout.levels_after(topic, "ready", 1)
            if companion == self.companion_id:
                return  # ours, or one an earlier run of ours left behind
            if not payload:
                return  # cleared: a companion that has left keeps what it announced
            report = decode_ready(companion, payload)
        except PayloadRejected as exc:
            self.rejected += 1
            log.warning("MQTT: dropped a ready announcement on %s (%s)", topic, exc)
            return
        self._heard[companion] = report
        self._news.set()

    async def wait(
        self,
        *,
        plan: str,
        fleet_size: int,
        uavs: Sequence[int],
        timeout_s: float,
        lead_s: float = DEFAULT_LEAD_S,
        max_age_s: float | None = None,
    ) -> float:
        """Announce our ``uavs`` of the ``fleet_size``-UAV ``plan``, wait until the fleet is
        complete and then until the agreed start; returns that start (Unix seconds).

        ``max_age_s``: announcements made more than this before ours are ignored (default
        ``timeout_s``).

        Raises:
            FleetStartConflict, FleetStartTimeout: see the module docstring.
        """
        mine = ReadyReport(
            self.companion_id, self.session, plan, fleet_size, tuple(sorted(uavs)), self._wall()
        )
        oldest = mine.time_unix - (timeout_s if max_age_s is None else max_age_s)
        payload = encode_ready(
            companion=mine.companion,
            session=mine.session,
            plan=plan,
            fleet_size=fleet_size,
            uavs=mine.uavs,
            time_unix=mine.time_unix,
        )
        deadline = time.monotonic() + timeout_s
        while True:
            if not self._announced:  # again after a failed publish (broker away)
                self._announced = await self.connection.publish(
                    self.layout.ready(self.companion_id), payload, qos=1, retain=True
                )
            current = [a for a in self._heard.values() if a.time_unix >= oldest]
            start = agreed_start([mine, *current], plan=plan, fleet_size=fleet_size, lead_s=lead_s)
            if start is not None:
                break
            left = deadline - time.monotonic()
            if left <= 0:
                covered = {u for a in (mine, *current) for u in a.uavs}
                missing = tuple(u for u in range(1, fleet_size + 1) if u not in covered)
                raise FleetStartTimeout(
                    f"no companion announced UAV(s) {list(missing)} of the fleet of "
                    f"{fleet_size} within {timeout_s:g} s (ready: "
                    f"{', '.join(sorted(a.companion for a in (mine, *current)))})",
                    missing,
                )
            self._news.clear()
            try:
                async with asyncio.timeout(min(left, 0.5)):
                    await self._news.wait()
            except TimeoutError:
                pass
        delay = start - self._wall()
        if delay > 0:
            await asyncio.sleep(delay)
        return start

    async def withdraw(self) -> None:
        """Clear our retained announcement (if we made one)."""
        if self._announced:
            await self.connection.publish(
                self.layout.ready(self.companion_id), b"", qos=1, retain=True
            )
            self._announced = False
