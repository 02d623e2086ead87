"""Benchmark of the path-cost objective on the batches real plans hand it, across code trees.

Records the ``(P, D)`` batches that the optimizers pass to each UAV's ``PathCost`` in plans with
the experiment protocol's settings (``mission bench``: HHO's dives sequential, one optimizer
run per UAV), then replays them, unchanged, through ``PathCost.__call__`` in fresh processes,
one per code tree and round, alternating (``--trees``: each a directory put first on
``PYTHONPATH``, e.g. a checkout of main and this one), so that the trees are compared in the
same minutes on the same calls. Prints per tree and UAV index (the number of earlier flights
the separation term checks) the median time per call and per row over the rounds, the ratio
against the first tree, and whether every replayed cost is the same to the bit in every tree
(a digest of all of them), and the time of a one-row call (``x = 0``: the fixed cost of a call).

Run from the repository root: ``PYTHONPATH=. python bench/bench_objective.py [--scenario
paper:static-1] [--algorithms hho-pd,ssa] [--seeds 2] [--uavs 6] [--rounds 3]
[--trees /path/to/main,.] [--kernel numba]``. Only public API is used (``plan``,
``PathCost``, ``TimedTrack``), so any tree with the same API can be measured.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PROTOCOL_OPTIONS = {"hho-pd": {"dives": "sequential"}, "hho": {"dives": "sequential"}}


def record(args: argparse.Namespace, path: Path) -> None:
    """Plans with the protocol's settings; every UAV's batches, pickled to ``path``."""
    from mission import cost as cost_module
    from mission.planning import plan
    from mission.scenario import load_scenario

    recorded: list[tuple[object, list[np.ndarray]]] = []
    original = cost_module.PathCost.__call__

    def recording(self: object, x: np.ndarray) -> np.ndarray:
        if not recorded or recorded[-1][0] is not self:
            recorded.append((self, []))
        recorded[-1][1].append(np.array(x, dtype=float, copy=True))
        return original(self, x)

    scenario = load_scenario(args.scenario)
    cost_module.PathCost.__call__ = recording  # type: ignore[method-assign]
    try:
        for algorithm in args.algorithms.split(","):
            for seed in range(args.seeds):
                plan(
                    scenario,
                    algorithm=algorithm,
                    seed=seed,
                    uav_count=args.uavs,
                    max_attempts=1,
                    optimizer_options=PROTOCOL_OPTIONS.get(algorithm),
                )
    finally:
        cost_module.PathCost.__call__ = original  # type: ignore[method-assign]
    uavs = []
    for cost, batches in recorded:
        others = [(o.vertices, o.speed, o.departure_s) for o in cost.others]  # type: ignore[attr-defined]
        uavs.append((cost.start, cost.goal, others, cost.departure_s, batches))  # type: ignore[attr-defined]
    with open(path, "wb") as f:
        pickle.dump({"scenario": args.scenario, "uavs": args.uavs, "records": uavs}, f)


def replay(path: Path, kernel: str, repeats: int) -> dict[str, object]:
    """Every recorded batch through a fresh ``PathCost`` of this process's tree (the best of
    ``repeats`` passes per UAV); times per UAV index and a digest of all costs."""
    from mission.cost import PathCost
    from mission.scenario import load_scenario
    from mission.tracks import TimedTrack

    with open(path, "rb") as f:
        data = pickle.load(f)
    scenario = load_scenario(data["scenario"]).with_uav_count(data["uavs"])
    digest = hashlib.sha256()
    by_index: dict[int, list[float]] = {}
    for start, goal, others, departure, batches in data["records"]:
        flights = [TimedTrack(v, speed, dep) for v, speed, dep in others]
        cost = PathCost(scenario, start, goal, others=flights, departure_s=departure, kernel=kernel)
        for x in batches:
            digest.update(np.ascontiguousarray(cost(x)).tobytes())
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            for x in batches:
                cost(x)
            best = min(best, time.perf_counter() - t0)
        entry = by_index.setdefault(len(flights), [0.0, 0, 0])
        entry[0] += best
        entry[1] += len(batches)
        entry[2] += sum(len(x) for x in batches)
    # The fixed cost of a call: 5000 calls of one row, x = 0 (the path through the slot
    # centres at mid height) for the first UAV.
    start, goal, _, departure, batches = data["records"][0]
    cost = PathCost(scenario, start, goal, departure_s=departure, kernel=kernel)
    row = np.zeros((1, batches[0].shape[1]))
    one_row = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(5000):
            cost(row)
        one_row = min(one_row, (time.perf_counter() - t0) / 5000)
    return {"by_index": by_index, "digest": digest.hexdigest(), "one_row_s": one_row}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="paper:static-1")
    parser.add_argument("--algorithms", default="hho-pd,ssa")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--uavs", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3, help="passes per UAV in a process")
    parser.add_argument("--trees", default=".", help="comma-separated code trees")
    parser.add_argument("--kernel", default="numba", choices=["numba", "numpy"])
    parser.add_argument("--replay", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.replay:
        print(json.dumps(replay(Path(args.replay), args.kernel, args.repeats)))
        return

    trees = [str(Path(t).resolve()) for t in args.trees.split(",") if t]
    with tempfile.TemporaryDirectory(prefix="bench-objective-") as tmp:
        path = Path(tmp) / "batches.pickle"
        record(args, path)
        runs: dict[str, list[dict[str, object]]] = {t: [] for t in trees}
        for r in range(args.rounds):
            for tree in trees if r % 2 == 0 else trees[::-1]:
                env = dict(os.environ, PYTHONPATH=tree)
                out = subprocess.run(
                    [sys.executable, __file__, "--replay", str(path), "--kernel", args.kernel,
                     "--repeats", str(args.repeats)],
                    env=env, capture_output=True, text=True, check=True, timeout=3600,
                )  # fmt: skip
                runs[tree].append(json.loads(out.stdout.splitlines()[-1]))
    print(
        f"{args.scenario}, {args.uavs} UAVs, {args.algorithms} x {args.seeds} seeds, protocol "
        f"settings; {args.kernel} kernel; medians of {args.rounds} alternating processes per "
        f"tree (each the best of {args.repeats} passes)"
    )
    first = trees[0]
    totals: dict[str, float] = {}
    for tree in trees:
        indices = sorted(int(k) for k in runs[tree][0]["by_index"])  # type: ignore[union-attr]
        total = 0.0
        cells = []
        for u in indices:
            seconds = statistics.median(run["by_index"][str(u)][0] for run in runs[tree])  # type: ignore[index]
            calls, rows = runs[tree][0]["by_index"][str(u)][1:]  # type: ignore[index]
            total += seconds
            cells.append(
                f"u={u} {seconds / calls * 1e6:5.1f} us/call {seconds / rows * 1e9:4.0f} ns/row"
            )
        totals[tree] = total
        ratio = f", {total / totals[first]:.3f}x of the first tree" if tree != first else ""
        one_row = statistics.median(run["one_row_s"] for run in runs[tree])  # type: ignore[misc]
        print(f"{tree}: total {total:.3f} s{ratio}; a one-row call (x = 0) {one_row * 1e6:.2f} us")
        print("    " + "; ".join(cells))
    digests = {run["digest"] for tree in trees for run in runs[tree]}
    print(f"costs bitwise identical across trees and rounds: {len(digests) == 1}")


if __name__ == "__main__":
    main()
