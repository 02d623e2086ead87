"""Benchmark of one single-UAV HHO-PD plan (paper:static-1, N = 30, T = 200, D = 30) against
mealpy's HHO on the same objective and budget.

Prints:

* ours, for HHO-PD with its dives evaluated in a second call (``sequential``, the paper's
  semantics and our default) and stacked into one call per iteration: the median wall time of
  ``mission.planning.plan`` (set-up, optimizer, report) over several seeded runs, with the mean
  and best final cost; then the optimizer run alone on the same objective, split into the time
  spent inside the objective and the optimizer's own steps, and the objective's time per call
  and per path;
* six UAVs with the planner's defaults: median wall time of three plans;
* mealpy 3's ``OriginalHHO`` minimizing the same objective one path per call (its interface),
  with the same population and epochs: median wall time, mean final cost, and the ratio of
  median wall times (mealpy / ours) measured in this process.

Everything above runs once per kernel (``--kernels``, default ``numba,numpy`` when numba is
installed: :mod:`mission.kernels`), alternating, so that the two are compared in the same
minutes; mealpy gets the objective of the first kernel. With numba it also prints, from fresh
processes with an empty numba cache directory, the first call's cost (import and compilation)
and then, in another fresh process, the cached load.

With ``--uavs 6`` (any N > 1) it times instead, for every algorithm, N-UAV plans with the
settings of the experiment protocol (``mission bench``: HHO's dives sequential, one optimizer
run per UAV) against single-UAV plans of the same algorithm as the peer, and projects the
planning CPU time of the full protocol from them.

Run from the repository root with the project installed with its bench extra
(``pip install -e ".[bench]"``) or with ``PYTHONPATH=.``.

Usage: python bench/bench_plan.py [--runs 15] [--mealpy-runs 5] [--scenario paper:static-1]
       [--population 30] [--iterations 200] [--kernels numba,numpy] [--uavs 6
       [--algorithms hho-pd,hho,pso,ssa]]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mission import kernels
from mission.cost import PathCost
from mission.optim import Termination, make_optimizer
from mission.planning import plan
from mission.scenario import load_scenario


class TimedObjective:
    """Wraps the batch objective and accumulates the time spent in it and the calls."""

    def __init__(self, cost: PathCost) -> None:
        self.cost = cost
        self.seconds = 0.0
        self.calls = 0
        self.rows = 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        out = self.cost(x)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        self.rows += len(x)
        return out


def bench_plan(
    ref: str, runs: int, population: int, iterations: int, dives: str
) -> dict[str, list[float]]:
    """``mission.planning.plan`` end to end (set-up, optimizer, report), seeds 0 .. runs-1."""
    out: dict[str, list[float]] = {"wall_s": [], "cpu_s": [], "cost": [], "feasible": []}
    options = {"dives": dives}
    plan(ref, seed=1000, population=population, iterations=iterations, optimizer_options=options)
    for seed in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        p = plan(
            ref, seed=seed, population=population, iterations=iterations, optimizer_options=options
        )
        out["wall_s"].append(time.perf_counter() - t0)
        out["cpu_s"].append(time.process_time() - c0)
        out["cost"].append(p.uavs[0].cost)
        out["feasible"].append(p.feasible)
    return out


def bench_optimizer(
    ref: str, runs: int, population: int, iterations: int, dives: str
) -> dict[str, list[float]]:
    """The optimizer run alone on the planner's objective, timing the objective inside it."""
    s = load_scenario(ref)
    cost = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0])
    opt = make_optimizer("hho-pd", dives=dives)
    out: dict[str, list[float]] = {"wall_s": [], "objective_s": [], "calls": [], "rows": []}
    for seed in range(runs):
        timed = TimedObjective(cost)
        rng = np.random.default_rng(seed)
        t0 = time.perf_counter()
        opt.minimize(
            timed,
            cost.lower,
            cost.upper,
            population=population,
            termination=Termination(max_iterations=iterations),
            rng=rng,
            initial=cost.codec.initial_population(rng, population),
        )
        out["wall_s"].append(time.perf_counter() - t0)
        out["objective_s"].append(timed.seconds)
        out["calls"].append(timed.calls)
        out["rows"].append(timed.rows)
    return out


