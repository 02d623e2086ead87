"""Benchmark of the flights of `mission bench`: the BINN flight simulation of the dynamic cases.

The full protocol flies 1600 plans (2 dynamic scenarios x 4 algorithms x 50 runs x 2 protocols,
800 with one UAV and 800 with six) through :func:`mission.experiments.flights.fly_plan` (the
simulation with BINN avoidance and its flight report). This benchmark plans ``--runs`` runs per
(scenario, fleet size, algorithm) of the paper's protocol with the protocol's own seeds (so
the flights are a sample of the protocol's), then times the same flights with two trees of the
code: this one and ``--baseline`` (a git revision, by default ``db45a7e``, main before the
compiled flight kernels; ``1420db7`` is the last one before the first flight speed-up), each
in its own process, alternately, ``--repeats`` times. Each process flies the first flight
once untimed before the timed ones (imports; the compiled kernels' load and self-check, paid
once per process: timed on its own with ``--load-time``).

Printed per tree, in wall time and in CPU time (of the flying process): the median time per
flight for one and six UAVs (median over the flights of each flight's fastest repeat), the mean,
and the projected time of the protocol's 1600 flights (800 x the mean of each fleet size); the
ratios baseline / this tree; and whether both trees flew the same: every track, episode and
collision count, compared to the bit. The machine is shared: the load average is printed before
and after; CPU time is the steadier figure under load, and the ratio of two trees timed
alternately is the one to trust.

Run from the repository root: ``PYTHONPATH=. python bench/bench_flights.py [--runs 2]
[--repeats 3] [--baseline db45a7e | --no-baseline] [--load-time]``.
"""

from __future__ import annotations

import argparse
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("paper:dynamic-1", "paper:dynamic-2")
ALGORITHMS = ("hho-pd", "hho", "pso", "ssa")
PROTOCOL_FLIGHTS = {1: 800, 6: 800}
"""Flights of each fleet size in the full protocol (2 scenarios x 4 algorithms x 50 runs x 2
protocols)."""


def plan_flights(runs: int) -> list[dict]:
    """The sample: ``runs`` runs per scenario, fleet size and algorithm, planned as the
    protocol's runs are (:func:`mission.experiments.runner.execute_run`), as plain arrays."""
    from mission.experiments.runner import ATTEMPTS, OPTIMIZER_OPTIONS, cached_scenario
    from mission.experiments.spec import BenchConfig, iteration_specs
    from mission.planning import plan

    config = BenchConfig(
        scenarios=SCENARIOS,
        algorithms=ALGORITHMS,
        runs=runs,
        uav_counts=(1, 6),
        protocols=("iterations",),
        fly=True,
    )
    out = []
    for spec in iteration_specs(config):
        p = plan(
            cached_scenario(spec.scenario),
            algorithm=spec.algorithm,
            seed=spec.seed,
            uav_count=spec.uavs,
            population=spec.population,
            iterations=spec.iterations,
            max_attempts=ATTEMPTS,
            optimizer_options=OPTIMIZER_OPTIONS.get(spec.algorithm),
        )
        out.append(
            {
                "run_id": spec.run_id,
                "scenario": spec.scenario,
                "uavs": spec.uavs,
                "trajectories": [np.asarray(u.trajectory, dtype=float) for u in p.uavs],
                "departures": [float(u.departure_s) for u in p.uavs],
                "ids": [int(u.id) for u in p.uavs],
            }
        )
    return out


def worker(flights_file: str, out_file: str) -> None:
    """Fly every flight once with the ``mission`` on the path; write times and outcomes."""
    from mission.experiments.flights import fly_plan
    from mission.flight import fly_scenario, paths_from_plan
    from mission.scenario import load_scenario

    flights = pickle.loads(Path(flights_file).read_bytes())
    scenarios = {}
    times, cpus, outcomes = [], [], []
    cpu0 = time.process_time()
    for n, f in enumerate(flights):
        key = (f["scenario"], f["uavs"])
        if key not in scenarios:
            scenarios[key] = load_scenario(f["scenario"]).with_uav_count(f["uavs"])
        scenario = scenarios[key]
        plan = SimpleNamespace(
            uavs=[
                SimpleNamespace(id=i, trajectory=t, departure_s=d)
                for i, t, d in zip(f["ids"], f["trajectories"], f["departures"], strict=True)
            ]
        )
        if n == 0:
            fly_plan(scenario, plan)  # untimed: the imports and any compiled kernels' load
            cpu0 = time.process_time()
        t0, c0 = time.perf_counter(), time.process_time()
        summary = fly_plan(scenario, plan)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        outcomes.append({k: v for k, v in vars(summary).items() if k != "wall_time_s"})
    cpu = time.process_time() - cpu0
    # The tracks themselves, outside the timing, for the comparison of the two trees.
    tracks = []
    for f, outcome in zip(flights, outcomes, strict=True):
        scenario = scenarios[(f["scenario"], f["uavs"])]
        plan = SimpleNamespace(
            uavs=[
                SimpleNamespace(id=i, trajectory=t, departure_s=d)
                for i, t, d in zip(f["ids"], f["trajectories"], f["departures"], strict=True)
            ]
        )
        flight = fly_scenario(scenario, paths_from_plan(plan), avoidance="binn")
        tracks.append([u.track for u in flight.uavs])
        outcome["episodes"] = [
            [(e.start_t, e.end_t, e.steps, e.reason, e.rejoined) for e in u.episodes]
            for u in flight.uavs
        ]
    Path(out_file).write_bytes(
        pickle.dumps(
            {"times": times, "cpus": cpus, "cpu": cpu, "outcomes": outcomes, "tracks": tracks}
        )
    )


