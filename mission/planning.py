"""Global mission planning for one or several UAVs, and the plan file.

:func:`plan` runs one optimizer per UAV on :class:`~mission.cost.PathCost` (prioritized
planning in space-time): UAV 1 plans alone; UAV i then treats the timed flights of UAVs
1 .. i-1, flown at the scenario speed from their departure times, as moving obstacles it must
keep ``separation`` from. All UAVs of a shared start and goal take off from and land at the
spread points of :mod:`mission.fleet` (the emulator spawns them there too).

Conventions (``docs/planning.md``):

* UAV ids are 1 .. N, the emulator's MAVLink system ids; UAV i departs at
  ``(i - 1) * stagger_s`` seconds (0 unless departures are staggered), flies its polyline at
  ``speed`` units/s without stopping, waits at its take-off point before departure and holds
  at its landing point after arrival.
* ``convergence`` is the sum over UAVs of each UAV's best cost after each iteration (for one
  UAV, its own curve); ``iterations`` is the iterations each UAV ran (the largest, if a time
  or evaluation budget stopped them at different counts); ``evaluations`` and
  ``wall_time_s`` are totals.
* ``margins['separation']`` is the exact smallest distance over time to any other UAV minus
  ``R2`` (``inf`` for one UAV); the other margins are those of the path report.
* Seeds: UAV i's optimizer uses the i-th child of ``numpy.random.SeedSequence(seed)``; if its
  best path is infeasible, it is planned again (up to ``max_attempts`` runs) from the next
  children of that child; the best run is kept. ``evaluations`` counts every run;
  ``convergence`` shows the run kept.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mission.cost import MARGINS, TERMS, CostParams, PathCost, PathReport
from mission.fleet import landing_points, spawn_points
from mission.optim import ALGORITHMS, Termination, make_optimizer
from mission.paths import ENCODINGS, PathEncoding, densify
from mission.scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict
from mission.tracks import TimedTrack, pairwise_min_separation

PLAN_FORMAT = "binn-hho-plan/1"
TRAJECTORY_SPACING = 1.0
"""Largest distance (units) between consecutive points of a plan's trajectory."""

DEFAULT_OPTIMIZER_OPTIONS: dict[str, dict[str, Any]] = {
    "hho-pd": {"dives": "stacked"},
    "hho": {"dives": "stacked"},
}
"""Hyper-parameters the planner passes unless told otherwise: HHO's rapid dives are evaluated in
the same objective call as the other moves (one call per iteration instead of two; the moves and
the acceptance rule are the paper's, the Z candidates of every diver are evaluated)."""

ProgressCallback = Callable[[int, int], object]
"""``progress(iterations_done, iterations_total)`` over all UAVs."""


@dataclass(frozen=True, eq=False)
class UavPlan:
    """One UAV's planned flight.

    Attributes:
        id: 1 .. N, the emulator's MAVLink system id.
        waypoints: ``(K, 3)`` vertices flown as straight legs, take-off and landing points
            included (units, local ENU).
        trajectory: ``(M, 3)`` the flown polyline sampled at most ``TRAJECTORY_SPACING`` apart,
            every waypoint included.
        times: ``(M,)`` seconds after this UAV's departure at which it passes each trajectory
            point (at the scenario speed).
        length: path length (units).
        cost: penalized cost (feasible paths: ``F``; see :mod:`mission.cost`).
        cost_terms: normalized ``length``, ``height`` and ``threat`` terms (before weights).
        feasible: every constraint holds (all margins >= 0, threat and separation > 0).
        margins: per constraint, see :data:`mission.cost.MARGINS` (units; ``climb_deg`` in
            degrees; ``inf`` where a constraint does not apply).
        departure_s: departure time in seconds after the first UAV's departure.
    """

    id: int
    waypoints: np.ndarray
    trajectory: np.ndarray
    times: np.ndarray
    length: float
    cost: float
    cost_terms: dict[str, float]
    feasible: bool
    margins: dict[str, float]
    departure_s: float


