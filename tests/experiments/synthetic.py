"""Synthetic per-run records with known distributions, for testing the statistics alone."""

from __future__ import annotations

import numpy as np

from mission.experiments.flights import FlightSummary
from mission.experiments.records import RunRecord
from mission.experiments.spec import derive_seed

REPORT_SCENARIOS = ("paper:static-1", "paper:dynamic-1")
REPORT_ALGORITHMS = ("hho-pd", "hho", "pso")
"""The experiments of the synthetic report (the ``report_dir`` fixture of conftest.py)."""


def synthetic_records(
    means: dict[str, float],
    *,
    scenario: str = "paper:static-1",
    uavs: int = 1,
    protocol: str = "iterations",
    runs: int = 40,
    rel_sd: float = 0.01,
    seed: int = 7,
) -> list[RunRecord]:
    """``runs`` records per algorithm whose cost and mean length are normal with the given
    ``means`` and relative standard deviation ``rel_sd``; length = 100 x cost. Runs of the
    dynamic cases carry a flight 2 % longer than planned, every third one with a collision
    with an obstacle."""
    rng = np.random.default_rng(seed)
    out = []
    for alg, mean in means.items():
        for run in range(runs):
            cost = float(mean * (1 + rel_sd * rng.standard_normal()))
            lengths = tuple(float(100 * cost * (1 + 0.001 * k)) for k in range(uavs))
            curve = tuple(float(cost * (1 + 1.0 / (i + 1))) for i in range(10))
            out.append(
                RunRecord(
                    protocol=protocol,
                    scenario=scenario,
                    uavs=uavs,
                    algorithm=alg,
                    run=run,
                    seed=derive_seed(scenario, alg, uavs, protocol, run),
                    budget_evaluations=None if protocol == "iterations" else 6000,
                    iterations=10,
                    evaluations=300 + run,
                    wall_time_s=0.01,
                    cost=cost * uavs,
                    mean_length=float(np.mean(lengths)),
                    feasible=run % 10 != 0,
                    min_separation=float("nan") if uavs == 1 else 2.5,
                    uav_lengths=lengths,
                    uav_costs=(cost,) * uavs,
                    uav_feasible=(run % 10 != 0,) * uavs,
                    convergence=curve,
                    flight=_flight(float(np.mean(lengths)), uavs, run)
                    if "dynamic" in scenario
                    else None,
                )
            )
    return out


def _flight(length: float, uavs: int, run: int) -> FlightSummary:
    hit = int(run % 3 == 0)
    return FlightSummary(
        flown_length=1.02 * length,
        planned_length=length,
        collisions=hit,
        by_kind=(hit, 0, 0, 0),
        reached=uavs,
        uavs=uavs,
        episodes=1 + run % 2,
        min_obstacle_distance=-0.5 if hit else 1.5,
        wall_time_s=0.01,
    )
