"""The benchmark report as Markdown, and its machine-readable twin, from computed statistics.

Pure: takes the statistics (see :mod:`mission.experiments.stats`) and returns text or plain
data. Numbers are written with 6 significant digits (percentages with 2 decimals), so a reader
can recompute any cell from the raw files. Everything that depends on the machine's speed (wall
times, load) sits in the section headed :data:`TIMING_HEADING`; all other sections are the same
for the same seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field

from mission.experiments.claims import ClaimResult, SafetyResult, format_p
from mission.experiments.flights import COLLISION_KINDS
from mission.experiments.spec import REFERENCE_ALGORITHM, BenchConfig
from mission.experiments.stats import Comparison, FlightStats, GroupStats, Summary, gap_pct

TIMING_HEADING = "## Machine and wall time"
PROTOCOL_TITLES = {
    "iterations": "Paper's protocol (equal iterations)",
    "evaluations": "Equal evaluation budgets",
}


@dataclass(frozen=True)
class ReferenceCost:
    """The best-known cost of one experiment (scenario, UAV count).

    ``independent``: the cost found by the independent method (grid search + local refinement,
    see :mod:`mission.experiments.reference`); ``feasible``: whether that plan meets every
    constraint; ``best_known``: the lowest of ``independent`` and of every benchmark run's cost;
    ``found_by``: which of them it is; ``note``: how the reference was found.
    """

    scenario: str
    uavs: int
    independent: float
    feasible: bool
    best_known: float
    found_by: str
    note: str = ""


@dataclass(frozen=True)
class Timing:
    """How long the benchmark took and on what: seconds of wall time per phase, the executor
    ("processes: 2" or "dask: tcp://..."), and the 1-minute load average before and after.

    How well it used the machine (``None`` in reports from before these were measured):
    ``slots`` tasks could run at once; ``cpu_s`` is the CPU time (user + system, s) of the
    whole execution, this process and its workers; ``tasks`` tasks (runs and references) ran
    for ``task_wall_s`` seconds in total, of which ``task_cpu_s`` on a CPU and
    ``task_waited_s`` waiting for one (run-queue delay, Linux; taken by other processes);
    ``reference_cpu_s`` of the tasks' CPU time went to the reference."""

    total_s: float
    phases_s: dict[str, float]
    executor: str
    cpu_count: int
    load_before: float
    load_after: float
    started: str
    platform: str
    slots: int | None = None
    cpu_s: float | None = None
    tasks: int | None = None
    task_wall_s: float | None = None
    task_cpu_s: float | None = None
    task_waited_s: float | None = None
    reference_cpu_s: float | None = None

    @property
    def utilisation(self) -> float | None:
        """``cpu_s / (total_s * slots)``: the share of the slots' time spent computing."""
        if self.cpu_s is None or not self.slots or self.total_s <= 0:
            return None
        return self.cpu_s / (self.total_s * self.slots)

    @property
    def occupancy(self) -> float | None:
        """``task_wall_s / (total_s * slots)``: the share of the slots' time a task was
        assigned to them (running or waiting for a CPU); 1 - occupancy is idle scheduling."""
        if self.task_wall_s is None or not self.slots or self.total_s <= 0:
            return None
        return self.task_wall_s / (self.total_s * self.slots)

    def usage_text(self) -> str:
        """One sentence on CPU use, or "" when not measured."""
        if self.utilisation is None or self.occupancy is None:
            return ""
        text = (
            f"CPU time {self.cpu_s:.1f} s on {self.slots} slot(s): utilisation "
            f"CPU / (wall x slots) = {100 * self.utilisation:.1f} %; {self.tasks} task(s) "
            f"occupied the slots {100 * self.occupancy:.1f} % of the wall time"
        )
        if self.task_waited_s is not None and math.isfinite(self.task_waited_s):
            share = self.task_waited_s / self.task_wall_s if self.task_wall_s else 0.0
            text += (
                f" and spent {100 * share:.1f} % of their {self.task_wall_s:.1f} s waiting "
                "for a CPU (busy with other processes)"
            )
        return text + "."


