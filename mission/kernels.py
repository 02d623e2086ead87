"""Choice of the compiled (numba) or pure-numpy kernels of the hot paths.

The path cost (:class:`mission.cost.PathCost`) and the optimizers' steps (HHO and HHO-PD,
PSO, SSA: :mod:`mission.optim`) each have two implementations that compute the same numbers, to the bit (the compiled loops add in
numpy's order and call the same C library functions; ``docs/planning.md``): plain numpy (always
available, a few dozen array operations per call) and numba-compiled loops
(:mod:`mission._numba_kernels`, used when the optional dependency ``numba`` is installed:
``pip install "binn-hho-planner[fast]"``). Which one runs:

* ``MISSION_KERNEL=auto`` (the default, also when the variable is unset or empty): numba when
  it imports and its kernels compile, else numpy (with one warning when numba is installed but
  fails, naming the error);
* ``MISSION_KERNEL=numba``: numba, or :class:`RuntimeError` when it is not available;
* ``MISSION_KERNEL=numpy``: numpy even when numba is installed.

Objects that use a kernel also take ``kernel="auto" | "numba" | "numpy"`` to override the
variable. numba is imported only when a kernel is first asked for, so ``import mission`` stays
as quick as before. Compiled code is cached on disk (``cache=True``: numba's ``__pycache__``
next to the module, else its user-wide cache directory, or ``$NUMBA_CACHE_DIR``), so only the
first process ever pays the compilation (a few seconds); later ones load it (a fraction of a
second, see ``bench/bench_plan.py``). The cache is keyed by numpy too (by its version; the
flight kernels by its BLAS binding: :mod:`mission._numba_cache`), so interpreters with
different numpy builds on one checkout each compile and keep their own entries.
"""

from __future__ import annotations

import os
import threading
import warnings
from collections.abc import Callable
from types import ModuleType

KERNEL_ENV = "MISSION_KERNEL"
KERNELS = ("auto", "numba", "numpy")

_lock = threading.Lock()
_loaded: dict[str, ModuleType | None] = {}
_failure: list[str] = []


def requested(kernel: str | None = None) -> str:
    """The kernel asked for: ``kernel`` if given, else ``$MISSION_KERNEL`` (default ``auto``).

    Raises:
        ValueError: an unknown name (the message names the variable when it came from there).
    """
    source = "kernel"
    if kernel is None:
        kernel = os.environ.get(KERNEL_ENV, "").strip().lower() or "auto"
        source = KERNEL_ENV
    if kernel not in KERNELS:
        raise ValueError(f"{source} must be one of {list(KERNELS)}, got {kernel!r}")
    return kernel


def numba_kernels(kernel: str | None = None) -> ModuleType | None:
    """The compiled kernels module if ``kernel`` (see :func:`requested`) selects numba and it is
    usable, else ``None`` (use numpy).

    Raises:
        RuntimeError: ``numba`` was asked for explicitly and is not available.
    """
    return _chosen(kernel, _load, _failure, "kernels")


def _chosen(
    kernel: str | None, load: Callable[[], ModuleType | None], failure: list[str], what: str
) -> ModuleType | None:
    """``load()`` unless ``kernel`` selects numpy; RuntimeError naming the first ``failure``
    when numba was asked for and ``load()`` gives None."""
    choice = requested(kernel)
    if choice == "numpy":
        return None
    module = load()
    if module is None and choice == "numba":
        why = failure[0] if failure else "numba is not installed"
        raise RuntimeError(
            f"the numba {what} were asked for ({KERNEL_ENV}=numba or kernel='numba') but are "
            f"not available: {why} (pip install 'binn-hho-planner[fast]')"
        )
    return module


def numba_flight_kernels(kernel: str | None = None) -> ModuleType | None:
    """The compiled BINN step and threat test (:mod:`mission._numba_flight`) if ``kernel``
    selects numba and they are usable, else ``None`` (numpy), as :func:`numba_kernels`. Usable
    also means that they passed their check against the numpy code
    (:func:`mission._numba_flight.self_check`): they must give the same bits, and do so only
    with numpy's own evaluation order.

    Raises:
        RuntimeError: ``numba`` was asked for explicitly and the kernels are not available.
    """
    return _chosen(kernel, _load_flight, _flight_failure, "flight kernels")


_flight_failure: list[str] = []


def _load_flight() -> ModuleType | None:
    """Import, warm up and check the compiled flight kernels once per process."""

    def load() -> tuple[ModuleType | None, str]:
        from mission import _numba_flight

        return _numba_flight, _numba_flight.self_check()

    return _load_once(
        "flight",
        _flight_failure,
        load,
        "numba is installed but the compiled flight kernels are not used ({}); "
        "using the numpy code",
    )


def active(kernel: str | None = None) -> str:
    """``"numba"`` or ``"numpy"``: what :func:`numba_kernels` gives for ``kernel``."""
    return "numpy" if numba_kernels(kernel) is None else "numba"


def _load() -> ModuleType | None:
    """Import and warm up the compiled kernels once per process (``None`` when unusable)."""

    def load() -> tuple[ModuleType | None, str]:
        from mission import _numba_kernels

        _numba_kernels.warm_up()
        return _numba_kernels, ""

    return _load_once(
        "module",
        _failure,
        load,
        "numba is installed but its kernels failed to compile ({}); using the numpy kernels",
    )


def _load_once(
    key: str,
    failure: list[str],
    load: Callable[[], tuple[ModuleType | None, str]],
    warning: str,
) -> ModuleType | None:
    """``load()`` (the module and what is wrong with it, ``""`` for nothing) once per process
    under ``key``; ``None`` when numba is missing, the load raises or reports a problem (then
    recorded in ``failure`` and warned about with ``warning``, ``{}`` the problem)."""
    if key in _loaded:
        return _loaded[key]
    with _lock:
        if key in _loaded:
            return _loaded[key]
        module: ModuleType | None = None
        try:
            import numba  # noqa: F401
        except ImportError:
            failure.append("numba is not installed")
        else:
            try:
                module, problem = load()
            except Exception as exc:  # a numba that cannot compile or run these kernels
                module, problem = None, f"{type(exc).__name__}: {exc}".splitlines()[0]
            if problem:
                module = None
                failure.append(problem)
                warnings.warn(warning.format(problem), RuntimeWarning, stacklevel=4)
        _loaded[key] = module
        return module
