"""Compare algorithms and path encodings on the real path cost (one UAV).

For every scenario, encoding and algorithm: several seeded runs with the paper's protocol
(N = 30, T = 200: equal iterations) and, with ``--evaluations E``, with an equal budget of E
objective evaluations instead. Prints, per row, how many runs ended feasible, the mean, best
and worst final cost, the mean path length and the mean evaluations.

Usage: python bench/compare_planning.py [--seeds 10] [--evaluations 6000]
       [--scenarios paper:static-1,paper:static-2] [--encodings axis,free,sorted]
       [--algorithms hho-pd,hho,pso,ssa]
"""

from __future__ import annotations

import argparse

import numpy as np

from mission.optim import Termination
from mission.planning import plan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--evaluations", type=int, default=None)
    parser.add_argument("--scenarios", default="paper:static-1,paper:static-2")
    parser.add_argument("--encodings", default="axis,free,sorted")
    parser.add_argument("--algorithms", default="hho-pd,hho,pso,ssa")
    args = parser.parse_args()
    if args.evaluations:
        budget = f"equal evaluations ({args.evaluations})"
        termination = Termination(max_evaluations=args.evaluations)
    else:
        budget = "equal iterations (T = 200)"
        termination = Termination(max_iterations=200)
    print(f"one UAV, N = 30, {budget}, seeds 0..{args.seeds - 1}")
    print(
        f"| scenario | encoding | algorithm | feasible | mean cost | best | worst | "
        f"mean length | evaluations |\n|{'---|' * 9}"
    )
    for ref in args.scenarios.split(","):
        for encoding in args.encodings.split(","):
            for algorithm in args.algorithms.split(","):
                plans = [
                    plan(
                        ref,
                        algorithm=algorithm,
                        seed=seed,
                        encoding=encoding,
                        termination=termination,
                        max_attempts=1,
                    )
                    for seed in range(args.seeds)
                ]
                costs = np.array([p.uavs[0].cost for p in plans])
                lengths = np.array([p.uavs[0].length for p in plans])
                ok = np.array([p.feasible for p in plans])
                evals = np.mean([p.evaluations for p in plans])
                mean_length = f"{lengths[ok].mean():.1f}" if ok.any() else "-"
                print(
                    f"| {ref} | {encoding} | {algorithm} | {ok.sum()}/{len(plans)} | "
                    f"{costs.mean():.4f} | {costs.min():.4f} | {costs.max():.4f} | "
                    f"{mean_length} | {evals:.0f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
