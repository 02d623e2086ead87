"""Execute a benchmark's runs: in this process, over local worker processes, or on a Dask
cluster, with a tqdm progress bar.

Every run is a pure function of its :class:`~mission.experiments.spec.RunSpec` (its seed comes
from its identity), so results never depend on the executor, the number of workers or the
order in which runs finish; :func:`run_all` returns the outcomes sorted canonically.

Scheduling (:func:`schedule_priority`): longest first. The runs wait in a priority queue, larger
fleets before smaller ones (a 6-UAV plan takes 12-17 times a 1-UAV plan), and within a
fleet size the paper's-protocol runs of HHO-PD first: as soon as all HHO-PD runs of an
experiment are done, its equal-evaluation budget is known and that experiment's
equal-evaluation runs join the queue at their fleet size's priority. Local backends get at
most :attr:`Backend.capacity` runs at a time (a short window, so that a newly released
6-UAV run overtakes queued 1-UAV runs and the last runs to finish are short ones); Dask gets
every run at once with its priority. Each task is measured in its worker
(:class:`TaskClock`: wall, CPU and time spent waiting for a CPU).
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import heapq
import itertools
import math
import os
import resource
import signal
import socket
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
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
class TaskClock:
    """How one task ran, measured in the worker around the call.

    ``wall_s``: elapsed time; ``cpu_s``: CPU time of the thread that ran it (user + system);
    ``waited_s``: time it was ready to run but waiting for a CPU (the scheduler's run-queue
    delay from Linux ``/proc/thread-self/schedstat``; NaN where that is not available).
    On a machine shared with other work, ``wall_s - cpu_s`` is mostly ``waited_s``. All in
    seconds. ``worker`` is ``host:pid``."""

    worker: str
    wall_s: float
    cpu_s: float
    waited_s: float


def run_queue_delay_s() -> float:
    """Seconds this thread has spent runnable but not running since it started (Linux
    schedstat); NaN when unavailable."""
    try:
        with open("/proc/thread-self/schedstat", "rb") as f:
            return int(f.read().split()[1]) / 1e9
    except (OSError, IndexError, ValueError):
        return math.nan


@dataclass(frozen=True)
class Timed:
    """``fn`` wrapped to return ``(fn(arg), TaskClock)``; picklable when ``fn`` is a module-level
    function, so it runs in any worker."""

    fn: Callable[[Any], Any]

    def __call__(self, arg: Any) -> tuple[Any, TaskClock]:
        w0, c0, q0 = time.perf_counter(), time.thread_time(), run_queue_delay_s()
        result = self.fn(arg)
        clock = TaskClock(
            worker=f"{socket.gethostname()}:{os.getpid()}",
            wall_s=time.perf_counter() - w0,
            cpu_s=time.thread_time() - c0,
            waited_s=run_queue_delay_s() - q0,
        )
        return result, clock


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
    """Where runs execute: futures in, finished futures out.

    ``slots``: how many tasks run at once (worker processes or threads), the denominator of
    the utilisation; ``capacity``: how many runs :func:`run_all` keeps submitted at a time
    (``None``: all at once, ordered by ``priority``, higher first)."""

    name: str
    slots: int
    capacity: int | None

    def submit(self, fn: Callable[[Any], Any], arg: Any, priority: float = 0.0) -> Any: ...

    def wait_any(self, pending: set[Any]) -> tuple[set[Any], set[Any]]: ...

    def close(self, cancel: bool) -> None: ...

    def worker_cpu_s(self) -> float | None:
        """CPU seconds the workers used outside this process (after :meth:`close`), or
        ``None`` when only the tasks' own clocks can tell."""
        ...


def ignore_sigint() -> None:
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


WINDOW_PER_JOB = 4
"""Runs kept submitted per local worker: enough that the workers never wait for this process
to hand them the next run (it shares the CPUs with them), few enough that a newly released
6-UAV run still overtakes most queued 1-UAV runs."""


def _children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _warm_worker() -> None:
    """Worker initializer: ignore Ctrl-C (see :func:`ignore_sigint`) and import the planner
    and load the compiled flight kernels (:func:`mission.binn.step_kernels`, when numba is
    there) before the first task, so that no run's clock includes the imports."""
    ignore_sigint()
    import mission.optim
    import mission.planning  # noqa: F401
    from mission.binn import step_kernels

    step_kernels()