PROTOCOL_OPTIONS: dict[str, dict[str, str]] = {
    "hho-pd": {"dives": "sequential"},
    "hho": {"dives": "sequential"},
}
"""The experiment protocol's optimizer settings (``mission.experiments.runner``): the paper's
rapid dives, Z evaluated only for the hawks whose Y failed."""


def bench_protocol_plans(
    ref: str, algorithm: str, uavs: int, runs: int, population: int, iterations: int
) -> dict[str, list[float]]:
    """Plans as the experiment protocol runs them (one optimizer run per UAV), seeds 0 ..
    runs-1, after one warm-up plan."""
    out: dict[str, list[float]] = {"wall_s": [], "cpu_s": [], "cost": [], "feasible": []}
    kwargs = {
        "algorithm": algorithm,
        "uav_count": uavs,
        "population": population,
        "iterations": iterations,
        "max_attempts": 1,
        "optimizer_options": PROTOCOL_OPTIONS.get(algorithm),
    }
    plan(ref, seed=1000, **kwargs)
    for seed in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        p = plan(ref, seed=seed, **kwargs)
        out["wall_s"].append(time.perf_counter() - t0)
        out["cpu_s"].append(time.process_time() - c0)
        out["cost"].append(sum(u.cost for u in p.uavs))
        out["feasible"].append(p.feasible)
    return out


def fleet_main(args: argparse.Namespace) -> None:
    """``--uavs N``: N-UAV plans per algorithm against single-UAV plans (the peer)."""
    n, t, u = args.population, args.iterations, args.uavs
    print(
        f"{args.scenario}, experiment protocol settings (HHO dives sequential, 1 attempt), "
        f"N={n}, T={t}, {args.runs} seeded plans each; medians, CPU in brackets"
    )
    total = 0.0
    for algorithm in args.algorithms.split(","):
        one = bench_protocol_plans(args.scenario, algorithm, 1, args.runs, n, t)
        many = bench_protocol_plans(args.scenario, algorithm, u, args.runs, n, t)
        w1, c1 = statistics.median(one["wall_s"]), statistics.median(one["cpu_s"])
        wn, cn = statistics.median(many["wall_s"]), statistics.median(many["cpu_s"])
        total += c1 + cn
        print(
            f"{algorithm:7s} 1 UAV {w1 * 1e3:6.1f} ms ({c1 * 1e3:6.1f});  {u} UAVs "
            f"{wn:6.3f} s ({cn:6.3f} s), feasible {sum(many['feasible'])}/{args.runs}, "
            f"mean cost {np.mean(many['cost']):.3f};  {u}-UAV / 1-UAV CPU {cn / c1:.1f}x"
        )
    # 4 scenarios x 50 runs x 2 protocols, each with a 1-UAV and a 6-UAV plan per algorithm.
    print(
        f"projected planning CPU of the full protocol (4 scenarios x 50 runs x 2 protocols, "
        f"as if every plan cost what it costs here): {400 * total:.0f} s"
    )


@contextlib.contextmanager
def kernel(name: str) -> Iterator[None]:
    """``$MISSION_KERNEL`` set to ``name`` inside the block."""
    before = os.environ.get(kernels.KERNEL_ENV)
    os.environ[kernels.KERNEL_ENV] = name
    try:
        yield
    finally:
        if before is None:
            del os.environ[kernels.KERNEL_ENV]
        else:
            os.environ[kernels.KERNEL_ENV] = before


