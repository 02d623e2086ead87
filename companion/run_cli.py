"""``companion run`` and ``companion demo``: argument parsing; the work is in
:mod:`companion.fleet_run` and :mod:`companion.demo`."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from companion.avoidance import companion_binn
from companion.mqtt.cli import add_mqtt_arguments

RUN_EPILOG = (
    "exit codes: 0 every vehicle reached its goal, 5 some did not (or the time limit passed), "
    "2 bad input, 3 refused by a vehicle, 4 no vehicle or timeout, 130/143 SIGINT/SIGTERM."
)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--algorithm", default="hho-pd", help="global planner (default hho-pd)")
    p.add_argument("--seed", type=int, default=1, help="planner seed (default 1)")
    p.add_argument(
        "--iterations", type=int, default=None, help="planner iterations (default: scenario's)"
    )
    p.add_argument(
        "--no-avoidance",
        action="store_true",
        help="fly the missions without taking over (threats are still detected and reported)",
    )
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def register_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="plan, upload and fly missions with obstacle avoidance",
        description=(
            "Discover the vehicles on the links, plan all of them together, upload the missions, "
            "arm, take off, fly them with BINN avoidance of moving obstacles (ADS-B, "
            "OBSTACLE_DISTANCE and, with --mqtt, tracks from an MQTT broker) and of each other "
            "(and of other companions' vehicles over the broker), land, and write a flight report."
        ),
        epilog=RUN_EPILOG,
    )
    p.add_argument(
        "--connect",
        metavar="URL",
        action="append",
        required=True,
        help="MAVLink link (repeatable), e.g. udpin://0.0.0.0:14540 or tcpout://127.0.0.1:5760",
    )
    p.add_argument("--scenario", required=True, help="paper:dynamic-1, ... or a TOML file")
    p.add_argument(
        "--unit-m",
        type=float,
        default=None,
        metavar="M",
        help="metres per scenario unit (default: the scenario's); the same as simlink's",
    )
    p.add_argument(
        "--vehicles",
        type=int,
        default=None,
        metavar="N",
        help="wait for N vehicles (default: those heard within 1.5 s of the first)",
    )
    p.add_argument("--report", type=Path, default=None, help="write the flight report here")
    p.add_argument("--tlog", type=Path, default=None, metavar="DIR", help="one .tlog per vehicle")
    p.add_argument(
        "--obstacle-radius",
        type=float,
        default=None,
        metavar="R",
        help="radius (units) given to ADS-B obstacles (default: the scenario's largest)",
    )
    p.add_argument(
        "--timeout", type=float, default=10.0, metavar="S", help="wait for vehicles (s, 10)"
    )
    p.add_argument(
        "--time-limit",
        type=float,
        default=None,
        metavar="S",
        help="flight time limit in vehicle seconds (default: twice the longest plan + 120)",
    )
    p.add_argument(
        "--on-exit",
        choices=("hold", "land", "continue"),
        default="hold",
        help="what flying vehicles do on Ctrl-C/SIGTERM or at the time limit (default hold)",
    )
    p.add_argument("--no-range-sensor", action="store_true", help="ignore OBSTACLE_DISTANCE")
    p.add_argument(
        "--no-reflections",
        action="store_true",
        help="predict obstacles at constant velocity only, even when the scenario's sweep",
    )
    p.add_argument(
        "--avoid-speed-factor",
        type=float,
        default=1.5,
        metavar="F",
        help="fly avoidance steps at F times the cruise speed (default 1.5)",
    )
    p.add_argument(
        "--outrun-speed-factor",
        type=float,
        default=2.0,
        metavar="F",
        help="... at F times it when a threatening obstacle is faster than that (default 2.0)",
    )
    p.add_argument(
        "--threat-buffer",
        type=float,
        default=1.0,
        metavar="U",
        help="units added to every threat radius for planning (default 1)",
    )
    p.add_argument(
        "--plan-apart",
        action="store_true",
        help="plan the fleet further apart than the separation: by the 1.5 units the local "
        "steps keep from other vehicles, or what the take-off and landing rings leave room for "
        "(2.91 units in all for the paper's); planned at the separation when no feasible plan "
        "keeps that",
    )
    p.add_argument("--source-system", type=int, default=245, metavar="N")
    split = p.add_argument_group(
        "a fleet split between companions",
        "every companion plans the whole fleet with the same scenario, algorithm and seed "
        "(so the plans agree) and flies its own UAVs; with --mqtt they see each other's vehicles",
    )
    split.add_argument(
        "--fleet-size",
        type=int,
        default=None,
        metavar="N",
        help="plan N UAVs together (default: as many as the vehicles found)",
    )
    split.add_argument(
        "--uavs",
        type=uav_list,
        default=None,
        metavar="LIST",
        help="the planned UAVs this companion flies, e.g. 4-6 or 1,3 (needs --fleet-size); "
        "its vehicles fly them in the order of their system ids",
    )
    split.add_argument(
        "--fleet-start-timeout-s",
        type=float,
        default=120.0,
        metavar="S",
        help="with --uavs and --mqtt the companions start together once every UAV of the "
        "fleet is uploaded; give up (exit 4, nothing armed) when some UAV is not announced "
        "within S wall seconds (default 120)",
    )
    add_mqtt_arguments(p)
    _common(p)
    p.set_defaults(func=run_command_handler)


def uav_list(text: str) -> tuple[int, ...]:
    """``"4-6"`` -> (4, 5, 6), ``"1,3"`` -> (1, 3), ``"1-2,5"`` -> (1, 2, 5)."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            first, last = int(lo), int(hi) if sep else int(lo)
            if first < 1 or last < first:
                raise ValueError
            out.extend(range(first, last + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--uavs must be UAV numbers from 1 like 4-6 or 1,3, got {text!r}"
        ) from None
    return tuple(out)


def register_demo(sub: argparse._SubParsersAction) -> None:
    from companion import demo

    p = sub.add_parser(
        "demo",
        help="fly six emulated PX4 vehicles through paper:dynamic-1 with avoidance",
        description=(
            "Start the built-in emulator (python -m simlink) and fly it with the companion over "
            "UDP loopback; write both reports, the tlogs and a plot of planned versus flown "
            "tracks. Defaults: PX4, paper:dynamic-1, 6 vehicles, 5 m per unit, speed-up 4."
        ),
        epilog=RUN_EPILOG,
    )
    p.add_argument("--out", type=Path, default=Path("demo-out"), help="output directory")
    p.add_argument("--scenario", default=demo.DEMO_SCENARIO)
    p.add_argument("--vehicles", type=int, default=demo.DEMO_VEHICLES)
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--unit-m", type=float, default=demo.DEMO_UNIT_M, metavar="M")
    p.add_argument("--speedup", type=float, default=demo.DEMO_SPEEDUP, metavar="S")
    p.add_argument("--no-plots", action="store_true")
    _common(p)
    p.set_defaults(func=demo_command_handler)


def _logging(args: argparse.Namespace) -> None:
    logging.basicConfig(
        level=args.log_level, stream=sys.stderr, format="companion: %(levelname)s %(message)s"
    )


def run_command_handler(args: argparse.Namespace) -> int:
    from companion.fleet_run import RunConfig, run_command, run_fleet
    from mission.cli import CommandError

    _logging(args)
    try:
        config = RunConfig(
            mqtt=_broker(args),
            mqtt_id=args.mqtt_id,
            mqtt_fleet_rate_hz=args.mqtt_fleet_rate_hz,
            fleet_size=args.fleet_size,
            uavs=args.uavs,
            fleet_start_timeout_s=args.fleet_start_timeout_s,
            connect=tuple(args.connect),
            scenario=args.scenario,
            algorithm=args.algorithm,
            seed=args.seed,
            iterations=args.iterations,
            unit_m=args.unit_m,
            vehicles=args.vehicles,
            avoidance=not args.no_avoidance,
            report=args.report,
            tlog_dir=args.tlog,
            obstacle_radius=args.obstacle_radius,
            timeout_s=args.timeout,
            time_limit_s=args.time_limit,
            on_exit=args.on_exit,
            source_system=args.source_system,
            range_sensor=not args.no_range_sensor,
            threat_buffer=args.threat_buffer,
            plan_apart=args.plan_apart,
            avoid_speed_factor=args.avoid_speed_factor,
            outrun_speed_factor=args.outrun_speed_factor,
            reflections=False if args.no_reflections else None,
            binn=companion_binn(),
        )
    except ValueError as exc:
        raise CommandError(str(exc), 2) from None
    return run_command(lambda signals: run_fleet(config, signals=signals))


def _broker(args: argparse.Namespace):
    """The broker settings of ``--mqtt`` and the TLS options (None without ``--mqtt``); raises
    ``ValueError`` (a :class:`~companion.mqtt.BrokerUrlError`) naming what is wrong."""
    from companion.mqtt.cli import settings_from_args

    if args.mqtt is None:
        if any((args.mqtt_ca, args.mqtt_cert, args.mqtt_key, args.mqtt_insecure)):
            raise ValueError("--mqtt-ca, --mqtt-cert, --mqtt-key and --mqtt-insecure need --mqtt")
        return None
    return settings_from_args(args.mqtt, args)


def demo_command_handler(args: argparse.Namespace) -> int:
    from companion.demo import DemoConfig, run_demo
    from companion.fleet_run import _say, run_command
    from mission.cli import CommandError

    _logging(args)
    try:
        config = DemoConfig(
            out=args.out,
            scenario=args.scenario,
            vehicles=args.vehicles,
            autopilot=args.autopilot,
            unit_m=args.unit_m,
            speedup=args.speedup,
            seed=args.seed,
            algorithm=args.algorithm,
            iterations=args.iterations,
            avoidance=not args.no_avoidance,
            plots=not args.no_plots,
        )
    except ValueError as exc:
        raise CommandError(str(exc), 2) from None
    return run_command(lambda signals: run_demo(config, say=_say, signals=signals))
