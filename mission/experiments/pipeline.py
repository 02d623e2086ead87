"""The whole benchmark: run, store the raw data, then build the report from the stored data.

The report is always built from the files in ``OUT/raw/`` (never from in-memory results), so
what the report says is exactly what the raw data recompute to; ``mission bench --report-only``
rebuilds it from them. Layout of ``OUT``::

    REPORT.md            the report (tables, claims, figures, timing)
    summary.json         the report's numbers as data ("deterministic" and "timing" parts)
    figures/*.png        convergence, path-length box plots, maps
    raw/runs.csv         one row per run            (see mission.experiments.records)
    raw/uavs.csv         one row per run and UAV
    raw/convergence.jsonl.gz
    raw/best_paths.json  the lowest-cost plan of each group (thinned trajectories, waypoints)
    raw/references.json  the reference (best-known) costs and their paths
    raw/bench.json       configuration, command, budgets, timing

Every file is written to a temporary name and renamed into place, so an interrupted write
never leaves a half-written file, and REPORT.md is written last.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import math
import multiprocessing as mp
import os
import platform
import resource
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from mission.experiments import figures
from mission.experiments.claims import evaluate_claims, evaluate_safety
from mission.experiments.figures import BestPath
from mission.experiments.records import (
    CONVERGENCE_FILE,
    FLIGHTS_FILE,
    RUNS_FILE,
    UAVS_FILE,
    RunRecord,
    read_records,
    write_records,
)
from mission.experiments.reference import (
    ReferenceOptions,
    ReferenceOutcome,
    execute_reference,
    planning_problem,
    reference_tasks,
)
from mission.experiments.report import ReferenceCost, ReportInputs, Timing, render, summary_data
from mission.experiments.runner import (
    Backend,
    RunOutcome,
    TaskClock,
    Timed,
    best_paths,
    ignore_sigint,
    run_all,
)
from mission.experiments.spec import BenchConfig
from mission.experiments.stats import compare, flight_stats, group_stats
from mission.scenario import load_scenario

FILE_MODE = 0o644
RAW_DIR = "raw"
FIGURES_DIR = "figures"
REPORT_FILE = "REPORT.md"
SUMMARY_FILE = "summary.json"
BENCH_FILE = "bench.json"
BEST_FILE = "best_paths.json"
REFERENCES_FILE = "references.json"


@contextmanager
def atomic_write(path: Path, mode: str = "w") -> Iterator[Any]:
    """Write ``path`` through a temporary file in the same directory, renamed on success."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            yield f
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run_bench(
    config: BenchConfig,
    out: Path,
    backend: Backend,
    *,
    command: str,
    progress: bool = False,
    reference: ReferenceOptions | None = None,
    report_jobs: int = 1,
) -> ReportInputs:
    """Run every benchmark run (and the reference, unless ``reference`` is ``None``) on
    ``backend``, store the raw data under ``out/raw`` and build the report from them (its
    figures drawn by ``report_jobs`` local processes). Closes ``backend``. Returns the
    report's inputs.

    The reference tasks are queued first (they are the longest tasks), so they run alongside
    the benchmark's runs.
    """
    for ref in config.scenarios:
        load_scenario(ref)  # a bad scenario fails before any work is done
    started = datetime.now(UTC).isoformat(timespec="seconds")
    load_before = os.getloadavg()[0]
    t0, cpu0 = time.perf_counter(), _own_cpu_s()
    cancel = True
    ref_futures: list[Any] = []
    ref_clocks: list[TaskClock] = []
    try:
        if reference is not None:
            ref_futures = [
                backend.submit(Timed(execute_reference), task, priority=REFERENCE_PRIORITY)
                for task in reference_tasks(config, reference)
            ]
        executed = run_all(config, backend, progress=progress)
        phases = {f"{p} protocol done at": s for p, s in executed.phase_end.items()}
        refs: list[ReferenceOutcome] = []
        for fut in ref_futures:
            outcomes, clock = fut.result()
            refs += outcomes
            ref_clocks.append(clock)
        scen, counts = list(config.scenarios), list(config.uav_counts)
        refs.sort(key=lambda r: (scen.index(r.cost.scenario), counts.index(r.cost.uavs)))
        if reference is not None:
            phases["reference done at"] = time.perf_counter() - t0
        cancel = False
    finally:
        if cancel:
            for fut in ref_futures:
                fut.cancel()
        backend.close(cancel=cancel)
    total = time.perf_counter() - t0
    clocks = [*executed.clocks, *ref_clocks]
    workers = backend.worker_cpu_s()
    cpu = _own_cpu_s() - cpu0 + (sum(c.cpu_s for c in clocks) if workers is None else workers)
    timing = Timing(
        total_s=total,
        phases_s=phases,
        executor=backend.name,
        cpu_count=os.cpu_count() or 1,
        load_before=load_before,
        load_after=os.getloadavg()[0],
        started=started,
        platform=f"{platform.system()} {platform.machine()}, Python {platform.python_version()}",
        slots=backend.slots,
        cpu_s=cpu,
        tasks=len(clocks),
        task_wall_s=sum(c.wall_s for c in clocks),
        task_cpu_s=sum(c.cpu_s for c in clocks),
        task_waited_s=sum(c.waited_s for c in clocks),
        reference_cpu_s=sum(c.cpu_s for c in ref_clocks),
    )
    write_raw(
        out, config, command, executed.outcomes, executed.budgets,
        best_paths(executed.outcomes), refs, timing,
    )  # fmt: skip
    return build_report(out, jobs=report_jobs)


