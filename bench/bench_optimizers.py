"""Benchmark of the optimizers on sphere D=30, N=30, T=200 against mealpy's HHO.

Prints, per algorithm: median wall time over several seeded runs, the optimizer's own overhead
per iteration (wall time minus the time spent inside the objective, divided by the
iterations), evaluations and the mean final cost; then mealpy's OriginalHHO on the same
objective and budget (same population and iterations), with the ratio of median times and the
mean final costs. All figures come from one process run, so ratios are comparable even on a
noisy machine.

With ``--convergence`` it prints instead the median and worst final cost over 7 seeds of
every algorithm on sphere and Rastrigin, centred and shifted (D = 10, N = 30, T = 200), the
problems of the contract tests.

Run from the repository root with the project installed (`pip install -e ".[bench]"`) or
with `PYTHONPATH=.`.

Usage: python bench/bench_optimizers.py [--runs 11] [--dimension 30] [--population 30]
       [--iterations 200] [--no-mealpy] [--convergence]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass

import numpy as np

from mission.optim import ALGORITHMS, Termination, make_optimizer


@dataclass
class Timing:
    wall_s: list[float]
    overhead_us_per_iteration: list[float]
    costs: list[float]
    evaluations: list[int]
    calls: list[int]


class TimedSphere:
    """Batch sphere sum(x^2) that accumulates the time spent inside it."""

    def __init__(self) -> None:
        self.inside_s = 0.0
        self.calls = 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        out = np.einsum("ij,ij->i", x, x)
        self.inside_s += time.perf_counter() - t0
        self.calls += 1
        return out


def bench_ours(
    name: str, dimension: int, population: int, iterations: int, runs: int, **params: object
) -> Timing:
    lower, upper = np.full(dimension, -100.0), np.full(dimension, 100.0)
    opt = make_optimizer(name, **params)
    timing = Timing([], [], [], [], [])
    for seed in range(runs):
        sphere = TimedSphere()
        t0 = time.perf_counter()
        res = opt.minimize(
            sphere,
            lower,
            upper,
            population=population,
            termination=Termination(max_iterations=iterations),
            rng=np.random.default_rng(seed),
        )
        wall = time.perf_counter() - t0
        timing.wall_s.append(wall)
        timing.overhead_us_per_iteration.append((wall - sphere.inside_s) / iterations * 1e6)
        timing.costs.append(res.best_cost)
        timing.evaluations.append(res.evaluations)
        timing.calls.append(sphere.calls)
    return timing


def bench_mealpy(dimension: int, population: int, iterations: int, runs: int) -> Timing | None:
    try:
        from mealpy import HHO, FloatVar
    except ImportError:
        print("mealpy is not installed (pip install '.[bench]'); skipping the comparison")
        return None
    timing = Timing([], [], [], [], [])
    for seed in range(runs):
        calls = [0]

        def sphere(x: np.ndarray, calls: list[int] = calls) -> float:
            calls[0] += 1
            return float(np.dot(x, x))

        problem = {
            "obj_func": sphere,
            "bounds": FloatVar(lb=(-100.0,) * dimension, ub=(100.0,) * dimension),
            "minmax": "min",
            "log_to": None,
        }
        model = HHO.OriginalHHO(epoch=iterations, pop_size=population)
        t0 = time.perf_counter()
        best = model.solve(problem, seed=seed)
        timing.wall_s.append(time.perf_counter() - t0)
        timing.costs.append(float(best.target.fitness))
        timing.evaluations.append(calls[0])
        timing.calls.append(calls[0])
    return timing


def convergence_table(population: int, iterations: int, seeds: int = 7) -> None:
    d = 10
    sphere_centre = np.random.default_rng(123).uniform(-2.0, 2.0, d)
    rastrigin_centre = np.random.default_rng(321).uniform(-1.0, 1.0, d)

    def sphere(x: np.ndarray, c: np.ndarray | float = 0.0) -> np.ndarray:
        return ((x - c) ** 2).sum(axis=1)

    def rastrigin(x: np.ndarray, c: np.ndarray | float = 0.0) -> np.ndarray:
        z = x - c
        return 10.0 * d + (z * z - 10.0 * np.cos(2.0 * np.pi * z)).sum(axis=1)

    problems = [
        ("sphere [-10,10]", sphere, 0.0, 10.0),
        ("shifted sphere", sphere, sphere_centre, 10.0),
        ("rastrigin [-5.12,5.12]", rastrigin, 0.0, 5.12),
        ("shifted rastrigin", rastrigin, rastrigin_centre, 5.12),
    ]
    print(f"D={d}, N={population}, T={iterations}; median (worst) final cost over {seeds} seeds")
    print(f"{'algorithm':10s}" + "".join(f"{label:>26s}" for label, *_ in problems))
    for name in ALGORITHMS:
        cells = []
        for _, objective, centre, half in problems:
            finals = [
                make_optimizer(name)
                .minimize(
                    lambda x, f=objective, c=centre: f(x, c),
                    np.full(d, -half),
                    np.full(d, half),
                    population=population,
                    termination=Termination(max_iterations=iterations),
                    rng=np.random.default_rng(seed),
                )
                .best_cost
                for seed in range(seeds)
            ]
            cells.append(f"{np.median(finals):.3g} ({max(finals):.3g})")
        print(f"{name:10s}" + "".join(f"{c:>26s}" for c in cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=11)
    parser.add_argument("--dimension", type=int, default=30)
    parser.add_argument("--population", type=int, default=30)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--no-mealpy", action="store_true")
    parser.add_argument("--convergence", action="store_true")
    args = parser.parse_args()
    if args.convergence:
        convergence_table(args.population, args.iterations)
        return
    d, n, t, runs = args.dimension, args.population, args.iterations, args.runs
    print(f"sphere D={d}, bounds [-100, 100], N={n}, T={t}, {runs} runs (seeds 0..{runs - 1})")
    print(
        f"{'algorithm':22s} {'median ms':>10s} {'overhead us/it':>15s} {'evals':>7s} "
        f"{'calls/it':>9s} {'mean cost':>11s}"
    )
    variants: list[tuple[str, str, dict[str, object]]] = [(a, a, {}) for a in ALGORITHMS]
    variants.insert(2, ("hho-pd dives=stacked", "hho-pd", {"dives": "stacked"}))
    results = {}
    for label, name, params in variants:
        timing = bench_ours(name, d, n, t, runs, **params)
        results[label] = timing
        print(
            f"{label:22s} {statistics.median(timing.wall_s) * 1e3:10.2f} "
            f"{statistics.median(timing.overhead_us_per_iteration):15.1f} "
            f"{statistics.mean(timing.evaluations):7.0f} "
            f"{(statistics.mean(timing.calls) - 1) / t:9.2f} "
            f"{statistics.mean(timing.costs):11.3g}"
        )
    if args.no_mealpy:
        return
    peer = bench_mealpy(d, n, t, max(3, runs // 2))
    if peer is None:
        return
    peer_ms = statistics.median(peer.wall_s) * 1e3
    print(
        f"{'mealpy OriginalHHO':22s} {peer_ms:10.2f} {'':>15s} "
        f"{statistics.mean(peer.evaluations):7.0f} {'':>9s} {statistics.mean(peer.costs):11.3g}"
    )
    for label in ("hho", "hho-pd"):
        ours_ms = statistics.median(results[label].wall_s) * 1e3
        print(
            f"mealpy OriginalHHO / {label}: time ratio {peer_ms / ours_ms:.1f}x, mean final cost "
            f"{statistics.mean(peer.costs):.3g} (mealpy) vs "
            f"{statistics.mean(results[label].costs):.3g} ({label})"
        )


if __name__ == "__main__":
    main()
