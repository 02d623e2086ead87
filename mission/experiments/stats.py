"""Pure statistics over per-run records: summaries, tests, confidence intervals, curves.

Conventions (also in ``docs/experiments.md``):

- ``length`` of a run is the mean path length over its UAVs; ``cost`` the plan's total cost.
- ``std`` is the sample standard deviation (``ddof = 1``; ``nan`` for a single run).
- A relative difference is ``100 * (mean(HHO-PD) / mean(other) - 1)`` percent, negative when
  HHO-PD is better (lower), the way the paper states its claims.
- Its 95 % confidence interval is a percentile bootstrap (resampling both samples
  independently, :data:`BOOTSTRAP_RESAMPLES` times, with a generator seeded from the
  comparison's identity, so intervals are reproducible).
- The test is the two-sided Wilcoxon rank-sum test (Mann-Whitney U, ``scipy.stats.mannwhitneyu``,
  exact for small tie-free samples, else the normal approximation with tie and continuity
  correction). ``p_adjusted`` is Holm's step-down correction over the family of all
  HHO-PD-versus-other comparisons of one protocol and one metric.
"""

from __future__ import annotations

import hashlib
import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as sps

from mission.experiments.records import RunRecord
from mission.experiments.spec import REFERENCE_ALGORITHM

METRICS = ("cost", "length", "flown")
"""``flown``: the mean flown path length over the UAVs (dynamic cases, when flown)."""
BOOTSTRAP_RESAMPLES = 4000
CONFIDENCE = 0.95

Group = tuple[str, str, int, str]
"""(protocol, scenario, uavs, algorithm)"""
Block = tuple[str, str, int]
"""(protocol, scenario, uavs): the runs of all algorithms that compete with each other."""


@dataclass(frozen=True)
class Summary:
    """Best (lowest), mean, median, sample standard deviation and worst (highest) of ``n``
    values."""

    n: int
    best: float
    mean: float
    median: float
    std: float
    worst: float


def summarize(values: Sequence[float]) -> Summary:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        raise ValueError("values: cannot summarize an empty sample")
    return Summary(
        n=int(a.size),
        best=float(a.min()),
        mean=float(a.mean()),
        median=float(np.median(a)),
        std=float(a.std(ddof=1)) if a.size > 1 else math.nan,
        worst=float(a.max()),
    )


@dataclass(frozen=True)
class GroupStats:
    """One table row: the runs of one algorithm in one (protocol, scenario, uavs) block."""

    protocol: str
    scenario: str
    uavs: int
    algorithm: str
    cost: Summary
    length: Summary
    feasible_rate: float
    iterations_median: float
    evaluations_median: float
    wall_time_mean_s: float
    wall_time_median_s: float

    @property
    def block(self) -> Block:
        return (self.protocol, self.scenario, self.uavs)


def metric_values(records: Iterable[RunRecord], metric: str) -> np.ndarray:
    """The per-run values of ``metric`` (``cost`` or ``length``) in record order."""
    if metric == "cost":
        return np.array([r.cost for r in records], dtype=float)
    if metric == "length":
        return np.array([r.mean_length for r in records], dtype=float)
    if metric == "flown":
        return np.array([_flight(r).flown_length for r in records], dtype=float)
    raise ValueError(f"metric: choose from {list(METRICS)}, got {metric!r}")


def _flight(r: RunRecord):
    if r.flight is None:
        raise ValueError(f"run {r.run_id} was not flown")
    return r.flight


def group_records(records: Iterable[RunRecord]) -> dict[Group, list[RunRecord]]:
    """Records by (protocol, scenario, uavs, algorithm), each list ordered by run index; the
    groups keep the order in which they first appear."""
    groups: dict[Group, list[RunRecord]] = {}
    for r in records:
        groups.setdefault(r.group, []).append(r)
    return {g: sorted(rs, key=lambda r: r.run) for g, rs in groups.items()}


def group_stats(records: Iterable[RunRecord]) -> list[GroupStats]:
    out = []
    for (protocol, scenario, uavs, algorithm), rs in group_records(records).items():
        wall = np.array([r.wall_time_s for r in rs])
        out.append(
            GroupStats(
                protocol=protocol,
                scenario=scenario,
                uavs=uavs,
                algorithm=algorithm,
                cost=summarize(metric_values(rs, "cost")),
                length=summarize(metric_values(rs, "length")),
                feasible_rate=float(np.mean([r.feasible for r in rs])),
                iterations_median=float(np.median([r.iterations for r in rs])),
                evaluations_median=float(np.median([r.evaluations for r in rs])),
                wall_time_mean_s=float(wall.mean()),
                wall_time_median_s=float(np.median(wall)),
            )
        )
    return out


