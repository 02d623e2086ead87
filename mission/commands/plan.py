"""``mission plan``: plan a scenario's UAVs and write plan.json (and optionally its figure).

Exit status: 0 when every UAV's plan is feasible, 3 when the files were written but some plan
is infeasible (a warning names the UAVs), 2 for bad arguments or input (one line on stderr),
130 on Ctrl-C and 143 on SIGTERM (nothing written).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mission.cli import CommandError, sigterm_unwinds
from mission.optim import ALGORITHMS
from mission.paths import ENCODINGS
from mission.planning import Plan, plan, plan_json, write_atomically
from mission.scenario import ScenarioError

EXIT_INFEASIBLE = 3


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="plan global paths for a scenario's UAVs",
        description="Plan a scenario's UAVs (prioritized in space-time) and write plan.json.",
    )
    p.add_argument("--scenario", required=True, help="paper:static-1, ... or a TOML file path")
    p.add_argument("--algorithm", default="hho-pd", help=f"one of {', '.join(ALGORITHMS)}")
    p.add_argument("--seed", default="1", help="seed of the run (integer >= 0; default 1)")
    p.add_argument("--uavs", help="number of UAVs (default: the scenario's [uavs].count)")
    p.add_argument("--population", help="agents per optimizer run (default: [planner])")
    p.add_argument("--iterations", help="iterations per UAV (default: [planner])")
    p.add_argument("--encoding", default="axis", help=f"one of {', '.join(ENCODINGS)}")
    p.add_argument("--stagger", default="0", help="seconds between departures (default 0)")
    p.add_argument("--out", required=True, help="plan file to write (JSON)")
    p.add_argument("--plot", help="figure to write (PNG): map, 3D view, convergence")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_plan)


def _plan(args: argparse.Namespace) -> int:
    with sigterm_unwinds():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    if args.algorithm not in ALGORITHMS:
        raise CommandError(
            f"--algorithm: must be one of {', '.join(ALGORITHMS)}, got {args.algorithm!r}"
        )
    if args.encoding not in ENCODINGS:
        raise CommandError(
            f"--encoding: must be one of {', '.join(ENCODINGS)}, got {args.encoding!r}"
        )
    seed = _integer("--seed", args.seed, 0)
    uavs = None if args.uavs is None else _integer("--uavs", args.uavs, 1)
    population = None if args.population is None else _integer("--population", args.population, 2)
    iterations = None if args.iterations is None else _integer("--iterations", args.iterations, 1)
    stagger = _number("--stagger", args.stagger)
    out = Path(args.out)
    plot = Path(args.plot) if args.plot else None
    if out.suffix.lower() != ".json":
        raise CommandError(f"--out: expected a .json file name, got {args.out!r}")
    if plot is not None and plot.suffix.lower() != ".png":
        raise CommandError(f"--plot: expected a .png file name, got {args.plot!r}")
    for flag, path in (("--out", out), ("--plot", plot)):
        if path is not None and path.is_dir():
            raise CommandError(f"{flag}: {path} is a directory")

    show_progress = not args.quiet and sys.stderr.isatty()
    try:
        result = plan(
            args.scenario,
            algorithm=args.algorithm,
            seed=seed,
            uav_count=uavs,
            population=population,
            iterations=iterations,
            progress=show_progress,
            encoding=args.encoding,
            stagger_s=stagger,
        )
    except ScenarioError:
        raise  # reported by the CLI as one line
    except ValueError as exc:
        raise CommandError(str(exc)) from None

    payload = plan_json(result)
    image = None
    if plot is not None:
        from mission.plotting import plan_png

        image = plan_png(result)
    try:
        write_atomically(out, payload)
        if image is not None and plot is not None:
            write_atomically(plot, image)
    except OSError as exc:
        raise CommandError(f"cannot write {exc.filename or out}: {exc.strerror or exc}") from None

    print(_summary(result, out, plot))
    bad = [u.id for u in result.uavs if not u.feasible]
    if bad:
        ids = ", ".join(str(i) for i in bad)
        print(f"mission: warning: no feasible path found for UAV {ids}", file=sys.stderr)
        return EXIT_INFEASIBLE
    return 0


def _summary(result: Plan, out: Path, plot: Path | None) -> str:
    n = len(result.uavs)
    lengths = [u.length for u in result.uavs]
    status = "feasible" if result.feasible else "INFEASIBLE"
    sep = "" if n == 1 else f", min separation {result.min_separation:.2f}"
    written = f"{out}" + (f" and {plot}" if plot else "")
    return (
        f"{result.scenario_ref}: {n} UAV{'s' if n > 1 else ''} with {result.algorithm} "
        f"(seed {result.seed}): {status}, length {min(lengths):.1f}"
        + (f"-{max(lengths):.1f}" if n > 1 else "")
        + f"{sep}, {result.evaluations} evaluations in {result.wall_time_s:.2f} s; wrote {written}"
    )


def _integer(flag: str, text: str, least: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise CommandError(f"{flag}: expected an integer, got {text!r}") from None
    if value < least:
        raise CommandError(f"{flag}: must be at least {least}, got {value}")
    return value


def _number(flag: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CommandError(f"{flag}: expected a number, got {text!r}") from None
    if not (value >= 0 and value < float("inf")):
        raise CommandError(f"{flag}: must be a non-negative number, got {text!r}")
    return value
