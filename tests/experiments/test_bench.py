"""`mission bench` end to end with the real planner at a small budget: the report's structure,
its numbers recomputed from the raw data, the equal-evaluation budgets, determinism across
executors (1 process, 2 processes, a Dask LocalCluster), bad input and clean interruption."""

from __future__ import annotations

import csv
import json
import os
import select
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission.cli import main
from mission.experiments.flights import flights_available
from mission.experiments.pipeline import run_bench
from mission.experiments.report import TIMING_HEADING
from mission.experiments.runner import DaskBackend
from mission.experiments.spec import BenchConfig, derive_seed
from tests.experiments.report_check import check_report, parse_tables

ROOT = Path(__file__).resolve().parents[2]
SMALL = [
    "bench",
    "--scenarios=paper:static-1,paper:dynamic-2",
    "--runs=3",
    "--uavs=1,6",
    "--population=8",
    "--iterations=6",
    "--no-progress",
]
TINY = [
    "bench",
    "--scenarios=paper:static-2",
    "--algorithms=hho-pd,pso",
    "--runs=3",
    "--uavs=1,2",
    "--population=6",
    "--iterations=5",
    "--no-reference",
    "--no-progress",
]


def processes_mentioning(text: str) -> list[int]:
    """Pids of the live processes whose command line contains ``text`` (Linux /proc)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if text in cmdline:
                pids.append(int(entry.name))
    return pids


def body(report: Path) -> str:
    """REPORT.md without the machine-dependent timing section."""
    text = report.read_text()
    return text[: text.index(TIMING_HEADING)]


def deterministic_runs(raw: Path) -> list[dict[str, str]]:
    with (raw / "runs.csv").open(newline="") as f:
        return [{k: v for k, v in r.items() if k != "wall_time_s"} for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bench")
    args = [*SMALL, f"--out={out}", "--jobs=2", "--reference-cell=5", "--reference-polish=300"]
    assert main(args) == 0
    return out


def test_small_pipeline_writes_a_complete_report(small: Path) -> None:
    md = (small / "REPORT.md").read_text()
    tables = parse_tables(md)
    claims = tables[
        ("The paper's claims against our measurements", "Paper's protocol (equal iterations)", "")
    ][0]
    keys = {r["#"]: r for r in claims}
    # static I and dynamic II were run with 1 and 6 UAVs: their claims are measured
    for key in ("1", "2", "3-pso", "5", "8", "10", "12", "14-pso", "14-ssa"):
        assert keys[key]["verdict"] != "**not measured**", key
        assert "%" in keys[key]["our measurement: Δ mean % [95 % CI]"]
    assert keys["7"]["verdict"] == "**not measured**"  # dynamic I was not run
    if flights_available():  # the BINN flight simulation flew every dynamic II plan
        assert keys["10f"]["verdict"] != "**not measured**"
        flights = tables[
            (
                "Flights through the dynamic cases (BINN avoidance)",
                "Paper's protocol (equal iterations)",
                "",
            )
        ][0]
        assert len(flights) == 8 and all(int(r["flights"]) == 3 for r in flights)
        assert "Flown with BINN avoidance" in md
    for f in (
        "runs.csv",
        "uavs.csv",
        "convergence.jsonl.gz",
        "best_paths.json",
        "references.json",
        "bench.json",
    ):
        assert (small / "raw" / f).stat().st_size > 0
    for f in (
        "convergence-iterations.png",
        "convergence-evaluations.png",
        "length-iterations.png",
        "maps.png",
    ):
        assert (small / "figures" / f).stat().st_size > 5_000
    refs = tables[("Reference: best-known cost per experiment", "", "")][0]
    assert len(refs) == 4 and all(r["feasible"] == "yes" for r in refs)
    for r in refs:  # best-known is the lower of the reference and every run
        assert float(r["best-known"]) <= float(r["independent reference"])


def test_small_pipeline_measures_its_use_of_the_machine(small: Path) -> None:
    timing = json.loads((small / "raw" / "bench.json").read_text())["timing"]
    runs = 2 * 2 * 4 * 3 * 2  # scenarios x fleets x algorithms x runs x protocols
    assert timing["slots"] == 2 and timing["tasks"] == runs + 2  # + one reference per scenario
    assert 0 < timing["task_cpu_s"] <= timing["task_wall_s"] + 0.5
    assert timing["cpu_s"] > 0 and timing["task_wall_s"] <= 2 * timing["total_s"] + 0.5
    summary = json.loads((small / "summary.json").read_text())["timing"]
    assert 0 < summary["utilisation"] <= 1.05 and 0 < summary["occupancy"] <= 1.05
    assert "utilisation CPU / (wall x slots) = " in body_and_timing(small / "REPORT.md")[1]


def body_and_timing(report: Path) -> tuple[str, str]:
    text = report.read_text()
    i = text.index(TIMING_HEADING)
    return text[:i], text[i:]


def test_small_pipeline_numbers_recompute_from_raw_data(small: Path) -> None:
    # 2 protocols x 4 experiments x 4 algorithms x (10 summary + 1) cells, and 2 x 24 tests x 3;
    # flown (dynamic II, 2 fleets): 2 x 6 flown-length tests x 3 and 2 x 8 flight rows x 3
    expected = 2 * 4 * 4 * 11 + 2 * 24 * 3
    if flights_available():
        expected += 2 * 6 * 3 + 2 * 8 * 3
    assert check_report(small, ("iterations", "evaluations")) == expected


def test_runs_use_derived_seeds_and_equal_budgets(small: Path) -> None:
    with (small / "raw" / "runs.csv").open(newline="") as f:
        runs = list(csv.DictReader(f))
    assert len(runs) == 2 * 2 * 4 * 3 * 2  # scenarios x fleets x algorithms x runs x protocols
    for r in runs:
        assert int(r["seed"]) == derive_seed(
            r["scenario"], r["algorithm"], int(r["uavs"]), r["protocol"], int(r["run"])
        )
    for scenario in ("paper:static-1", "paper:dynamic-2"):
        for uavs in ("1", "6"):
            basis = [
                int(r["evaluations"])
                for r in runs
                if (r["protocol"], r["scenario"], r["uavs"], r["algorithm"])
                == ("iterations", scenario, uavs, "hho-pd")
            ]
            budget = statistics.median_low(basis)
            equal = [
                r
                for r in runs
                if (r["protocol"], r["scenario"], r["uavs"]) == ("evaluations", scenario, uavs)
            ]
            assert len(equal) == 12
            for r in equal:
                assert int(r["budget_evaluations"]) == budget
                # each UAV gets ceil(budget / N) and stops at the first iteration reaching it
                # (HHO evaluates at most 3 N per iteration)
                n = int(uavs)
                assert budget <= int(r["evaluations"]) < budget + n * (1 + 3 * 8)


def test_same_seeds_same_report_inline_processes_and_dask(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")  # the `dask` extra; installed by `.[test]`
    one, two, dask = tmp_path / "one", tmp_path / "two", tmp_path / "dask"
    assert main([*TINY, f"--out={one}", "--jobs=1"]) == 0
    assert main([*TINY, f"--out={two}", "--jobs=2"]) == 0
    config = BenchConfig(
        scenarios=("paper:static-2",),
        algorithms=("hho-pd", "pso"),
        runs=3,
        uav_counts=(1, 2),
        protocols=("iterations", "evaluations"),
        population=6,
        iterations=5,
        fly=flights_available(),
    )
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster, timeout=30) as client,
    ):
        command = (one / "raw" / "bench.json").read_text().split('"command": "')[1].split('"')[0]
        run_bench(config, dask, DaskBackend(client=client), command=command)
    assert body(one / "REPORT.md") == body(two / "REPORT.md") == body(dask / "REPORT.md")
    assert (
        deterministic_runs(one / "raw")
        == deterministic_runs(two / "raw")
        == deterministic_runs(dask / "raw")
    )
    for name in ("uavs.csv", "convergence.jsonl.gz"):
        assert (
            (one / "raw" / name).read_bytes()
            == (two / "raw" / name).read_bytes()
            == (dask / "raw" / name).read_bytes()
        )
    assert "executor dask: inproc://" in (dask / "REPORT.md").read_text()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--algorithms=hho-pd,foo"], "--algorithms: unknown foo"),
        (["--algorithms=hho,pso"], "must include 'hho-pd'"),
        (["--uavs=1,x"], "--uavs: expected comma-separated integers"),
        (["--runs=0"], "runs: must be at least 1"),
        (["--scenarios=no/such.toml"], "no such scenario file"),
        (["--jobs=0"], "--jobs: must be at least 1"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    assert main([*TINY, f"--out={tmp_path / 'out'}", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mission: error:") and message in err and "\n" not in err
    assert not (tmp_path / "out" / "REPORT.md").exists()


def test_unreachable_dask_scheduler_is_a_clear_error(tmp_path: Path, capsys) -> None:
    pytest.importorskip("distributed")
    args = [*TINY, f"--out={tmp_path}", "--dask=tcp://127.0.0.1:9", "--dask-timeout=2"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "cannot connect to the Dask scheduler at tcp://127.0.0.1:9" in err


def test_sigterm_stops_workers_and_keeps_the_previous_report(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "REPORT.md").write_text("previous report\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    args = [*TINY[:-1], "--runs=400", "--jobs=2", f"--out={out}"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission", *args], cwd=ROOT, env=env, stderr=subprocess.PIPE
    )
    try:
        deadline = time.monotonic() + 60
        progress = b""
        while time.monotonic() < deadline and b"/3200 [" not in progress:
            ready, _, _ = select.select([proc.stderr], [], [], 1.0)
            if ready:
                progress += os.read(proc.stderr.fileno(), 4096)
        assert b"/3200 [" in progress, f"the benchmark never started: {progress[-300:]!r}"
        time.sleep(0.5)  # let the workers get busy
        proc.send_signal(signal.SIGTERM)
        _, err_bytes = proc.communicate(timeout=30)
        err = err_bytes.decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    assert proc.returncode == 143
    assert "mission: terminated" in err and "Traceback" not in err
    # the forked workers carry the parent's command line: none may be left running
    assert not [pid for pid in processes_mentioning(f"--out={out}") if pid != os.getpid()]
    assert (out / "REPORT.md").read_text() == "previous report\n"
    assert not (out / "raw" / "runs.csv").exists()
