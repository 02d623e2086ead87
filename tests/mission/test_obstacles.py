"""Obstacle motion: linear and back-and-forth sweeps inside the space."""

from __future__ import annotations

import numpy as np

from mission.obstacles import obstacle_states
from mission.scenario import ObstacleSpec, Space, load_scenario


def test_sweep_stays_inside_and_reverses() -> None:
    s = load_scenario("paper:dynamic-1")
    t = np.linspace(0.0, 200.0, 4001)
    pos, vel = obstacle_states(s.obstacles, s.space, t)
    assert pos.shape == (4001, 2, 3)
    for k, o in enumerate(s.obstacles):
        moving = np.asarray(o.velocity) != 0
        assert np.all(pos[:, k, moving] >= o.radius - 1e-9)
        assert np.all(pos[:, k, moving] <= np.asarray(s.space.size)[moving] - o.radius + 1e-9)
        assert np.all(pos[:, k, ~moving] == np.asarray(o.start)[~moving])
        speeds = np.linalg.norm(vel[:, k], axis=-1)
        assert np.allclose(speeds, 3.0)
        axis = int(np.argmax(np.abs(o.velocity)))
        assert np.any(vel[:, k, axis] > 0) and np.any(vel[:, k, axis] < 0)
    assert np.allclose(pos[0], [o.start for o in s.obstacles])
    # Finite differences agree with the reported velocity away from the turning points.
    fd = np.diff(pos, axis=0) / np.diff(t)[:, None, None]
    agree = np.isclose(fd, vel[:-1], atol=1e-6).all(axis=-1).mean()
    assert agree > 0.99


def test_linear_motion_is_unbounded() -> None:
    o = ObstacleSpec(start=(1.0, 2.0, 3.0), velocity=(1.0, -0.5, 0.0), radius=1.0, motion="linear")
    pos, vel = obstacle_states([o], Space((10.0, 10.0, 10.0)), np.array([0.0, 20.0]))
    assert np.allclose(pos[1, 0], [21.0, -8.0, 3.0])
    assert np.allclose(vel, [1.0, -0.5, 0.0])
