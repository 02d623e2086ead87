"""Vehicles of the fleet that avoid at the same time choose their local steps in the same
instants (``AvoidanceParams.align_updates``), without sockets: when one chooses a step, one
that is out of step with it chooses its next at once. With their own phases one of two
vehicles avoiding each other acts on the other's intention of up to a period ago (the pair
bench: 28 of 800 encounters broke the separation so, 11 with the updates aligned)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from companion.avoidance import Phase
from companion.tracker import Observation
from tests.companion.test_fleet_forecast import EAST, cruising_east
from tests.companion.test_fleet_landing import _position

ROUTE_Y = {1: 50.0, 2: 60.0}
PERIOD = 1.0
"""BinnParams.period_s (s)."""


def block(flight, sysid: int, now: float) -> None:
    """An obstacle 6 units ahead of vehicle ``sysid``, coming at it."""
    x = float(flight.tracks[sysid].position_at(now)[0]) + 6.0
    flight.add_observation(
        Observation(
            f"adsb:00000{sysid}", "adsb", now, np.array([x, ROUTE_Y[sysid], 10.0]),
            np.array([-3.0, 0.0, 0.0]), 2.0,
        )
    )  # fmt: skip


def test_a_vehicle_that_starts_avoiding_pulls_the_other_avoiding_ones_into_step() -> None:
    async def main() -> None:
        flight = cruising_east()
        one, two = flight.supervisors[1], flight.supervisors[2]
        block(flight, 1, flight.clock.now())
        assert one.phase is Phase.AVOIDING and two.phase is Phase.FOLLOW
        first = one.next_update_s
        # 0.4 s later vehicle 2 meets its own obstacle.
        for k in range(1, 5):
            t = 20.9 + 0.1 * k
            for s in (1, 2):
                flight.handle(_position(s, t, flight.tracks[s].position_at(t), EAST))
        now = flight.clock.now()
        assert 0.5 < first - now < 0.7  # vehicle 1's next step is 0.6 s away
        block(flight, 2, now)
        assert two.phase is Phase.AVOIDING
        assert two.next_update_s - now == pytest.approx(PERIOD, abs=0.05)
        assert one.next_update_s <= now + 0.05  # vehicle 1 chooses its next step at once
        # ... and when it has, vehicle 2 is in step with it: not pulled again.
        due = two.next_update_s
        flight.align_updates(1, now + 0.03)
        assert two.next_update_s == due
        # Out of step by more than ALIGN_TOLERANCE_S (0.1 s): pulled.
        flight.align_updates(1, now + 0.15)
        assert two.next_update_s == now + 0.15
        await flight.close()

    asyncio.run(main())
