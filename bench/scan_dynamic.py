"""Scan UAV speed and obstacle radius of the paper's dynamic cases: do blind flights collide, does
BINN avoid, does anything happen at all?

For every speed, radius, case and fleet size (1 and 6 UAVs), plans HHO-PD for plan seeds 1..N
(200 iterations; speed changes the multi-UAV timing, so each speed is planned anew) and flies each
plan blind and with BINN. Prints, per row: in how many runs a blind UAV hits an obstacle, in how
many BINN has any collision or a UAV misses its goal, and in how many BINN has no episode at all.
This is how the dynamic scenarios' radius 8 and speed 1.7 were chosen (docs/binn.md).

Usage: python bench/scan_dynamic.py [--speeds 1.4,1.7,2.0] [--radii 8,10] [--seeds 12]
"""

from __future__ import annotations

import argparse
import dataclasses

from mission.flight import Avoidance, fly_scenario, paths_from_plan
from mission.flight_report import flight_report, summarize
from mission.planning import plan
from mission.scenario import load_scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speeds", default="1.4,1.7,2.0")
    ap.add_argument("--radii", default="8,10")
    ap.add_argument("--seeds", type=int, default=12)
    args = ap.parse_args()
    seeds = range(1, args.seeds + 1)
    n = len(seeds)
    print(
        f"{'speed':>5s} {'radius':>6s} {'case':10s} {'uavs':>4s} {'blind hit':>9s} {'BINN fail':>9s} {'no episode':>10s}"
    )
    for speed in (float(v) for v in args.speeds.split(",")):
        for name in ("dynamic-1", "dynamic-2"):
            base = load_scenario(f"paper:{name}")
            base = dataclasses.replace(base, uavs=dataclasses.replace(base.uavs, speed=speed))
            for count in (1, 6):
                fleet = base.with_uav_count(count)
                plans = [paths_from_plan(plan(fleet, seed=seed)) for seed in seeds]
                for radius in (float(r) for r in args.radii.split(",")):
                    obstacles = tuple(
                        dataclasses.replace(o, radius=radius) for o in fleet.obstacles
                    )
                    s = dataclasses.replace(fleet, obstacles=obstacles)
                    blind = fail = quiet = 0
                    for paths in plans:
                        b = flight_report(
                            fly_scenario(s, paths, avoidance=Avoidance.NONE),
                            s,
                            separation=s.uavs.separation,
                        )
                        blind += any(
                            c["kind"] == "obstacle" for u in b["uavs"] for c in u["collisions"]
                        )
                        r = summarize(
                            flight_report(fly_scenario(s, paths), s, separation=s.uavs.separation)[
                                "uavs"
                            ]
                        )
                        fail += r["collisions"] > 0 or r["reached_goal"] < count
                        quiet += r["avoidance_episodes"] == 0
                    print(
                        f"{speed:5.2f} {radius:6.1f} {name:10s} {count:4d} {blind:5d}/{n:<3d} {fail:5d}/{n:<3d} {quiet:6d}/{n:<3d}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
