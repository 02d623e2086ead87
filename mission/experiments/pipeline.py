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

import json
import math
import os
import platform
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict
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
    reference_tasks,
)
from mission.experiments.report import ReferenceCost, ReportInputs, Timing, render, summary_data
from mission.experiments.runner import Backend, RunOutcome, best_paths, run_all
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
) -> ReportInputs:
    """Run every benchmark run (and the reference, unless ``reference`` is ``None``) on
    ``backend``, store the raw data under ``out/raw`` and build the report from them. Closes
    ``backend``. Returns the report's inputs.

    The reference tasks are queued first, so they run alongside the benchmark's runs.
    """
    for ref in config.scenarios:
        load_scenario(ref)  # a bad scenario fails before any work is done
    started = datetime.now(UTC).isoformat(timespec="seconds")
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    cancel = True
    ref_futures: list[Any] = []
    try:
        if reference is not None:
            ref_futures = [
                backend.submit(execute_reference, task)
                for task in reference_tasks(config, reference)
            ]
        outcomes, budgets, phase_end = run_all(config, backend, progress=progress)
        phases = {f"{p} protocol done at": s for p, s in phase_end.items()}
        refs: list[ReferenceOutcome] = [r for fut in ref_futures for r in fut.result()]
        if reference is not None:
            phases["reference done at"] = time.perf_counter() - t0
        cancel = False
    finally:
        if cancel:
            for fut in ref_futures:
                fut.cancel()
        backend.close(cancel=cancel)
    total = time.perf_counter() - t0
    timing = Timing(
        total_s=total,
        phases_s=phases,
        executor=backend.name,
        cpu_count=os.cpu_count() or 1,
        load_before=load_before,
        load_after=os.getloadavg()[0],
        started=started,
        platform=f"{platform.system()} {platform.machine()}, Python {platform.python_version()}",
    )
    write_raw(out, config, command, outcomes, budgets, best_paths(outcomes), refs, timing)
    return build_report(out)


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


def build_report(out: Path) -> ReportInputs:
    """Recompute every statistic from ``out/raw``, draw the figures, and write REPORT.md and
    summary.json. Raises ``ValueError`` naming the file when the raw data are missing or
    malformed."""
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

    groups = group_stats(records)
    comparisons = compare(records)
    claims = {p: evaluate_claims(comparisons, p) for p in config.protocols}
    separations = {ref: s.uavs.separation for ref, s in scenarios.items()}
    safety = {p: evaluate_safety(records, p, separations) for p in config.protocols}

    fig_dir = out / FIGURES_DIR
    fig_dir.mkdir(parents=True, exist_ok=True)
    fig_list: list[tuple[str, str]] = []
    algs, scen, uavs = list(config.algorithms), list(config.scenarios), list(config.uav_counts)
    for p in config.protocols:
        name = f"convergence-{p}.png"
        with atomic_write(fig_dir / name, "wb") as f:
            figures.convergence_figure(records, p, scen, uavs, algs, f)
        fig_list.append(
            (f"Convergence, {p} protocol (cf. paper Figures 6 and 13)", f"{FIGURES_DIR}/{name}")
        )
        name = f"length-{p}.png"
        with atomic_write(fig_dir / name, "wb") as f:
            figures.length_boxplot_figure(records, p, scen, uavs, algs, f)
        fig_list.append(
            (f"Path length, {p} protocol (cf. Figures 7, 10, 14, 17)", f"{FIGURES_DIR}/{name}")
        )
    flown_scenarios = [s for s in scen if any(r.scenario == s and r.flight for r in records)]
    for p in config.protocols if flown_scenarios else ():
        name = f"flown-length-{p}.png"
        with atomic_write(fig_dir / name, "wb") as f:
            figures.length_boxplot_figure(
                records, p, flown_scenarios, uavs, algs, f, metric="flown"
            )
        fig_list.append(
            (
                f"Flown path length with BINN avoidance, {p} protocol (cf. Figures 14, 17)",
                f"{FIGURES_DIR}/{name}",
            )
        )
    if best:
        with atomic_write(fig_dir / "maps.png", "wb") as f:
            figures.maps_figure(scenarios, uavs, algs, best, ref_paths, f)
        fig_list.append(
            (
                "Best paths of the paper's protocol (cf. Figures 5, 8, 11, 15)",
                f"{FIGURES_DIR}/maps.png",
            )
        )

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


def identical_problem_notes(scenarios: dict[str, Any]) -> list[str]:
    """A note for each pair of scenarios whose global planning problems are the same: equal in
    everything the planner reads (the moving obstacles and the names aside)."""

    def problem(s: Any) -> dict:
        d = s.to_dict()
        for key in ("name", "description", "obstacles"):
            d.pop(key, None)
        return d

    refs = list(scenarios)
    notes = []
    for i, a in enumerate(refs):
        for b in refs[i + 1 :]:
            if problem(scenarios[a]) == problem(scenarios[b]):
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
