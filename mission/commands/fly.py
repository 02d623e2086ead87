"""``mission fly``: plan a scenario globally, fly it with local avoidance, write flight.json."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from mission.binn import BinnParams
from mission.cli import CommandError
from mission.flight import Avoidance, fly_scenario, paths_from_plan
from mission.flight_report import flight_report, save_report, summarize
from mission.scenario import load_scenario


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fly",
        help="plan a scenario, fly it with BINN avoidance of the moving obstacles, write a report",
        description=(
            "Plan the scenario globally (or load a plan), fly every UAV along its plan at the "
            "scenario speed while the obstacles move, avoid them and each other with the BINN "
            "local planner, and write the flight report (flight.json, see docs/binn.md)."
        ),
    )
    p.add_argument("--scenario", required=True, help="paper:dynamic-1, ... or a TOML file")
    p.add_argument("--uavs", type=int, default=None, help="fleet size (default: the scenario's)")
    p.add_argument("--algorithm", default="hho-pd", help="global planner (default hho-pd)")
    p.add_argument("--seed", type=int, default=1, help="global planner seed (default 1)")
    p.add_argument("--population", type=int, default=None, help="planner population")
    p.add_argument("--iterations", type=int, default=None, help="planner iterations")
    p.add_argument("--plan", type=Path, default=None, help="fly this plan.json instead of planning")
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "--no-avoidance", action="store_true", help="fly the plans blindly (shows the collisions)"
    )
    group.add_argument(
        "--avoidance",
        choices=[a.value for a in Avoidance],
        default=Avoidance.BINN.value,
        help="local planner: binn (default), potential (baseline) or none",
    )
    p.add_argument("--out", type=Path, required=True, help="where to write flight.json")
    p.add_argument("--plot", type=Path, default=None, help="also draw the flight as a PNG")
    p.set_defaults(func=_fly)


def _fly(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.uavs is not None:
        scenario = scenario.with_uav_count(args.uavs)
    avoidance = Avoidance.NONE if args.no_avoidance else Avoidance(args.avoidance)
    plan = _load_or_make_plan(args, scenario)
    paths = paths_from_plan(plan)
    params = BinnParams()
    flight = fly_scenario(scenario, paths, avoidance=avoidance, params=params)
    meta = {
        "scenario_ref": str(args.scenario),
        "algorithm": getattr(plan, "algorithm", args.algorithm),
        "seed": getattr(plan, "seed", args.seed),
        "avoidance": avoidance.value,
        "speed": scenario.uavs.speed,
        "binn": dataclasses.asdict(params),
    }
    report = flight_report(flight, scenario, separation=scenario.uavs.separation, meta=meta)
    report["summary"] = summarize(report["uavs"])
    try:
        save_report(report, args.out)
    except OSError as exc:
        raise CommandError(f"cannot write {args.out}: {exc}") from None
    if args.plot is not None:
        from mission.flight_plot import plot_flight

        try:
            plot_flight(report, scenario, args.plot)
        except OSError as exc:
            raise CommandError(f"cannot write {args.plot}: {exc}") from None
    _print_summary(report)
    return 0


def _load_or_make_plan(args: argparse.Namespace, scenario):
    from mission import planning

    if args.plan is not None:
        try:
            plan = planning.load_plan(args.plan)
        except (OSError, ValueError) as exc:
            raise CommandError(f"cannot read plan {args.plan}: {exc}") from None
        if plan.scenario.name != scenario.name:
            raise CommandError(
                f"plan {args.plan} was made for scenario {plan.scenario.name!r}, "
                f"not {scenario.name!r}"
            )
        if args.uavs is not None and len(plan.uavs) != args.uavs:
            raise CommandError(
                f"plan {args.plan} has {len(plan.uavs)} UAVs but --uavs is {args.uavs}"
            )
        return plan
    try:
        return planning.plan(
            scenario,
            algorithm=args.algorithm,
            seed=args.seed,
            population=args.population,
            iterations=args.iterations,
        )
    except ValueError as exc:
        raise CommandError(str(exc)) from None


def _print_summary(report: dict) -> None:
    s = report["summary"]
    for u in report["uavs"]:
        eps = u["avoidance_episodes"]
        print(
            f"uav {u['id']}: {'reached goal' if u['reached_goal'] else 'did NOT reach goal'}, "
            f"length {u['length']:.1f} (planned {u['planned_length']:.1f}), "
            f"{len(eps)} avoidance episodes, {len(u['collisions'])} collisions, "
            f"min obstacle distance {_fmt(u['min_obstacle_distance'])}, "
            f"min separation {_fmt(u['min_separation'])}"
        )
    print(
        f"{s['reached_goal']}/{s['uavs']} reached their goal, {s['collisions']} collisions, "
        f"{s['avoidance_episodes']} avoidance episodes ({report['avoidance']})"
    )


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"