@dataclass(frozen=True)
class ReportInputs:
    config: BenchConfig
    command: str
    groups: Sequence[GroupStats]
    comparisons: Sequence[Comparison]
    claims: dict[str, list[ClaimResult]]
    safety: dict[str, SafetyResult]
    budgets: dict[tuple[str, int], int]
    references: Sequence[ReferenceCost]
    figures: Sequence[tuple[str, str]]
    timing: Timing
    raw_files: Sequence[str]
    extra_sections: Sequence[str] = field(default_factory=tuple)
    notes: Sequence[str] = field(default_factory=tuple)
    flights: Sequence[FlightStats] = field(default_factory=tuple)


def fmt(x: float) -> str:
    """6 significant digits; ``n/a`` for ``nan``."""
    return "n/a" if math.isnan(x) else f"{x:.6g}"


def pct(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:+.2f}"


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def experiment_title(scenario: str, uavs: int) -> str:
    return f"{scenario}, {uavs} UAV{'s' if uavs > 1 else ''}"


def render(inp: ReportInputs) -> str:
    c = inp.config
    protocols = [p for p in ("iterations", "evaluations") if p in c.protocols]
    pop = c.population if c.population is not None else "scenario's (30)"
    its = c.iterations if c.iterations is not None else "scenario's (200)"
    out = [
        "# BINN-HHO (Sensors 2022) section 6: our reproduction",
        "",
        f"Produced by `{inp.command}`.",
        "",
        f"Scenarios: {', '.join(c.scenarios)}; algorithms: {', '.join(c.algorithms)}; "
        f"{c.runs} runs per algorithm, experiment and protocol; fleets of "
        f"{', '.join(map(str, c.uav_counts))} UAV(s); population {pop}, iterations {its}; "
        f"base seed {c.base_seed}. Every run's seed is derived from its identity "
        "(SHA-256 of base seed, scenario, algorithm, UAVs, protocol, run index).",
        "",
        "Differences are `100 (mean HHO-PD / mean other - 1)` %: negative means HHO-PD is "
        "lower (better). Intervals are 95 % percentile-bootstrap intervals; p-values are "
        "two-sided Wilcoxon rank-sum (Mann-Whitney U) tests, Holm-adjusted within each "
        "protocol and metric. How it all works: `docs/experiments.md`.",
        "",
    ]
    out += _findings_section(inp, protocols)
    out += _glance_section(inp, protocols)
    for note in inp.notes:
        out += [f"> {note}", ""]
    out += _claims_section(inp, protocols)
    out += _results_section(inp, protocols)
    out += _flights_section(inp, protocols)
    out += _tests_section(inp, protocols)
    out += _reference_section(inp)
    if "evaluations" in protocols:
        out += _budget_section(inp)
    for extra in inp.extra_sections:
        out += [extra.rstrip(), ""]
    out += _figures_section(inp)
    out += _raw_section(inp)
    out += _timing_section(inp)
    return "\n".join(out).rstrip() + "\n"


