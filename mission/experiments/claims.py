"""The paper's claims (section 6) and the verdict our measurements give on each.

Every claim compares HHO-PD with another algorithm on the mean of one metric in one experiment
(scenario and fleet size) and states the relative difference in percent (negative: HHO-PD lower;
a range when the paper gives one). The verdict is decided by the Holm-adjusted rank-sum p-value
at :data:`ALPHA` and by whether the bootstrap interval of our difference meets the claimed value:

- ``reproduced``: HHO-PD significantly better and the interval meets the claimed value;
- ``direction reproduced, improvement larger/smaller than claimed``: significantly better, but
  the claimed value lies outside the interval;
- ``not reproduced: no significant difference``;
- ``contradicted: HHO-PD significantly worse``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from mission.experiments.records import RunRecord
from mission.experiments.spec import REFERENCE_ALGORITHM
from mission.experiments.stats import Comparison

ALPHA = 0.05

S1, S2, D1, D2 = "paper:static-1", "paper:static-2", "paper:dynamic-1", "paper:dynamic-2"

PAPER_EXPERIMENTS: tuple[tuple[str, int], ...] = (
    (S1, 1),
    (S1, 6),
    (S2, 6),
    (D1, 1),
    (D2, 1),
    (D1, 6),
    (D2, 6),
)
"""The (scenario, UAV count) experiments the paper ran (Figures 7, 10, 14 and 17)."""

BETTER = (-math.inf, 0.0)
"""A claim that only states the direction (HHO-PD lower)."""


@dataclass(frozen=True)
class Claim:
    """One claim: ``100 (mean HHO-PD / mean opponent - 1)`` of ``metric`` lies in ``claimed``
    for every experiment in ``experiments`` (one experiment for most claims; the paper's
    "overall" claims span all of them)."""

    key: str
    section: str
    statement: str
    experiments: tuple[tuple[str, int], ...]
    metric: str
    opponent: str
    claimed: tuple[float, float]


def _claims() -> tuple[Claim, ...]:
    c = [
        Claim(
            "1",
            "6.2 A",
            "static I, 1 UAV: cost 2.2 % lower than HHO",
            ((S1, 1),),
            "cost",
            "hho",
            (-2.2, -2.2),
        ),
        Claim(
            "2",
            "6.2 A",
            "static I, 1 UAV: mean path 1.9 % shorter than HHO",
            ((S1, 1),),
            "length",
            "hho",
            (-1.9, -1.9),
        ),
    ]
    for opp in ("pso", "ssa"):
        c.append(
            Claim(
                f"3-{opp}",
                "6.2 A",
                f"static I, 1 UAV: lower cost than {opp.upper()} (Fig. 6)",
                ((S1, 1),),
                "cost",
                opp,
                BETTER,
            )
        )
        c.append(
            Claim(
                f"4-{opp}",
                "6.2 A",
                f"static I, 1 UAV: shorter mean path than {opp.upper()} (Fig. 7)",
                ((S1, 1),),
                "length",
                opp,
                BETTER,
            )
        )
    c += [
        Claim(
            "5",
            "6.2 B",
            "static I, 6 UAVs: mean path 1.5 % shorter than HHO",
            ((S1, 6),),
            "length",
            "hho",
            (-1.5, -1.5),
        ),
        Claim(
            "6",
            "6.2 B",
            "static II, 6 UAVs: mean path 1.5 % shorter than HHO",
            ((S2, 6),),
            "length",
            "hho",
            (-1.5, -1.5),
        ),
        Claim(
            "7",
            "6.3 A",
            "dynamic I, 1 UAV: converged cost 6 % lower than HHO",
            ((D1, 1),),
            "cost",
            "hho",
            (-6.0, -6.0),
        ),
        Claim(
            "8",
            "6.3 A",
            "dynamic II, 1 UAV: converged cost 1.2 % lower than HHO",
            ((D2, 1),),
            "cost",
            "hho",
            (-1.2, -1.2),
        ),
        Claim(
            "9",
            "6.3 A",
            "dynamic I, 1 UAV: path 0.8 % shorter than HHO",
            ((D1, 1),),
            "length",
            "hho",
            (-0.8, -0.8),
        ),
        Claim(
            "10",
            "6.3 A",
            "dynamic II, 1 UAV: path 1.2 % shorter than HHO",
            ((D2, 1),),
            "length",
            "hho",
            (-1.2, -1.2),
        ),
        Claim(
            "11",
            "6.3 B",
            "dynamic I, 6 UAVs: mean path 0.61-0.68 % shorter than HHO",
            ((D1, 6),),
            "length",
            "hho",
            (-0.68, -0.61),
        ),
        Claim(
            "12",
            "6.3 B",
            "dynamic II, 6 UAVs: mean path 0.61-0.68 % shorter than HHO",
            ((D2, 6),),
            "length",
            "hho",
            (-0.68, -0.61),
        ),
    ]
    for key, sc, name in (("13", D1, "I"), ("14", D2, "II")):
        for opp in ("pso", "ssa"):
            c.append(
                Claim(
                    f"{key}-{opp}",
                    "6.3 B",
                    f"dynamic {name}, 6 UAVs: mean path 1.5-2.9 % shorter than {opp.upper()}",
                    ((sc, 6),),
                    "length",
                    opp,
                    (-2.9, -1.5),
                )
            )
    c.append(
        Claim(
            "15",
            "6.3 B",
            "overall: paths 0.6-1.9 % shorter than HHO",
            PAPER_EXPERIMENTS,
            "length",
            "hho",
            (-1.9, -0.6),
        )
    )
    for opp in ("pso", "ssa"):
        c.append(
            Claim(
                f"16-{opp}",
                "6.3 B",
                f"overall: paths 1.5-4.1 % shorter than {opp.upper()}",
                PAPER_EXPERIMENTS,
                "length",
                opp,
                (-4.1, -1.5),
            )
        )
    return tuple(_with_flown_twins(c))


def _with_flown_twins(claims: list[Claim]) -> list[Claim]:
    """After each path-length claim about the dynamic cases, the same claim on the flown paths
    (the plans flown with BINN avoidance): the paper's Figures 14 and 17 may show either."""
    out = []
    for claim in claims:
        out.append(claim)
        dynamic = all(s in (D1, D2) for s, _ in claim.experiments)
        if claim.metric == "length" and dynamic:
            out.append(
                Claim(
                    f"{claim.key}f",
                    claim.section,
                    claim.statement.replace("path", "flown path", 1) + " (flown with BINN)",
                    claim.experiments,
                    "flown",
                    claim.opponent,
                    claim.claimed,
                )
            )
    return out


