"""Shared fixtures: a report built from synthetic raw data."""

from __future__ import annotations

import numpy as np
import pytest

from mission.experiments.pipeline import build_report, write_raw
from mission.experiments.reference import NOTE, ReferenceOutcome
from mission.experiments.report import ReferenceCost, Timing
from mission.experiments.runner import RunOutcome, best_paths
from mission.experiments.spec import BenchConfig
from tests.experiments.synthetic import REPORT_ALGORITHMS, REPORT_SCENARIOS, synthetic_records


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    recs = []
    for p in ("iterations", "evaluations"):
        for i, sc in enumerate(REPORT_SCENARIOS):
            for u in (1, 6):
                recs += synthetic_records(
                    {"hho-pd": 0.98, "hho": 1.0, "pso": 1.03},
                    scenario=sc,
                    uavs=u,
                    protocol=p,
                    runs=12,
                    seed=10 * i + u,
                )
    line = np.linspace([10.0, 50.0, 5.57], [130.0, 10.0, 6.38], 30)
    outcomes = [
        RunOutcome(r, tuple(line + np.array([0.0, k, 0.0]) for k in range(r.uavs))) for r in recs
    ]
    config = BenchConfig(
        scenarios=REPORT_SCENARIOS,
        algorithms=REPORT_ALGORITHMS,
        runs=12,
        uav_counts=(1, 6),
        protocols=("iterations", "evaluations"),
    )
    refs = [
        ReferenceOutcome(
            ReferenceCost(s, u, 0.9 * u, True, 0.9 * u, "independent reference", NOTE), (line,) * u
        )
        for s in REPORT_SCENARIOS
        for u in (1, 6)
    ]
    timing = Timing(12.5, {"runs": 12.0}, "inline (1 process)", 2, 0.5, 1.5, "2026-01-01", "test")
    budgets = {(s, u): 305 for s in REPORT_SCENARIOS for u in (1, 6)}
    write_raw(
        out,
        config,
        "mission bench (synthetic)",
        outcomes,
        budgets,
        best_paths(outcomes),
        refs,
        timing,
    )
    build_report(out)
    return out