@dataclass(frozen=True, eq=False)
class Plan:
    """A planned mission; see the module docstring for the conventions.

    Attributes:
        scenario: the scenario planned in (with the UAV count actually planned).
        scenario_ref: how it was addressed (``paper:static-1``, a path, or its name).
        algorithm: one of :data:`mission.optim.ALGORITHMS`.
        seed: the seed of the run.
        iterations: iterations per UAV.
        evaluations: objective evaluations, all UAVs together.
        wall_time_s: planning time in seconds, all UAVs together.
        convergence: ``(iterations,)`` sum over UAVs of the best cost after each iteration.
        min_separation: smallest distance (units) between any two UAVs at any time
            (``inf`` for one UAV).
        uavs: one :class:`UavPlan` per UAV, ids 1 .. N in order.
        population: agents per optimizer run.
        encoding: the path encoding used (:data:`mission.paths.ENCODINGS`).
    """

    scenario: Scenario
    scenario_ref: str
    algorithm: str
    seed: int
    iterations: int
    evaluations: int
    wall_time_s: float
    convergence: np.ndarray
    min_separation: float
    uavs: list[UavPlan]
    population: int = 0
    encoding: str = "axis"

    @property
    def feasible(self) -> bool:
        """True when every UAV's flight is feasible."""
        return all(u.feasible for u in self.uavs)


