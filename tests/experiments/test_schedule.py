"""Scheduling of `mission bench`: longest runs first, equal-budget runs released by their basis,
results independent of the order and of the number of workers, the shared reference of twin
scenarios, the task clocks, and figures drawn in parallel identical to serial ones."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from mission.experiments.grid import GridOptions
from mission.experiments.pipeline import build_report
from mission.experiments.reference import (
    ReferenceOptions,
    ReferenceTask,
    execute_reference,
    reference_tasks,
)
from mission.experiments.runner import (
    LocalBackend,
    TaskClock,
    Timed,
    execute_run,
    run_all,
    schedule_priority,
)
from mission.experiments.spec import REFERENCE_ALGORITHM, BenchConfig

CONFIG = BenchConfig(
    scenarios=("paper:static-2",),
    algorithms=("hho-pd", "pso"),
    runs=2,
    uav_counts=(1, 3),
    protocols=("iterations", "evaluations"),
    population=6,
    iterations=4,
)


def identity(run_id: str) -> tuple[str, int, str]:
    protocol, _, uavs, algorithm, _ = run_id.split("/")  # scenario "paper:x" has no "/"
    return protocol, int(uavs), algorithm


def deterministic(outcomes) -> list:
    """The records without their wall time (as text: NaN equals NaN there), and the map
    trajectories."""
    return [
        (repr(replace(o.record, wall_time_s=0.0)), [t.tobytes() for t in o.trajectories])
        for o in outcomes
    ]


def test_longest_first_and_budgets_released_by_their_basis() -> None:
    backend = LocalBackend(1)  # in this process, one run submitted at a time: the exact order
    try:
        executed = run_all(CONFIG, backend)
    finally:
        backend.close(cancel=False)
    order = [identity(r) for r in executed.submitted]
    assert len(order) == len(executed.outcomes) == 2 * 2 * 2 * 2
    sizes = [u for _, u, _ in order]
    assert sizes == sorted(sizes, reverse=True)  # every 3-UAV run before any 1-UAV run
    for uavs in (1, 3):
        mine = [(p, a) for p, u, a in order if u == uavs]
        basis = [i for i, x in enumerate(mine) if x == ("iterations", REFERENCE_ALGORITHM)]
        evals = [i for i, (p, _) in enumerate(mine) if p == "evaluations"]
        assert basis == [0, 1] and min(evals) > max(basis)
    assert set(executed.budgets) == {("paper:static-2", 1), ("paper:static-2", 3)}
    assert len(executed.clocks) == len(executed.outcomes)


def test_priority_orders_fleet_sizes_before_the_budget_basis() -> None:
    from mission.experiments.spec import evaluation_specs, iteration_specs

    specs = iteration_specs(CONFIG) + evaluation_specs(CONFIG, "paper:static-2", 1, 100)
    ranked = sorted(specs, key=schedule_priority, reverse=True)
    assert [s.uavs for s in ranked] == sorted((s.uavs for s in specs), reverse=True)
    top_1uav = next(s for s in ranked if s.uavs == 1)
    assert (top_1uav.protocol, top_1uav.algorithm) == ("iterations", REFERENCE_ALGORITHM)


def test_same_results_with_one_or_two_workers_and_in_any_order() -> None:
    one, two = LocalBackend(1), LocalBackend(2)
    try:
        a = run_all(CONFIG, one)
        b = run_all(CONFIG, two)
    finally:
        one.close(cancel=False)
        two.close(cancel=False)
    assert deterministic(a.outcomes) == deterministic(b.outcomes)
    assert a.budgets == b.budgets
    # the runs again, in reverse canonical order in this process (the scenario cache of a
    # warm worker must not carry anything from one run to the next)
    again = [execute_run(_spec_of(o.record, a.budgets)) for o in reversed(a.outcomes)]
    assert deterministic(reversed(again)) == deterministic(a.outcomes)
    # two workers: a window of runs is submitted ahead, so the order is longest first up to it;
    # the paper's-protocol runs are all queued at the start, so they go out largest fleet first
    # (when the equal-budget runs are released depends on timing: a 3-UAV one may go last)
    sizes = [identity(r)[1] for r in b.submitted]
    assert sizes[:4] == [3, 3, 3, 3]
    first_protocol = [identity(r)[1] for r in b.submitted if identity(r)[0] == "iterations"]
    assert first_protocol == sorted(first_protocol, reverse=True) and first_protocol[-1] == 1
    # one id per worker process (not per run); whether the second process got any of these
    # short runs depends on how fast it started (under load the first may take them all)
    worker_ids = {c.worker for c in b.clocks}
    assert 1 <= len(worker_ids) <= 2
    for c in b.clocks:
        assert c.wall_s > 0 and 0 < c.cpu_s <= c.wall_s + 0.05


def _spec_of(record, budgets):
    from mission.experiments.spec import RunSpec

    return RunSpec(
        protocol=record.protocol,
        scenario=record.scenario,
        uavs=record.uavs,
        algorithm=record.algorithm,
        run=record.run,
        seed=record.seed,
        population=CONFIG.population,
        iterations=CONFIG.iterations,
        budget_evaluations=record.budget_evaluations,
    )


def test_timed_measures_cpu_and_wait() -> None:
    result, clock = Timed(sum)(range(2_000_000))
    assert result == sum(range(2_000_000))
    assert isinstance(clock, TaskClock) and clock.cpu_s > 0 and clock.wall_s >= clock.cpu_s * 0.9
    assert np.isnan(clock.waited_s) or 0 <= clock.waited_s <= clock.wall_s + 1e-3


def test_twin_scenarios_share_one_reference_identical_to_their_own() -> None:
    options = ReferenceOptions(grid=GridOptions(cell=5.0), polish_evaluations=200)
    config = BenchConfig(
        scenarios=("paper:static-1", "paper:static-2", "paper:dynamic-1"),
        algorithms=("hho-pd",),
        runs=1,
        uav_counts=(1, 2),
        protocols=("iterations",),
    )
    tasks = reference_tasks(config, options)
    assert [(t.scenario, t.twins) for t in tasks] == [
        ("paper:static-1", ("paper:dynamic-1",)),
        ("paper:static-2", ()),
    ]
    shared = execute_reference(tasks[0])
    assert [(o.cost.scenario, o.cost.uavs) for o in shared] == [
        ("paper:static-1", 1),
        ("paper:static-1", 2),
        ("paper:dynamic-1", 1),
        ("paper:dynamic-1", 2),
    ]
    own = execute_reference(ReferenceTask("paper:dynamic-1", (1, 2), options))
    for mine, theirs in zip(shared[2:], own, strict=True):
        assert mine.cost == theirs.cost
        assert all(
            np.array_equal(x, y)
            for x, y in zip(mine.trajectories, theirs.trajectories, strict=True)
        )


def test_figures_drawn_in_parallel_equal_serial_ones(tmp_path: Path, report_dir: Path) -> None:
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    for d in (serial, parallel):
        shutil.copytree(report_dir / "raw", d / "raw")
    build_report(serial, jobs=1)
    build_report(parallel, jobs=2)
    assert (serial / "REPORT.md").read_bytes() == (parallel / "REPORT.md").read_bytes()
    names = sorted(p.name for p in (serial / "figures").iterdir())
    assert names == sorted(p.name for p in (parallel / "figures").iterdir()) and len(names) >= 5
    for n in names:
        assert (serial / "figures" / n).read_bytes() == (parallel / "figures" / n).read_bytes(), n