FIRST_CALL = """
import time
t0 = time.perf_counter()
from mission.cost import PathCost
from mission.scenario import load_scenario
s = load_scenario({ref!r})
t1 = time.perf_counter()
c = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0], kernel="numba")
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def bench_first_call(ref: str) -> tuple[float, float, float, float]:
    """``(import_s, compile_s, import_s, cached_s)``: two fresh processes sharing an empty numba
    cache directory; the first compiles every kernel, the second loads them (numba's import
    is in the second figure of each pair, mission's in the first)."""
    root = Path(__file__).resolve().parents[1]
    figures = []
    with tempfile.TemporaryDirectory(prefix="bench-numba-cache-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        env["PYTHONPATH"] = os.pathsep.join(
            [str(root), *filter(None, [os.environ.get("PYTHONPATH")])]
        )
        for _ in range(2):
            out = subprocess.run(
                [sys.executable, "-c", FIRST_CALL.format(ref=ref)],
                env=env, capture_output=True, text=True, check=True, timeout=600,
            )  # fmt: skip
            figures.extend(float(v) for v in out.stdout.split())
    return tuple(figures)  # type: ignore[return-value]


def bench_mealpy(
    ref: str, runs: int, population: int, iterations: int
) -> dict[str, list[float]] | None:
    try:
        from mealpy import HHO, FloatVar
    except ImportError:
        print("mealpy is not installed (pip install '.[bench]'); skipping the comparison")
        return None
    s = load_scenario(ref)
    cost = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0])
    out: dict[str, list[float]] = {"plan_s": [], "cpu_s": [], "cost": []}
    for seed in range(runs):
        problem = {
            "obj_func": lambda x: float(cost(x[None, :])[0]),
            "bounds": FloatVar(lb=tuple(cost.lower), ub=tuple(cost.upper)),
            "minmax": "min",
            "log_to": None,
        }
        model = HHO.OriginalHHO(epoch=iterations, pop_size=population)
        t0, c0 = time.perf_counter(), time.process_time()
        best = model.solve(problem, seed=seed)
        out["plan_s"].append(time.perf_counter() - t0)
        out["cpu_s"].append(time.process_time() - c0)
        out["cost"].append(float(best.target.fitness))
    return out