def plan(
    scenario: Scenario | str | os.PathLike[str],
    *,
    algorithm: str = "hho-pd",
    seed: int = 1,
    uav_count: int | None = None,
    population: int | None = None,
    iterations: int | None = None,
    termination: Termination | None = None,
    progress: bool | ProgressCallback = False,
    encoding: str = "axis",
    stagger_s: float = 0.0,
    cost_params: CostParams | None = None,
    max_attempts: int = 3,
    optimizer_options: Mapping[str, Any] | None = None,
) -> Plan:
    """Plan every UAV of ``scenario`` with ``algorithm``.

    Args:
        scenario: a :class:`Scenario` or a reference for :func:`load_scenario`.
        algorithm: one of :data:`mission.optim.ALGORITHMS`.
        seed: seed of the run (an integer >= 0).
        uav_count: plan this many UAVs instead of the scenario's count (shared start and
            goal only).
        population: agents per optimizer run; default the scenario's ``[planner]``.
        iterations: iterations per UAV; default the scenario's ``[planner]``. Not together
            with ``termination``.
        termination: any :class:`Termination` per UAV instead of ``iterations``.
        progress: ``True`` shows a tqdm bar on stderr; a callable receives
            ``(iterations_done, iterations_total)`` after every iteration.
        encoding: path encoding, one of :data:`mission.paths.ENCODINGS`.
        stagger_s: departure interval between consecutive UAVs (seconds, >= 0).
        cost_params: evaluation settings (:class:`mission.cost.CostParams`).
        max_attempts: runs per UAV: a UAV whose best path is infeasible is planned again
            from a fresh population (seeded from its own seed), at most this many times.
        optimizer_options: hyper-parameters for :func:`mission.optim.make_optimizer`
            (e.g. ``{"k": 6}``), on top of :data:`DEFAULT_OPTIMIZER_OPTIONS` (pass
            ``{"dives": "sequential"}`` for the paper's evaluation count).

    Raises:
        ValueError: an argument is invalid (the message names it).
        ScenarioError: the scenario cannot be loaded or the UAV count cannot be changed.
    """
    if isinstance(scenario, Scenario):
        ref = scenario.name
    else:
        ref = str(scenario)
        scenario = load_scenario(ref)
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm must be one of {list(ALGORITHMS)}, got {algorithm!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {list(ENCODINGS)}, got {encoding!r}")
    if not (isinstance(stagger_s, int | float) and math.isfinite(stagger_s) and stagger_s >= 0):
        raise ValueError(f"stagger_s must be a non-negative number, got {stagger_s!r}")
    if uav_count is not None:
        _check_count("uav_count", uav_count, 1)
        scenario = scenario.with_uav_count(uav_count)
    population = scenario.planner.population if population is None else population
    _check_count("population", population, 2)
    _check_count("max_attempts", max_attempts, 1)
    if termination is not None and iterations is not None:
        raise ValueError("give either iterations or termination, not both")
    if termination is None:
        iterations = scenario.planner.iterations if iterations is None else iterations
        _check_count("iterations", iterations, 1)
        termination = Termination(max_iterations=iterations)

    count = scenario.uavs.count
    starts, goals = spawn_points(scenario), landing_points(scenario)
    path_encoding = PathEncoding.for_dimension(scenario.planner.dimension, kind=encoding)
    seeds = np.random.SeedSequence(int(seed)).spawn(count)
    options = dict(DEFAULT_OPTIMIZER_OPTIONS.get(algorithm, {}))
    options.update(optimizer_options or {})
    optimizer = make_optimizer(algorithm, **options)
    speed = scenario.uavs.speed

    report_progress, close_progress = _progress(progress, count, termination)
    tracks: list[TimedTrack] = []
    reports: list[PathReport] = []
    histories: list[np.ndarray] = []
    evaluations = 0
    iterations_done = 0
    started = time.perf_counter()
    try:
        for i in range(count):
            departure = i * float(stagger_s)
            cost = PathCost(
                scenario,
                starts[i],
                goals[i],
                encoding=path_encoding,
                others=tracks,
                departure_s=departure,
                params=cost_params,
            )
            result = None
            for attempt in range(max_attempts):
                rng = np.random.default_rng(seeds[i] if attempt == 0 else seeds[i].spawn(1)[0])
                run = optimizer.minimize(
                    cost,
                    cost.lower,
                    cost.upper,
                    population=population,
                    termination=termination,
                    rng=rng,
                    initial=cost.codec.initial_population(rng, population),
                    callback=lambda done, _best, k=i: report_progress(k, done),
                )
                evaluations += run.evaluations
                if result is None or run.best_cost < result.best_cost:
                    result = run
                if result.best_cost <= cost.feasible_cost_bound:
                    break  # feasible (every infeasible path costs more than the bound)
            assert result is not None
            vertices = cost.codec.decode(result.best_x[None])[0]
            reports.append(cost.report(vertices))
            tracks.append(TimedTrack(vertices, speed, departure))
            histories.append(result.history)
            iterations_done = max(iterations_done, result.iterations)
    finally:
        close_progress()
    wall = time.perf_counter() - started

    separations = pairwise_min_separation(tracks)
    uavs = _uav_plans(scenario, tracks, reports, separations)
    return Plan(
        scenario=scenario,
        scenario_ref=ref,
        algorithm=algorithm,
        seed=int(seed),
        iterations=iterations_done,
        evaluations=evaluations,
        wall_time_s=wall,
        convergence=_sum_histories(histories),
        min_separation=float(separations.min(initial=math.inf)),
        uavs=uavs,
        population=population,
        encoding=encoding,
    )


def _check_count(name: str, value: Any, least: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < least:
        raise ValueError(f"{name} must be at least {least}, got {value}")


def _progress(
    progress: bool | ProgressCallback, count: int, termination: Termination
) -> tuple[Callable[[int, int], None], Callable[[], None]]:
    """``(report(uav_index, iterations_done), close())`` for the chosen progress display."""
    per_uav = termination.max_iterations
    total = count * per_uav if per_uav is not None else 0
    if callable(progress):
        callback = progress

        def report(k: int, done: int) -> None:
            callback(k * (per_uav or 0) + done, total)

        return report, lambda: None
    if not progress:
        return (lambda k, done: None), (lambda: None)
    from tqdm import tqdm

    bar = tqdm(total=total or None, unit="it", desc="planning", leave=False, dynamic_ncols=True)
    state = {"shown": 0}

    def report(k: int, done: int) -> None:
        now = k * (per_uav or 0) + done
        bar.set_postfix_str(f"UAV {k + 1}/{count}", refresh=False)
        bar.update(max(now - state["shown"], 0))
        state["shown"] = now

    return report, bar.close


def _sum_histories(histories: list[np.ndarray]) -> np.ndarray:
    """Elementwise sum of per-UAV best-cost curves; shorter curves hold their last value."""
    n = max((len(h) for h in histories), default=0)
    total = np.zeros(n)
    for h in histories:
        if len(h):
            total += np.concatenate([h, np.full(n - len(h), h[-1])])
    return total


def _uav_plans(
    scenario: Scenario,
    tracks: list[TimedTrack],
    reports: list[PathReport],
    separations: np.ndarray,
) -> list[UavPlan]:
    """The UAVs' plans; ``separations`` from :func:`mission.tracks.pairwise_min_separation`."""
    r2 = scenario.uavs.separation
    plans = []
    for i, (track, rep) in enumerate(zip(tracks, reports, strict=True)):
        nearest = float(separations[i].min(initial=math.inf))
        margins = dict(rep.margins)
        margins["separation"] = nearest - r2
        feasible = all(margins[k] >= 0 for k in MARGINS) and all(
            margins[k] > 0 for k in ("threat", "separation")
        )
        trajectory = densify(track.vertices, TRAJECTORY_SPACING)
        times = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(trajectory, axis=0), axis=1))]
        )
        plans.append(
            UavPlan(
                id=i + 1,
                waypoints=track.vertices,
                trajectory=trajectory,
                times=times / track.speed,
                length=rep.length,
                cost=rep.cost,
                cost_terms=dict(rep.cost_terms),
                feasible=feasible,
                margins=margins,
                departure_s=track.departure_s,
            )
        )
    return plans


# ---------------------------------------------------------------------------------------------
# The plan file


