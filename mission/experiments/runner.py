"""Execute a benchmark's runs: in this process, over local worker processes, or on a Dask
cluster, with a tqdm progress bar.

Every run is a pure function of its :class:`~mission.experiments.spec.RunSpec` (its seed comes
from its identity), so results never depend on the executor, the number of workers or the
order in which runs finish; :func:`run_all` returns the outcomes sorted canonically.

Scheduling: the paper's-protocol runs of HHO-PD go first; as soon as all HHO-PD runs of an
experiment are done, its equal-evaluation budget is known and that experiment's
equal-evaluation runs are queued.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import signal
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from mission.experiments.figures import BestPath
from mission.experiments.flights import fly_plan
from mission.experiments.records import RunRecord, sort_key
from mission.experiments.spec import (
    REFERENCE_ALGORITHM,
    BenchConfig,
    RunSpec,
    evaluation_specs,
    iteration_specs,
)
from mission.experiments.stats import evaluation_budget
from mission.scenario import Scenario, load_scenario

ATTEMPTS = 1
"""One optimizer run per UAV, as in the paper: the planner's retries of infeasible UAVs
(``plan(max_attempts=3)`` by default) would give the algorithms that fail more often more
evaluations and hide their failures."""

OPTIMIZER_OPTIONS = {"hho-pd": {"dives": "sequential"}, "hho": {"dives": "sequential"}}
"""The paper's rapid dives: Z is evaluated only for the hawks whose Y failed (the planner's
default, ``"stacked"``, evaluates every diver's Z in the same call, which costs more
evaluations and would shrink HHO's share of an equal-evaluation budget)."""

MAP_POINTS = 120
"""Trajectories kept for the maps are thinned to at most this many points per UAV."""


@dataclass(frozen=True)
class RunOutcome:
    """A run's record and its UAV trajectories (thinned, float32) for the maps."""

    record: RunRecord
    trajectories: tuple[np.ndarray, ...]


@functools.lru_cache(maxsize=16)
def cached_scenario(ref: str) -> Scenario:
    """Scenarios are loaded once per worker process."""
    return load_scenario(ref)


def execute_run(spec: RunSpec) -> RunOutcome:
    """Plan one run (and fly it, for ``spec.fly`` in a scenario with moving obstacles) and
    reduce it to its record. Runs in worker processes; ``wall_time_s`` is the planning time."""
    from mission.optim import Termination
    from mission.planning import plan

    scenario = cached_scenario(spec.scenario)
    iterations, termination = spec.iterations, None
    if spec.protocol == "evaluations":
        iterations = None
        termination = Termination(max_evaluations=per_uav_budget(spec))
    t0 = time.perf_counter()
    p = plan(
        scenario,
        algorithm=spec.algorithm,
        seed=spec.seed,
        uav_count=spec.uavs,
        population=spec.population,
        iterations=iterations,
        termination=termination,
        max_attempts=ATTEMPTS,
        optimizer_options=OPTIMIZER_OPTIONS.get(spec.algorithm),
    )
    wall = time.perf_counter() - t0
    flight = fly_plan(p.scenario, p) if spec.fly and scenario.obstacles else None
    lengths = tuple(float(u.length) for u in p.uavs)
    costs = tuple(float(u.cost) for u in p.uavs)
    feasible = tuple(bool(u.feasible) for u in p.uavs)
    record = RunRecord(
        protocol=spec.protocol,
        scenario=spec.scenario,
        uavs=spec.uavs,
        algorithm=spec.algorithm,
        run=spec.run,
        seed=spec.seed,
        budget_evaluations=spec.budget_evaluations,
        iterations=int(p.iterations),
        evaluations=int(p.evaluations),
        wall_time_s=wall,
        cost=float(sum(costs)),
        mean_length=float(np.mean(lengths)),
        feasible=all(feasible),
        min_separation=float(p.min_separation) if spec.uavs > 1 else float("nan"),
        uav_lengths=lengths,
        uav_costs=costs,
        uav_feasible=feasible,
        convergence=tuple(float(c) for c in np.asarray(p.convergence, dtype=float)),
        flight=flight,
    )
    return RunOutcome(record, tuple(thin(np.asarray(u.trajectory)) for u in p.uavs))


