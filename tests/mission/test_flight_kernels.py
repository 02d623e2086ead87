"""The compiled flight kernels (:mod:`mission._numba_flight`) against the numpy code.

The BINN step, the threat test, the route queries and the flight report's distances have a
numba-compiled twin that must give the same bits as the numpy code (the benchmark's flights
may not change with the kernel): the self-check on seeded random inputs, the pinned protocol
flights flown both ways and compared to the bit, ``binn_step`` with either kernel, the
fallback to numpy when numba is missing or the self-check fails, and the on-disk cache keyed by
numpy's BLAS binding (code compiled against another numpy's BLAS symbols is never loaded).
"""

from __future__ import annotations

import json
import os
import shutil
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


def _run(script: str, *args: str, **env_vars: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **env_vars)
    env.pop(kernels.KERNEL_ENV, None)
    return subprocess.run(
        [sys.executable, "-c", script, *args], env=env, capture_output=True, text=True, timeout=180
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


def test_every_compiled_kernel_caches_under_numpy_s_binding():
    """Every kernel of both modules has the cache keyed by numpy (the flight kernels by the
    BLAS functions they call, the planning kernels by numpy's version)."""
    from numba.core.registry import CPUDispatcher

    from mission import _numba_flight as nf
    from mission import _numba_kernels as nk
    from mission._numba_cache import cache_key

    binding = nf.blas_binding()
    assert binding[0] == np.__version__
    assert binding[2] in ("cblas_dgemv64_", "scipy_cblas_dgemv64_")
    assert binding[3] != "?" and Path(binding[3]).is_file()
    for module, key in ((nf, nf.BLAS_FINGERPRINT), (nk, nk.NUMPY_KEY)):
        dispatchers = [v for v in vars(module).values() if isinstance(v, CPUDispatcher)]
        assert len(dispatchers) >= 8
        assert {cache_key(d) for d in dispatchers} == {key}
    assert nk.NUMPY_KEY.startswith("numpy" + np.__version__.split("+")[0])


# A fresh interpreter that calls the BLAS kernels with the cache in $NUMBA_CACHE_DIR and prints
# its fingerprint and cache hits and misses. With the argument "other" it stands for another
# numpy build: another version (so another fingerprint) and other BLAS symbol names in the code
# it compiles (aliases of the real functions, which no other process registers: loaded there,
# that code would call address 0, as numpy 1.26's code did under numpy 2).
CACHE_PROBE = """
import json, sys
import numba  # checks numpy's version before it is faked
import numpy as np
other = sys.argv[1] == "other"
if other:
    np.__version__ += "rc1"  # numba parses it
import llvmlite.binding as llvm
from mission import _numba_flight as nf
if other:
    for name in ("_DGEMV", "_DDOT"):
        real = getattr(nf, name)
        llvm.add_symbol("other_" + real, llvm.address_of_symbol(real))
        setattr(nf, name, "other_" + real)
rng = np.random.default_rng(7)
a, x = rng.normal(size=(17, 17)), rng.normal(size=17)
assert np.array_equal(nf.gemv(a, x), a @ x) and nf.ddot(x, a[0]) == x @ a[0]
stats = [d.stats for d in (nf.gemv, nf.ddot)]
print(json.dumps({
    "fingerprint": nf.BLAS_FINGERPRINT,
    "symbol": nf._DGEMV,
    "hits": sum(sum(s.cache_hits.values()) for s in stats),
    "misses": sum(sum(s.cache_misses.values()) for s in stats),
}))
"""


def _probe(cache: Path, binding: str) -> dict:
    out = _run(CACHE_PROBE, binding, NUMBA_CACHE_DIR=str(cache))
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    return json.loads(out.stdout.splitlines()[-1])


def test_a_cache_written_under_another_blas_binding_is_not_loaded(tmp_path):
    """The cache of another numpy build is a miss (then compiled and cached anew), even when its
    files are found under this binding's names; this binding's own cache is a hit; both
    coexist in one cache directory."""
    other = _probe(tmp_path, "other")
    assert (other["hits"], other["misses"]) == (0, 2)
    files = sorted(tmp_path.rglob("*.nb[ic]"))
    assert len(files) == 4 and all(f".{other['fingerprint']}-" in p.name for p in files)
    assert any(other["symbol"].encode() in p.read_bytes() for p in files)
    from mission import _numba_flight as nf

    mine = nf.BLAS_FINGERPRINT
    assert other["fingerprint"] != mine
    for p in files:  # as if the file names did not tell the bindings apart
        shutil.copy(p, p.with_name(p.name.replace(other["fingerprint"], mine)))
    first = _probe(tmp_path, "this")
    assert (first["fingerprint"], first["hits"], first["misses"]) == (mine, 0, 2)
    assert _probe(tmp_path, "this")["hits"] == 2
    back = _probe(tmp_path, "other")
    assert (back["fingerprint"], back["hits"], back["misses"]) == (other["fingerprint"], 2, 0)
