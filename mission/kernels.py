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
second, see ``bench/bench_plan.py``).
"""

from __future__ import annotations

import os
import threading
import warnings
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
    choice = requested(kernel)
    if choice == "numpy":
        return None
    module = _load()
    if module is None and choice == "numba":
        why = _failure[0] if _failure else "numba is not installed"
        raise RuntimeError(
            f"the numba kernels were asked for ({KERNEL_ENV}=numba or kernel='numba') but are "
            f"not available: {why} (pip install 'binn-hho-planner[fast]')"
        )
    return module


def active(kernel: str | None = None) -> str:
    """``"numba"`` or ``"numpy"``: what :func:`numba_kernels` gives for ``kernel``."""
    return "numpy" if numba_kernels(kernel) is None else "numba"


def _load() -> ModuleType | None:
    """Import and warm up the compiled kernels once per process (``None`` when unusable)."""
    if "module" in _loaded:
        return _loaded["module"]
    with _lock:
        if "module" in _loaded:
            return _loaded["module"]
        module: ModuleType | None = None
        try:
            import numba  # noqa: F401
        except ImportError:
            _failure.append("numba is not installed")
        else:
            try:
                from mission import _numba_kernels as module

                module.warm_up()
            except Exception as exc:  # a numba that cannot compile these kernels
                module = None
                _failure.append(f"{type(exc).__name__}: {exc}".splitlines()[0])
                warnings.warn(
                    f"numba is installed but its kernels failed to compile ({_failure[0]}); "
                    "using the numpy kernels",
                    RuntimeWarning,
                    stacklevel=3,
                )
        _loaded["module"] = module
        return module