def _findings_section(inp: ReportInputs, protocols: list[str]) -> list[str]:
    """Counted facts: claim verdicts, which algorithm has the lowest mean cost and path, and
    HHO-PD's significant wins and losses against each opponent (Holm-adjusted, alpha 0.05)."""
    out = ["## Findings", ""]
    algorithms = list(inp.config.algorithms)
    for p in protocols:
        results = inp.claims.get(p, [])
        measured = [r for r in results if r.verdict != "not measured"]
        counts: dict[str, int] = {}
        for r in measured:
            counts[_verdict_kind(r.verdict)] = counts.get(_verdict_kind(r.verdict), 0) + 1
        lines = [
            f"- Claims: {len(measured)} of {len(results)} measured; "
            + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))
            + "."
        ]
        for metric, label in (("cost", "mean cost"), ("length", "mean path length")):
            wins = {a: 0 for a in algorithms}
            blocks: dict[tuple[str, int], list[GroupStats]] = {}
            for g in inp.groups:
                if g.protocol == p:
                    blocks.setdefault((g.scenario, g.uavs), []).append(g)
            for gs in blocks.values():
                best = min(gs, key=lambda g: g.cost.mean if metric == "cost" else g.length.mean)
                wins[best.algorithm] += 1
            lines.append(
                f"- Lowest {label} in the {len(blocks)} experiments: "
                + ", ".join(f"{a.upper()} {n}" for a, n in wins.items())
                + "."
            )
        for metric in ("cost", "length", "flown"):
            comps = [c for c in inp.comparisons if c.protocol == p and c.metric == metric]
            if not comps:
                continue
            parts = []
            for opp in algorithms[1:] if algorithms[0] == "hho-pd" else algorithms:
                cs = [c for c in comps if c.opponent == opp]
                if not cs:
                    continue
                better = sum(c.p_adjusted < 0.05 and c.diff_pct < 0 for c in cs)
                worse = sum(c.p_adjusted < 0.05 and c.diff_pct > 0 for c in cs)
                parts.append(f"vs {opp.upper()} better in {better}, worse in {worse} of {len(cs)}")
            what = {"cost": "cost", "length": "planned path length", "flown": "flown path length"}
            lines.append(f"- HHO-PD, {what[metric]}, significant: " + "; ".join(parts) + ".")
        out += [f"### {PROTOCOL_TITLES[p]}", "", *lines, ""]
    return out


def _glance_section(inp: ReportInputs, protocols: list[str]) -> list[str]:
    """Per protocol: each algorithm's mean cost as a gap to the best-known cost, and its mean
    path length, one row per experiment; the best of each row in bold."""
    best_known = _best_known(inp)
    algorithms = list(inp.config.algorithms)
    out = ["## At a glance", ""]
    for p in protocols:
        rows_gap, rows_len = [], []
        blocks: dict[tuple[str, int], dict[str, GroupStats]] = {}
        for g in inp.groups:
            if g.protocol == p:
                blocks.setdefault((g.scenario, g.uavs), {})[g.algorithm] = g
        for (scenario, uavs), by_alg in blocks.items():
            ref = best_known.get((scenario, uavs), math.nan)
            gaps = [
                gap_pct(by_alg[a].cost.mean, ref) if a in by_alg else math.nan for a in algorithms
            ]
            lens = [by_alg[a].length.mean if a in by_alg else math.nan for a in algorithms]
            title = experiment_title(scenario, uavs)
            rows_gap.append([title, *_bold_lowest(gaps, pct)])
            rows_len.append([title, *_bold_lowest(lens, fmt)])
        out += [
            f"### {PROTOCOL_TITLES[p]}",
            "",
            "Mean cost above the best-known cost, in percent (lower is better; best in bold):",
            "",
            table(["experiment", *algorithms], rows_gap),
            "",
            "Mean path length (km; best in bold):",
            "",
            table(["experiment", *algorithms], rows_len),
            "",
        ]
    return out


def _bold_lowest(values: Sequence[float], show) -> list[str]:
    finite = [v for v in values if not math.isnan(v)]
    low = min(finite) if finite else math.nan
    return [f"**{show(v)}**" if v == low else show(v) for v in values]


