"""Two vehicles that avoid each other, thousands of times in a minute: how often the separation
breaks, for the companion's choices of escape and forecast.

The demo breaks the six-vehicle separation in about 2 % of its runs, too rarely to compare two
versions of the supervisor in a session (hundreds of 40-s runs per arm). Every break seen was
two vehicles of the fleet in episodes at once, a few units apart, closing at about 4 units/s.
This puts just that on a bench: two vehicles head for a common point from random bearings
(2-7 units out, both at 0.6-1.0 times the local speed, heights within 0.5 units), both already
planning locally: each runs :func:`mission.binn.binn_step` once a second, at its own random
phase, towards a target three cruise steps ahead on its own straight route, with the other as a
sphere of the fleet's radius (2 units: the separation) at constant velocity. The vehicles fly
their steps as the companion streams them -- position setpoints on the step's line with its
velocity as feed-forward -- through the emulator's vehicle model (:func:`simlink.kinematics.step`,
the default envelope: horizontal acceleration 1.5 cruise speeds per second), for 12 s.

Arms (the companion's settings, :mod:`companion.avoidance` and :mod:`companion.fleet_flight`):

- ``paper``: the escape from a blocked step judged with instant turns (``escape_accel`` 0), the
  other vehicle forecast at its intention (the velocity of its setpoints);
- ``turning``: the escape judged with turns at the vehicle's acceleration;
- ``both-forecasts``: the other vehicle avoided both at its intention and at its velocity;
- ``turning+both``: the two together;
- ``aligned``: ``turning+both`` with the updates aligned (the companion's default,
  :meth:`companion.fleet_flight.FleetFlight.align_updates`): when one vehicle chooses a step,
  the other, if out of step, chooses its next one at once, and from then on they decide in
  the same instants (the first vehicle in index order acting on the other's previous step).

Every arm flies the same encounters (paired); printed per arm: encounters in which the
separation broke, the closest distance (median, 5th percentile), blocked steps; and against
``paper`` (``aligned`` also against ``turning+both``): encounters fixed and broken, with the
exact McNemar p.

Run from the repository root: ``python -m bench.pair_encounters [--encounters 800] [--seed 7]
[--arms paper,aligned]`` (``paper`` is always flown: the others are compared with it).
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy.stats import binomtest

from mission.binn import BinnParams, Obstacles, UavState, binn_step
from simlink.kinematics import Command, Limits, State, step

CRUISE = 1.7
"""units/s, the scenarios' cruise speed; local steps at 1.5 times it (the companion's)."""
LOCAL = 1.5 * CRUISE
SEPARATION = 2.0
"""units; also the radius each vehicle gives the other (``AvoidanceParams.uav_radius``)."""
FLIGHT_S = 12.0
DT = 0.02
LIMITS = Limits.default_envelope(CRUISE)
COMPANION = {"target_way": True, "escape_ties": True, "level_continuations": True}


@dataclass(frozen=True)
class Arm:
    name: str
    escape_accel: float
    both_forecasts: bool
    aligned: bool = False
    compare_with: str | None = None
    """Another arm this one is compared with (besides ``paper``), when flown before it."""

    @property
    def params(self) -> BinnParams:
        return BinnParams(**COMPANION, escape_accel=self.escape_accel)


ARMS = (
    Arm("paper", 0.0, False),
    Arm("turning", 1.5 * CRUISE, False),
    Arm("both-forecasts", 0.0, True),
    Arm("turning+both", 1.5 * CRUISE, True),
    Arm("aligned", 1.5 * CRUISE, True, aligned=True, compare_with="turning+both"),
)
ALIGN_TOLERANCE_S = 0.1
"""As :data:`companion.fleet_flight.ALIGN_TOLERANCE_S` (the bench does not import the companion)."""


@dataclass(frozen=True)
class Encounter:
    positions: np.ndarray  # (2, 3) units
    velocities: np.ndarray  # (2, 3) units/s
    headings: np.ndarray  # (2, 3) unit vectors of the routes
    phases: np.ndarray  # (2,) s, first BINN update of each


def encounter(rng: np.random.Generator) -> Encounter | None:
    """Two vehicles heading for (0, 0, 10); None when they start inside the step's reach."""
    meet = np.array([0.0, 0.0, 10.0])
    ang = rng.uniform(0.0, 2.0 * math.pi, 2)
    headings = np.stack([np.cos(ang), np.sin(ang), np.zeros(2)], axis=1)
    positions = meet - headings * rng.uniform(2.0, 7.0, 2)[:, None]
    positions[:, 2] += rng.uniform(-0.5, 0.5, 2)
    velocities = headings * (LOCAL * rng.uniform(0.6, 1.0, 2))[:, None]
    if np.linalg.norm(positions[0] - positions[1]) < SEPARATION + 1.6:
        return None
    return Encounter(positions, velocities, headings, rng.uniform(0.0, 1.0, 2))