@dataclass(frozen=True)
class Comparison:
    """HHO-PD against one other algorithm on one metric in one block.

    ``diff_pct``: relative difference of the means (negative: HHO-PD lower); ``ci_low_pct``,
    ``ci_high_pct``: its bootstrap interval; ``median_diff_pct``: the same for medians;
    ``prob_better``: the probability that a random HHO-PD run beats a random run of the other
    (U / (n1 n2), ties half); ``p_value`` two-sided rank-sum, ``p_adjusted`` after Holm.
    """

    protocol: str
    scenario: str
    uavs: int
    metric: str
    opponent: str
    n_reference: int
    n_opponent: int
    mean_reference: float
    mean_opponent: float
    diff_pct: float
    ci_low_pct: float
    ci_high_pct: float
    median_diff_pct: float
    prob_better: float
    p_value: float
    p_adjusted: float

    @property
    def block(self) -> Block:
        return (self.protocol, self.scenario, self.uavs)


def relative_diff_pct(a: float, b: float) -> float:
    """``100 * (a / b - 1)``; ``nan`` when ``b`` is zero."""
    return 100.0 * (a / b - 1.0) if b != 0 else math.nan


def bootstrap_diff_ci(
    a: np.ndarray, b: np.ndarray, rng: np.random.Generator, resamples: int = BOOTSTRAP_RESAMPLES
) -> tuple[float, float]:
    """Percentile bootstrap interval (level :data:`CONFIDENCE`) of ``100 (mean a / mean b - 1)``,
    resampling ``a`` and ``b`` independently with replacement."""
    ia = rng.integers(0, a.size, size=(resamples, a.size))
    ib = rng.integers(0, b.size, size=(resamples, b.size))
    ratio = a[ia].mean(axis=1) / b[ib].mean(axis=1)
    tail = 100.0 * (1.0 - CONFIDENCE) / 2.0
    lo, hi = np.percentile(100.0 * (ratio - 1.0), [tail, 100.0 - tail])
    return float(lo), float(hi)


def rank_sum(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """Two-sided Wilcoxon rank-sum (Mann-Whitney U) test: ``(P(a < b) + P(a = b)/2, p)``.

    Two samples with no variation at all and the same value give ``(0.5, 1.0)``.
    """
    if np.ptp(np.concatenate([a, b])) == 0:
        return 0.5, 1.0
    res = sps.mannwhitneyu(a, b, alternative="two-sided", method="auto")
    # U counts pairs with a > b (ties half); "better" means lower.
    return 1.0 - float(res.statistic) / (a.size * b.size), float(res.pvalue)


def holm(p_values: Sequence[float]) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error control under any dependence)."""
    p = np.asarray(p_values, dtype=float)
    m = p.size
    if m == 0:
        return p
    order = np.argsort(p, kind="stable")
    stepped = np.maximum.accumulate((m - np.arange(m)) * p[order])
    adjusted = np.empty(m)
    adjusted[order] = np.minimum(stepped, 1.0)
    return adjusted


def comparison_seed(*identity: object) -> int:
    """A seed for the bootstrap of one comparison, from its identity only."""
    key = "|".join(map(str, identity)).encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "big")


def compare(
    records: Iterable[RunRecord],
    reference: str = REFERENCE_ALGORITHM,
    metrics: Sequence[str] = METRICS,
    resamples: int = BOOTSTRAP_RESAMPLES,
) -> list[Comparison]:
    """Every comparison of ``reference`` with each other algorithm, per block and metric, with
    Holm's correction applied within each (protocol, metric) family."""
    groups = group_records(records)
    raw: list[dict] = []
    for (protocol, scenario, uavs, algorithm), opp in groups.items():
        if algorithm == reference:
            continue
        ref = groups.get((protocol, scenario, uavs, reference))
        if not ref:
            continue
        flown = all(r.flight is not None for r in (*ref, *opp))
        for metric in metrics:
            if metric == "flown" and not flown:
                continue
            a, b = metric_values(ref, metric), metric_values(opp, metric)
            rng = np.random.default_rng(
                comparison_seed(protocol, scenario, uavs, metric, algorithm)
            )
            lo, hi = bootstrap_diff_ci(a, b, rng, resamples)
            prob, p = rank_sum(a, b)
            raw.append(
                dict(
                    protocol=protocol,
                    scenario=scenario,
                    uavs=uavs,
                    metric=metric,
                    opponent=algorithm,
                    n_reference=int(a.size),
                    n_opponent=int(b.size),
                    mean_reference=float(a.mean()),
                    mean_opponent=float(b.mean()),
                    diff_pct=relative_diff_pct(float(a.mean()), float(b.mean())),
                    ci_low_pct=lo,
                    ci_high_pct=hi,
                    median_diff_pct=relative_diff_pct(float(np.median(a)), float(np.median(b))),
                    prob_better=prob,
                    p_value=p,
                )
            )
    families: dict[tuple[str, str], list[int]] = {}
    for i, c in enumerate(raw):
        families.setdefault((c["protocol"], c["metric"]), []).append(i)
    adjusted = [math.nan] * len(raw)
    for idx in families.values():
        for i, pa in zip(idx, holm([raw[i]["p_value"] for i in idx]), strict=True):
            adjusted[i] = float(pa)
    return [Comparison(**c, p_adjusted=pa) for c, pa in zip(raw, adjusted, strict=True)]


