"""The compiled flight kernels (:mod:`mission._numba_flight`) against the numpy code.

The BINN step, the threat test, the route queries and the flight report's distances have a
numba-compiled twin that must give the same bits as the numpy code (the benchmark's flights
may not change with the kernel): the self-check on seeded random inputs, the pinned protocol
flights flown both ways and compared to the bit, ``binn_step`` with either kernel, and the
fallback to numpy when numba is missing or the self-check fails.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mission import kernels
from mission.binn import BinnParams, Obstacles, StaticWorld, UavState, binn_step
from mission.flight import GlobalPath, world_of
from mission.scenario import load_scenario
from mission.terrain import Terrain
from tests.mission.test_flight_pins import _fly, _load, _step_inputs

ROOT = Path(__file__).resolve().parents[2]


def test_the_self_check_passes_on_many_inputs():
    nb = kernels.numba_flight_kernels("numba")
    assert nb is not None
    assert nb.self_check(400) == ""


@pytest.mark.parametrize("index", range(5))
def test_pinned_flights_are_the_same_bits_with_either_kernel(monkeypatch, index):
    meta, arrays = _load()
    case = meta["flights"][index]
    paths = [
        GlobalPath(j + 1, arrays[f"f{index}/path{j}"], case["departures"][j])
        for j in range(case["uavs"])
    ]
    got = {}
    for kernel in ("numpy", "numba"):
        monkeypatch.setenv(kernels.KERNEL_ENV, kernel)
        got[kernel] = _fly(case["scenario"], case["uavs"], paths, case["avoidance"])
    plain, fast = got["numpy"], got["numba"]
    for j in range(case["uavs"]):
        assert np.array_equal(fast["tracks"][j], plain["tracks"][j])
        assert np.array_equal(fast["tracks"][j], arrays[f"f{index}/track{j}"])
    assert fast["episodes"] == plain["episodes"]
    assert fast["collisions"] == plain["collisions"]
    assert fast["reached"] == plain["reached"] == case["reached"]
    assert fast["end_t"] == plain["end_t"]


def test_binn_step_is_the_same_with_either_kernel():
    """The pins' step inputs, with the default parameters, ``target_way`` and another period;
    with the scenario's world, a heightmap world (numpy in both) and none."""
    heightmap = Terrain.from_array(np.arange(20.0).reshape(4, 5), cell=40.0)
    worlds = (
        world_of(load_scenario("paper:dynamic-1")),
        StaticWorld(heightmap, 2.0),
        None,
    )
    params = (BinnParams(), BinnParams(target_way=True), BinnParams(period_s=0.5))
    for i in range(60):
        inp = _step_inputs(i)
        state = UavState(inp["position"], inp["velocity"], 1.7)
        obstacles = Obstacles(inp["obstacles"], inp["obstacle_velocities"], inp["radii"])
        path = inp["path"] if len(inp["path"]) else None
        for world in worlds:
            for p in params:
                a, b = (
                    binn_step(
                        state,
                        obstacles,
                        p,
                        target=inp["target"],
                        path_points=path,
                        world=world,
                        kernel=kernel,
                    )
                    for kernel in ("numba", "numpy")
                )
                for name in vars(b):
                    assert np.array_equal(getattr(a, name), getattr(b, name)), (i, name)


def _run(script: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop(kernels.KERNEL_ENV, None)
    return subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=180
    )


FLY = """
from mission.flight import GlobalPath, fly_scenario
from mission.scenario import load_scenario
import numpy as np
s = load_scenario("paper:dynamic-1")
path = GlobalPath(1, np.array([[10.0, 50.0, 6.0], [60.0, 50.0, 6.0], [130.0, 10.0, 7.0]]))
flight = fly_scenario(s, [path])
assert flight.uavs[0].reached_goal and flight.uavs[0].episodes
"""


REFUSED = """
try:
    kernels.numba_flight_kernels("numba")
except RuntimeError as exc:
    print(exc)
"""


def test_without_numba_the_flights_use_numpy_and_numba_is_refused():
    script = "\n".join(
        [
            "import sys",
            "sys.modules['numba'] = None",
            "from mission import kernels",
            "from mission.binn import step_kernels",
            "assert step_kernels() is None",
            FLY,
            REFUSED,
        ]
    )
    out = _run(script)
    assert out.returncode == 0, out.stderr
    assert "flight kernels were asked for" in out.stdout
    assert "numba is not installed" in out.stdout


def test_a_failed_self_check_falls_back_to_numpy_with_a_warning():
    """As on a numpy or BLAS whose evaluation order the kernels do not reproduce."""
    script = "\n".join(
        [
            "import warnings",
            "from mission import _numba_flight, kernels",
            "_numba_flight.self_check = lambda: 'the compiled BINN step differs (case 3)'",
            "with warnings.catch_warnings(record=True) as caught:",
            "    warnings.simplefilter('always')",
            "    assert kernels.numba_flight_kernels() is None",
            "print([str(w.message) for w in caught])",
            FLY,
            REFUSED,
        ]
    )
    out = _run(script)
    assert out.returncode == 0, out.stderr
    assert "compiled flight kernels are not used" in out.stdout
    assert out.stdout.count("the compiled BINN step differs (case 3)") == 2