PAPER_CLAIMS: tuple[Claim, ...] = _claims()


@dataclass(frozen=True)
class ClaimResult:
    """Our measurement for one claim under one protocol. ``comparisons`` are the tests it rests
    on (one per experiment); ``measured`` and ``verdict`` are the report's words."""

    claim: Claim
    protocol: str
    comparisons: tuple[Comparison, ...]
    measured: str
    p_text: str
    verdict: str


def single_verdict(c: Comparison, claimed: tuple[float, float], alpha: float = ALPHA) -> str:
    if not c.p_adjusted < alpha:
        return "not reproduced: no significant difference"
    if c.diff_pct > 0:
        return "contradicted: HHO-PD significantly worse"
    lo, hi = claimed
    if c.ci_high_pct >= lo and c.ci_low_pct <= hi:
        return "reproduced"
    if c.ci_high_pct < lo:
        return "direction reproduced, improvement larger than claimed"
    return "direction reproduced, improvement smaller than claimed"


def evaluate_claims(
    comparisons: Iterable[Comparison], protocol: str, claims: Sequence[Claim] = PAPER_CLAIMS
) -> list[ClaimResult]:
    """The verdict on each claim from the comparisons of ``protocol``."""
    index = {
        (c.scenario, c.uavs, c.metric, c.opponent): c for c in comparisons if c.protocol == protocol
    }
    results = []
    for claim in claims:
        found = [index.get((s, u, claim.metric, claim.opponent)) for s, u in claim.experiments]
        have = tuple(c for c in found if c is not None)
        if not have or (len(claim.experiments) == 1 and len(have) < len(found)):
            results.append(
                ClaimResult(
                    claim, protocol, have, "not measured (experiment not run)", "", "not measured"
                )
            )
            continue
        if len(claim.experiments) == 1:
            c = have[0]
            results.append(
                ClaimResult(
                    claim,
                    protocol,
                    have,
                    f"{c.diff_pct:+.2f} % [{c.ci_low_pct:+.2f}, {c.ci_high_pct:+.2f}]",
                    format_p(c.p_adjusted),
                    single_verdict(c, claim.claimed),
                )
            )
            continue
        verdicts = [single_verdict(c, claim.claimed) for c in have]
        n = len(have)
        n_in = sum(v == "reproduced" for v in verdicts)
        n_better = sum(v.startswith(("reproduced", "direction")) for v in verdicts)
        n_worse = sum(v.startswith("contradicted") for v in verdicts)
        diffs = [c.diff_pct for c in have]
        of = "" if n == len(found) else f" of the {len(found)} claimed (the others not run)"
        measured = (
            f"{min(diffs):+.2f} % to {max(diffs):+.2f} % over {n} experiments{of}; significantly "
            f"better in {n_better}, worse in {n_worse}, within the claimed range in {n_in}"
        )
        if n_in == n:
            verdict = "reproduced"
        elif n_better == n:
            verdict = "direction reproduced, magnitude differs"
        elif n_better > 0:
            verdict = f"partly reproduced ({n_better} of {n} experiments)"
        elif n_worse > 0:
            verdict = (
                "contradicted: HHO-PD significantly worse" if n_worse == n else "not reproduced"
            )
        else:
            verdict = "not reproduced: no significant difference"
        ps = [c.p_adjusted for c in have]
        results.append(
            ClaimResult(
                claim,
                protocol,
                have,
                measured,
                f"{format_p(min(ps))} to {format_p(max(ps))}",
                verdict,
            )
        )
    return results


