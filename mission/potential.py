"""Baseline local planner: an artificial potential field step (beyond the paper, for comparison).

The UAV moves one step (``speed * period_s`` units) along the resultant of a unit attraction
towards the target and repulsions from every obstacle (predicted at constant velocity one
period ahead), from the ground when the clearance gets short, from the threat zones and from the
walls of the space. The classic Khatib form: a repulsion ``gain * (1/rho - 1/rho0) / rho**2``
for a surface distance ``rho`` (radius and margins subtracted) inside the influence distance
``rho0``. No lookahead beyond one period and no notion of time to collision: that is what makes
it a baseline. Units: scenario units, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from mission.binn import Obstacles, StaticWorld, UavState


@dataclass(frozen=True)
class PotentialParams:
    """Gains and distances of the potential field (validated; ``ValueError`` names the field)."""

    period_s: float = 1.0
    """Update period; one step of ``speed * period_s`` per period."""
    influence: float = 8.0
    """rho0: obstacles, ground, threats and walls repel within this surface distance (units)."""
    gain: float = 30.0
    """Repulsion gain (attraction has magnitude 1)."""
    safety_margin: float = 1.0
    """Added to every obstacle radius (units)."""
    threat_margin: float = 0.25
    """Added to every threat radius (units)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
            ):
                raise ValueError(f"PotentialParams.{f.name} must be a finite number, got {value!r}")
            if value < 0 or (value == 0 and f.name in ("period_s", "influence")):
                raise ValueError(f"PotentialParams.{f.name} must be positive, got {value!r}")


@dataclass(frozen=True)
class PotentialStep:
    """``next_position`` (3,) one period ahead and the ``force`` (3,) that chose it."""

    next_position: np.ndarray
    force: np.ndarray


def _repulsion(offsets: np.ndarray, surface: np.ndarray, p: PotentialParams) -> np.ndarray:
    """Sum of Khatib repulsions along ``offsets`` (N, 3) for surface distances ``surface`` (N,)."""
    rho = np.maximum(surface, 1e-3)
    inside = rho < p.influence
    if not inside.any():
        return np.zeros(3)
    norms = np.maximum(np.linalg.norm(offsets, axis=1, keepdims=True), 1e-9)
    mag = p.gain * (1.0 / rho - 1.0 / p.influence) / rho**2
    return np.sum((offsets / norms) * np.where(inside, mag, 0.0)[:, None], axis=0)


def potential_step(
    state: UavState,
    obstacles: Obstacles,
    params: PotentialParams,
    *,
    target: np.ndarray,
    world: StaticWorld | None = None,
) -> PotentialStep:
    """One potential-field step of the UAV towards ``target`` (3,)."""
    pos = state.position
    to_target = np.asarray(target, dtype=float) - pos
    dist = float(np.linalg.norm(to_target))
    force = to_target / dist if dist > 1e-9 else np.zeros(3)
    if len(obstacles):
        ahead = obstacles.positions + obstacles.velocities * params.period_s
        off = pos - ahead
        surface = np.linalg.norm(off, axis=1) - obstacles.radii - params.safety_margin
        force = force + _repulsion(off, surface, params)
    if world is not None:
        if world.terrain is not None:
            ground = float(world.terrain.height(pos[0], pos[1]))
            clearance = pos[2] - ground - world.min_clearance
            force = force + _repulsion(np.array([[0.0, 0.0, 1.0]]), np.array([clearance]), params)
        centres = world.threat_centres
        if len(centres):
            off = pos - centres
            surface = np.linalg.norm(off, axis=1) - world.threat_radii - params.threat_margin
            force = force + _repulsion(off, surface, params)
        if world.space is not None:
            size = np.asarray(world.space.size, dtype=float)
            eye = np.eye(3)
            offs = np.concatenate([eye, -eye])
            surface = np.concatenate([pos, size - pos])
            force = force + _repulsion(offs, surface, params)
    norm = float(np.linalg.norm(force))
    direction = force / norm if norm > 1e-9 else np.zeros(3)
    step = min(state.speed * params.period_s, dist) if norm > 1e-9 else 0.0
    return PotentialStep(pos + direction * step, force)
