"""The pure statistics, on synthetic records with known distributions."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import stats as sps

from mission.experiments.claims import (
    PAPER_CLAIMS,
    PAPER_EXPERIMENTS,
    evaluate_claims,
    evaluate_safety,
    single_verdict,
)
from mission.experiments.records import read_records, write_records
from mission.experiments.spec import BenchConfig, RunSpec, derive_seed, expand_scenarios
from mission.experiments.stats import (
    Comparison,
    bootstrap_diff_ci,
    compare,
    convergence_band,
    convergence_band_by_evaluations,
    evaluation_budget,
    gap_pct,
    group_stats,
    holm,
    rank_sum,
    summarize,
)
from tests.experiments.synthetic import synthetic_records


def test_summary_matches_numpy() -> None:
    v = [3.0, 1.0, 4.0, 1.5, 9.0]
    s = summarize(v)
    assert (s.n, s.best, s.worst, s.median) == (5, 1.0, 9.0, 3.0)
    assert s.mean == pytest.approx(np.mean(v))
    assert s.std == pytest.approx(np.std(v, ddof=1))
    assert math.isnan(summarize([2.0]).std)
    with pytest.raises(ValueError, match="empty"):
        summarize([])


def test_holm_step_down() -> None:
    # sorted 0.005, 0.01, 0.03, 0.04 -> x4, x3, x2, x1 = 0.02, 0.03, 0.06, 0.04 -> monotone 0.06
    adjusted = holm([0.01, 0.04, 0.03, 0.005])
    np.testing.assert_allclose(adjusted, [0.03, 0.06, 0.06, 0.02])
    np.testing.assert_allclose(holm([0.5, 0.9]), [1.0, 1.0])
    assert holm([]).size == 0


def test_rank_sum_agrees_with_scipy_and_direction() -> None:
    rng = np.random.default_rng(3)
    a = rng.normal(0.0, 1.0, 50)
    b = rng.normal(0.8, 1.0, 50)
    prob, p = rank_sum(a, b)
    assert p == pytest.approx(sps.mannwhitneyu(a, b, alternative="two-sided").pvalue)
    # rank-sum and Mann-Whitney agree closely for 50 + 50 tie-free values
    assert p == pytest.approx(sps.ranksums(a, b).pvalue, rel=0.05)
    assert prob == pytest.approx(np.mean(a[:, None] < b[None, :]))
    assert prob > 0.6
    assert rank_sum(np.ones(5), np.ones(5)) == (0.5, 1.0)
    assert rank_sum(np.zeros(6), np.ones(6))[0] == 1.0


def test_bootstrap_interval_covers_the_true_ratio() -> None:
    rng = np.random.default_rng(5)
    a = rng.normal(98.0, 1.0, 60)
    b = rng.normal(100.0, 1.0, 60)
    lo, hi = bootstrap_diff_ci(a, b, np.random.default_rng(1))
    assert lo < -2.0 < hi
    assert hi - lo < 1.0
    again = bootstrap_diff_ci(a, b, np.random.default_rng(1))
    assert again == (lo, hi)


def test_compare_finds_the_planted_difference_only() -> None:
    recs = synthetic_records({"hho-pd": 0.97, "hho": 1.0, "pso": 0.97}, runs=40)
    comps = {(c.opponent, c.metric): c for c in compare(recs)}
    assert set(comps) == {("hho", "cost"), ("hho", "length"), ("pso", "cost"), ("pso", "length")}
    vs_hho = comps[("hho", "cost")]
    assert vs_hho.diff_pct == pytest.approx(
        100 * (vs_hho.mean_reference / vs_hho.mean_opponent - 1)
    )
    assert vs_hho.ci_low_pct < vs_hho.diff_pct < vs_hho.ci_high_pct
    # the planted -3 % within 4 standard errors (0.01 sd, 40 runs each: SE ~ 0.22 %)
    assert abs(vs_hho.diff_pct + 3.0) < 0.9
    assert 0.3 < vs_hho.ci_high_pct - vs_hho.ci_low_pct < 1.5
    assert vs_hho.p_adjusted < 1e-6 and vs_hho.prob_better > 0.9
    vs_pso = comps[("pso", "cost")]
    assert vs_pso.p_adjusted > 0.05
    # Holm within (protocol, metric): 2 tests, the adjusted p is at least the raw p
    assert vs_pso.p_adjusted >= vs_pso.p_value
    assert vs_pso.p_adjusted == pytest.approx(min(1.0, max(2 * vs_hho.p_value, vs_pso.p_value)))


def test_group_stats_recompute() -> None:
    recs = synthetic_records({"hho-pd": 1.0, "ssa": 1.1}, uavs=6, runs=20)
    g = {x.algorithm: x for x in group_stats(recs)}["ssa"]
    costs = [r.cost for r in recs if r.algorithm == "ssa"]
    assert g.cost.mean == pytest.approx(np.mean(costs))
    assert g.length.worst == max(r.mean_length for r in recs if r.algorithm == "ssa")
    assert g.feasible_rate == pytest.approx(0.9)  # runs 0 and 10 are infeasible
    assert g.evaluations_median == pytest.approx(np.median([300 + i for i in range(20)]))


def test_convergence_band_pads_shorter_runs() -> None:
    band = convergence_band([[3.0, 2.0, 1.0], [4.0, 2.0]])
    np.testing.assert_array_equal(band.x, [1, 2, 3])
    np.testing.assert_allclose(band.mean, [3.5, 2.0, 1.5])
    assert np.all(band.q25 <= band.mean) and np.all(band.mean <= band.q75)
    # by evaluations: 300 evaluations in 3 iterations (at 100, 200, 300) and in 2 (150, 300);
    # the second run is held at 4 before 150 and read at 200 between 4 and 2
    band = convergence_band_by_evaluations([[3.0, 2.0, 1.0], [4.0, 2.0]], [300, 300], points=3)
    np.testing.assert_allclose(band.x, [100.0, 200.0, 300.0])
    np.testing.assert_allclose(band.mean, [3.5, (2.0 + 10.0 / 3.0) / 2, 1.5])


def test_budget_is_an_observed_count() -> None:
    assert evaluation_budget([6100, 6000, 6400, 6300]) == 6100
    assert evaluation_budget([5]) == 5
    with pytest.raises(ValueError):
        evaluation_budget([])
    assert gap_pct(1.1, 1.0) == pytest.approx(10.0)


def _comp(diff: float, lo: float, hi: float, p: float) -> Comparison:
    return Comparison(
        "iterations",
        "paper:static-1",
        1,
        "cost",
        "hho",
        50,
        50,
        1.0,
        1.0,
        diff,
        lo,
        hi,
        diff,
        0.5,
        p,
        p,
    )


def test_verdicts() -> None:
    assert single_verdict(_comp(-2.0, -2.6, -1.5, 1e-4), (-2.2, -2.2)) == "reproduced"
    assert single_verdict(_comp(-0.5, -0.8, -0.2, 1e-3), (-2.2, -2.2)).startswith(
        "direction reproduced, improvement smaller"
    )
    assert "larger" in single_verdict(_comp(-5.0, -6.0, -4.0, 1e-3), (-2.2, -2.2))
    assert single_verdict(_comp(-2.0, -4.0, 0.1, 0.2), (-2.2, -2.2)).startswith("not reproduced")
    assert single_verdict(_comp(1.0, 0.5, 1.5, 1e-3), (-2.2, -2.2)).startswith("contradicted")
    # a claimed range is met when the interval overlaps it
    assert single_verdict(_comp(-0.5, -0.62, -0.3, 1e-3), (-0.68, -0.61)) == "reproduced"


def test_every_paper_claim_gets_a_verdict() -> None:
    recs = []
    for i, (sc, u) in enumerate(PAPER_EXPERIMENTS):
        recs += synthetic_records(
            {"hho-pd": 0.98, "hho": 1.0, "pso": 1.02, "ssa": 1.03},
            scenario=sc,
            uavs=u,
            runs=30,
            seed=i,
        )
    comps = compare(recs)
    results = evaluate_claims(comps, "iterations")
    assert [r.claim.key for r in results] == [c.key for c in PAPER_CLAIMS]
    assert all(r.verdict != "not measured" for r in results)
    by_key = {r.claim.key: r for r in results}
    two = by_key["2"]  # -1.9 % planted and claimed
    assert two.verdict == single_verdict(two.comparisons[0], two.claim.claimed)
    assert two.verdict.startswith(("reproduced", "direction reproduced"))
    assert abs(two.comparisons[0].diff_pct + 1.9) < 0.6
    assert by_key["7"].verdict.startswith("direction reproduced, improvement smaller")  # -6 %
    assert len(by_key["15"].comparisons) == len(PAPER_EXPERIMENTS)
    assert "over 7 experiments" in by_key["15"].measured
    assert evaluate_claims(comps, "evaluations")[0].verdict == "not measured"
    safety = evaluate_safety(recs, "iterations", {"paper:dynamic-1": 2.0, "paper:dynamic-2": 2.0})
    assert safety.plans == 4 * 30 and safety.feasible == 4 * 27
    assert (safety.flights, safety.collision_free) == (4 * 30, 4 * 20)
    assert safety.collisions_by_kind == (4 * 10, 0, 0, 0)
    assert safety.verdict.startswith("not reproduced: 40 of 120 flights had a collision")
    flown = by_key["9f"]  # the flown twin of claim 9: flights 2 % longer for everyone
    assert flown.claim.metric == "flown" and "flown" in flown.claim.statement
    assert flown.comparisons[0].diff_pct == pytest.approx(by_key["9"].comparisons[0].diff_pct)


def test_seeds_depend_on_identity_only() -> None:
    s = derive_seed("paper:static-1", "hho-pd", 1, "iterations", 0)
    assert s == derive_seed("paper:static-1", "hho-pd", 1, "iterations", 0)
    assert 0 <= s < 2**63
    others = {
        derive_seed("paper:static-2", "hho-pd", 1, "iterations", 0),
        derive_seed("paper:static-1", "hho", 1, "iterations", 0),
        derive_seed("paper:static-1", "hho-pd", 6, "iterations", 0),
        derive_seed("paper:static-1", "hho-pd", 1, "evaluations", 0),
        derive_seed("paper:static-1", "hho-pd", 1, "iterations", 1),
        derive_seed("paper:static-1", "hho-pd", 1, "iterations", 0, base_seed=1),
    }
    assert s not in others and len(others) == 6


def test_config_and_spec_validation() -> None:
    ok = dict(
        scenarios=("paper:static-1",),
        algorithms=("hho-pd", "hho"),
        runs=2,
        uav_counts=(1,),
        protocols=("iterations",),
    )
    BenchConfig(**ok)
    for field, bad in [
        ("algorithms", ("hho", "pso")),
        ("runs", 0),
        ("uav_counts", (0,)),
        ("protocols", ("speed",)),
        ("scenarios", ()),
    ]:
        with pytest.raises(ValueError, match=field):
            BenchConfig(**{**ok, field: bad})
    with pytest.raises(ValueError, match="budget_evaluations"):
        RunSpec("evaluations", "paper:static-1", 1, "hho", 0, 1)
    assert expand_scenarios(["paper:all", "paper:static-1"]) == (
        "paper:static-1",
        "paper:static-2",
        "paper:dynamic-1",
        "paper:dynamic-2",
    )


def test_raw_files_round_trip_exactly(tmp_path) -> None:
    recs = synthetic_records({"hho-pd": 1.0, "pso": 1.1}, uavs=6, runs=5) + synthetic_records(
        {"hho-pd": 1.0}, protocol="evaluations", runs=3
    )
    recs += synthetic_records({"hho-pd": 1.0}, scenario="paper:dynamic-2", runs=3)  # flown
    write_records(tmp_path, recs)
    back = read_records(tmp_path)
    # curves keep 8 significant digits; everything else is exact
    for a, b in zip(back, recs, strict=True):
        np.testing.assert_allclose(a.convergence, b.convergence, rtol=1e-7)
    exact = [dataclasses.replace(r, convergence=()) for r in recs]
    # repr, because the single-UAV records hold min_separation = nan (nan != nan)
    assert [repr(dataclasses.replace(r, convergence=())) for r in back] == [repr(r) for r in exact]
    assert sum(r.flight is not None for r in back) == 3
    first = (tmp_path / "convergence.jsonl.gz").read_bytes()
    write_records(tmp_path, recs)
    assert (tmp_path / "convergence.jsonl.gz").read_bytes() == first
    (tmp_path / "uavs.csv").unlink()
    with pytest.raises(ValueError, match=r"uavs\.csv"):
        read_records(tmp_path)
