"""Reflections of sweeping obstacles: after the turn the reflection is where the obstacle is."""

from __future__ import annotations

import numpy as np

from companion.prediction import with_reflections
from mission.binn import Obstacles
from mission.obstacles import obstacle_states
from mission.scenario import ObstacleSpec, Space

SPACE = Space((150.0, 100.0, 20.0))


def test_the_reflection_follows_the_sweep_after_the_turn() -> None:
    spec = ObstacleSpec(
        start=(50.0, 15.0, 13.0), velocity=(0.0, -3.0, 0.0), radius=8.0, motion="sweep"
    )
    now = Obstacles(np.array([spec.start]), np.array([spec.velocity]), np.array([spec.radius]))
    both, index = with_reflections(now, SPACE, horizon_s=12.0)
    assert len(both) == 2 and index.tolist() == [0, 0]
    t = np.linspace(2.5, 12.0, 20)  # the centre turns at y = 8 after 7/3 s
    truth, _ = obstacle_states([spec], SPACE, t)
    ghost = both.positions[1] + both.velocities[1] * t[:, None]
    assert np.allclose(ghost, truth[:, 0], atol=1e-9)
    assert both.radii[1] == 8.0


def test_no_reflection_far_from_the_walls_or_beyond_the_horizon() -> None:
    mid = Obstacles(np.array([[75.0, 50.0, 13.0]]), np.array([[3.0, 0.0, 0.0]]), np.array([8.0]))
    both, index = with_reflections(mid, SPACE, horizon_s=12.0)
    assert len(both) == 1 and index.tolist() == [0]
    both, _ = with_reflections(mid, SPACE, horizon_s=30.0)  # reaches x = 142 after 22.3 s
    assert len(both) == 2 and np.allclose(both.positions[1], [2 * 142.0 - 75.0, 50.0, 13.0])
    assert len(with_reflections(Obstacles.none(), SPACE, 12.0)[0]) == 0


def test_a_track_extrapolated_past_its_turn_is_reflected_back_inside() -> None:
    # Reported at y = 8.45 heading south, predicted 0.5 s later: y = 6.95, 1.05 past the plane
    # at y = 8 where the sweep turns. The obstacle is really at y = 9.05, heading north; a
    # prediction without the reflection lets a vehicle rejoin into its way.
    spec = ObstacleSpec(
        start=(60.0, 8.45, 13.0), velocity=(0.0, -3.0, 0.0), radius=8.0, motion="sweep"
    )
    late = Obstacles(np.array([[60.0, 6.95, 13.0]]), np.array([spec.velocity]), np.array([8.0]))
    both, index = with_reflections(late, SPACE, horizon_s=12.0)
    assert len(both) == 2 and index.tolist() == [0, 0]
    assert np.allclose(both.positions[1], [60.0, 9.05, 13.0])
    assert np.allclose(both.velocities[1], [0.0, 3.0, 0.0])
    t = np.linspace(0.0, 10.0, 21)
    truth, _ = obstacle_states([spec], SPACE, 0.5 + t)
    ghost = both.positions[1] + both.velocities[1] * t[:, None]
    assert np.allclose(ghost, truth[:, 0], atol=1e-9)


def test_no_reflection_for_a_track_far_past_its_plane_or_coming_from_outside() -> None:
    far = Obstacles(np.array([[60.0, -40.0, 13.0]]), np.array([[0.0, -3.0, 0.0]]), np.array([8.0]))
    assert len(with_reflections(far, SPACE, horizon_s=12.0)[0]) == 1  # 16 s past the turn
    outside = Obstacles(  # below the lower plane, heading further down: never inside the sweep
        np.array([[60.0, 5.0, 13.0]]), np.array([[0.0, 3.0, 0.0]]), np.array([8.0])
    )
    both, _ = with_reflections(outside, SPACE, horizon_s=12.0)
    assert len(both) == 1