def run_worker(tree: Path, flights_file: Path, out_file: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    script = Path(__file__).resolve()
    subprocess.run(
        [sys.executable, str(script), "--worker", str(flights_file), str(out_file)],
        check=True,
        env=env,
        cwd=tree,
    )
    return pickle.loads(out_file.read_bytes())


def same_flights(a: dict, b: dict) -> tuple[bool, float]:
    """Whether two passes flew the same (outcomes and episodes equal, tracks' largest
    difference)."""
    worst = 0.0
    same = repr(a["outcomes"]) == repr(b["outcomes"])  # nan-safe
    for ta, tb in zip(a["tracks"], b["tracks"], strict=True):
        for x, y in zip(ta, tb, strict=True):
            if x.shape != y.shape:
                return False, float("inf")
            worst = max(worst, float(np.max(np.abs(x - y))))
    return same, worst


def summarize(name: str, flights: list[dict], passes: list[dict]) -> dict[str, dict[int, float]]:
    """Print and return the mean time per flight of each fleet size, wall and CPU."""
    out: dict[str, dict[int, float]] = {}
    for kind, key in (("wall", "times"), ("CPU", "cpus")):
        best = np.min([p[key] for p in passes], axis=0)
        means = {}
        parts = []
        for n in (1, 6):
            sel = [t for t, f in zip(best, flights, strict=True) if f["uavs"] == n]
            means[n] = float(np.mean(sel))
            parts.append(
                f"{n} UAV{'s' if n > 1 else ''} median {1e3 * statistics.median(sel):6.1f} ms, "
                f"mean {1e3 * means[n]:6.1f} ms"
            )
        total = sum(PROTOCOL_FLIGHTS[n] * means[n] for n in means)
        print(f"  {name:17s} {kind:4s}: {'; '.join(parts)}; 1600 flights {total:6.1f} s")
        out[kind] = means
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=2, help="runs per scenario, fleet, algorithm")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--baseline", default="db45a7e", help="git revision to compare with")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument(
        "--load-time",
        action="store_true",
        help="also time a fresh process's first use of the compiled flight kernels",
    )
    ap.add_argument("--worker", nargs=2, metavar=("FLIGHTS", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(*args.worker)
        return

    load0 = os.getloadavg()
    t0 = time.perf_counter()
    flights = plan_flights(args.runs)
    print(
        f"{len(flights)} flights planned ({args.runs} runs x {len(SCENARIOS)} scenarios x "
        f"{len(ALGORITHMS)} algorithms x 1 and 6 UAVs, paper's protocol, protocol seeds) in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    with tempfile.TemporaryDirectory(prefix="bench-flights-") as tmp:
        tmp_path = Path(tmp)
        flights_file = tmp_path / "flights.pkl"
        flights_file.write_bytes(pickle.dumps(flights))
        trees = {"this tree": ROOT}
        if not args.no_baseline:
            base = tmp_path / "baseline"
            base.mkdir()
            archive = subprocess.run(
                ["git", "-C", str(ROOT), "archive", args.baseline],
                check=True,
                capture_output=True,
            ).stdout
            subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
            trees = {f"baseline {args.baseline}": base, **trees}
        passes: dict[str, list[dict]] = {name: [] for name in trees}
        for r in range(args.repeats):
            for name, tree in trees.items():
                passes[name].append(run_worker(tree, flights_file, tmp_path / f"out{r}.pkl"))
    load1 = os.getloadavg()
    print(
        f"load average (1, 5, 15 min) {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} before, "
        f"{load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f} after; {args.repeats} alternate "
        "passes per tree, each flight's fastest pass"
    )
    means = {name: summarize(name, flights, p) for name, p in passes.items()}
    if len(trees) == 2:
        (bn, b_all), (tn, t_all) = means.items()
        for kind in ("wall", "CPU"):
            bm, tm = b_all[kind], t_all[kind]
            total_b = sum(PROTOCOL_FLIGHTS[n] * bm[n] for n in bm)
            total_t = sum(PROTOCOL_FLIGHTS[n] * tm[n] for n in tm)
            print(
                f"  ratio {bn} / {tn}, {kind}: 1 UAV {bm[1] / tm[1]:.2f}, "
                f"6 UAVs {bm[6] / tm[6]:.2f}, the protocol's flights {total_b / total_t:.2f}"
            )
        same, worst = same_flights(passes[bn][0], passes[tn][0])
        print(
            f"  same flights: outcomes and episodes {'identical' if same else 'DIFFER'}, "
            f"largest track difference {worst:.3g} units"
        )
    if args.load_time:
        print_load_time(args.repeats)


LOAD_SCRIPT = """
import time
w0, c0 = time.perf_counter(), time.process_time()
from mission.binn import step_kernels
nb = step_kernels()
print(time.perf_counter() - w0, time.process_time() - c0, nb is not None)
"""


def print_load_time(repeats: int) -> None:
    """Time ``repeats`` fresh processes' first :func:`mission.binn.step_kernels` (import of
    numba, load of the cached compiled kernels, their self-check against numpy)."""
    walls, cpus, used = [], [], set()
    for _ in range(repeats):
        out = subprocess.run(
            [sys.executable, "-c", LOAD_SCRIPT],
            check=True,
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            cwd=ROOT,
        ).stdout.split()
        walls.append(float(out[0]))
        cpus.append(float(out[1]))
        used.add(out[2])
    print(
        f"  compiled flight kernels' first use in a fresh process (numba import, cached load, "
        f"self-check; {'used' if used == {'True'} else 'NOT used'}): median "
        f"{statistics.median(walls):.2f} s wall, {statistics.median(cpus):.2f} s CPU "
        f"over {repeats} processes"
    )


if __name__ == "__main__":
    main()