@dataclass(frozen=True)
class FlightStats:
    """The flights of one group: how many, how many without any collision, the collisions by
    kind (obstacle, uav, terrain, threat), how many with every UAV at its goal, avoidance
    episodes per flight, the flown length (mean over UAVs per flight) and the detour: mean
    flown over mean planned length, minus 1, in percent."""

    protocol: str
    scenario: str
    uavs: int
    algorithm: str
    flights: int
    collision_free_rate: float
    collisions: int
    by_kind: tuple[int, ...]
    all_reached_rate: float
    episodes_mean: float
    flown: Summary
    planned_mean: float
    detour_pct: float


def flight_stats(records: Iterable[RunRecord]) -> list[FlightStats]:
    out = []
    for (protocol, scenario, uavs, algorithm), rs in group_records(records).items():
        fs = [r.flight for r in rs if r.flight is not None]
        if not fs:
            continue
        flown = summarize([f.flown_length for f in fs])
        planned = float(np.mean([f.planned_length for f in fs]))
        out.append(
            FlightStats(
                protocol=protocol,
                scenario=scenario,
                uavs=uavs,
                algorithm=algorithm,
                flights=len(fs),
                collision_free_rate=float(np.mean([f.collisions == 0 for f in fs])),
                collisions=int(sum(f.collisions for f in fs)),
                by_kind=tuple(
                    int(sum(f.by_kind[k] for f in fs)) for k in range(len(fs[0].by_kind))
                ),
                all_reached_rate=float(np.mean([f.reached == f.uavs for f in fs])),
                episodes_mean=float(np.mean([f.episodes for f in fs])),
                flown=flown,
                planned_mean=planned,
                detour_pct=relative_diff_pct(flown.mean, planned),
            )
        )
    return out


def evaluation_budget(evaluations: Sequence[int]) -> int:
    """The equal-evaluations budget from HHO-PD's evaluation counts at T iterations: their low
    median (an observed count, so an integer, deterministic for the same runs)."""
    if not evaluations:
        raise ValueError("evaluations: need at least one HHO-PD run to set the budget")
    return int(statistics.median_low(evaluations))


@dataclass(frozen=True)
class CurveBand:
    """Best cost over the runs of one group at the abscissae ``x`` (iterations, or
    evaluations): the mean and the interquartile band."""

    x: np.ndarray
    mean: np.ndarray
    q25: np.ndarray
    q75: np.ndarray


def _band(x: np.ndarray, m: np.ndarray) -> CurveBand:
    q25, q75 = np.percentile(m, [25.0, 75.0], axis=0)
    return CurveBand(x, m.mean(axis=0), q25, q75)


def _check_curves(curves: Sequence[Sequence[float]]) -> None:
    if not curves or not all(len(c) for c in curves):
        raise ValueError("curves: need at least one non-empty convergence curve")


def convergence_band(curves: Sequence[Sequence[float]]) -> CurveBand:
    """By iteration (1, 2, ...); runs that stopped earlier keep their last best cost."""
    _check_curves(curves)
    length = max(len(c) for c in curves)
    m = np.array([np.pad(np.asarray(c, float), (0, length - len(c)), mode="edge") for c in curves])
    return _band(np.arange(1, length + 1), m)


def convergence_band_by_evaluations(
    curves: Sequence[Sequence[float]], evaluations: Sequence[int], points: int = 120
) -> CurveBand:
    """By evaluations spent, for comparing algorithms that spend them at different rates:
    a run of ``E`` evaluations and ``n`` iterations is taken to reach iteration ``i`` after
    ``E i / n`` evaluations (exact for PSO and SSA up to the initial population, an average
    for HHO), and each curve is read at ``points`` evaluation counts (held before its first
    and after its last point)."""
    _check_curves(curves)
    if len(evaluations) != len(curves):
        raise ValueError("evaluations: need one count per curve")
    xs = [e * np.arange(1, len(c) + 1) / len(c) for c, e in zip(curves, evaluations, strict=True)]
    grid = np.linspace(min(x[0] for x in xs), max(x[-1] for x in xs), points)
    m = np.array(
        [np.interp(grid, x, np.asarray(c, float)) for x, c in zip(xs, curves, strict=True)]
    )
    return _band(grid, m)


def gap_pct(cost: float, reference: float) -> float:
    """How far ``cost`` lies above the ``reference`` cost, in percent of the reference."""
    return 100.0 * (cost - reference) / abs(reference) if reference != 0 else math.nan
