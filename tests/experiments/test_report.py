"""The report built from stored raw data: structure, recomputation, and the claims table."""

from __future__ import annotations

import json

import pytest

from mission.cli import main
from mission.experiments.claims import PAPER_CLAIMS
from mission.experiments.report import TIMING_HEADING
from tests.experiments.report_check import check_report, parse_tables
from tests.experiments.synthetic import REPORT_SCENARIOS


def test_report_has_every_section_and_figure(report_dir) -> None:
    md = (report_dir / "REPORT.md").read_text()
    for heading in (
        "## The paper's claims against our measurements",
        "## Results per experiment",
        "## Rank-sum tests: HHO-PD against each other algorithm",
        "## Reference: best-known cost per experiment",
        "## Equal-evaluation budgets",
        "## Figures",
        "## Raw data",
        TIMING_HEADING,
    ):
        assert heading in md, heading
    tables = parse_tables(md)
    claims = tables[
        ("The paper's claims against our measurements", "Paper's protocol (equal iterations)", "")
    ][0]
    assert [r["#"] for r in claims] == [c.key for c in PAPER_CLAIMS]
    # SSA was not run, and static II not either: those claims say so instead of guessing
    by_key = {r["#"]: r for r in claims}
    assert by_key["3-ssa"]["verdict"] == "**not measured**"
    assert by_key["6"]["verdict"] == "**not measured**"
    assert by_key["1"]["verdict"] != "**not measured**"
    for name in (
        "convergence-iterations.png",
        "length-evaluations.png",
        "flown-length-iterations.png",
        "maps.png",
    ):
        assert (report_dir / "figures" / name).stat().st_size > 10_000
        assert f"(figures/{name})" in md
    refs = tables[("Reference: best-known cost per experiment", "", "")][0]
    assert {(r["scenario"], r["UAVs"]) for r in refs} == {
        (s, str(u)) for s in REPORT_SCENARIOS for u in (1, 6)
    }
    assert all(r["found by"] == "independent reference" for r in refs)
    assert "Total wall time **12.5 s**" in md
    flights = tables[
        (
            "Flights through the dynamic cases (BINN avoidance)",
            "Paper's protocol (equal iterations)",
            "",
        )
    ][0]
    assert {r["experiment"] for r in flights} == {
        "paper:dynamic-1, 1 UAV",
        "paper:dynamic-1, 6 UAVs",
    }
    assert all(r["collisions o/u/te/th"] == "4/0/0/0" and r["detour %"] == "+2.00" for r in flights)
    assert "Flown with BINN avoidance: 16 of 24 flights without any collision" in md


def test_report_numbers_recompute_from_raw_data(report_dir) -> None:
    checked = check_report(report_dir, ("iterations", "evaluations"))
    # 2 protocols x 4 experiments x 3 algorithms x 11 cells, 2 x (8 + 8 + 4) tests x 3 cells,
    # 2 x 6 flight rows x 3 cells
    assert checked == 2 * 4 * 3 * 11 + 2 * 20 * 3 + 2 * 6 * 3
    summary = json.loads((report_dir / "summary.json").read_text())
    assert set(summary) == {"deterministic", "timing"}
    assert "wall_time_mean_s" not in json.dumps(summary["deterministic"])


def test_gap_to_best_known_is_recomputable(report_dir) -> None:
    tables = parse_tables((report_dir / "REPORT.md").read_text())
    cost_table = tables[
        ("Results per experiment", "Paper's protocol (equal iterations)", "paper:static-1, 6 UAVs")
    ][0]
    for row in cost_table:
        best = float(row["cost best"])
        assert float(row["gap best %"]) == pytest.approx(100 * (best - 5.4) / 5.4, abs=0.006)


def test_report_only_rebuilds_identically(report_dir, capsys) -> None:
    before = (report_dir / "REPORT.md").read_text()
    (report_dir / "REPORT.md").unlink()
    assert main(["bench", "--out", str(report_dir), "--report-only"]) == 0
    assert (report_dir / "REPORT.md").read_text() == before
    assert "rebuilt" in capsys.readouterr().out


def test_report_only_without_raw_data_is_one_clear_error(tmp_path, capsys) -> None:
    assert main(["bench", "--out", str(tmp_path / "nothing"), "--report-only"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mission: error:") and "bench.json" in err and "Traceback" not in err