def plan_to_dict(p: Plan) -> dict[str, Any]:
    """The plan as JSON-ready data (``inf`` becomes ``null``)."""
    return {
        "format": PLAN_FORMAT,
        "scenario_ref": p.scenario_ref,
        "scenario": p.scenario.to_dict(),
        "algorithm": p.algorithm,
        "seed": p.seed,
        "population": p.population,
        "encoding": p.encoding,
        "iterations": p.iterations,
        "evaluations": p.evaluations,
        "wall_time_s": p.wall_time_s,
        "convergence": p.convergence.tolist(),
        "min_separation": _finite_or_none(p.min_separation),
        "feasible": p.feasible,
        "uavs": [
            {
                "id": u.id,
                "waypoints": u.waypoints.tolist(),
                "trajectory": u.trajectory.tolist(),
                "times": u.times.tolist(),
                "length": u.length,
                "cost": u.cost,
                "cost_terms": dict(u.cost_terms),
                "feasible": u.feasible,
                "margins": {k: _finite_or_none(v) for k, v in u.margins.items()},
                "departure_s": u.departure_s,
            }
            for u in p.uavs
        ],
    }


def plan_from_dict(data: dict[str, Any], *, origin: str = "<plan>") -> Plan:
    """Inverse of :func:`plan_to_dict`; raises :class:`ScenarioError` naming the bad field."""

    def need(
        obj: dict[str, Any], key: str, where: str, convert: Callable[[Any], Any] = _same
    ) -> Any:
        if not isinstance(obj, dict) or key not in obj:
            raise ScenarioError(f"{origin}: {where}{key}: missing required field")
        try:
            return convert(obj[key])
        except (KeyError, TypeError, ValueError) as exc:
            detail = f"missing key {exc.args[0]!r}" if isinstance(exc, KeyError) else str(exc)
            raise ScenarioError(f"{origin}: {where}{key}: malformed: {detail}") from None

    scenario = scenario_from_dict(need(data, "scenario", ""), origin=f"{origin}: scenario")
    uavs_data = need(data, "uavs", "")
    if not isinstance(uavs_data, list):
        raise ScenarioError(f"{origin}: uavs: expected a list of UAV plans")
    uavs = []
    for i, u in enumerate(uavs_data):
        where = f"uavs[{i}]."
        uavs.append(
            UavPlan(
                id=need(u, "id", where, int),
                waypoints=need(u, "waypoints", where, _points),
                trajectory=need(u, "trajectory", where, _points),
                times=need(u, "times", where, _floats),
                length=need(u, "length", where, float),
                cost=need(u, "cost", where, float),
                cost_terms=need(u, "cost_terms", where, lambda d: {k: float(d[k]) for k in TERMS}),
                feasible=need(u, "feasible", where, bool),
                margins=need(
                    u, "margins", where, lambda d: {k: _none_to_inf(d[k]) for k in MARGINS}
                ),
                departure_s=need(u, "departure_s", where, float),
            )
        )
    return Plan(
        scenario=scenario,
        scenario_ref=need(data, "scenario_ref", "", str),
        algorithm=need(data, "algorithm", "", str),
        seed=need(data, "seed", "", int),
        iterations=need(data, "iterations", "", int),
        evaluations=need(data, "evaluations", "", int),
        wall_time_s=need(data, "wall_time_s", "", float),
        convergence=need(data, "convergence", "", _floats),
        min_separation=need(data, "min_separation", "", _none_to_inf),
        uavs=uavs,
        population=need(data, "population", "", int) if "population" in data else 0,
        encoding=need(data, "encoding", "", str) if "encoding" in data else "axis",
    )


def plan_json(p: Plan) -> bytes:
    """The plan file's content (UTF-8 JSON)."""
    return json.dumps(plan_to_dict(p), indent=1, allow_nan=False).encode("utf-8")


def save_plan(p: Plan, path: str | os.PathLike[str]) -> None:
    """Write ``p`` as JSON to ``path`` atomically (a temporary file in the same directory,
    renamed over the target), creating missing parent directories."""
    write_atomically(Path(path), plan_json(p))


def load_plan(path: str | os.PathLike[str]) -> Plan:
    """Read a plan written by :func:`save_plan`; :class:`ScenarioError` if it is malformed."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such plan file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ScenarioError(f"{p}: cannot read plan file: {exc}") from None
    if not isinstance(data, dict):
        raise ScenarioError(f"{p}: not a plan (expected a JSON object)")
    return plan_from_dict(data, origin=str(p))


def write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename: readers see the old file
    or the new one, never a partial one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _none_to_inf(v: Any) -> float:
    return math.inf if v is None else float(v)


def _same(v: Any) -> Any:
    return v


def _floats(v: Any) -> np.ndarray:
    return np.asarray(v, dtype=float)


def _points(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"expected a list of [x, y, z] points, got shape {a.shape}")
    return a