def _claims_section(inp: ReportInputs, protocols: list[str]) -> list[str]:
    out = ["## The paper's claims against our measurements", ""]
    for p in protocols:
        results = inp.claims.get(p, [])
        out += [f"### {PROTOCOL_TITLES[p]}", ""]
        counts: dict[str, int] = {}
        for r in results:
            kind = _verdict_kind(r.verdict)
            counts[kind] = counts.get(kind, 0) + 1
        if counts:
            out += [
                "Verdicts: " + "; ".join(f"{k}: {v}" for k, v in sorted(counts.items())) + ".",
                "",
            ]
        rows = [
            [
                r.claim.key,
                r.claim.section,
                r.claim.statement,
                _claimed_text(r.claim.claimed),
                r.measured,
                r.p_text or "n/a",
                f"**{r.verdict}**",
            ]
            for r in results
        ]
        out += [
            table(
                [
                    "#",
                    "section",
                    "paper's claim",
                    "claimed Δ %",
                    "our measurement: Δ mean % [95 % CI]",
                    "p (Holm)",
                    "verdict",
                ],
                rows,
            ),
            "",
        ]
        s = inp.safety.get(p)
        if s is not None:
            sep = "n/a" if math.isnan(s.min_separation) else fmt(s.min_separation)
            req = "n/a" if s.required_separation is None else fmt(s.required_separation)
            flights = ""
            if s.flights:
                kinds = ", ".join(
                    f"{n} {k}" for n, k in zip(s.collisions_by_kind, COLLISION_KINDS, strict=True)
                )
                flights = (
                    f" Flown with BINN avoidance: {s.collision_free} of {s.flights} flights "
                    f"without any collision ({kinds}), every UAV at its goal in {s.all_reached}."
                )
            out += [
                f"Collision-free (section 6.3): {s.feasible} of {s.plans} HHO-PD plans of the "
                f"dynamic cases meet every constraint (terrain clearance, threats, length, climb, "
                f"separation); smallest UAV separation {sep} (required {req}).{flights} "
                f"Verdict: **{s.verdict}**.",
                "",
            ]
    return out


def _verdict_kind(verdict: str) -> str:
    """The verdict without its detail: "not reproduced: no ..." -> "not reproduced"."""
    return verdict.split(":")[0].split(" (")[0]


def _claimed_text(claimed: tuple[float, float]) -> str:
    lo, hi = claimed
    if math.isinf(lo):
        return "< 0"
    return f"{lo:+.2f}" if lo == hi else f"{lo:+.2f} to {hi:+.2f}"


def _best_known(inp: ReportInputs) -> dict[tuple[str, int], float]:
    return {(r.scenario, r.uavs): r.best_known for r in inp.references}


def _results_section(inp: ReportInputs, protocols: list[str]) -> list[str]:
    best_known = _best_known(inp)
    out = [
        "## Results per experiment",
        "",
        "Cost is the plan's total cost (sum over UAVs); length the mean path length over the "
        "UAVs of a plan (scenario units, km). Best = lowest, worst = highest; std is the sample "
        "standard deviation. Gap: how far above the best-known cost (see the reference section), "
        "for the best run and for the mean. Iterations and evaluations are medians over the runs.",
        "",
    ]
    cost_header = [
        "algorithm", "runs", "feasible %", "cost best", "cost mean", "cost median", "cost std",
        "cost worst", "gap best %", "gap mean %", "iterations", "evaluations",
    ]  # fmt: skip
    length_header = [
        "algorithm", "length best", "length mean", "length median", "length std", "length worst",
    ]  # fmt: skip
    for p in protocols:
        out += [f"### {PROTOCOL_TITLES[p]}", ""]
        blocks: dict[tuple[str, int], list[GroupStats]] = {}
        for g in inp.groups:
            if g.protocol == p:
                blocks.setdefault((g.scenario, g.uavs), []).append(g)
        for (scenario, uavs), gs in blocks.items():
            ref = best_known.get((scenario, uavs), math.nan)
            cost_rows = [
                [
                    g.algorithm,
                    str(g.cost.n),
                    f"{100 * g.feasible_rate:.1f}",
                    *_summary_cells(g.cost),
                    pct(gap_pct(g.cost.best, ref)),
                    pct(gap_pct(g.cost.mean, ref)),
                    fmt(g.iterations_median),
                    fmt(g.evaluations_median),
                ]
                for g in gs
            ]
            length_rows = [[g.algorithm, *_summary_cells(g.length)] for g in gs]
            out += [
                f"#### {experiment_title(scenario, uavs)}",
                "",
                table(cost_header, cost_rows),
                "",
                table(length_header, length_rows),
                "",
            ]
    return out


def _summary_cells(s: Summary) -> list[str]:
    return [fmt(s.best), fmt(s.mean), fmt(s.median), fmt(s.std), fmt(s.worst)]