REFERENCE_PRIORITY = 1e9
"""Dask priority of the reference tasks: before every run (see
:func:`mission.experiments.runner.schedule_priority`)."""


def _own_cpu_s() -> float:
    """CPU seconds (user + system) of this process so far."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def write_raw(
    out: Path,
    config: BenchConfig,
    command: str,
    outcomes: Sequence[RunOutcome],
    budgets: dict[tuple[str, int], int],
    best: dict[tuple[str, str, int, str], BestPath],
    refs: Sequence[ReferenceOutcome],
    timing: Timing,
) -> None:
    raw = out / RAW_DIR
    raw.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=raw, prefix=".records.") as tmp:
        write_records(Path(tmp), [o.record for o in outcomes])
        for name in (RUNS_FILE, UAVS_FILE, CONVERGENCE_FILE, FLIGHTS_FILE):
            os.replace(Path(tmp) / name, raw / name)
    with atomic_write(raw / BEST_FILE) as f:
        json.dump([_best_to_json(b) for b in best.values()], f)
    with atomic_write(raw / REFERENCES_FILE) as f:
        json.dump(
            [
                {**asdict(r.cost), "trajectories": [t.round(4).tolist() for t in r.trajectories]}
                for r in refs
            ],
            f,
        )
    with atomic_write(raw / BENCH_FILE) as f:
        json.dump(
            {
                "config": asdict(config),
                "command": command,
                "budgets": [
                    {"scenario": s, "uavs": u, "budget": b} for (s, u), b in budgets.items()
                ],
                "timing": asdict(timing),
            },
            f,
            indent=1,
        )


def _best_to_json(b: BestPath) -> dict:
    d = {k: v for k, v in asdict(b).items() if k != "trajectories"}
    d["trajectories"] = [np.asarray(t, float).round(4).tolist() for t in b.trajectories]
    return d


def _best_from_json(d: dict) -> BestPath:
    trajs = tuple(np.asarray(t, dtype=float).reshape(-1, 3) for t in d.pop("trajectories"))
    return BestPath(**d, trajectories=trajs)


def _config_from_json(d: dict) -> BenchConfig:
    return BenchConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def build_report(out: Path, *, jobs: int = 1) -> ReportInputs:
    """Recompute every statistic from ``out/raw``, draw the figures (on ``jobs`` processes,
    while this one computes the statistics), and write REPORT.md and summary.json. Raises
    ``ValueError`` naming the file when the raw data are missing or malformed."""
    raw = out / RAW_DIR
    try:
        bench = json.loads((raw / BENCH_FILE).read_text("utf-8"))
        best_list = json.loads((raw / BEST_FILE).read_text("utf-8"))
        ref_list = json.loads((raw / REFERENCES_FILE).read_text("utf-8"))
        config = _config_from_json(bench["config"])
        timing = Timing(**bench["timing"])
        budgets = {(b["scenario"], int(b["uavs"])): int(b["budget"]) for b in bench["budgets"]}
        command = str(bench["command"])
    except FileNotFoundError as exc:
        raise ValueError(f"{exc.filename}: raw benchmark file missing") from None
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{raw}: malformed benchmark metadata: {exc}") from None
    all_records = read_records(raw)
    records = [r for r in all_records if r.protocol in config.protocols]
    best = {
        (b.scenario, b.uavs, b.algorithm): b
        for b in map(_best_from_json, best_list)
        if b.protocol == "iterations"
    }
    ref_costs = [
        ReferenceCost(**{k: v for k, v in r.items() if k != "trajectories"}) for r in ref_list
    ]
    ref_paths = {
        (r["scenario"], int(r["uavs"])): [
            np.asarray(t, float).reshape(-1, 3) for t in r["trajectories"]
        ]
        for r in ref_list
    }
    scenarios = {ref: load_scenario(ref) for ref in config.scenarios}

    fig_jobs = figure_jobs(out / FIGURES_DIR, config, records, scenarios, best, ref_paths)
    with draw_figures([j for _, j in fig_jobs], processes=jobs):
        # the statistics are computed here while the figures are drawn
        groups = group_stats(records)
        comparisons = compare(records)
        claims = {p: evaluate_claims(comparisons, p) for p in config.protocols}
        separations = {ref: s.uavs.separation for ref, s in scenarios.items()}
        safety = {p: evaluate_safety(records, p, separations) for p in config.protocols}
    fig_list = [(title, f"{FIGURES_DIR}/{job.path.name}") for title, job in fig_jobs]

    inputs = ReportInputs(
        config=config,
        command=command,
        groups=groups,
        comparisons=comparisons,
        claims=claims,
        safety=safety,
        budgets=budgets,
        references=_with_run_minimum(ref_costs, all_records),
        figures=fig_list,
        timing=timing,
        notes=identical_problem_notes(scenarios),
        flights=flight_stats(records),
        raw_files=[
            f"{RAW_DIR}/{n}"
            for n in (
                RUNS_FILE,
                UAVS_FILE,
                CONVERGENCE_FILE,
                FLIGHTS_FILE,
                BEST_FILE,
                REFERENCES_FILE,
                BENCH_FILE,
            )
        ],
    )
    with atomic_write(out / SUMMARY_FILE) as f:
        json.dump(_json_safe(summary_data(inputs)), f, indent=1)
    with atomic_write(out / REPORT_FILE) as f:
        f.write(render(inputs))
    return inputs


@dataclass(frozen=True)
class FigureJob:
    """One figure: ``draw(*args, file, **kwargs)`` writes the PNG ``path`` (a function of
    :mod:`mission.experiments.figures`, so the job pickles to a worker process)."""

    path: Path
    draw: Callable[..., None]
    args: tuple
    kwargs: dict = field(default_factory=dict)
    weight: float = 1.0


def draw_figure(job: FigureJob) -> None:
    """Draw ``job`` into its file (through a temporary file renamed into place)."""
    with atomic_write(job.path, "wb") as f:
        job.draw(*job.args, f, **job.kwargs)


def figure_jobs(
    fig_dir: Path,
    config: BenchConfig,
    records: Sequence[RunRecord],
    scenarios: dict[str, Any],
    best: dict[tuple[str, int, str], BestPath],
    ref_paths: dict[tuple[str, int], list[np.ndarray]],
) -> list[tuple[str, FigureJob]]:
    """The report's figures in report order, each with its caption. Each job gets only the
    records it draws (one protocol's; the box plots without convergence curves) to keep what
    is sent to a worker small. ``weight``: relative drawing time, longest first."""
    algs, scen, uavs = list(config.algorithms), list(config.scenarios), list(config.uav_counts)
    out: list[tuple[str, FigureJob]] = []
    flown_scenarios = [s for s in scen if any(r.scenario == s and r.flight for r in records)]
    mine = {p: [r for r in records if r.protocol == p] for p in config.protocols}
    lean = {p: [replace(r, convergence=()) for r in rs] for p, rs in mine.items()}
    for p in config.protocols:
        out.append((
            f"Convergence, {p} protocol (cf. paper Figures 6 and 13)",
            FigureJob(fig_dir / f"convergence-{p}.png", figures.convergence_figure,
                      (mine[p], p, scen, uavs, algs), weight=3.0),
        ))  # fmt: skip
        out.append((
            f"Path length, {p} protocol (cf. Figures 7, 10, 14, 17)",
            FigureJob(fig_dir / f"length-{p}.png", figures.length_boxplot_figure,
                      (lean[p], p, scen, uavs, algs)),
        ))  # fmt: skip
    for p in config.protocols if flown_scenarios else ():
        out.append((
            f"Flown path length with BINN avoidance, {p} protocol (cf. Figures 14, 17)",
            FigureJob(fig_dir / f"flown-length-{p}.png", figures.length_boxplot_figure,
                      (lean[p], p, flown_scenarios, uavs, algs), {"metric": "flown"}),
        ))  # fmt: skip
    if best:
        out.append((
            "Best paths of the paper's protocol (cf. Figures 5, 8, 11, 15)",
            FigureJob(fig_dir / "maps.png", figures.maps_figure,
                      (scenarios, uavs, algs, best, ref_paths), weight=2.0),
        ))  # fmt: skip
    return out


@contextmanager
def draw_figures(jobs: Sequence[FigureJob], *, processes: int) -> Iterator[None]:
    """Draw ``jobs`` while the body runs: with ``processes > 1`` on that many forked worker
    processes (heaviest first), otherwise in this process after the body. Raises the first
    drawing error after the body; on an interrupt the queued drawings are cancelled and the
    running ones finish.

    Forked rather than spawned: the children start with matplotlib and this package already
    imported (a spawned child would import them again, about a second each). They touch only
    matplotlib and their own output file, so the parent's other threads (tqdm's monitor, a
    closed Dask client's) do not matter to them."""
    n = min(processes, len(jobs))
    if n <= 1 or "fork" not in mp.get_all_start_methods():
        yield
        for job in jobs:
            draw_figure(job)
        return
    order = sorted(jobs, key=lambda j: -j.weight)
    pool = cf.ProcessPoolExecutor(n, mp_context=mp.get_context("fork"), initializer=ignore_sigint)
    ok = False
    try:
        futures = [pool.submit(draw_figure, job) for job in order]
        yield
        for fut in futures:
            fut.result()
        ok = True
    finally:
        pool.shutdown(wait=True, cancel_futures=not ok)


def identical_problem_notes(scenarios: dict[str, Any]) -> list[str]:
    """A note for each pair of scenarios whose global planning problems are the same: equal in
    everything the planner reads (the moving obstacles and the names aside)."""

    refs = list(scenarios)
    notes = []
    for i, a in enumerate(refs):
        for b in refs[i + 1 :]:
            if planning_problem(scenarios[a]) == planning_problem(scenarios[b]):
                notes.append(
                    f"{a} and {b} pose the same global planning problem: they differ only in "
                    "their moving obstacles, which the global planner does not see (they are "
                    "the local planner's job, as in the paper). Their planning results are "
                    "independent samples of one experiment, so their claims test the same "
                    "comparison twice."
                )
    return notes


def _with_run_minimum(
    refs: Sequence[ReferenceCost], records: Sequence[RunRecord]
) -> list[ReferenceCost]:
    """Best-known = the lowest of the stored reference costs and every run's cost."""
    out = []
    for r in refs:
        runs = [x for x in records if x.scenario == r.scenario and x.uavs == r.uavs]
        if runs:
            low = min(runs, key=lambda x: x.cost)
            if low.cost < r.best_known:
                r = ReferenceCost(
                    r.scenario, r.uavs, r.independent, r.feasible, low.cost,
                    f"run {low.run_id}", r.note,
                )  # fmt: skip
        out.append(r)
    return out


def _json_safe(obj: Any) -> Any:
    """NaN and infinities become ``null`` (JSON has no such numbers)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj
