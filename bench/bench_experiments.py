"""Benchmark of `mission bench` itself: how well a reduced protocol uses the machine, and what
that projects for the full protocol against its 5-minute target.

Runs the real pipeline (``mission.experiments.pipeline.run_bench``: runs, flights, reference,
raw data, report) on a reduced protocol into a temporary directory and prints:

* the measured wall time (whole pipeline, runs phase, raw data and report), the CPU time of
  this process and all its children, the utilisation CPU / (wall x jobs), the workers'
  occupancy (task time / (runs-phase wall x jobs)) and the share of the tasks' time spent
  waiting for a CPU held by other processes (Linux run-queue delay);
* the CPU time by part: runs (plans and flights), reference, and everything else (this
  process's scheduling, the raw data and the report, figures included);
* a projection for the full protocol (50 runs): the runs' CPU scaled by 50 / runs, plus the
  reference and the rest as measured, divided over the jobs, i.e. the wall time on a machine
  with ``jobs`` free cores and perfect packing (a lower bound), and its ratio to the 300 s
  target. Scaling assumes the per-run cost does not depend on the number of runs (the
  equal-evaluation budgets are medians of HHO-PD's evaluation counts, which vary little).

The figures depend on what else runs on the machine: the waiting share says how much.

Run from the repository root with ``PYTHONPATH=.``.

Usage: python bench/bench_experiments.py [--runs 4] [--jobs 2] [--scenarios paper:all]
       [--uavs 1,6] [--no-fly] [--no-reference] [--full-runs 50] [--target-s 300]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from mission.experiments.flights import flights_available
from mission.experiments.pipeline import run_bench
from mission.experiments.reference import ReferenceOptions
from mission.experiments.runner import LocalBackend
from mission.experiments.spec import PROTOCOLS, BenchConfig, expand_scenarios


def cpu_now() -> float:
    """CPU seconds (user + system) of this process and of its reaped children."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--scenarios", default="paper:all")
    ap.add_argument("--algorithms", default="hho-pd,hho,pso,ssa")
    ap.add_argument("--uavs", default="1,6")
    ap.add_argument("--no-fly", action="store_true")
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--full-runs", type=int, default=50)
    ap.add_argument("--target-s", type=float, default=300.0)
    args = ap.parse_args()

    config = BenchConfig(
        scenarios=expand_scenarios(args.scenarios.split(",")),
        algorithms=tuple(args.algorithms.split(",")),
        runs=args.runs,
        uav_counts=tuple(int(u) for u in args.uavs.split(",")),
        protocols=PROTOCOLS,
        fly=not args.no_fly and flights_available(),
    )
    reference = None if args.no_reference else ReferenceOptions()
    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench-experiments-") as tmp:
        w0, c0 = time.perf_counter(), cpu_now()
        inputs = run_bench(
            config,
            Path(tmp),
            LocalBackend(args.jobs),
            command="bench_experiments",
            reference=reference,
            report_jobs=args.jobs,
        )
        wall, cpu = time.perf_counter() - w0, cpu_now() - c0
    t = inputs.timing
    assert t.task_cpu_s is not None and t.task_wall_s is not None and t.occupancy is not None
    ref_cpu = t.reference_cpu_s or 0.0
    runs_cpu = t.task_cpu_s - ref_cpu
    rest_cpu = cpu - t.task_cpu_s
    waited = t.task_waited_s if t.task_waited_s is not None else float("nan")

    print(
        f"reduced protocol: {len(config.scenarios)} scenarios x {len(config.algorithms)} "
        f"algorithms x {args.runs} runs x UAVs {args.uavs} x 2 protocols, "
        f"flights {'on' if config.fly else 'off'}, reference {'off' if reference is None else 'on'}; "
        f"--jobs {args.jobs}, load {load:.2f} -> {os.getloadavg()[0]:.2f}"
    )
    print(
        f"  wall {wall:.1f} s (runs phase {t.total_s:.1f} s, raw data and report "
        f"{wall - t.total_s:.1f} s); CPU {cpu:.1f} s; utilisation CPU / (wall x jobs) "
        f"{100 * cpu / (wall * args.jobs):.1f} %"
    )
    print(
        f"  workers: occupancy {100 * t.occupancy:.1f} % of the runs phase; {t.tasks} tasks, "
        f"{t.task_wall_s:.1f} s, of which {100 * waited / t.task_wall_s:.1f} % waiting for a CPU"
    )
    print(
        f"  CPU by part: runs {runs_cpu:.1f} s, reference {ref_cpu:.1f} s, "
        f"rest (scheduling, raw data, report) {rest_cpu:.1f} s"
    )
    full_cpu = runs_cpu * args.full_runs / args.runs + ref_cpu + rest_cpu
    free_wall = full_cpu / args.jobs
    print(
        f"  projected full protocol ({args.full_runs} runs): CPU {full_cpu:.0f} s, wall on "
        f"{args.jobs} free cores >= {free_wall:.0f} s = {free_wall / args.target_s:.2f} x the "
        f"{args.target_s:.0f} s target (needs {full_cpu / args.target_s:.1f} free cores at this "
        "CPU cost)"
    )


if __name__ == "__main__":
    main()
