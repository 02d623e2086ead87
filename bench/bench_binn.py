"""Benchmark of the BINN local planner against the potential-field baseline.

Prints, for BINN and for the potential-field step (``mission.potential``), flown in the same
simulator (``mission.flight``) on the same inputs:

1. Randomized encounters (``mission.encounters``, seeded): success rate over all encounters and
   over those within the documented limits of a 17-neuron step, mean path-length overhead of the
   successful flights (flown / planned - 1), and the median wall time of one local step.
2. The paper's dynamic scenarios flown along global plans (``mission.planning``; skipped with
   ``--no-scenarios``): per scenario and fleet size, collisions, goals reached and the mean
   path-length overhead, plus the blind flight (no avoidance) for reference.
3. The median time of one isolated step call (``binn_step`` / ``potential_step``) on a typical
   input (two obstacles, the dynamic-1 terrain and threats) and their ratio.

All figures come from one process run; the machine is shared, so compare ratios rather than
absolute times. Run from the repository root: ``python bench/bench_binn.py [--encounters 400]
[--seed 1] [--no-scenarios] [--iterations 200] [--plan-seed 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from mission.binn import BinnParams, Obstacles, UavState, binn_step
from mission.encounters import fly_encounter, generate_encounters, within_limits
from mission.flight import Avoidance, fly_scenario, paths_from_plan, world_of
from mission.flight_report import flight_report, summarize
from mission.potential import PotentialParams, potential_step
from mission.scenario import load_scenario

PLANNERS = (Avoidance.BINN, Avoidance.POTENTIAL)


def bench_encounters(count: int, seed: int, params: BinnParams) -> None:
    encounters = generate_encounters(np.random.default_rng(seed), count)
    inside = [within_limits(e, params) for e in encounters]
    print(f"Encounters: {count} (seed {seed}), {sum(inside)} within the limits of a 17-neuron step")
    print(
        f"{'planner':10s} {'success all':>12s} {'within limits':>14s} {'overhead':>9s} {'step ms (median)':>17s}"
    )
    for planner in PLANNERS:
        outcomes = [fly_encounter(e, planner, params) for e in encounters]
        ok = [o.success for o in outcomes]
        ok_in = [o.success for o, w in zip(outcomes, inside, strict=True) if w]
        overhead = [o.overhead for o in outcomes if o.success]
        steps = [t for o in outcomes for t in o.step_times_s]
        print(
            f"{planner.value:10s} {100 * np.mean(ok):11.1f}% {100 * np.mean(ok_in):13.1f}% "
            f"{100 * np.mean(overhead):8.1f}% {1e3 * statistics.median(steps):17.3f}"
        )


def bench_scenarios(iterations: int, seed: int, params: BinnParams) -> None:
    from mission.planning import plan

    print(f"\nScenarios (plans: hho-pd, seed {seed}, {iterations} iterations)")
    print(
        f"{'scenario':11s} {'uavs':>4s} {'planner':10s} {'collisions':>10s} {'goals':>6s} {'episodes':>8s} {'overhead':>9s} {'step ms':>8s}"
    )
    for name in ("dynamic-1", "dynamic-2"):
        for count in (1, 6):
            scenario = load_scenario(f"paper:{name}").with_uav_count(count)
            paths = paths_from_plan(plan(scenario, seed=seed, iterations=iterations))
            for planner in (Avoidance.NONE, *PLANNERS):
                flight = fly_scenario(scenario, paths, avoidance=planner, params=params)
                report = flight_report(flight, scenario, separation=scenario.uavs.separation)
                s = summarize(report["uavs"])
                over = np.mean([u["length"] / u["planned_length"] - 1 for u in report["uavs"]])
                steps = [t for u in flight.uavs for t in u.local_compute_s]
                step_ms = f"{1e3 * statistics.median(steps):8.3f}" if steps else f"{'-':>8s}"
                print(
                    f"{name:11s} {count:4d} {planner.value:10s} {s['collisions']:10d} "
                    f"{s['reached_goal']:3d}/{count:<2d} {s['avoidance_episodes']:8d} "
                    f"{100 * over:8.1f}% {step_ms}"
                )


def bench_step_calls(params: BinnParams, repeats: int = 3000) -> None:
    scenario = load_scenario("paper:dynamic-1")
    world = world_of(scenario)
    state = UavState(np.array([50.0, 40.0, 7.0]), np.array([2.0, -0.5, 0.0]), 2.0)
    obstacles = Obstacles(
        np.array([[55.0, 50.0, 13.0], [70.0, 30.0, 13.0]]),
        np.array([[0.0, -3.0, 0.0], [-3.0, 0.0, 0.0]]),
        np.array([8.0, 8.0]),
    )
    target = np.array([56.0, 38.5, 7.0])
    path = np.linspace([50.0, 40.0, 7.0], [56.0, 38.5, 7.0], 7)
    pf = PotentialParams()

    def one_binn() -> None:
        binn_step(state, obstacles, params, target=target, path_points=path, world=world)

    def one_potential() -> None:
        potential_step(state, obstacles, pf, target=target, world=world)

    times = {}
    for name, fn in (("binn_step", one_binn), ("potential_step", one_potential)):
        samples = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            samples.append(time.perf_counter() - t0)
        times[name] = statistics.median(samples)
    print(f"\nOne step call, median of {repeats} (two obstacles, dynamic-1 terrain and threats):")
    for name, t in times.items():
        print(f"  {name:15s} {1e3 * t:.3f} ms")
    print(f"  ratio binn/potential {times['binn_step'] / times['potential_step']:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--encounters", type=int, default=400)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--iterations", type=int, default=200, help="planner iterations")
    ap.add_argument("--plan-seed", type=int, default=2, help="planner seed (tests use 2)")
    ap.add_argument("--no-scenarios", action="store_true")
    args = ap.parse_args()
    params = BinnParams()
    bench_step_calls(params)
    bench_encounters(args.encounters, args.seed, params)
    if not args.no_scenarios:
        bench_scenarios(args.iterations, args.plan_seed, params)


if __name__ == "__main__":
    main()
