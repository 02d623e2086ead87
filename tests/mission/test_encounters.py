"""Randomized encounters: BINN avoids every one the documented limits allow."""

from __future__ import annotations

from collections import Counter

import numpy as np

from mission.binn import BinnParams
from mission.encounters import (
    ENCOUNTER_KINDS,
    SINGLE_KINDS,
    fly_encounter,
    generate_encounters,
    within_limits,
)

PARAMS = BinnParams()
COUNT = 240


def test_binn_avoids_every_encounter_within_the_limits() -> None:
    encounters = generate_encounters(np.random.default_rng(2024), COUNT)
    kinds = Counter(e.kind for e in encounters)
    assert set(kinds) == set(ENCOUNTER_KINDS) and min(kinds.values()) == COUNT // len(
        ENCOUNTER_KINDS
    )
    two = [e for e in encounters if e.kind == "two-obstacles"]
    assert all(len(e.obstacles) == 2 for e in two)
    assert {k for e in two for k in e.kinds} == set(SINGLE_KINDS)
    ratios = [r for e in encounters for r in e.speed_ratios]
    assert min(ratios) < 0.55 and max(ratios) > 1.95

    inside, failures, blind_hits = 0, [], 0
    for i, e in enumerate(encounters):
        # The encounters are real: flown blindly, every one of them collides.
        blind = fly_encounter(e, "none", PARAMS)
        blind_hits += blind.min_surface_distance < 0
        if not within_limits(e, PARAMS):
            continue
        inside += 1
        outcome = fly_encounter(e, "binn", PARAMS)
        assert outcome.episodes >= 1
        if not outcome.success:
            failures.append((i, e.kinds, e.speed_ratios, outcome.min_surface_distance))
    assert blind_hits == COUNT
    assert inside >= 200, inside
    assert failures == []
