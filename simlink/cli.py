"""The ``simlink`` command line: run the emulator until Ctrl-C or SIGTERM, then write the report.

Once every endpoint is bound it prints one line to stdout::

    SIMLINK READY {"autopilot": "px4", "vehicles": [{"sysid": 1, "endpoints": [...],
                   "client_urls": [...]}, ...]}

so a parent process can wait for it and read where to connect. Expected failures (a bad
scenario, URL or option, a port already in use) print one line on stderr and exit with 2.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import signal
import sys
from collections.abc import Sequence

from mission.scenario import Home, ScenarioError
from simlink.emulator import Emulator, EmulatorConfig
from simlink.transport import EndpointError, EndpointSpec

READY_PREFIX = "SIMLINK READY "
EXIT_USAGE = 2


def _home(text: str) -> Home:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--home must be LAT,LON,ALT in degrees and metres, got {text!r}"
        ) from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(f"--home latitude/longitude out of range: {text!r}")
    return Home(lat, lon, alt)


def _endpoint(text: str) -> tuple[int, str]:
    index, sep, url = text.partition("=")
    if not sep or not index.isdigit():
        raise ValueError(f"--endpoint must be INSTANCE=URL (instance 0-based), got {text!r}")
    EndpointSpec.parse(url)
    return int(index), url


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="simlink",
        description="Kinematic MAVLink vehicle emulator (PX4 / ArduPilot SITL style).",
    )
    p.add_argument(
        "--scenario", default="paper:dynamic-1", help="built-in paper:NAME or a TOML path"
    )
    p.add_argument(
        "--vehicles", type=int, default=None, help="number of vehicles (default: the scenario's)"
    )
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--speedup", type=float, default=1.0, help="simulated seconds per real second")
    p.add_argument("--home", type=_home, default=None, help="LAT,LON,ALT of the scenario origin")
    p.add_argument(
        "--unit-m",
        type=float,
        default=None,
        help="metres per scenario unit (default: the scenario's)",
    )
    p.add_argument("--report", default=None, help="write the flight report (JSON) here on exit")
    p.add_argument("--loss", type=float, default=0.0, help="fraction of packets dropped each way")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--endpoint",
        action="append",
        default=[],
        metavar="I=URL",
        help="replace instance I's endpoints (repeatable): udpout://H:P[?local_port=L], udpin://H:P, tcpin://H:P",
    )
    p.add_argument("--adsb-rate-hz", type=float, default=2.0)
    p.add_argument("--adsb-range-m", type=float, default=None)
    p.add_argument(
        "--adsb-out",
        action="store_true",
        help="every vehicle transmits ADS-B: the others' receivers report it as ADSB_VEHICLE",
    )
    p.add_argument(
        "--obstacle-distance-rate-hz",
        type=float,
        default=5.0,
        help="0 switches OBSTACLE_DISTANCE off",
    )
    p.add_argument("--obstacle-distance-range-m", type=float, default=None)
    p.add_argument("--body-radius-m", type=float, default=0.5)
    p.add_argument("--max-wall-rate-hz", type=float, default=30.0)
    p.add_argument("--transfer-timeout-s", type=float, default=5.0)
    p.add_argument(
        "--mqtt",
        default=None,
        metavar="URL",
        help="publish ground-truth obstacle tracks to mqtt://[user:pass@]host:port/prefix (or mqtts://); "
        "add --adsb-rate-hz 0 to have obstacles only over MQTT",
    )
    p.add_argument(
        "--mqtt-rate-hz", type=float, default=5.0, help="track messages per obstacle per second"
    )
    p.add_argument("--mqtt-ca", default=None, metavar="FILE", help="CA file for mqtts://")
    p.add_argument(
        "--mqtt-insecure", action="store_true", help="mqtts:// without the host-name check"
    )
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    return p


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    endpoints: dict[int, list[str]] = {}
    for index, url in map(_endpoint, args.endpoint):
        endpoints.setdefault(index, []).append(url)
    if args.vehicles is not None and endpoints and max(endpoints) >= args.vehicles:
        raise ValueError(
            f"--endpoint names instance {max(endpoints)} but there are only {args.vehicles} vehicles"
        )
    return EmulatorConfig(
        scenario=args.scenario,
        vehicles=args.vehicles,
        autopilot=args.autopilot,
        speedup=args.speedup,
        home=args.home,
        unit_m=args.unit_m,
        report_path=args.report,
        loss=args.loss,
        seed=args.seed,
        endpoints=endpoints,
        adsb_rate_hz=args.adsb_rate_hz,
        adsb_range_m=args.adsb_range_m,
        adsb_out=args.adsb_out,
        obstacle_distance_rate_hz=args.obstacle_distance_rate_hz,
        obstacle_distance_range_m=args.obstacle_distance_range_m,
        body_radius_m=args.body_radius_m,
        max_wall_rate_hz=args.max_wall_rate_hz,
        transfer_timeout_s=args.transfer_timeout_s,
        mqtt_url=args.mqtt,
        mqtt_rate_hz=args.mqtt_rate_hz,
        mqtt_ca_file=args.mqtt_ca,
        mqtt_insecure=args.mqtt_insecure,
    )


async def run(config: EmulatorConfig) -> int:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    emulator = Emulator(config)
    async with emulator:
        ready = {
            "autopilot": config.autopilot,
            "vehicles": [
                {
                    "sysid": v.sysid,
                    "endpoints": list(v.endpoints),
                    "client_urls": list(v.client_urls),
                }
                for v in emulator.vehicles
            ],
        }
        print(READY_PREFIX + json.dumps(ready), flush=True)
        await stop.wait()
    if config.report_path:
        print(f"simlink: report written to {config.report_path}", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=args.log_level,
        stream=sys.stderr,
        format="simlink: %(levelname)s %(name)s: %(message)s",
    )
    try:
        config = config_from_args(args)
        Emulator(config)  # validate the scenario and endpoints before binding anything
        return asyncio.run(run(config))
    except (ScenarioError, EndpointError, ValueError) as exc:
        print(f"simlink: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 0
