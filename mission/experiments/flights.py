"""Flying the benchmark's plans through the dynamic cases with BINN avoidance.

Each plan of a scenario with moving obstacles is flown by the offline flight simulation
(:func:`mission.flight.fly_scenario`, BINN local planner, docs/binn.md) and reduced to a
:class:`FlightSummary`: what the paper's section 6.3 talks about (flown path length, collisions,
every UAV reaching its goal). The simulation is deterministic, so the summaries are as
reproducible as the plans.
"""

from __future__ import annotations

import importlib.util
import math
import time
from dataclasses import dataclass
from typing import Any

COLLISION_KINDS = ("obstacle", "uav", "terrain", "threat")


@dataclass(frozen=True)
class FlightSummary:
    """One plan flown with avoidance.

    ``flown_length``/``planned_length``: mean over the UAVs of the flown track's and of the
    global path's length (units); ``collisions``: contact spells of every kind (inside an
    obstacle, closer than the separation to another UAV, below the ground, inside a threat
    zone), with the count per kind in ``by_kind`` (order of :data:`COLLISION_KINDS`);
    ``reached``: UAVs that reached their goal; ``episodes``: avoidance episodes;
    ``min_obstacle_distance``: the smallest distance to an obstacle's surface (units, ``nan``
    when none was ever near); ``wall_time_s``: simulation time.
    """

    flown_length: float
    planned_length: float
    collisions: int
    by_kind: tuple[int, int, int, int]
    reached: int
    uavs: int
    episodes: int
    min_obstacle_distance: float
    wall_time_s: float

    @property
    def collision_free(self) -> bool:
        return self.collisions == 0

    @property
    def all_reached(self) -> bool:
        return self.reached == self.uavs


def flights_available() -> bool:
    """Whether the flight simulation of the BINN part is installed in this tree."""
    return all(
        importlib.util.find_spec(m) is not None for m in ("mission.flight", "mission.flight_report")
    )


def fly_plan(scenario: Any, plan: Any) -> FlightSummary:
    """Fly ``plan`` (a :class:`mission.planning.Plan`) through ``scenario`` with BINN."""
    from mission.flight import fly_scenario, paths_from_plan
    from mission.flight_report import flight_report

    t0 = time.perf_counter()
    flight = fly_scenario(scenario, paths_from_plan(plan), avoidance="binn")
    report = flight_report(flight, scenario, separation=scenario.uavs.separation)
    wall = time.perf_counter() - t0
    uavs = report["uavs"]
    kinds = [c["kind"] for u in uavs for c in u["collisions"]]
    dists = [u["min_obstacle_distance"] for u in uavs if u["min_obstacle_distance"] is not None]
    return FlightSummary(
        flown_length=sum(u["length"] for u in uavs) / len(uavs),
        planned_length=sum(u["planned_length"] for u in uavs) / len(uavs),
        collisions=len(kinds),
        by_kind=tuple(kinds.count(k) for k in COLLISION_KINDS),  # type: ignore[arg-type]
        reached=sum(bool(u["reached_goal"]) for u in uavs),
        uavs=len(uavs),
        episodes=sum(len(u["avoidance_episodes"]) for u in uavs),
        min_obstacle_distance=min(dists) if dists else math.nan,
        wall_time_s=wall,
    )
