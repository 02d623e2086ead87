"""An independent check that a bench report's numbers recompute from its raw files.

Reads ``raw/runs.csv`` with the csv module and recomputes every statistic with numpy and scipy
directly (not through ``mission.experiments``), then compares with the cells of REPORT.md.
"""

from __future__ import annotations

import csv
import math
import re
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats as sps

REL = 1e-5  # the report prints 6 significant digits


def parse_tables(markdown: str) -> dict[tuple[str, ...], list[list[dict[str, str]]]]:
    """Tables by the headings above them (levels 2 to 4): ``{(h2, h3, h4): [table, ...]}``,
    each table a list of rows ``{column: cell}``."""
    heads = ["", "", ""]
    tables: dict[tuple[str, ...], list[list[dict[str, str]]]] = defaultdict(list)
    lines = markdown.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        m = re.match(r"^(#{2,4}) (.*)$", line)
        if m:
            level = len(m.group(1)) - 2
            heads[level] = m.group(2)
            for j in range(level + 1, 3):
                heads[j] = ""
        elif line.startswith("| ") and i + 1 < len(lines) and lines[i + 1].startswith("|---"):
            header = _cells(line)
            rows = []
            i += 2
            while i < len(lines) and lines[i].startswith("| "):
                rows.append(dict(zip(header, _cells(lines[i]), strict=True)))
                i += 1
            tables[tuple(heads)].append(rows)
            continue
        i += 1
    return dict(tables)


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split(" | ")]


def read_runs(raw: Path) -> dict[tuple[str, str, int, str], list[dict[str, str]]]:
    """Rows of runs.csv by group; a flown run also carries its flights.csv cells, prefixed
    ``flight_``."""
    with (raw / "runs.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    with (raw / "flights.csv").open(newline="") as f:
        flights = {r["run_id"]: r for r in csv.DictReader(f)}
    groups: dict[tuple[str, str, int, str], list[dict[str, str]]] = defaultdict(list)
    for r in rows:
        for k, v in flights.get(r["run_id"], {}).items():
            r[f"flight_{k}"] = v
        groups[(r["protocol"], r["scenario"], int(r["uavs"]), r["algorithm"])].append(r)
    return groups


def close(cell: str, value: float) -> bool:
    if cell == "n/a":
        return math.isnan(value)
    return math.isclose(float(cell), value, rel_tol=REL, abs_tol=1e-12)


def close_pct(cell: str, value: float) -> bool:
    return abs(float(cell) - value) <= 0.005 + 1e-9


def holm(p: list[float]) -> list[float]:
    m = len(p)
    order = sorted(range(m), key=lambda i: p[i])
    out = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, (m - rank) * p[i])
        out[i] = min(running, 1.0)
    return out


def check_report(out: Path, protocols: tuple[str, ...]) -> int:
    """Assert that every results table, test table and claim cell of ``out/REPORT.md``
    recomputes from ``out/raw/runs.csv``. Returns the number of cells checked."""
    md = (out / "REPORT.md").read_text()
    tables = parse_tables(md)
    groups = read_runs(out / "raw")
    titles = {
        "iterations": "Paper's protocol (equal iterations)",
        "evaluations": "Equal evaluation budgets",
    }
    checked = 0
    for p in protocols:
        for (proto, scenario, uavs, alg), rows in groups.items():
            if proto != p:
                continue
            title = f"{scenario}, {uavs} UAV{'s' if uavs > 1 else ''}"
            cost_table, length_table = tables[("Results per experiment", titles[p], title)]
            crow = next(r for r in cost_table if r["algorithm"] == alg)
            lrow = next(r for r in length_table if r["algorithm"] == alg)
            cost = np.array([float(r["cost"]) for r in rows])
            length = np.array([float(r["mean_length"]) for r in rows])
            assert int(crow["runs"]) == len(rows)
            assert float(crow["feasible %"]) == round(
                100 * np.mean([r["feasible"] == "1" for r in rows]), 1
            )
            for name, values, row in (("cost", cost, crow), ("length", length, lrow)):
                expect = {
                    "best": values.min(),
                    "mean": values.mean(),
                    "median": np.median(values),
                    "std": values.std(ddof=1) if len(values) > 1 else math.nan,
                    "worst": values.max(),
                }
                for k, v in expect.items():
                    assert close(row[f"{name} {k}"], v), (
                        p,
                        scenario,
                        uavs,
                        alg,
                        name,
                        k,
                        row[f"{name} {k}"],
                        v,
                    )
                    checked += 1
            assert close(
                crow["evaluations"], float(np.median([int(r["evaluations"]) for r in rows]))
            )
            checked += 1

        # rank-sum tests with Holm within (protocol, metric)
        test_rows = tables[("Rank-sum tests: HHO-PD against each other algorithm", titles[p], "")][
            0
        ]
        for metric, column in (
            ("cost", "cost"),
            ("length", "mean_length"),
            ("flown", "flight_flown_length"),
        ):
            fam = [r for r in test_rows if r["metric"] == metric]
            raw_p = []
            for r in fam:
                a = np.array(
                    [float(x[column]) for x in groups[(p, r["scenario"], int(r["UAVs"]), "hho-pd")]]
                )
                b = np.array(
                    [float(x[column]) for x in groups[(p, r["scenario"], int(r["UAVs"]), r["vs"])]]
                )
                assert close_pct(r["Δ mean %"], 100 * (a.mean() / b.mean() - 1))
                pv = (
                    1.0
                    if np.ptp(np.concatenate([a, b])) == 0
                    else sps.mannwhitneyu(a, b, alternative="two-sided").pvalue
                )
                raw_p.append(float(pv))
                assert _p_close(r["p"], pv), (r, pv)
                checked += 2
            for r, pa in zip(fam, holm(raw_p), strict=True):
                assert _p_close(r["p (Holm)"], pa), (r, pa)
                checked += 1

        # flights: counts, collision-free rate and flown lengths
        flight_rows = tables.get(
            ("Flights through the dynamic cases (BINN avoidance)", titles[p], "")
        )
        for r in flight_rows[0] if flight_rows else []:
            scenario, rest = r["experiment"].split(", ")
            runs = groups[(p, scenario, int(rest.split()[0]), r["algorithm"])]
            flown = [x for x in runs if "flight_flown_length" in x]
            assert int(r["flights"]) == len(flown)
            free = np.mean([x["flight_collisions"] == "0" for x in flown])
            assert float(r["collision-free %"]) == round(100 * free, 1)
            assert close(r["flown mean"], np.mean([float(x["flight_flown_length"]) for x in flown]))
            checked += 3
    return checked


def _p_close(cell: str, p: float) -> bool:
    if cell.startswith("<"):
        return p < float(cell[1:])
    return math.isclose(float(cell), p, rel_tol=5e-3)
