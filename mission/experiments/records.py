"""Per-run records of a benchmark and their raw files (CSV and gzipped JSON lines).

A :class:`RunRecord` holds everything the statistics need from one plan; the raw files hold
every tabulated number exactly (floats written with ``repr``, which round-trips), so any table
of the report can be recomputed from them:

- ``runs.csv``: one row per run (:data:`RUN_COLUMNS`);
- ``uavs.csv``: one row per run and UAV (``uav`` is the planner's UAV id, 1 .. N): its path
  length, cost and feasibility;
- ``convergence.jsonl.gz``: per run the best cost after each iteration (8 significant
  digits);
- ``flights.csv``: per flown run (dynamic cases) its :class:`FlightSummary`.
"""

from __future__ import annotations

import csv
import gzip
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from mission.experiments.flights import COLLISION_KINDS, FlightSummary
from mission.experiments.spec import PROTOCOLS, RunIdentity

RUN_COLUMNS = (
    "run_id",
    "protocol",
    "scenario",
    "uavs",
    "algorithm",
    "run",
    "seed",
    "budget_evaluations",
    "iterations",
    "evaluations",
    "wall_time_s",
    "cost",
    "mean_length",
    "feasible",
    "min_separation",
)
UAV_COLUMNS = ("run_id", "uav", "length", "cost", "feasible")

FLIGHT_COLUMNS = (
    "run_id",
    "flown_length",
    "planned_length",
    "collisions",
    "obstacle_collisions",
    "uav_collisions",
    "terrain_collisions",
    "threat_collisions",
    "reached",
    "uavs",
    "episodes",
    "min_obstacle_distance",
    "wall_time_s",
)

CURVE_DIGITS = 8
"""Significant digits of the stored convergence curves (they are only drawn; every number of
the tables is stored exactly)."""

RUNS_FILE = "runs.csv"
FLIGHTS_FILE = "flights.csv"
UAVS_FILE = "uavs.csv"
CONVERGENCE_FILE = "convergence.jsonl.gz"


@dataclass(frozen=True)
class RunRecord(RunIdentity):
    """The outcome of one planning run.

    ``cost`` is the plan's total cost (sum over UAVs, the planner's cost function);
    ``mean_length`` the mean path length over the UAVs (scenario units, the paper's "average
    path length" for a fleet); ``feasible`` is true when every UAV's path meets every
    constraint; ``min_separation`` the smallest distance between two UAVs at equal times
    (``nan`` for one UAV); ``convergence`` the best cost after each iteration; ``flight`` the
    plan flown with BINN avoidance (dynamic cases, when flown).
    """

    protocol: str
    scenario: str
    uavs: int
    algorithm: str
    run: int
    seed: int
    budget_evaluations: int | None
    iterations: int
    evaluations: int
    wall_time_s: float
    cost: float
    mean_length: float
    feasible: bool
    min_separation: float
    uav_lengths: tuple[float, ...]
    uav_costs: tuple[float, ...]
    uav_feasible: tuple[bool, ...]
    convergence: tuple[float, ...]
    flight: FlightSummary | None = None

    def __post_init__(self) -> None:
        if not (
            len(self.uav_lengths) == len(self.uav_costs) == len(self.uav_feasible) == self.uavs
        ):
            raise ValueError(
                f"uav_lengths/uav_costs/uav_feasible: need {self.uavs} entries each, got "
                f"{len(self.uav_lengths)}/{len(self.uav_costs)}/{len(self.uav_feasible)}"
            )


def sort_key(record: RunRecord, scenarios: list[str], algorithms: list[str]) -> tuple:
    """Canonical order: protocol, scenario and algorithm as configured, then UAVs and run."""
    return (
        _index(list(PROTOCOLS), record.protocol),
        _index(scenarios, record.scenario),
        record.uavs,
        _index(algorithms, record.algorithm),
        record.run,
    )


def _index(order: list[str], value: str) -> tuple[int, str]:
    return (order.index(value), "") if value in order else (len(order), value)