def single_main(args: argparse.Namespace, kernel_names: list[str]) -> None:
    """One-UAV plans per kernel and dive mode, six-UAV plans, then mealpy."""
    n, t = args.population, args.iterations
    print(f"{args.scenario}, one UAV, HHO-PD, N={n}, T={t}, D=30; kernels: {', '.join(kernel_names)}")
    results: dict[tuple[str, str], tuple[float, dict[str, list[float]]]] = {}
    fleets: dict[str, list[tuple[float, bool, float]]] = {}
    for name in kernel_names:
        with kernel(name):
            for dives in ("sequential", "stacked"):
                ours = bench_plan(args.scenario, args.runs, n, t, dives)
                med = statistics.median(ours["wall_s"])
                results[name, dives] = (med, ours)
                print(
                    f"[{name}] ours ({dives} dives) plan(): median {med * 1e3:6.1f} ms over "
                    f"{args.runs} runs (CPU {statistics.median(ours['cpu_s']) * 1e3:.1f} ms); "
                    f"mean cost {np.mean(ours['cost']):.4f}, best {np.min(ours['cost']):.4f}, "
                    f"feasible {sum(ours['feasible'])}/{args.runs}"
                )
                run = bench_optimizer(args.scenario, args.runs, n, t, dives)
                wall = statistics.median(run["wall_s"])
                obj = statistics.median(run["objective_s"])
                calls = statistics.median(run["calls"])
                rows = statistics.median(run["rows"])
                print(
                    f"    optimizer run alone: median {wall * 1e3:.1f} ms = objective "
                    f"{obj * 1e3:.1f} ms + optimizer steps {(wall - obj) * 1e3:.1f} ms; objective "
                    f"{obj / calls * 1e6:.0f} us per call, {obj / rows * 1e6:.2f} us per path "
                    f"({rows / calls:.1f} paths per call)"
                )
            fleet = fleets[name] = []
            for seed in range(3):
                t0 = time.perf_counter()
                p = plan(args.scenario, seed=seed, uav_count=6, population=n, iterations=t)
                fleet.append((time.perf_counter() - t0, p.feasible, p.min_separation))
            print(
                f"[{name}] six UAVs (default settings): median "
                f"{statistics.median(f[0] for f in fleet):.3f} s over 3 runs, feasible "
                f"{sum(f[1] for f in fleet)}/3, closest approach {min(f[2] for f in fleet):.4f} "
                f"(R2 = {load_scenario(args.scenario).uavs.separation})"
            )
    if len(kernel_names) > 1:
        fast, slow = kernel_names[0], kernel_names[1]
        for dives in ("sequential", "stacked"):
            print(
                f"{slow} / {fast} ({dives}): "
                f"{results[slow, dives][0] / results[fast, dives][0]:.1f}x"
            )
        f6 = statistics.median(f[0] for f in fleets[fast])
        s6 = statistics.median(f[0] for f in fleets[slow])
        print(f"{slow} / {fast} (six UAVs): {s6 / f6:.1f}x")
    if "numba" in kernel_names:
        imp1, first, imp2, cached = bench_first_call(args.scenario)
        print(
            f"numba in a fresh process (empty cache directory): first PathCost {first:.2f} s "
            f"(numba import and compilation of every kernel); next fresh process, cached: "
            f"{cached:.2f} s (import of mission and the scenario: {imp1:.2f} s, {imp2:.2f} s)"
        )

    with kernel(kernel_names[0]):
        theirs = bench_mealpy(args.scenario, args.mealpy_runs, n, t)
    if theirs is None:
        return
    s = load_scenario(args.scenario)
    bound = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0]).feasible_cost_bound
    tmed = statistics.median(theirs["plan_s"])
    print(
        f"mealpy OriginalHHO ({kernel_names[0]} objective): median {tmed * 1e3:7.1f} ms over "
        f"{args.mealpy_runs} runs (CPU {statistics.median(theirs['cpu_s']) * 1e3:.1f} ms); "
        f"mean cost {np.mean(theirs['cost']):.4f}, best {np.min(theirs['cost']):.4f}, "
        f"feasible {sum(c <= bound for c in theirs['cost'])}/{args.mealpy_runs}"
    )
    tcpu = statistics.median(theirs["cpu_s"])
    for (name, dives), (med, ours) in results.items():
        if name != kernel_names[0]:
            continue  # mealpy ran on this kernel's objective only
        cpu = statistics.median(ours["cpu_s"])
        print(
            f"ratio mealpy / ours ([{name}] {dives}): {tmed / med:.1f}x slower (CPU time "
            f"{tcpu / cpu:.1f}x); mean cost {np.mean(theirs['cost']):.4f} (mealpy) vs "
            f"{np.mean(ours['cost']):.4f} (ours)"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper:static-1")
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--mealpy-runs", type=int, default=5)
    parser.add_argument("--population", type=int, default=30)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument(
        "--kernels",
        default=None,
        help="comma-separated kernels to time (numba, numpy); default both when numba is "
        "installed, else numpy",
    )
    parser.add_argument("--uavs", type=int, default=1, help="N > 1: time N-UAV plans")
    parser.add_argument("--algorithms", default="hho-pd,hho,pso,ssa")
    args = parser.parse_args()
    if args.kernels is None:
        names = ["numba", "numpy"] if kernels.active("auto") == "numba" else ["numpy"]
    else:
        names = [k.strip() for k in args.kernels.split(",") if k.strip()]
        bad = [k for k in names if k not in ("numba", "numpy")]
        if bad or not names:
            parser.error(f"--kernels takes numba and/or numpy, got {args.kernels!r}")
    if args.uavs > 1:
        for name in names:
            with kernel(name):
                print(f"[{name} kernel]")
                fleet_main(args)
        return
    single_main(args, names)


if __name__ == "__main__":
    main()