def _flights_section(inp: ReportInputs, protocols: list[str]) -> list[str]:
    out = [
        "## Flights through the dynamic cases (BINN avoidance)",
        "",
    ]
    if not inp.flights:
        why = (
            "no scenario of this benchmark has moving obstacles"
            if inp.config.fly
            else "`--no-fly`, or the flight simulation is not part of this build"
        )
        return [*out, f"No plan was flown: {why}.", ""]
    out += [
        "Every plan of a scenario with moving obstacles flown by the deterministic flight "
        "simulation with BINN local avoidance (`mission fly`, docs/binn.md). Collisions: "
        "contact spells inside an obstacle, closer than the separation to another UAV, below "
        "the ground or inside a threat zone, counted as obstacle/uav/terrain/threat. Flown: "
        "the mean flown track length over the UAVs of a flight (km); detour: mean flown over "
        "mean planned length.",
        "",
    ]
    header = [
        "experiment", "algorithm", "flights", "collision-free %", "collisions o/u/te/th",
        "all at goal %", "episodes per flight", "flown best", "flown mean", "flown median",
        "flown std", "flown worst", "planned mean", "detour %",
    ]  # fmt: skip
    for p in protocols:
        rows = [
            [
                experiment_title(f.scenario, f.uavs),
                f.algorithm,
                str(f.flights),
                f"{100 * f.collision_free_rate:.1f}",
                "/".join(map(str, f.by_kind)),
                f"{100 * f.all_reached_rate:.1f}",
                f"{f.episodes_mean:.2f}",
                *_summary_cells(f.flown),
                fmt(f.planned_mean),
                pct(f.detour_pct),
            ]
            for f in inp.flights
            if f.protocol == p
        ]
        if rows:
            out += [f"### {PROTOCOL_TITLES[p]}", "", table(header, rows), ""]
    return out


def _tests_section(inp: ReportInputs, protocols: list[str]) -> list[str]:
    out = ["## Rank-sum tests: HHO-PD against each other algorithm", ""]
    header = [
        "scenario", "UAVs", "metric", "vs", "mean HHO-PD", "mean other", "Δ mean %",
        "95 % CI", "Δ median %", "P(HHO-PD better)", "p", "p (Holm)",
    ]  # fmt: skip
    for p in protocols:
        rows = [
            [
                c.scenario,
                str(c.uavs),
                c.metric,
                c.opponent,
                fmt(c.mean_reference),
                fmt(c.mean_opponent),
                pct(c.diff_pct),
                f"[{pct(c.ci_low_pct)}, {pct(c.ci_high_pct)}]",
                pct(c.median_diff_pct),
                f"{c.prob_better:.3f}",
                format_p(c.p_value),
                format_p(c.p_adjusted),
            ]
            for c in inp.comparisons
            if c.protocol == p
        ]
        out += [f"### {PROTOCOL_TITLES[p]}", "", table(header, rows), ""]
    return out


def _reference_section(inp: ReportInputs) -> list[str]:
    out = [
        "## Reference: best-known cost per experiment",
        "",
        "How good is good? The independent reference does not use the benchmarked optimizers: a "
        "Dijkstra search on a voxel grid of the scenario (terrain clearance and threat zones as "
        "obstacles, an additive approximation of the cost as edge weights) gives candidate "
        "paths, which are resampled to the planner's decision vector and refined on the "
        "planner's own cost function by a compass search and a Nelder-Mead polish. Fleets are "
        "refined UAV by UAV in the planner's order, each keeping the separation from the ones "
        "before it, so the fleet reference is a valid fleet plan. Best-known is the lower of the "
        "reference and the best run of any algorithm (`docs/experiments.md`).",
        "",
    ]
    if not inp.references:
        return [*out, "Not computed for this report (`--no-reference`).", ""]
    rows = [
        [
            r.scenario,
            str(r.uavs),
            fmt(r.independent),
            "yes" if r.feasible else "no",
            fmt(r.best_known),
            r.found_by,
            r.note,
        ]
        for r in inp.references
    ]
    header = [
        "scenario", "UAVs", "independent reference", "feasible", "best-known", "found by", "method",
    ]  # fmt: skip
    return [*out, table(header, rows), ""]