def write_records(directory: Path, records: Iterable[RunRecord]) -> None:
    """Write the three raw files into ``directory`` (which must exist)."""
    records = list(records)
    with (directory / RUNS_FILE).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(RUN_COLUMNS)
        for r in records:
            w.writerow(
                [
                    r.run_id,
                    r.protocol,
                    r.scenario,
                    r.uavs,
                    r.algorithm,
                    r.run,
                    r.seed,
                    "" if r.budget_evaluations is None else r.budget_evaluations,
                    r.iterations,
                    r.evaluations,
                    repr(r.wall_time_s),
                    repr(r.cost),
                    repr(r.mean_length),
                    int(r.feasible),
                    repr(r.min_separation),
                ]
            )
    with (directory / UAVS_FILE).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(UAV_COLUMNS)
        for r in records:
            for k in range(r.uavs):
                w.writerow(
                    [
                        r.run_id,
                        k + 1,
                        repr(r.uav_lengths[k]),
                        repr(r.uav_costs[k]),
                        int(r.uav_feasible[k]),
                    ]
                )
    # mtime=0 keeps the compressed file byte-identical for identical records.
    with (
        (directory / CONVERGENCE_FILE).open("wb") as raw,
        gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz,
    ):
        for r in records:
            curve = [float(f"{c:.{CURVE_DIGITS}g}") for c in r.convergence]
            line = json.dumps({"run_id": r.run_id, "best_cost": curve}, separators=(",", ":"))
            gz.write(line.encode() + b"\n")
    with (directory / FLIGHTS_FILE).open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(FLIGHT_COLUMNS)
        for r in records:
            if r.flight is not None:
                w.writerow([r.run_id, *_flight_cells(r.flight)])


def _flight_cells(s: FlightSummary) -> list[object]:
    return [
        repr(s.flown_length),
        repr(s.planned_length),
        s.collisions,
        *s.by_kind,
        s.reached,
        s.uavs,
        s.episodes,
        repr(s.min_obstacle_distance),
        repr(s.wall_time_s),
    ]


def _flight_from_row(row: dict[str, str]) -> FlightSummary:
    return FlightSummary(
        flown_length=float(row["flown_length"]),
        planned_length=float(row["planned_length"]),
        collisions=int(row["collisions"]),
        by_kind=tuple(int(row[f"{k}_collisions"]) for k in COLLISION_KINDS),  # type: ignore[arg-type]
        reached=int(row["reached"]),
        uavs=int(row["uavs"]),
        episodes=int(row["episodes"]),
        min_obstacle_distance=float(row["min_obstacle_distance"]),
        wall_time_s=float(row["wall_time_s"]),
    )


def read_records(directory: Path) -> list[RunRecord]:
    """Read the raw files written by :func:`write_records`, in file order.

    Raises ``ValueError`` naming the file when one is missing or malformed. ``flights.csv``
    may be missing (nothing was flown).
    """
    runs_path = directory / RUNS_FILE
    flights: dict[str, FlightSummary] = {}
    try:
        if (directory / FLIGHTS_FILE).exists():
            with (directory / FLIGHTS_FILE).open(newline="", encoding="utf-8") as f:
                flights = {row["run_id"]: _flight_from_row(row) for row in csv.DictReader(f)}
        with runs_path.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        with (directory / UAVS_FILE).open(newline="", encoding="utf-8") as f:
            uav_rows = list(csv.DictReader(f))
        with gzip.open(directory / CONVERGENCE_FILE, "rt", encoding="utf-8") as f:
            curves = {
                d["run_id"]: tuple(float(v) for v in d["best_cost"]) for d in map(json.loads, f)
            }
    except FileNotFoundError as exc:
        raise ValueError(f"{exc.filename}: raw benchmark file missing") from None
    except (OSError, json.JSONDecodeError, KeyError, ValueError) as exc:
        raise ValueError(f"{directory}: malformed raw benchmark files: {exc}") from None

    per_uav: dict[str, list[dict[str, str]]] = {}
    for u in uav_rows:
        per_uav.setdefault(u["run_id"], []).append(u)
    records = []
    for i, row in enumerate(rows):
        try:
            uav_list = sorted(per_uav.get(row["run_id"], []), key=lambda u: int(u["uav"]))
            records.append(
                RunRecord(
                    protocol=row["protocol"],
                    scenario=row["scenario"],
                    uavs=int(row["uavs"]),
                    algorithm=row["algorithm"],
                    run=int(row["run"]),
                    seed=int(row["seed"]),
                    budget_evaluations=int(row["budget_evaluations"])
                    if row["budget_evaluations"]
                    else None,
                    iterations=int(row["iterations"]),
                    evaluations=int(row["evaluations"]),
                    wall_time_s=float(row["wall_time_s"]),
                    cost=float(row["cost"]),
                    mean_length=float(row["mean_length"]),
                    feasible=row["feasible"] == "1",
                    min_separation=float(row["min_separation"]),
                    uav_lengths=tuple(float(u["length"]) for u in uav_list),
                    uav_costs=tuple(float(u["cost"]) for u in uav_list),
                    uav_feasible=tuple(u["feasible"] == "1" for u in uav_list),
                    convergence=curves[row["run_id"]],
                    flight=flights.get(row["run_id"]),
                )
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise ValueError(f"{runs_path}: row {i + 2}: {exc}") from None
    return records