def per_uav_budget(spec: RunSpec) -> int:
    """The planner applies a termination to each UAV's optimizer run: a plan budget of B
    evaluations gives each of the N UAVs ``ceil(B / N)``."""
    assert spec.budget_evaluations is not None
    return -(-spec.budget_evaluations // spec.uavs)


def thin(trajectory: np.ndarray, points: int = MAP_POINTS) -> np.ndarray:
    """At most ``points`` samples of a ``(M, 3)`` trajectory, first and last kept, float32."""
    m = len(trajectory)
    idx = np.unique(np.linspace(0, m - 1, min(points, m)).round().astype(int))
    return trajectory[idx].astype(np.float32)


class Backend(Protocol):
    """Where runs execute: futures in, finished futures out."""

    name: str

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> Any: ...

    def wait_any(self, pending: set[Any]) -> tuple[set[Any], set[Any]]: ...

    def close(self, cancel: bool) -> None: ...


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group; only the parent reacts and shuts the pool down.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class _InlineFuture(cf.Future):
    """A future that runs its call in this process when it is waited for (``jobs = 1``)."""

    def __init__(self, fn: Callable[[Any], Any], arg: Any, seq: int) -> None:
        super().__init__()
        self._call: tuple[Callable[[Any], Any], Any] | None = (fn, arg)
        self.seq = seq

    def run(self) -> None:
        if self._call is None or not self.set_running_or_notify_cancel():
            return
        fn, arg = self._call
        self._call = None
        try:
            self.set_result(fn(arg))
        except Exception as exc:  # KeyboardInterrupt propagates at once
            self.set_exception(exc)

    def result(self, timeout: float | None = None) -> Any:
        self.run()
        return super().result(timeout)


class LocalBackend:
    """``jobs`` worker processes (``concurrent.futures``); ``jobs = 1`` runs each call in this
    process, in submission order, when it is waited for."""

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError(f"jobs: must be at least 1, got {jobs}")
        self.jobs = jobs
        self.name = f"processes: {jobs}" if jobs > 1 else "inline (1 process)"
        self._pool = cf.ProcessPoolExecutor(jobs, initializer=_ignore_sigint) if jobs > 1 else None
        self._seq = 0

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> cf.Future:
        if self._pool is not None:
            return self._pool.submit(fn, arg)
        self._seq += 1
        return _InlineFuture(fn, arg, self._seq)

    def wait_any(self, pending: set[Any]) -> tuple[set[Any], set[Any]]:
        if self._pool is None:
            first = min(pending, key=lambda f: f.seq)
            first.run()
            return {first}, pending - {first}
        done, rest = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
        return set(done), set(rest)

    def close(self, cancel: bool) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=cancel)


class DaskBackend:
    """Runs on an existing Dask cluster (``pip install .[dask]``); its workers must be able to
    import this project. ``client`` may be given instead of ``address`` (tests pass the client
    of a ``LocalCluster``)."""

    def __init__(self, address: str | None = None, *, client: Any = None, timeout_s: float = 30.0):
        try:
            import distributed
        except ImportError:
            raise RuntimeError(
                "--dask needs the optional dask extra: pip install 'binn-hho-planner[dask]'"
            ) from None
        self._distributed = distributed
        self._own_client = client is None
        if client is None:
            try:
                client = distributed.Client(address, timeout=timeout_s)
            except (OSError, TimeoutError) as exc:
                raise RuntimeError(
                    f"cannot connect to the Dask scheduler at {address}: {exc}"
                ) from None
        self.client = client
        self.name = f"dask: {client.scheduler.address}"

    def submit(self, fn: Callable[[Any], Any], arg: Any) -> Any:
        return self.client.submit(fn, arg, pure=False)

    def wait_any(self, pending: set[Any]) -> tuple[set[Any], set[Any]]:
        res = self._distributed.wait(list(pending), return_when="FIRST_COMPLETED")
        return set(res.done), set(res.not_done)

    def close(self, cancel: bool) -> None:
        if self._own_client:
            self.client.close()


