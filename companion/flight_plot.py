"""Plot a companion flight report: planned versus flown tracks, avoidance episodes marked.

The drawing is :func:`mission.flight_plot.plot_flight` (the offline simulator's figure: map with
terrain, threat zones, every UAV's plan dashed and its flown track solid, avoidance in red, the
obstacles' tracks dotted, collisions as crosses; and the same in 3D). This module only turns a
companion report (and optionally the emulator's referee report, for the collisions it saw) into
the layout that function reads. The referee's times are the emulator's simulated time, the same
clock as the companion's report (the vehicles' ``time_boot_ms``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mission.flight_plot import plot_flight
from mission.scenario import Scenario


def offline_layout(report: dict[str, Any], referee: dict[str, Any] | None = None) -> dict[str, Any]:
    """The companion ``report`` in the layout of :mod:`mission.flight_report`."""
    hits: dict[int, list[dict[str, Any]]] = {}
    for v in (referee or {}).get("vehicles", []):
        hits[int(v["sysid"])] = [{"start_t": c["t_s"], "kind": c["kind"]} for c in v["collisions"]]
    uavs = []
    for v in report["vehicles"]:
        if len(v["track"]) < 2:
            continue
        uavs.append(
            {
                "id": v["sysid"],
                "global_path": v["route"],
                "track": v["track"],
                "avoidance_episodes": [
                    {
                        "start_t": e["start_s"],
                        "end_t": e["end_s"] if e["end_s"] is not None else e["start_s"],
                    }
                    for e in v["avoidance_episodes"]
                ],
                "collisions": hits.get(int(v["sysid"]), []),
            }
        )
    obstacles = [
        {"id": o["id"], "radius": o["radius"], "track": o["track"]}
        for o in report.get("obstacles", [])
        if len(o["track"]) >= 2
    ]
    return {
        "scenario": report.get("scenario", ""),
        "uavs": uavs,
        "obstacles": obstacles,
        "summary": {
            "reached_goal": sum(bool(v["reached_goal"]) for v in report["vehicles"]),
            "collisions": sum(len(h) for h in hits.values()) if referee is not None else "?",
            "avoidance_episodes": sum(len(v["avoidance_episodes"]) for v in report["vehicles"]),
        },
    }


def plot_companion_flight(
    report: dict[str, Any],
    scenario: Scenario,
    path: str | Path,
    *,
    referee: dict[str, Any] | None = None,
) -> Path:
    """Draw ``report`` over ``scenario`` into the PNG ``path``; returns the path."""
    layout = offline_layout(report, referee)
    if not layout["uavs"]:
        raise ValueError("the report has no flown track to draw")
    plot_flight(layout, scenario, path)
    return Path(path)
