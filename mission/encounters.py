"""Randomized single-UAV encounters with moving obstacles, and the limits of a 17-neuron step.

An encounter is a UAV flying a straight global path east (+x) at cruise speed through open space
(no terrain, no threats, a box far larger than the encounter) and one or two obstacles at
constant velocity aimed to hit it: their centre would pass within half their radius of the UAV's
planned position at the collision time. Kinds: ``head-on``, ``crossing-left``,
``crossing-right``, ``overtaken`` (a faster obstacle from behind), ``overtaking`` (the UAV catches
a slower one), ``from-above``, ``from-below`` and ``two-obstacles`` (two of the others at once).

:func:`within_limits` decides whether an encounter is inside what a 17-neuron step can be
expected to avoid (``docs/binn.md``): at the first update at which the conflict is both seen
(surface within sensor range) and inside the network's prediction window (2T + H), one of the
17 candidate directions, flown straight at cruise speed from there on, keeps clear of every
obstacle's reach (radius + safety margin). Encounters outside are the ones the step cannot
escape: the UAV cannot stop, slow down or turn more than 90 degrees in one step, and it only
reacts to what its window shows.

Units: scenario units and seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mission.binn import CANDIDATE_CELLS, BinnParams, StaticWorld, grid_frame
from mission.flight import Avoidance, FlightConfig, GlobalPath, simulate
from mission.flight_report import pair_distances, track_length
from mission.scenario import ObstacleSpec, Space

ENCOUNTER_KINDS = (
    "head-on",
    "crossing-left",
    "crossing-right",
    "overtaken",
    "overtaking",
    "from-above",
    "from-below",
    "two-obstacles",
)
SINGLE_KINDS = ENCOUNTER_KINDS[:-1]

SPACE = Space((1000.0, 600.0, 600.0))
"""The open box encounters are flown in; the UAV starts at (20, 300, 300)."""
START = np.array([20.0, 300.0, 300.0])


@dataclass(frozen=True)
class Encounter:
    """One encounter: the UAV's straight ``path``, the ``obstacles`` (linear motion) and, per
    obstacle, its kind and speed as a multiple of the UAV's."""

    kind: str
    path: GlobalPath
    obstacles: tuple[ObstacleSpec, ...]
    kinds: tuple[str, ...]
    speed_ratios: tuple[float, ...]
    speed: float


@dataclass(frozen=True)
class EncounterOutcome:
    """How a flight through an encounter went: the smallest distance to an obstacle's surface
    (units), whether the goal was reached, the flown and planned lengths, the number of
    avoidance episodes and the wall time of each local step (s)."""

    min_surface_distance: float
    reached_goal: bool
    length: float
    planned_length: float
    episodes: int
    step_times_s: tuple[float, ...]

    @property
    def success(self) -> bool:
        """No contact with any obstacle and the goal reached."""
        return self.min_surface_distance > 0 and self.reached_goal

    @property
    def overhead(self) -> float:
        """Relative path-length overhead: flown / planned - 1."""
        return self.length / self.planned_length - 1.0


_DIRECTIONS = {
    "head-on": (-1.0, 0.0, 0.0),
    "crossing-left": (0.0, -1.0, 0.0),
    "crossing-right": (0.0, 1.0, 0.0),
    "overtaken": (1.0, 0.0, 0.0),
    "overtaking": (1.0, 0.0, 0.0),
    "from-above": (0.0, 0.0, -1.0),
    "from-below": (0.0, 0.0, 1.0),
}
_RATIOS = {"overtaken": (1.25, 2.0), "overtaking": (0.5, 0.75)}


def _obstacle(
    kind: str, rng: np.random.Generator, speed: float, radius: float, t_hit: float
) -> tuple[ObstacleSpec, float]:
    lo, hi = _RATIOS.get(kind, (0.5, 2.0))
    ratio = float(rng.uniform(lo, hi))
    direction = np.array(_DIRECTIONS[kind]) + rng.uniform(-0.3, 0.3, size=3)
    if kind in ("overtaken", "overtaking"):
        direction[0] = 1.0
    direction /= np.linalg.norm(direction)
    velocity = direction * ratio * speed
    hit = START + np.array([speed * t_hit, 0.0, 0.0])
    offset = rng.normal(size=3)
    offset *= rng.uniform(0.0, 0.5 * radius) / np.linalg.norm(offset)
    start = hit + offset - velocity * t_hit
    spec = ObstacleSpec(tuple(start.tolist()), tuple(velocity.tolist()), radius, "linear")
    return spec, ratio


