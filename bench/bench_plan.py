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

With ``--uavs 6`` (any N > 1) it times instead, for every algorithm, N-UAV plans with the
settings of the experiment protocol (``mission bench``: HHO's dives sequential, one optimizer
run per UAV) against single-UAV plans of the same algorithm as the peer, and projects the
planning CPU time of the full protocol from them.

Run from the repository root with the project installed with its bench extra
(``pip install -e ".[bench]"``) or with ``PYTHONPATH=.``.

Usage: python bench/bench_plan.py [--runs 15] [--mealpy-runs 5] [--scenario paper:static-1]
       [--population 30] [--iterations 200] [--uavs 6 [--algorithms hho-pd,hho,pso,ssa]]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper:static-1")
    parser.add_argument("--runs", type=int, default=15)
    parser.add_argument("--mealpy-runs", type=int, default=5)
    parser.add_argument("--population", type=int, default=30)
    parser.add_argument("--iterations", type=int, default=200)
    parser.add_argument("--uavs", type=int, default=1, help="N > 1: time N-UAV plans")
    parser.add_argument("--algorithms", default="hho-pd,hho,pso,ssa")
    args = parser.parse_args()
    if args.uavs > 1:
        fleet_main(args)
        return
    n, t = args.population, args.iterations
    print(f"{args.scenario}, one UAV, HHO-PD, N={n}, T={t}, D=30")

    results = {}
    for dives in ("sequential", "stacked"):
        ours = bench_plan(args.scenario, args.runs, n, t, dives)
        med = statistics.median(ours["wall_s"])
        results[dives] = (med, ours)
        print(
            f"ours ({dives} dives) plan(): median {med * 1e3:6.1f} ms over {args.runs} runs "
            f"(CPU {statistics.median(ours['cpu_s']) * 1e3:.1f} ms); "
            f"mean cost {np.mean(ours['cost']):.4f}, best {np.min(ours['cost']):.4f}, "
            f"feasible {sum(ours['feasible'])}/{args.runs}"
        )
        run = bench_optimizer(args.scenario, args.runs, n, t, dives)
        wall = statistics.median(run["wall_s"])
        obj = statistics.median(run["objective_s"])
        calls = statistics.median(run["calls"])
        rows = statistics.median(run["rows"])
        print(
            f"    optimizer run alone: median {wall * 1e3:.1f} ms = objective {obj * 1e3:.1f} ms "
            f"+ optimizer steps {(wall - obj) * 1e3:.1f} ms; objective {obj / calls * 1e6:.0f} "
            f"us per call, {obj / rows * 1e6:.2f} us per path ({rows / calls:.1f} paths per call)"
        )
    med, ours = results["sequential"]

    fleet = []
    for seed in range(3):
        t0 = time.perf_counter()
        p = plan(args.scenario, seed=seed, uav_count=6, population=n, iterations=t)
        fleet.append((time.perf_counter() - t0, p.feasible, p.min_separation))
    print(
        f"six UAVs (default settings): median {statistics.median(f[0] for f in fleet):.2f} s "
        f"over 3 runs, feasible {sum(f[1] for f in fleet)}/3, closest approach "
        f"{min(f[2] for f in fleet):.4f} (R2 = {load_scenario(args.scenario).uavs.separation})"
    )

    theirs = bench_mealpy(args.scenario, args.mealpy_runs, n, t)
    if theirs is None:
        return
    s = load_scenario(args.scenario)
    bound = PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0]).feasible_cost_bound
    tmed = statistics.median(theirs["plan_s"])
    print(
        f"mealpy OriginalHHO: median {tmed * 1e3:7.1f} ms over {args.mealpy_runs} runs "
        f"(CPU {statistics.median(theirs['cpu_s']) * 1e3:.1f} ms); "
        f"mean cost {np.mean(theirs['cost']):.4f}, best {np.min(theirs['cost']):.4f}, "
        f"feasible {sum(c <= bound for c in theirs['cost'])}/{args.mealpy_runs}"
    )
    tcpu = statistics.median(theirs["cpu_s"])
    for dives, (med, ours) in results.items():
        cpu = statistics.median(ours["cpu_s"])
        print(
            f"ratio mealpy / ours ({dives}): {tmed / med:.1f}x slower (CPU time "
            f"{tcpu / cpu:.1f}x); mean cost {np.mean(theirs['cost']):.4f} (mealpy) vs "
            f"{np.mean(ours['cost']):.4f} (ours)"
        )


if __name__ == "__main__":
    main()
