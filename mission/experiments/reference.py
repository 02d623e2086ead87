"""The independent reference: a best-known cost per experiment, found without the benchmarked
optimizers.

Method (``docs/experiments.md``): for each UAV, Dijkstra on a voxel grid of the scenario
(:mod:`mission.experiments.grid`) with a few trade-offs between length, altitude and threat
exposure gives candidate paths; each is resampled to the planner's path model (start, K = D / 3
waypoints at equal arc-length steps, goal, straight legs) and refined in waypoint coordinates on
the planner's own cost function (:class:`mission.cost.PathCost`, the objective the optimizers
see) by a vectorized compass search followed by a bounded Nelder-Mead polish
(``scipy.optimize``). Fleets are planned in the
planner's priority order: each UAV's cost includes the separation from the reference flights of
the UAVs before it, exactly as the planner's does, so the fleet reference is a feasible fleet
plan of the same problem.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from mission.experiments.grid import GridOptions, VoxelGrid, resample
from mission.experiments.report import ReferenceCost
from mission.experiments.spec import BenchConfig
from mission.scenario import Scenario, load_scenario

Objective = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ReferenceOptions:
    """``height_scales``: trade-offs tried by the grid search (see
    :meth:`~mission.experiments.grid.VoxelGrid.graph`); ``initial_step`` and ``min_step``:
    the compass search's first and last step (units); ``polish_evaluations``: the Nelder-Mead
    budget (cost evaluations) for the best candidate."""

    grid: GridOptions = field(default_factory=GridOptions)
    height_scales: tuple[float, ...] = (0.5, 1.0, 2.0)
    initial_step: float = 2.0
    min_step: float = 1e-2
    polish_evaluations: int = 10_000

    def __post_init__(self) -> None:
        if not self.height_scales or min(self.height_scales) < 0:
            raise ValueError(f"height_scales: need non-negative values, got {self.height_scales}")
        if not 0 < self.min_step < self.initial_step:
            raise ValueError(
                f"min_step, initial_step: need 0 < min_step < initial_step, got "
                f"{self.min_step}, {self.initial_step}"
            )
        if self.polish_evaluations < 0:
            raise ValueError(f"polish_evaluations: must be >= 0, got {self.polish_evaluations}")


def compass_search(
    f: Objective,
    x0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    step: float,
    min_step: float,
    max_evaluations: int = 500_000,
) -> tuple[np.ndarray, float, int]:
    """Minimize the batch objective ``f`` from ``x0`` within the box by compass search.

    Each round evaluates the 2 D points ``x +- step e_i`` in one batch and moves to the best
    improving one, then repeats that move while it keeps improving (a pattern move); when no
    neighbour improves, the step halves, until it drops below ``min_step``. Derivative-free, so
    the penalty's jump at the feasibility boundary does not mislead it. Returns the point, its
    value and the evaluations spent.
    """
    x = np.clip(np.asarray(x0, dtype=float), lower, upper)
    fx = float(f(x[None])[0])
    evals = 1
    eye = np.eye(x.size)
    while step >= min_step and evals < max_evaluations:
        cand = np.clip(np.concatenate([x + step * eye, x - step * eye]), lower, upper)
        fc = f(cand)
        evals += len(cand)
        i = int(np.argmin(fc))
        if not fc[i] < fx:
            step /= 2.0
            continue
        move = cand[i] - x
        x, fx = cand[i], float(fc[i])
        while evals < max_evaluations:
            nxt = np.clip(x + move, lower, upper)
            fn = float(f(nxt[None])[0])
            evals += 1
            if not fn < fx:
                break
            x, fx = nxt, fn
    return x, fx, evals


def polish(
    f: Objective, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, evaluations: int
) -> tuple[np.ndarray, float]:
    """Bounded adaptive Nelder-Mead from ``x0`` (``scipy.optimize.minimize``); never returns a
    point worse than ``x0``."""
    f0 = float(f(np.asarray(x0)[None])[0])
    if evaluations <= 0:
        return np.asarray(x0, float), f0
    res = minimize(
        lambda x: float(f(x[None])[0]),
        x0,
        method="Nelder-Mead",
        bounds=list(zip(lower, upper, strict=True)),
        options={"maxfev": evaluations, "adaptive": True, "xatol": 1e-6, "fatol": 1e-10},
    )
    if res.fun < f0:
        return np.clip(res.x, lower, upper), float(res.fun)
    return np.asarray(x0, float), f0


class WaypointObjective:
    """The planner's cost of the path start -> K waypoints -> goal (straight legs, the
    planner's path model) as a batch objective on ``(P, 3K)`` waypoint coordinates
    ``[x1, y1, z1, ...]`` within the space box.

    The reference searches this waypoint space directly rather than an optimizer encoding, so
    it does not depend on how the optimizers parametrize paths; ``cost`` is the UAV's
    :class:`mission.cost.PathCost` (terrain, threats, separation from earlier flights, length,
    climb), evaluated through its public ``evaluate_vertices``.
    """

    def __init__(self, cost, waypoints: int, size: Sequence[float]) -> None:
        self.cost = cost
        self.waypoints = waypoints
        self.start = np.asarray(cost.start, dtype=float)
        self.goal = np.asarray(cost.goal, dtype=float)
        self.lower = np.zeros(3 * waypoints)
        self.upper = np.tile(np.asarray(size, dtype=float), waypoints)

    def vertices(self, x: np.ndarray) -> np.ndarray:
        """``(P, 3K)`` -> ``(P, K + 2, 3)`` vertices, start and goal included."""
        p = x.shape[0]
        v = np.empty((p, self.waypoints + 2, 3))
        v[:, 0] = self.start
        v[:, 1:-1] = x.reshape(p, self.waypoints, 3)
        v[:, -1] = self.goal
        return v

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.cost.evaluate_vertices(self.vertices(x)).cost

    def feasible(self, x: np.ndarray) -> bool:
        return bool(self.cost.evaluate_vertices(self.vertices(x[None])).feasible[0])


@dataclass(frozen=True)
class UavReference:
    """The refined reference path of one UAV: its decision vector, vertices and cost."""

    x: np.ndarray
    vertices: np.ndarray
    cost: float
    feasible: bool
    candidates: tuple[float, ...]
    """The refined cost of each grid candidate (the best is ``cost`` before polishing)."""


def grid_seeds(
    scenario, start: np.ndarray, goal: np.ndarray, waypoints: int, options: ReferenceOptions
) -> list[np.ndarray]:
    """Waypoint vectors (``waypoints`` waypoints each) following the grid's shortest paths,
    one per distinct height scale; the straight line when the grid has no path."""
    grid = VoxelGrid(scenario, start, goal, options.grid)
    seeds: list[np.ndarray] = []
    for hs in options.height_scales:
        try:
            path = grid.shortest_path(start, goal, height_scale=hs)
        except ValueError:
            continue
        x0 = resample(path, waypoints).ravel()
        if not any(np.array_equal(x0, s) for s in seeds):
            seeds.append(x0)
    return seeds or [resample(np.stack([start, goal]), waypoints).ravel()]


def refine(
    objective,
    seeds: Sequence[np.ndarray],
    options: ReferenceOptions,
    polish_evaluations: int,
    *,
    first_feasible: bool = False,
) -> UavReference:
    """Compass search from every seed, then a Nelder-Mead polish of the best, on ``objective``
    (a :class:`WaypointObjective`).

    ``first_feasible``: take the seeds in the order given and stop at the first whose refined
    path is feasible (for the expensive fleet costs)."""
    lower, upper = objective.lower, objective.upper
    refined = []
    for x0 in seeds:
        x, fx, _ = compass_search(
            objective, x0, lower, upper, step=options.initial_step, min_step=options.min_step
        )
        refined.append((x, fx))
        if first_feasible and objective.feasible(x):
            break
    costs = tuple(r[1] for r in refined)
    best = refined[int(np.argmin(costs))]
    x, fx = polish(objective, best[0], lower, upper, polish_evaluations)
    return UavReference(x, objective.vertices(x[None])[0], fx, objective.feasible(x), costs)


def shifted(x: np.ndarray, start_offset: np.ndarray, goal_offset: np.ndarray) -> np.ndarray:
    """The decision vector ``x`` with its waypoints moved by the start's offset near the start
    blending linearly (by waypoint index) into the goal's offset near the goal: the same route
    flown from a neighbouring spawn point to a neighbouring landing point."""
    w = np.asarray(x, float).reshape(-1, 3)
    s = (np.arange(1, len(w) + 1) / (len(w) + 1))[:, None]
    return (w + (1.0 - s) * start_offset + s * goal_offset).ravel()


def raised(x: np.ndarray, dz: float, upper: np.ndarray) -> np.ndarray:
    """``x`` with every waypoint ``dz`` units higher (kept inside the space)."""
    w = np.asarray(x, float).reshape(-1, 3).copy()
    w[:, 2] += dz
    return np.minimum(w.ravel(), upper)


def total_cost(parts: Sequence[UavReference]) -> float:
    """A fleet's reference cost: the sum of its UAVs' costs (like a plan's)."""
    return float(sum(p.cost for p in parts)) if parts else math.nan


@dataclass(frozen=True)
class ReferenceTask:
    """Compute the references of one scenario for the given fleet sizes (one task, so the grid
    work of the single UAV is shared with the fleets). ``twins``: scenarios whose single-UAV
    problem is the same (:func:`single_uav_problem`); the task computes their fleets from the
    same single-UAV reference instead of searching it again."""

    scenario: str
    uav_counts: tuple[int, ...]
    options: ReferenceOptions
    twins: tuple[str, ...] = ()


@dataclass(frozen=True)
class ReferenceOutcome:
    """A reference cost with the vertices (one array per UAV) of the plan that achieves it."""

    cost: ReferenceCost
    trajectories: tuple[np.ndarray, ...]


def planning_problem(scenario: Scenario) -> dict:
    """What the global planner and the reference read of a scenario: everything but its
    name, description and moving obstacles (those are the local planner's)."""
    d = scenario.to_dict()
    for key in ("name", "description", "obstacles"):
        d.pop(key, None)
    return d


def single_uav_problem(scenario: Scenario) -> dict:
    """:func:`planning_problem` of the scenario with one UAV, without the UAV speed: a single
    UAV's cost does not depend on its speed (speed only times the flights that later UAVs
    keep their separation from)."""
    d = planning_problem(scenario.with_uav_count(1))
    d["uavs"] = {k: v for k, v in d["uavs"].items() if k != "speed"}
    return d


def reference_tasks(config: BenchConfig, options: ReferenceOptions) -> list[ReferenceTask]:
    """One task per distinct single-UAV problem of ``config``'s scenarios (in their order),
    with the other scenarios of the same single-UAV problem as its twins."""
    groups: list[tuple[dict, list[str]]] = []
    for ref in config.scenarios:
        problem = single_uav_problem(load_scenario(ref))
        for seen, refs in groups:
            if seen == problem:
                refs.append(ref)
                break
        else:
            groups.append((problem, [ref]))
    counts = tuple(config.uav_counts)
    return [ReferenceTask(refs[0], counts, options, tuple(refs[1:])) for _, refs in groups]


FLEET_LIFTS = (0.0, 1.0, 2.0)
"""Altitude offsets (units) of the fleet seeds, tried in order until one refines feasibly."""

NOTE = "grid Dijkstra + compass search + Nelder-Mead on the planner's cost"


def execute_reference(task: ReferenceTask) -> list[ReferenceOutcome]:
    """The references of ``task.scenario`` and its twins for each fleet size. Runs in workers.

    One UAV: grid seeds from start to goal, compass search, polish. Fleets: UAV by UAV in the
    planner's order, each from its own spawn point to its landing point with the planner's
    cost including separation from the reference flights before it, seeded with the refined
    single-UAV route shifted to the UAV's spawn and landing points (raised by
    :data:`FLEET_LIFTS` in turn until a refined path is feasible; the unshifted route last),
    compass search only (the polish is left out for fleets to bound the
    time; it changed single-UAV costs by about 0.1 %).
    """
    from mission.cost import PathCost
    from mission.fleet import landing_points, spawn_points
    from mission.tracks import TimedTrack

    base = load_scenario(task.scenario)
    opts = task.options
    k = base.planner.dimension // 3
    size = base.space.size
    single = base.with_uav_count(1)
    start, goal = spawn_points(single)[0], landing_points(single)[0]
    objective = WaypointObjective(PathCost(single, start, goal), k, size)
    alone = refine(
        objective, grid_seeds(single, start, goal, k, opts), opts, opts.polish_evaluations
    )
    out = []
    for ref in (task.scenario, *task.twins):
        own = load_scenario(ref)
        for count in task.uav_counts:
            if count == 1:
                parts = [alone]
            else:
                scenario = own.with_uav_count(count)
                starts, goals = spawn_points(scenario), landing_points(scenario)
                parts = []
                tracks: list[TimedTrack] = []
                for i in range(count):
                    cost = PathCost(scenario, starts[i], goals[i], others=tracks)
                    objective = WaypointObjective(cost, k, size)
                    route = shifted(alone.x, starts[i] - start, goals[i] - goal)
                    seeds = [raised(route, dz, objective.upper) for dz in FLEET_LIFTS]
                    part = refine(objective, [*seeds, alone.x], opts, 0, first_feasible=True)
                    parts.append(part)
                    tracks.append(TimedTrack(part.vertices, scenario.uavs.speed))
            total = total_cost(parts)
            out.append(
                ReferenceOutcome(
                    ReferenceCost(
                        scenario=ref,
                        uavs=count,
                        independent=total,
                        feasible=all(p.feasible for p in parts),
                        best_known=total,
                        found_by="independent reference",
                        note=NOTE,
                    ),
                    tuple(p.vertices for p in parts),
                )
            )
    return out