def fly(enc: Encounter, arm: Arm) -> tuple[float, int]:
    """(closest distance in units, blocked steps) of ``enc`` flown with ``arm``."""
    params = arm.params
    pos, vel = enc.positions.copy(), enc.velocities.copy()
    starts = enc.positions - enc.headings * 5.0  # each route runs through its start
    segments = [(0.0, pos[i].copy(), vel[i].copy()) for i in range(2)]  # (t_k, p_k, v_k)
    next_update = enc.phases.copy()
    closest, blocked = math.inf, 0
    nan2 = np.full(2, np.nan)
    inf2 = np.full(2, np.inf)
    for k in range(round(FLIGHT_S / DT)):
        t = k * DT
        for i in range(2):
            if t < next_update[i] - 1e-9:
                continue
            next_update[i] = t + 1.0 if arm.aligned else next_update[i] + 1.0
            j = 1 - i
            if arm.aligned and abs(next_update[j] - next_update[i]) > ALIGN_TOLERANCE_S:
                next_update[j] = t  # the other chooses its next step now (or at the next tick)
            if arm.both_forecasts:
                others = Obstacles(
                    np.stack([pos[j], pos[j]]),
                    np.stack([segments[j][2], vel[j]]),
                    np.full(2, SEPARATION),
                )
            else:
                others = Obstacles(pos[j][None], segments[j][2][None], np.array([SEPARATION]))
            a, d = starts[i], enc.headings[i]
            s = float((pos[i] - a) @ d)
            ahead = a + d * (s + np.arange(0.0, 17.0)[:, None] * CRUISE)  # cruise steps on
            chosen = binn_step(
                UavState(pos[i].copy(), vel[i].copy(), LOCAL),
                others,
                params,
                target=ahead[3],
                path_points=ahead[:4],
                onward=ahead[4:],
                onward_speed=CRUISE,
            )
            blocked += chosen.blocked
            segments[i] = (t, pos[i].copy(), chosen.velocity.copy())
        carrots = np.stack([p + v * (t - t0) for t0, p, v in segments])
        feed = np.stack([v for _, _, v in segments])
        command = Command(carrots, feed, inf2, inf2, inf2, nan2, nan2, np.ones(2, dtype=bool))
        new, _ = step(State(pos, vel, np.zeros(2)), command, LIMITS, DT, _no_ground)
        pos, vel = new.position, new.velocity
        closest = min(closest, float(np.linalg.norm(pos[0] - pos[1])))
    return closest, blocked


def _no_ground(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.full_like(x, -1e9)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--encounters", type=int, default=800)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument(
        "--arms", default=",".join(a.name for a in ARMS), help="comma-separated arm names"
    )
    args = ap.parse_args(argv)
    wanted = {"paper", *args.arms.split(",")}
    unknown = wanted - {a.name for a in ARMS}
    if unknown:
        ap.error(f"unknown arm(s) {sorted(unknown)}; the arms are {[a.name for a in ARMS]}")
    encounters: list[Encounter] = []
    k = 0
    while len(encounters) < args.encounters:
        enc = encounter(np.random.default_rng([args.seed, k]))
        k += 1
        if enc is not None:
            encounters.append(enc)
    print(f"{len(encounters)} encounters (seed {args.seed}), separation {SEPARATION:g} units")
    results: dict[str, np.ndarray] = {}
    for arm in (a for a in ARMS if a.name in wanted):
        t0 = time.perf_counter()
        flown = np.array([fly(enc, arm) for enc in encounters])
        results[arm.name] = flown
        closest, blocked = flown[:, 0], flown[:, 1]
        line = (
            f"{arm.name:15s} broke {int((closest < SEPARATION).sum()):4d}"
            f"  closest median {np.median(closest):.2f} q05 {np.quantile(closest, 0.05):.2f}"
            f"  blocked steps {blocked.mean():.2f}/encounter"
        )
        for other in ("paper", arm.compare_with):
            if other is None or other == arm.name or other not in results:
                continue
            base = results[other][:, 0] < SEPARATION
            this = closest < SEPARATION
            fixed, broken = int((base & ~this).sum()), int((this & ~base).sum())
            p = binomtest(fixed, fixed + broken).pvalue if fixed + broken else 1.0
            line += f"  vs {other}: fixed {fixed}, broken {broken} (McNemar p = {p:.3g})"
        print(line + f"  [{time.perf_counter() - t0:.0f} s]", flush=True)


if __name__ == "__main__":
    main()