class LocalBackend:
    """``jobs`` worker processes (``concurrent.futures``, kept for the whole benchmark, each
    with its own cached scenarios); ``jobs = 1`` runs each call in this process, in
    submission order, when it is waited for."""

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError(f"jobs: must be at least 1, got {jobs}")
        self.jobs = self.slots = jobs
        self.capacity = WINDOW_PER_JOB * jobs if jobs > 1 else 1  # inline: no window needed
        self.name = f"processes: {jobs}" if jobs > 1 else "inline (1 process)"
        self._children0 = _children_cpu_s()
        self._pool = cf.ProcessPoolExecutor(jobs, initializer=_warm_worker) if jobs > 1 else None
        self._seq = 0

    def submit(self, fn: Callable[[Any], Any], arg: Any, priority: float = 0.0) -> cf.Future:
        """Queue ``fn(arg)``; ``priority`` is ignored (the pool runs in submission order)."""
        if self._pool is not None:
            return self._pool.submit(fn, arg)
        self._seq += 1
        return _InlineFuture(fn, arg, self._seq)

    def worker_cpu_s(self) -> float | None:
        return _children_cpu_s() - self._children0 if self._pool is not None else 0.0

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
        self.slots = max(1, sum(client.nthreads().values()))
        self.capacity = None

    def submit(self, fn: Callable[[Any], Any], arg: Any, priority: float = 0.0) -> Any:
        return self.client.submit(fn, arg, pure=False, priority=priority)

    def worker_cpu_s(self) -> float | None:
        # in-process workers (an inproc:// LocalCluster) are counted in this process's CPU
        return 0.0 if self.client.scheduler.address.startswith("inproc://") else None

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


def estimated_cost(spec: RunSpec) -> float:
    """A run's planning time relative to a single-UAV run: UAV i of a fleet also checks its
    separation from the flights of the i - 1 UAVs before it, so a fleet of n costs about
    n (n + 1) / 2 single-UAV runs (21 for six UAVs; measured 12-17, docs/experiments.md).
    Only the order matters."""
    return spec.uavs * (spec.uavs + 1) / 2


def schedule_priority(spec: RunSpec) -> float:
    """Higher runs first: the estimated cost, plus one half for the paper's-protocol runs of
    HHO-PD (they release their experiment's equal-budget runs). The half never reorders
    fleet sizes, whose costs differ by at least 2."""
    releases = spec.protocol == "iterations" and spec.algorithm == REFERENCE_ALGORITHM
    return estimated_cost(spec) + (0.5 if releases else 0.0)


@dataclass
class Executed:
    """What :func:`run_all` returns: the outcomes (canonical order), the equal-evaluation
    budget per (scenario, uavs), the wall time (s) from the start to the completion of each
    protocol's last run, the runs' clocks (completion order), and the run ids in the order
    they were submitted."""

    outcomes: list[RunOutcome]
    budgets: dict[tuple[str, int], int]
    phase_end: dict[str, float]
    clocks: list[TaskClock] = field(default_factory=list)
    submitted: list[str] = field(default_factory=list)


def run_all(
    config: BenchConfig,
    backend: Backend,
    *,
    progress: bool = False,
    fn: Callable[[RunSpec], RunOutcome] = execute_run,
) -> Executed:
    """Execute every run of ``config``, longest first (:func:`schedule_priority`).

    The caller owns ``backend`` (and closes it). On ``KeyboardInterrupt`` the queued runs are
    cancelled and the interrupt re-raised.
    """
    first = iteration_specs(config)
    if "iterations" not in config.protocols:
        first = [s for s in first if s.algorithm == REFERENCE_ALGORITHM]
    want_eval = "evaluations" in config.protocols
    basis: dict[tuple[str, int], list[int]] = {}
    budgets: dict[tuple[str, int], int] = {}
    result = Executed([], {}, {})
    queue: list[tuple[float, int, RunSpec]] = []
    order = itertools.count()  # ties keep the order of identity (stable)
    timed = Timed(fn)
    t0 = time.perf_counter()
    pending: set[Any] = set()

    def enqueue(specs: Iterable[RunSpec]) -> None:
        for spec in specs:
            heapq.heappush(queue, (-schedule_priority(spec), next(order), spec))

    def fill() -> None:
        while queue and (backend.capacity is None or len(pending) < backend.capacity):
            neg, _, spec = heapq.heappop(queue)
            pending.add(backend.submit(timed, spec, priority=-neg))
            result.submitted.append(spec.run_id)

    bar = tqdm(
        total=planned_run_count(config), desc="mission bench", unit="run", disable=not progress
    )
    cancel = True
    try:
        enqueue(first)
        fill()
        while pending:
            done, pending = backend.wait_any(pending)
            for fut in done:
                out, clock = fut.result()
                result.outcomes.append(out)
                result.clocks.append(clock)
                bar.update(1)
                r = out.record
                result.phase_end[r.protocol] = time.perf_counter() - t0
                if want_eval and r.protocol == "iterations" and r.algorithm == REFERENCE_ALGORITHM:
                    key = (r.scenario, r.uavs)
                    basis.setdefault(key, []).append(r.evaluations)
                    if len(basis[key]) == config.runs:
                        budgets[key] = evaluation_budget(sorted(basis[key]))
                        enqueue(evaluation_specs(config, key[0], key[1], budgets[key]))
            fill()
        cancel = False
    finally:
        bar.close()
        if cancel:
            for fut in pending:
                fut.cancel()
    scen = list(config.scenarios)
    algs = list(config.algorithms)
    result.outcomes.sort(key=lambda o: sort_key(o.record, scen, algs))
    result.budgets = {
        (s, u): budgets[(s, u)] for s in scen for u in config.uav_counts if (s, u) in budgets
    }
    return result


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
