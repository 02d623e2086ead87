"""``mission bench``: reproduce the paper's experiments and write the report.

mission bench [--scenarios paper:all] [--algorithms hho-pd,hho,pso,ssa] [--runs 50]
              [--uavs 1,6] [--protocol iterations|evaluations|both] [--jobs N]
              [--dask ADDRESS] [--out results/] [--population N] [--iterations T]
              [--seed BASE] [--no-reference] [--no-progress] [--report-only]
"""

from __future__ import annotations

import argparse
import os
import shlex
import time
from pathlib import Path

from mission.cli import CommandError, sigterm_unwinds
from mission.experiments.flights import flights_available
from mission.experiments.spec import PROTOCOLS, BenchConfig, expand_scenarios

DEFAULT_ALGORITHMS = "hho-pd,hho,pso,ssa"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bench",
        help="reproduce the paper's experiments: statistics, figures and REPORT.md",
        description="Run every algorithm many times on each scenario under the paper's protocol "
        "(equal iterations) and at equal evaluation budgets, test the paper's claims, and write "
        "OUT/REPORT.md with tables and figures plus the raw per-run data.",
    )
    p.add_argument(
        "--scenarios", default="paper:all", help="comma-separated refs (default paper:all)"
    )
    p.add_argument(
        "--algorithms",
        default=DEFAULT_ALGORITHMS,
        help=f"comma-separated (default {DEFAULT_ALGORITHMS})",
    )
    p.add_argument(
        "--runs", type=int, default=50, help="runs per algorithm and experiment (default 50)"
    )
    p.add_argument("--uavs", default="1,6", help="comma-separated fleet sizes (default 1,6)")
    p.add_argument("--protocol", choices=(*PROTOCOLS, "both"), default="both", help="default both")
    p.add_argument(
        "--jobs",
        type=int,
        default=os.cpu_count() or 1,
        help="local worker processes (default: CPU count)",
    )
    p.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run on the Dask scheduler at ADDRESS instead (needs the dask extra)",
    )
    p.add_argument(
        "--dask-timeout",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="how long to wait for the Dask scheduler (default 30)",
    )
    p.add_argument(
        "--out", type=Path, default=Path("results"), help="output directory (default results/)"
    )
    p.add_argument("--population", type=int, help="population N (default: the scenario's, 30)")
    p.add_argument("--iterations", type=int, help="iterations T (default: the scenario's, 200)")
    p.add_argument(
        "--seed", type=int, default=0, help="base seed mixed into every run's seed (default 0)"
    )
    p.add_argument(
        "--no-reference", action="store_true", help="skip the best-known reference computation"
    )
    p.add_argument(
        "--reference-cell",
        type=float,
        default=2.0,
        help="horizontal cell (units) of the reference's voxel grid (default 2)",
    )
    p.add_argument(
        "--reference-polish",
        type=int,
        default=10_000,
        help="Nelder-Mead evaluations polishing the single-UAV reference (default 10000)",
    )
    p.add_argument(
        "--no-fly",
        action="store_true",
        help="do not fly the dynamic cases' plans through the BINN flight simulation",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="rebuild OUT/REPORT.md from OUT/raw without running anything",
    )
    p.set_defaults(func=_run)


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def config_from_args(args: argparse.Namespace) -> BenchConfig:
    from mission.optim import ALGORITHMS

    algorithms = _csv(args.algorithms)
    unknown = [a for a in algorithms if a not in ALGORITHMS]
    if unknown:
        raise CommandError(
            f"--algorithms: unknown {', '.join(unknown)}; choose from {', '.join(ALGORITHMS)}"
        )
    try:
        uavs = tuple(int(u) for u in _csv(args.uavs))
    except ValueError:
        raise CommandError(
            f"--uavs: expected comma-separated integers, got {args.uavs!r}"
        ) from None
    protocols = PROTOCOLS if args.protocol == "both" else (args.protocol,)
    try:
        return BenchConfig(
            scenarios=expand_scenarios(_csv(args.scenarios)),
            algorithms=tuple(algorithms),
            runs=args.runs,
            uav_counts=uavs,
            protocols=protocols,
            population=args.population,
            iterations=args.iterations,
            base_seed=args.seed,
            fly=not args.no_fly and flights_available(),
        )
    except ValueError as exc:
        raise CommandError(f"bench: {exc}") from None


def _run(args: argparse.Namespace) -> int:
    from mission.experiments.pipeline import build_report, run_bench

    if args.report_only:
        try:
            inputs = build_report(args.out, jobs=args.jobs)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        print(f"mission bench: rebuilt {args.out / 'REPORT.md'} from {len(inputs.groups)} groups")
        return 0
    config = config_from_args(args)
    if args.jobs < 1:
        raise CommandError(f"--jobs: must be at least 1, got {args.jobs}")
    backend = _backend(args)
    reference = None
    if not args.no_reference:
        from mission.experiments.grid import GridOptions
        from mission.experiments.reference import ReferenceOptions

        try:
            reference = ReferenceOptions(
                grid=GridOptions(cell=args.reference_cell),
                polish_evaluations=args.reference_polish,
            )
        except ValueError as exc:
            raise CommandError(f"--reference-*: {exc}") from None
    # Executor options (--jobs, --dask) stay out: the same seeds give the same report body.
    command = "mission bench " + shlex.join(_given(args))
    t0 = time.perf_counter()
    with sigterm_unwinds():
        inputs = run_bench(
            config,
            args.out,
            backend,
            command=command,
            progress=not args.no_progress,
            reference=reference,
            report_jobs=args.jobs,
        )
    t = inputs.timing
    elapsed = time.perf_counter() - t0
    print(
        f"mission bench: {args.out / 'REPORT.md'} written; {elapsed:.1f} s wall time (runs "
        f"{t.total_s:.1f} s, raw data and report {elapsed - t.total_s:.1f} s) on {t.executor} "
        f"(load {t.load_before:.2f} -> {t.load_after:.2f}). During the runs: {t.usage_text()}"
    )
    return 0


def _backend(args: argparse.Namespace):
    from mission.experiments.runner import DaskBackend, LocalBackend

    if args.dask:
        try:
            return DaskBackend(args.dask, timeout_s=args.dask_timeout)
        except RuntimeError as exc:
            raise CommandError(str(exc)) from None
    return LocalBackend(args.jobs)


def _given(args: argparse.Namespace) -> list[str]:
    """The options as they would be typed, for the report's "produced by" line."""
    out = [
        f"--scenarios={args.scenarios}",
        f"--algorithms={args.algorithms}",
        f"--runs={args.runs}",
        f"--uavs={args.uavs}",
        f"--protocol={args.protocol}",
        f"--seed={args.seed}",
    ]
    if args.population is not None:
        out.append(f"--population={args.population}")
    if args.iterations is not None:
        out.append(f"--iterations={args.iterations}")
    if args.no_fly:
        out.append("--no-fly")
    if args.no_reference:
        out.append("--no-reference")
    else:
        out += [
            f"--reference-cell={args.reference_cell:g}",
            f"--reference-polish={args.reference_polish}",
        ]
    return out