def _budget_section(inp: ReportInputs) -> list[str]:
    rows = [[s, str(u), str(b)] for (s, u), b in inp.budgets.items()]
    return [
        "## Equal-evaluation budgets",
        "",
        f"Each budget is the low median of the {REFERENCE_ALGORITHM.upper()} evaluation counts of "
        "the paper's protocol in the same experiment (cost evaluations of the whole plan, all "
        "UAVs); every algorithm then runs until it has spent it.",
        "",
        table(["scenario", "UAVs", "budget (evaluations)"], rows),
        "",
    ]


def _figures_section(inp: ReportInputs) -> list[str]:
    out = ["## Figures", ""]
    for title, path in inp.figures:
        out += [f"### {title}", "", f"![{title}]({path})", ""]
    return out


def _raw_section(inp: ReportInputs) -> list[str]:
    return [
        "## Raw data",
        "",
        "Every table above recomputes from these files (floats are stored exactly); "
        "`mission bench --report-only DIR` rebuilds this report from them.",
        "",
        *[f"- `{f}`" for f in inp.raw_files],
        "",
    ]


def _timing_section(inp: ReportInputs) -> list[str]:
    t = inp.timing
    phases = ", ".join(f"{k} {v:.1f} s" for k, v in t.phases_s.items())
    out = [
        TIMING_HEADING,
        "",
        f"Started {t.started} on {t.platform}, {t.cpu_count} CPU(s), executor {t.executor}. "
        f"Total wall time **{t.total_s:.1f} s** ({phases}). 1-minute load average "
        f"{t.load_before:.2f} before and {t.load_after:.2f} after (other work on the machine "
        "inflates these times).",
        "",
    ]
    if t.usage_text():
        out += [t.usage_text(), ""]
    rows = [
        [
            g.protocol,
            g.scenario,
            str(g.uavs),
            g.algorithm,
            f"{g.wall_time_mean_s:.3f}",
            f"{g.wall_time_median_s:.3f}",
        ]
        for g in inp.groups
    ]
    out += [
        table(["protocol", "scenario", "UAVs", "algorithm", "mean s/run", "median s/run"], rows),
        "",
    ]
    return out


def summary_data(inp: ReportInputs) -> dict:
    """The report's numbers as plain data (``summary.json``): ``deterministic`` holds what the
    same seeds reproduce exactly, ``timing`` what depends on the machine."""
    groups = []
    for g in inp.groups:
        d = asdict(g)
        d.pop("wall_time_mean_s")
        d.pop("wall_time_median_s")
        groups.append(d)
    return {
        "deterministic": {
            "config": asdict(inp.config),
            "groups": groups,
            "comparisons": [asdict(c) for c in inp.comparisons],
            "claims": {
                p: [
                    {
                        "key": r.claim.key,
                        "statement": r.claim.statement,
                        "claimed": list(r.claim.claimed),
                        "measured": r.measured,
                        "p": r.p_text,
                        "verdict": r.verdict,
                    }
                    for r in rs
                ]
                for p, rs in inp.claims.items()
            },
            "safety": {p: asdict(s) for p, s in inp.safety.items()},
            "flights": [asdict(f) for f in inp.flights],
            "budgets": [
                {"scenario": s, "uavs": u, "budget": b} for (s, u), b in inp.budgets.items()
            ],
            "references": [asdict(r) for r in inp.references],
        },
        "timing": {
            **asdict(inp.timing),
            "utilisation": inp.timing.utilisation,
            "occupancy": inp.timing.occupancy,
            "groups": [
                {
                    "protocol": g.protocol,
                    "scenario": g.scenario,
                    "uavs": g.uavs,
                    "algorithm": g.algorithm,
                    "wall_time_mean_s": g.wall_time_mean_s,
                    "wall_time_median_s": g.wall_time_median_s,
                }
                for g in inp.groups
            ],
        },
    }