@dataclass(frozen=True)
class SafetyResult:
    """The "collision-free" claim: how many HHO-PD plans of the dynamic cases meet every
    constraint and their smallest UAV separation; and, when the plans were flown with BINN
    avoidance, how many flights had no collision of any kind and brought every UAV to its
    goal, with the collisions by kind (obstacle, uav, terrain, threat)."""

    protocol: str
    plans: int
    feasible: int
    min_separation: float
    required_separation: float | None
    verdict: str
    flights: int = 0
    collision_free: int = 0
    all_reached: int = 0
    collisions_by_kind: tuple[int, ...] = ()


def evaluate_safety(
    records: Iterable[RunRecord], protocol: str, separations: dict[str, float]
) -> SafetyResult:
    """``separations``: the scenario's required separation R2 per scenario reference."""
    rs = [
        r
        for r in records
        if r.protocol == protocol and r.algorithm == REFERENCE_ALGORITHM and r.scenario in (D1, D2)
    ]
    feasible = sum(r.feasible for r in rs)
    seps = [r.min_separation for r in rs if r.uavs > 1 and math.isfinite(r.min_separation)]
    min_sep = float(np.min(seps)) if seps else math.nan
    required = min(
        (separations[s] for s in {r.scenario for r in rs} if s in separations), default=None
    )
    flown = [r.flight for r in rs if r.flight is not None]
    free = sum(f.collisions == 0 for f in flown)
    reached = sum(f.reached == f.uavs for f in flown)
    kinds = tuple(int(sum(f.by_kind[k] for f in flown)) for k in range(4)) if flown else ()
    plans_ok = feasible == len(rs) and (not seps or required is None or min_sep >= required)
    if not rs:
        verdict = "not measured"
    elif flown and (free < len(flown) or reached < len(flown)):
        verdict = (
            f"not reproduced: {len(flown) - free} of {len(flown)} flights had a collision, "
            f"{len(flown) - reached} left a UAV short of its goal"
        )
    elif flown and plans_ok:
        verdict = "reproduced: every plan feasible, every flight collision-free"
    elif flown:
        verdict = (
            f"flights collision-free, but {len(rs) - feasible} of {len(rs)} plans violate a "
            "constraint"
        )
    elif plans_ok:
        verdict = "reproduced for the global plans (flights not simulated)"
    else:
        verdict = f"not reproduced: {len(rs) - feasible} of {len(rs)} plans violate a constraint"
    return SafetyResult(
        protocol, len(rs), feasible, min_sep, required, verdict, len(flown), free, reached, kinds
    )


def format_p(p: float) -> str:
    """A p-value for the report: 3 significant digits, ``< 1e-10`` below that."""
    if math.isnan(p):
        return "n/a"
    return "< 1e-10" if p < 1e-10 else f"{p:.3g}"
