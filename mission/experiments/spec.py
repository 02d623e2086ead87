"""What a benchmark runs: its configuration, one spec per run, and the per-run seeds.

A run is identified by ``(protocol, scenario, uavs, algorithm, run)``. Its seed is derived from
that identity alone (SHA-256, see :func:`derive_seed`), so a run's result never depends on which
process or cluster worker executes it, on the order runs finish, or on how many runs there are.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from mission.scenario import builtin_names

PROTOCOLS = ("iterations", "evaluations")
"""``iterations``: the paper's protocol, every algorithm gets N = 30 and T = 200.
``evaluations``: every algorithm gets the same number of cost-function evaluations, the
budget HHO-PD used at T iterations (see :func:`mission.experiments.stats.evaluation_budget`)."""

REFERENCE_ALGORITHM = "hho-pd"
"""The algorithm the paper proposes; every statistical test compares it with the others."""

ALL_SCENARIOS = "paper:all"


@dataclass(frozen=True)
class BenchConfig:
    """A whole benchmark: which runs, with which budgets.

    ``population`` and ``iterations`` of ``None`` take each scenario's ``[planner]`` values (the
    paper's N = 30, T = 200). ``base_seed`` is mixed into every derived seed. ``fly``: fly
    every plan of a scenario with moving obstacles through the BINN flight simulation.
    """

    scenarios: tuple[str, ...]
    algorithms: tuple[str, ...]
    runs: int
    uav_counts: tuple[int, ...]
    protocols: tuple[str, ...]
    population: int | None = None
    iterations: int | None = None
    base_seed: int = 0
    fly: bool = False

    def __post_init__(self) -> None:
        if not self.scenarios:
            raise ValueError("scenarios: at least one scenario is needed")
        if len(set(self.scenarios)) != len(self.scenarios):
            raise ValueError(f"scenarios: duplicates in {list(self.scenarios)}")
        if REFERENCE_ALGORITHM not in self.algorithms:
            raise ValueError(
                f"algorithms: must include {REFERENCE_ALGORITHM!r} (the statistics compare it "
                f"with the others), got {list(self.algorithms)}"
            )
        if len(set(self.algorithms)) != len(self.algorithms):
            raise ValueError(f"algorithms: duplicates in {list(self.algorithms)}")
        if self.runs < 1:
            raise ValueError(f"runs: must be at least 1, got {self.runs}")
        if not self.uav_counts or min(self.uav_counts) < 1:
            raise ValueError(f"uav_counts: must be positive, got {list(self.uav_counts)}")
        if len(set(self.uav_counts)) != len(self.uav_counts):
            raise ValueError(f"uav_counts: duplicates in {list(self.uav_counts)}")
        if not self.protocols or any(p not in PROTOCOLS for p in self.protocols):
            raise ValueError(
                f"protocols: choose from {list(PROTOCOLS)}, got {list(self.protocols)}"
            )
        if len(set(self.protocols)) != len(self.protocols):
            raise ValueError(f"protocols: duplicates in {list(self.protocols)}")
        if self.population is not None and self.population < 2:
            raise ValueError(f"population: must be at least 2, got {self.population}")
        if self.iterations is not None and self.iterations < 1:
            raise ValueError(f"iterations: must be at least 1, got {self.iterations}")
        if self.base_seed < 0:
            raise ValueError(f"base_seed: must be non-negative, got {self.base_seed}")


class RunIdentity:
    """What names a run; mixed into :class:`RunSpec` and the records of finished runs, which
    have the fields ``protocol``, ``scenario``, ``uavs``, ``algorithm`` and ``run``."""

    protocol: str
    scenario: str
    uavs: int
    algorithm: str
    run: int

    @property
    def run_id(self) -> str:
        """``protocol/scenario/uavs/algorithm/run``, unique within a benchmark."""
        return run_id(self.protocol, self.scenario, self.uavs, self.algorithm, self.run)

    @property
    def group(self) -> tuple[str, str, int, str]:
        """``(protocol, scenario, uavs, algorithm)``: the runs that one table row summarizes."""
        return (self.protocol, self.scenario, self.uavs, self.algorithm)


@dataclass(frozen=True)
class RunSpec(RunIdentity):
    """One planning run. ``budget_evaluations`` is set for the ``evaluations`` protocol only:
    the number of cost evaluations of the whole plan (all UAVs together)."""

    protocol: str
    scenario: str
    uavs: int
    algorithm: str
    run: int
    seed: int
    population: int | None = None
    iterations: int | None = None
    budget_evaluations: int | None = None
    fly: bool = False

    def __post_init__(self) -> None:
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol: choose from {list(PROTOCOLS)}, got {self.protocol!r}")
        if self.protocol == "evaluations" and (
            self.budget_evaluations is None or self.budget_evaluations < 1
        ):
            raise ValueError("budget_evaluations: the evaluations protocol needs a positive budget")
        if self.protocol == "iterations" and self.budget_evaluations is not None:
            raise ValueError("budget_evaluations: only the evaluations protocol has a budget")


def run_id(protocol: str, scenario: str, uavs: int, algorithm: str, run: int) -> str:
    return f"{protocol}/{scenario}/{uavs}/{algorithm}/{run}"


def derive_seed(
    scenario: str, algorithm: str, uavs: int, protocol: str, run: int, base_seed: int = 0
) -> int:
    """A 63-bit seed that depends only on the run's identity (stable across Python versions and
    machines, unlike ``hash()``)."""
    key = f"{base_seed}|{scenario}|{algorithm}|{uavs}|{protocol}|{run}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "big") >> 1


def expand_scenarios(refs: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """Replace ``paper:all`` by the four built-in scenarios; keep order, drop repeats."""
    out: list[str] = []
    for ref in refs:
        for r in builtin_names() if ref == ALL_SCENARIOS else [ref]:
            if r not in out:
                out.append(r)
    return tuple(out)


def iteration_specs(config: BenchConfig) -> list[RunSpec]:
    """Every run of the paper's protocol, in configuration order."""
    return [
        _spec(config, "iterations", s, u, a, r)
        for s in config.scenarios
        for u in config.uav_counts
        for a in config.algorithms
        for r in range(config.runs)
    ]


def evaluation_specs(config: BenchConfig, scenario: str, uavs: int, budget: int) -> list[RunSpec]:
    """The equal-budget runs of one (scenario, uavs) block, every algorithm with ``budget``."""
    return [
        _spec(config, "evaluations", scenario, uavs, a, r, budget)
        for a in config.algorithms
        for r in range(config.runs)
    ]


def _spec(
    config: BenchConfig,
    protocol: str,
    scenario: str,
    uavs: int,
    algorithm: str,
    run: int,
    budget: int | None = None,
) -> RunSpec:
    return RunSpec(
        protocol=protocol,
        scenario=scenario,
        uavs=uavs,
        algorithm=algorithm,
        run=run,
        seed=derive_seed(scenario, algorithm, uavs, protocol, run, config.base_seed),
        population=config.population,
        iterations=config.iterations,
        budget_evaluations=budget,
        fly=config.fly,
    )
