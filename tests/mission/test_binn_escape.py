"""The escape when every candidate is blocked, judged with the UAV's inertia
(``BinnParams.escape_accel``): flown by the emulator's vehicle model (``simlink.kinematics``:
position setpoints on the escape's line with its velocity as feed-forward, the horizontal
acceleration limited), the escape chosen with turning flights keeps clear of a vehicle that
the escape chosen with instant turns runs into."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.binn import BinnParams, Obstacles, UavState, binn_step
from simlink.kinematics import Command, Limits, State, step

CRUISE = 1.7
"""units/s; the local steps fly at 1.5 times it, the accelerations are 1.5 and 1.0 times it
per second (the emulator's default envelope, :meth:`VehicleProfile.for_scenario`)."""
LOCAL = 1.5 * CRUISE
COMPANION = {"target_way": True, "escape_ties": True, "level_continuations": True}
LIMITS = Limits.default_envelope(CRUISE)
STATE = UavState(np.zeros(3), np.array([LOCAL, 0.0, 0.0]), LOCAL)
"""Flying east at the local speed..."""
NEIGHBOUR = Obstacles(np.array([[0.1, -3.1, 0.0]]), np.array([[0.5, 2.5, 0.0]]), np.array([2.0]))
"""... with a vehicle (radius 2: the separation) 3.1 units to the right, coming at it."""
TARGET = np.array([20.0, 0.0, 0.0])


def flown_clearance(velocity: np.ndarray, seconds: float = 2.0, dt: float = 0.02) -> float:
    """Smallest distance (units) to the neighbour's surface while the emulator's model flies
    the setpoints ``p0 + velocity t`` (feed-forward ``velocity``) from ``STATE``."""
    pos, vel = STATE.position[None].copy(), STATE.velocity[None].copy()
    nan = np.full(1, np.nan)
    inf = np.full(1, np.inf)
    closest = math.inf
    for k in range(1, round(seconds / dt) + 1):
        t = (k - 1) * dt
        command = Command(
            (STATE.position + velocity * t)[None], velocity[None], inf, inf, inf, nan, nan,
            np.array([True]),
        )  # fmt: skip
        new, _ = step(State(pos, vel, np.zeros(1)), command, LIMITS, dt, _no_ground)
        pos, vel = new.position, new.velocity
        there = NEIGHBOUR.positions[0] + NEIGHBOUR.velocities[0] * (k * dt)
        closest = min(closest, float(np.linalg.norm(pos[0] - there)) - NEIGHBOUR.radii[0])
    return closest


def _no_ground(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.full_like(x, -1e9)


def test_the_escape_judged_with_inertia_keeps_clear_where_instant_turns_run_in() -> None:
    instant = binn_step(STATE, NEIGHBOUR, BinnParams(**COMPANION), target=TARGET)
    turning = binn_step(
        STATE, NEIGHBOUR, BinnParams(**COMPANION, escape_accel=1.5 * CRUISE), target=TARGET
    )
    assert instant.blocked and turning.blocked
    assert turning.chosen != instant.chosen
    assert flown_clearance(instant.velocity) < 0.0 <= flown_clearance(turning.velocity)


def test_without_a_blocked_step_the_acceleration_changes_nothing() -> None:
    far = Obstacles(np.array([[12.0, -1.0, 0.0]]), np.array([[-1.0, 0.0, 0.0]]), np.array([2.0]))
    for obstacles in (far, Obstacles.none()):
        a = binn_step(STATE, obstacles, BinnParams(**COMPANION), target=TARGET)
        b = binn_step(STATE, obstacles, BinnParams(**COMPANION, escape_accel=2.0), target=TARGET)
        assert not a.blocked
        assert a.chosen == b.chosen
        np.testing.assert_array_equal(a.activities, b.activities)


@pytest.mark.parametrize("bad", [-1.0, math.inf, math.nan, "fast"])
def test_a_bad_escape_acceleration_is_refused_by_name(bad) -> None:
    with pytest.raises(ValueError, match="escape_accel"):
        BinnParams(escape_accel=bad)