def planned_run_count(config: BenchConfig) -> int:
    """How many runs :func:`run_all` executes for ``config``."""
    blocks = len(config.scenarios) * len(config.uav_counts)
    n = 0
    if "iterations" in config.protocols:
        n += blocks * len(config.algorithms) * config.runs
    elif "evaluations" in config.protocols:
        n += blocks * config.runs  # HHO-PD at T iterations, the budgets' basis
    if "evaluations" in config.protocols:
        n += blocks * len(config.algorithms) * config.runs
    return n


def run_all(
    config: BenchConfig,
    backend: Backend,
    *,
    progress: bool = False,
    fn: Callable[[RunSpec], RunOutcome] = execute_run,
) -> tuple[list[RunOutcome], dict[tuple[str, int], int], dict[str, float]]:
    """Execute every run of ``config``.

    Returns the outcomes (canonical order), the equal-evaluation budget per (scenario, uavs),
    and the wall time of each protocol's part in seconds (measured from the start to the
    completion of its last run). The caller owns ``backend`` (and closes it). On
    ``KeyboardInterrupt`` the queued runs are cancelled and the interrupt re-raised.
    """
    first = iteration_specs(config)
    if "iterations" not in config.protocols:
        first = [s for s in first if s.algorithm == REFERENCE_ALGORITHM]
    first.sort(key=lambda s: s.algorithm != REFERENCE_ALGORITHM)  # stable: HHO-PD first
    want_eval = "evaluations" in config.protocols
    basis: dict[tuple[str, int], list[int]] = {}
    budgets: dict[tuple[str, int], int] = {}
    outcomes: list[RunOutcome] = []
    phase_end: dict[str, float] = {}
    t0 = time.perf_counter()
    pending: set[Any] = set()
    bar = tqdm(
        total=planned_run_count(config), desc="mission bench", unit="run", disable=not progress
    )
    cancel = True
    try:
        for spec in first:
            pending.add(backend.submit(fn, spec))
        while pending:
            done, pending = backend.wait_any(pending)
            for fut in done:
                out: RunOutcome = fut.result()
                outcomes.append(out)
                bar.update(1)
                r = out.record
                phase_end[r.protocol] = time.perf_counter() - t0
                if want_eval and r.protocol == "iterations" and r.algorithm == REFERENCE_ALGORITHM:
                    key = (r.scenario, r.uavs)
                    basis.setdefault(key, []).append(r.evaluations)
                    if len(basis[key]) == config.runs:
                        budgets[key] = evaluation_budget(sorted(basis[key]))
                        for spec in evaluation_specs(config, key[0], key[1], budgets[key]):
                            pending.add(backend.submit(fn, spec))
        cancel = False
    finally:
        bar.close()
        if cancel:
            for fut in pending:
                fut.cancel()
    scen = list(config.scenarios)
    algs = list(config.algorithms)
    outcomes.sort(key=lambda o: sort_key(o.record, scen, algs))
    ordered_budgets = {
        (s, u): budgets[(s, u)] for s in scen for u in config.uav_counts if (s, u) in budgets
    }
    return outcomes, ordered_budgets, phase_end


def best_paths(outcomes: Iterable[RunOutcome]) -> dict[tuple[str, str, int, str], BestPath]:
    """The lowest-cost run of each group (ties: the lower run index)."""
    best: dict[tuple[str, str, int, str], BestPath] = {}
    for o in outcomes:
        r = o.record
        cur = best.get(r.group)
        if cur is None or r.cost < cur.cost:
            best[r.group] = BestPath(
                r.protocol, r.scenario, r.uavs, r.algorithm, r.run_id, r.cost, o.trajectories
            )
    return best
