"""numba's on-disk cache (``cache=True``) keyed by what the compiled code is bound to besides
numba itself.

numba keys a cache entry by the source file's hash, numba's version, the signature, the CPU
and the function's bytecode, not by numpy: two interpreters with one numba and different
numpy builds (two virtual environments on one checkout) share ``__pycache__`` and load each
other's code. For :mod:`mission._numba_flight` that code calls the BLAS functions by the
names the compiling numpy has (numpy 1.26's ``cblas_dgemv64_``, numpy 2's
``scipy_cblas_dgemv64_``); loaded under the other numpy the name is unresolved, the call goes
to address 0 and the process dies with a segmentation fault, before any check can run. numba
also lowers a few numpy functions differently by numpy version.

:func:`keyed_njit` compiles as ``njit(cache=True)`` does, with ``key`` (a short string) both
in every cache file's name (each key has its own index and data files: nothing shared to race
on, and switching back and forth keeps both caches warm) and in the index key (an entry found
in a file of another key, e.g. copied, is a miss, not a load). It replaces the dispatcher's
cache with a subclass of numba's :class:`~numba.core.caching.FunctionCache` (what
``Dispatcher.enable_caching`` installs): numba has no public option for an extra key (numba
issue 9304).

Imported only by the numba kernel modules (it imports numba).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

from numba import njit
from numba.core.caching import CompileResultCacheImpl, FunctionCache


def fingerprint(*parts: object) -> str:
    """A short (16 hex digits) hash of ``parts``' ``repr``, for :func:`keyed_njit`."""
    return hashlib.sha256(repr(parts).encode()).hexdigest()[:16]


def keyed_njit(key: str, **options: Any) -> Callable[[Callable], Any]:
    """A decorator: ``njit(**options)`` with numba's on-disk cache keyed by ``key`` too (the
    module doc). ``options`` are numba's, without ``cache``."""

    class Impl(CompileResultCacheImpl):
        def get_filename_base(self, fullname: str, abiflags: str) -> str:
            return super().get_filename_base(f"{fullname}.{key}", abiflags)

    class Cache(FunctionCache):
        _impl_class = Impl

        def _index_key(self, sig, codegen):
            return (*super()._index_key(sig, codegen), key)

    Cache.key = key

    def decorate(fn: Callable) -> Any:
        dispatcher = njit(**options)(fn)
        dispatcher._cache = Cache(dispatcher.py_func)
        return dispatcher

    return decorate


def cache_key(dispatcher: Any) -> str | None:
    """The ``key`` a dispatcher of :func:`keyed_njit` caches under (``None``: another cache)."""
    return getattr(dispatcher._cache, "key", None)
