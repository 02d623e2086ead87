"""The flight simulation and the BINN step pinned against the implementation before the speed-up.

``data/flight_pins.npz`` holds, for a few of the benchmark protocol's dynamic-case plans (their
global paths stored in the file, so the pins do not depend on the planner), what the simulation
flew with the per-tick implementation before the speed-up of ``docs/experiments.md`` (commit
``e8528d7`` of main; its flights are those of ``1420db7``): every UAV's track, its episodes and
whether it reached its goal, the last obstacle's track and the collision spells of the flight
report; and the full output of ``binn_step`` (the companion's avoidance step) on seeded random
inputs, with the default parameters and with ``target_way`` (the companion's). The current code
must give the same to 1e-9 (it gives the same bits on this machine, with the numpy code and
with the compiled flight kernels alike: ``test_flight_kernels.py`` flies them both ways and
compares to the bit) and the same discrete outcomes.

Regenerate only for an intended change of behaviour, with the implementation to pin on the path:
``PYTHONPATH=<tree> python tests/mission/test_flight_pins.py --write`` (plans the runs with
the protocol's seeds, a few seconds).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from mission.binn import BinnParams, Obstacles, StaticWorld, UavState, binn_step
from mission.flight import GlobalPath, fly_scenario, world_of
from mission.flight_report import flight_report
from mission.scenario import load_scenario

PIN_FILE = Path(__file__).parent / "data" / "flight_pins.npz"
TOL = 1e-9

FLIGHTS = (
    # (scenario, uavs, algorithm, run, avoidance): protocol "iterations" runs.
    ("paper:dynamic-1", 6, "hho-pd", 0, "binn"),  # 15 episodes, two UAV and one obstacle contact
    ("paper:dynamic-2", 6, "pso", 1, "binn"),  # 18 episodes, one obstacle contact
    ("paper:dynamic-1", 1, "hho-pd", 0, "binn"),
    ("paper:dynamic-2", 1, "hho", 0, "binn"),
    ("paper:dynamic-2", 6, "hho-pd", 0, "potential"),  # threat and UAV contacts
)
STEP_CASES = 40
WAY_CASES = 20
"""``binn_step`` calls with ``BinnParams(target_way=True)``, on the inputs of the first ones."""


def _fly(scenario_ref: str, uavs: int, paths: list[GlobalPath], avoidance: str) -> dict:
    scenario = load_scenario(scenario_ref).with_uav_count(uavs)
    flight = fly_scenario(scenario, paths, avoidance=avoidance)
    report = flight_report(flight, scenario, separation=scenario.uavs.separation)
    return {
        "tracks": [u.track for u in flight.uavs],
        "reached": [bool(u.reached_goal) for u in flight.uavs],
        "episodes": [
            [[e.start_t, e.end_t, e.steps, e.reason, e.rejoined] for e in u.episodes]
            for u in flight.uavs
        ],
        "obstacles": [o.track for o in flight.obstacles],
        "collisions": [
            [[c["kind"], c["id"], c["start_t"], c["end_t"], c["worst"]] for c in u["collisions"]]
            for u in report["uavs"]
        ],
        "end_t": flight.end_t,
    }


def _step_inputs(i: int) -> dict:
    """Seeded random inputs of one ``binn_step`` call around dynamic case I: mostly near the
    terrain, threats and other traffic; some without a world, obstacles, path or heading."""
    rng = np.random.default_rng(1000 + i)
    position = rng.uniform([5.0, 5.0, 4.0], [145.0, 95.0, 16.0])
    velocity = rng.normal(size=3) * 1.7 if i % 11 else np.zeros(3)
    k = int(rng.integers(0, 6)) if i % 7 else 0
    obstacles = position + rng.normal(size=(k, 3)) * rng.uniform(2.0, 15.0)
    ob_vel = rng.normal(size=(k, 3)) * 2.0
    radii = rng.choice([1.0, 8.0], size=k)
    target = position + rng.normal(size=3) * 5.0
    path = np.linspace(position + rng.normal(size=3), target, int(rng.integers(2, 8)))
    return {
        "position": position,
        "velocity": velocity,
        "obstacles": obstacles.reshape(-1, 3),
        "obstacle_velocities": ob_vel.reshape(-1, 3),
        "radii": radii,
        "target": target,
        "path": path if i % 5 else np.zeros((0, 3)),
        "world": i % 13 != 0,
    }


def _step(inp: dict, world: StaticWorld, params: BinnParams) -> dict:
    s = binn_step(
        UavState(inp["position"], inp["velocity"], 1.7),
        Obstacles(inp["obstacles"], inp["obstacle_velocities"], inp["radii"]),
        params,
        target=inp["target"],
        path_points=inp["path"] if len(inp["path"]) else None,
        world=world if inp["world"] else None,
    )
    return {
        "next_position": s.next_position,
        "velocity": s.velocity,
        "chosen": s.chosen,
        "candidates": s.candidates,
        "directions": s.directions,
        "activities": s.activities,
        "inputs": s.inputs,
        "reference_inputs": s.reference_inputs,
        "occupied": s.occupied,
        "blocked": s.blocked,
        "gaps": s.gaps,
    }


_STEP_SETS = (
    ("s", STEP_CASES, BinnParams()),
    ("w", WAY_CASES, BinnParams(target_way=True)),
)


def _load() -> tuple[dict, dict[str, np.ndarray]]:
    with np.load(PIN_FILE, allow_pickle=False) as data:
        arrays = {k: data[k] for k in data.files}
    return json.loads(str(arrays.pop("meta"))), arrays


def _assert_close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, (what, got.shape, want.shape)
    finite = np.isfinite(want)
    assert np.array_equal(got[~finite], want[~finite]), what  # a gap to nothing is inf
    if finite.any():
        err = np.max(np.abs(got[finite] - want[finite]))
        assert err <= TOL, (what, err)


@pytest.mark.parametrize("index", range(len(FLIGHTS)))
def test_flight_matches_the_pinned_flight(index: int) -> None:
    meta, arrays = _load()
    case = meta["flights"][index]
    paths = [
        GlobalPath(j + 1, arrays[f"f{index}/path{j}"], case["departures"][j])
        for j in range(case["uavs"])
    ]
    got = _fly(case["scenario"], case["uavs"], paths, case["avoidance"])
    for j in range(case["uavs"]):
        _assert_close(got["tracks"][j], arrays[f"f{index}/track{j}"], f"uav {j + 1} track")
    _assert_close(got["obstacles"][-1], arrays[f"f{index}/obstacle"], "last obstacle's track")
    assert got["reached"] == case["reached"]
    assert abs(got["end_t"] - case["end_t"]) <= TOL
    for what in ("episodes", "collisions"):
        for mine, pinned in zip(got[what], case[what], strict=True):
            assert len(mine) == len(pinned), (what, mine, pinned)
            for a, b in zip(mine, pinned, strict=True):
                for x, y in zip(a, b, strict=True):
                    if isinstance(y, float):
                        assert abs(x - y) <= TOL, (what, a, b)
                    else:
                        assert x == y, (what, a, b)


def test_binn_step_matches_the_pinned_steps() -> None:
    meta, arrays = _load()
    world = world_of(load_scenario("paper:dynamic-1"))
    assert (meta["steps"], meta["way_steps"]) == (STEP_CASES, WAY_CASES)
    for prefix, count, params in _STEP_SETS:
        for i in range(count):
            got = _step(_step_inputs(i), world, params)
            for key, value in got.items():
                pinned = arrays[f"{prefix}{i}/{key}"]
                if key in ("chosen", "blocked", "occupied"):
                    assert np.array_equal(value, pinned), (prefix, i, key)
                else:
                    _assert_close(value, pinned, f"{prefix}{i} {key}")


def write_pins(path: Path = PIN_FILE) -> None:
    """Plan the :data:`FLIGHTS` runs with the protocol's seeds, fly them and the
    :data:`STEP_CASES` steps with the implementation on the path, and write the pins."""
    from mission.experiments.runner import ATTEMPTS, OPTIMIZER_OPTIONS
    from mission.experiments.spec import derive_seed
    from mission.flight import paths_from_plan
    from mission.planning import plan

    arrays: dict[str, np.ndarray] = {}
    cases = []
    for index, (ref, uavs, algorithm, run, avoidance) in enumerate(FLIGHTS):
        p = plan(
            load_scenario(ref),
            algorithm=algorithm,
            seed=derive_seed(ref, algorithm, uavs, "iterations", run),
            uav_count=uavs,
            max_attempts=ATTEMPTS,
            optimizer_options=OPTIMIZER_OPTIONS.get(algorithm),
        )
        paths = paths_from_plan(p)
        got = _fly(ref, uavs, paths, avoidance)
        for j, gp in enumerate(paths):
            arrays[f"f{index}/path{j}"] = gp.points
            arrays[f"f{index}/track{j}"] = got["tracks"][j]
        arrays[f"f{index}/obstacle"] = got["obstacles"][-1]
        cases.append(
            {
                "scenario": ref,
                "uavs": uavs,
                "algorithm": algorithm,
                "run": run,
                "avoidance": avoidance,
                "departures": [gp.departure_s for gp in paths],
                "reached": got["reached"],
                "episodes": got["episodes"],
                "collisions": got["collisions"],
                "end_t": got["end_t"],
            }
        )
    world = world_of(load_scenario("paper:dynamic-1"))
    for prefix, count, params in _STEP_SETS:
        for i in range(count):
            for key, value in _step(_step_inputs(i), world, params).items():
                arrays[f"{prefix}{i}/{key}"] = np.asarray(value)
    meta = {"flights": cases, "steps": STEP_CASES, "way_steps": WAY_CASES}
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/mission/test_flight_pins.py --write")
    write_pins()
    print(f"wrote {PIN_FILE}")