def generate_encounters(
    rng: np.random.Generator,
    count: int,
    *,
    speed: float = 2.0,
    radius_range: tuple[float, float] = (2.0, 8.0),
    hit_time_range: tuple[float, float] = (6.0, 24.0),
) -> list[Encounter]:
    """``count`` encounters cycling through :data:`ENCOUNTER_KINDS`.

    Per obstacle: radius uniform in ``radius_range`` (units), speed 0.5 to 2 times ``speed``
    (1.25-2 for ``overtaken``, 0.5-0.75 for ``overtaking``), direction the kind's axis with a
    random tilt of up to about 17 degrees per component, and a collision at a time uniform in
    ``hit_time_range`` (s) after departure (two obstacles: within 4 s of each other).
    """
    out = []
    for i in range(count):
        kind = ENCOUNTER_KINDS[i % len(ENCOUNTER_KINDS)]
        t_hit = float(rng.uniform(*hit_time_range))
        if kind == "two-obstacles":
            picks = rng.choice(len(SINGLE_KINDS), size=2, replace=False)
            kinds = tuple(SINGLE_KINDS[j] for j in picks)
            hits = (t_hit, t_hit + float(rng.uniform(-4.0, 4.0)))
        else:
            kinds = (kind,)
            hits = (t_hit,)
        specs, ratios = [], []
        for k, th in zip(kinds, hits, strict=True):
            spec, ratio = _obstacle(k, rng, speed, float(rng.uniform(*radius_range)), max(th, 1.0))
            specs.append(spec)
            ratios.append(ratio)
        length = speed * max(hits) + 80.0
        path = GlobalPath(1, np.array([START, START + np.array([length, 0.0, 0.0])]), 0.0)
        out.append(Encounter(kind, path, tuple(specs), kinds, tuple(ratios), speed))
    return out


def _positions(specs: tuple[ObstacleSpec, ...], t: np.ndarray) -> np.ndarray:
    start = np.array([o.start for o in specs])
    vel = np.array([o.velocity for o in specs])
    return start + vel * np.asarray(t)[..., None, None]


@lru_cache(maxsize=1)
def _candidate_directions() -> np.ndarray:
    cells = CANDIDATE_CELLS / np.linalg.norm(CANDIDATE_CELLS, axis=1, keepdims=True)
    return cells @ grid_frame(np.array([1.0, 0.0, 0.0]))


def within_limits(encounter: Encounter, params: BinnParams) -> bool:
    """Is the encounter inside the documented limits of a 17-neuron step (module doc)?"""
    speed = encounter.speed
    period = params.period_s
    window = 2.0 * period + params.reference_horizon_s
    radii = np.array([o.radius for o in encounter.obstacles])
    reach = radii + params.safety_margin
    t_end = (encounter.path.points[-1, 0] - encounter.path.points[0, 0]) / speed
    fine = np.linspace(0.0, window, 241)
    for k in range(int(t_end / period) + 1):
        t = k * period
        uav = START + np.array([speed * t, 0.0, 0.0])
        now = _positions(encounter.obstacles, t)
        seen = np.linalg.norm(now - uav, axis=1) - radii <= params.sensor_range
        ahead = uav + np.outer(speed * fine, [1.0, 0.0, 0.0])
        later = _positions(encounter.obstacles, t + fine)
        gap = np.linalg.norm(later - ahead[:, None, :], axis=-1) - reach
        if np.any(np.linalg.norm(now - uav, axis=1) < reach):
            return False
        if not np.any(seen & np.any(gap < 0, axis=0)):
            continue
        escape_t = np.linspace(0.0, 60.0, 1201)
        dirs = _candidate_directions()
        flights = uav + (speed * escape_t)[:, None, None] * dirs  # (S, 17, 3)
        obs = _positions(encounter.obstacles, t + escape_t)  # (S, K, 3)
        d = np.linalg.norm(flights[:, :, None, :] - obs[:, None, :, :], axis=-1) - reach
        return bool(np.any(np.all(d > 0, axis=(0, 2))))
    return True


def fly_encounter(
    encounter: Encounter, avoidance: Avoidance | str, params: BinnParams
) -> EncounterOutcome:
    """Fly the encounter with the given local planner in :mod:`mission.flight`."""
    config = FlightConfig(
        speed=encounter.speed, separation=1.0, avoidance=Avoidance(avoidance), binn=params
    )
    flight = simulate(
        [encounter.path], encounter.obstacles, SPACE, StaticWorld(space=SPACE), config
    )
    uav = flight.uavs[0]
    surface = np.inf
    for ob in flight.obstacles:
        _, dist = pair_distances(uav.track, ob.track)
        if len(dist):
            surface = min(surface, float(dist.min()) - ob.radius)
    return EncounterOutcome(
        min_surface_distance=surface,
        reached_goal=uav.reached_goal,
        length=track_length(uav.track),
        planned_length=float(np.linalg.norm(uav.path[-1] - uav.path[0])),
        episodes=len(uav.episodes),
        step_times_s=uav.local_compute_s,
    )
