"""How the companion plans its fleet (:mod:`companion.fleet_setup`): threats grown for the
emulator's corner cutting, and the UAVs kept further apart than the separation -- as far as the
local steps keep vehicles (separation + ``uav_avoid_margin``) or the take-off and landing
rings allow -- with the take-off and landing points pinned."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from companion.avoidance import AvoidanceParams
from companion.fleet_setup import (
    DEFAULT_THREAT_BUFFER,
    plan_fleet,
    planning_scenario,
    separation_margin_for,
)
from mission.fleet import landing_points, spawn_points
from mission.scenario import load_scenario

SCENARIO = load_scenario("paper:dynamic-1").with_uav_count(6)


def test_the_separation_margin_keeps_the_rings_where_the_vehicles_stand() -> None:
    grown = planning_scenario(SCENARIO, DEFAULT_THREAT_BUFFER, 0.5)
    assert grown.uavs.separation == pytest.approx(SCENARIO.uavs.separation + 0.5)
    np.testing.assert_allclose(spawn_points(grown), spawn_points(SCENARIO))
    np.testing.assert_allclose(landing_points(grown), landing_points(SCENARIO))
    for before, after in zip(SCENARIO.threats, grown.threats, strict=True):
        assert after.radius > before.radius  # the threat buffer as before
    assert planning_scenario(SCENARIO, 0.0, 0.0) is SCENARIO
    with pytest.raises(ValueError, match="separation_margin must be >= 0"):
        planning_scenario(SCENARIO, 0.0, -0.5)


def test_the_margin_is_what_the_rings_leave_room_for() -> None:
    # The paper's rings put neighbours 1.5 separations (3 units) apart: 97 % of that, less the
    # separation (2), is 0.91 -- less than the local steps' 1.5.
    assert separation_margin_for(SCENARIO, 1.5) == pytest.approx(0.97 * 3.0 - 2.0)
    assert separation_margin_for(SCENARIO, 0.3) == pytest.approx(0.3)
    assert separation_margin_for(SCENARIO.with_uav_count(1), 1.5) == 0.0


def test_the_fleet_is_planned_further_apart_than_the_supervisors_judge_it() -> None:
    # Planned at the separation (2 units), the closest pairs come within 2.0 of each other,
    # which the supervisors take for a conflict (below separation + uav_margin = 2.5) the
    # moment both fly their plans.
    params = AvoidanceParams(speed=1.7, separation=2.0)
    margin = separation_margin_for(SCENARIO, params.uav_avoid_margin)

    def closest(separation_margin: float) -> float:
        fleet = asyncio.run(
            plan_fleet(SCENARIO, 6, algorithm="hho-pd", seed=1, separation_margin=separation_margin)
        )
        assert fleet.feasible
        return fleet.min_separation

    assert closest(0.0) < 2.0 + params.uav_margin
    assert closest(margin) >= 2.0 + margin > 2.0 + params.uav_margin


def test_a_fleet_that_cannot_keep_the_margin_is_planned_at_the_separation() -> None:
    # Seed 16 finds no feasible plan 2.91 units apart (its closest pair at 2.21); at the
    # separation (2 units) it does.
    margin = separation_margin_for(
        SCENARIO, AvoidanceParams(speed=1.7, separation=2.0).uav_avoid_margin
    )
    fleet = asyncio.run(
        plan_fleet(SCENARIO, 6, algorithm="hho-pd", seed=16, separation_margin=margin)
    )
    assert fleet.feasible and fleet.min_separation > 2.0
    assert fleet.scenario.uavs.separation == pytest.approx(2.0)
    kept = asyncio.run(
        plan_fleet(SCENARIO, 6, algorithm="hho-pd", seed=1, separation_margin=margin)
    )
    assert kept.scenario.uavs.separation == pytest.approx(2.0 + margin)
