"""numba-compiled kernels of the flight simulation and its report (optional; see
:mod:`mission.kernels`): the BINN step, the visibility and threat test, the route's stretch,
projection and path following, the report's track distances and terrain clearances.

Each kernel computes exactly what the numpy code it replaces computes, to the bit, not only to
rounding: the flights of the benchmark (``docs/experiments.md``) must not change with the
kernel. That takes reproducing numpy's own evaluation order where it is not the plain one, as
measured on numpy 1.26 with OpenBLAS on x86-64 (AVX2 + FMA):

* a sum along a last axis of length 3 or 7 (``a.sum(-1)`` of a 2-D or 3-D array) adds from the
  first element on, ``(x0 + x1) + x2``;
* ``numpy.einsum("nkc,nkc->nk")`` and ``einsum("ij,ij->i")`` with 3 terms add the products
  as ``(p0 + p2) + p1`` (its SIMD loop sums a 4-lane vector with a zero in the last lane);
* ``numpy.interp`` is its C loop's formula with its special cases;
* a matrix product with an inner dimension of 3 and more than one column (OpenBLAS ``dgemm``)
  is the fused chain ``fma(a2, b2, fma(a1, b1, a0 * b0))``;
* a matrix-vector product (OpenBLAS ``dgemv``, e.g. the 17 x 17 lateral weights) and a dot
  product of two vectors (``ddot``) have kernel-specific orders: they call the very BLAS
  functions numpy calls (the ones numpy's own extension resolves, registered with LLVM by
  name so that the compiled code can be cached: it holds the name, not the address), with
  numpy's arguments; the cache is keyed by that binding (:data:`BLAS_FINGERPRINT`: numpy's
  version, extension, the functions' names and libraries), so that code compiled under
  another numpy, which names them differently, is never loaded (it would call address 0);
* ``exp`` and ``sqrt`` are the C library's (numpy's float64 ``exp`` is the C library's without
  AVX-512; ``sqrt`` is correctly rounded everywhere); no fast-math.

:func:`self_check` runs every kernel against the numpy code on seeded random inputs; the loader
(:func:`mission.kernels.numba_flight_kernels`) uses the kernels only when it passes, so a numpy
or BLAS with another order falls back to numpy instead of flying differently.

Only :mod:`mission.kernels` imports this module (it imports numba).
"""

from __future__ import annotations

import ctypes
import math
import os

import llvmlite.binding as llvm
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from mission._numba_cache import fingerprint, keyed_njit

try:  # numpy 2
    from numpy._core import _multiarray_umath
except ImportError:  # numpy 1
    from numpy.core import _multiarray_umath


class _DlInfo(ctypes.Structure):
    _fields_ = [
        ("dli_fname", ctypes.c_char_p),
        ("dli_fbase", ctypes.c_void_p),
        ("dli_sname", ctypes.c_char_p),
        ("dli_saddr", ctypes.c_void_p),
    ]


def _library_of(address: int) -> str:
    """The shared library that holds ``address`` (``dladdr``; ``"?"`` where unknown)."""
    try:
        dladdr = ctypes.CDLL(None).dladdr
    except (AttributeError, OSError, TypeError):  # no dladdr (Windows)
        return "?"
    dladdr.argtypes = [ctypes.c_void_p, ctypes.POINTER(_DlInfo)]
    info = _DlInfo()
    if not dladdr(address, ctypes.byref(info)) or not info.dli_fname:
        return "?"
    return os.path.realpath(os.fsdecode(info.dli_fname))


def _blas_symbol(*names: str) -> tuple[str, str]:
    """Register the first of ``names`` that numpy's extension module resolves (it searches
    the BLAS numpy links) with LLVM under its own name; the name and the library it is in.

    The compiled code refers to the function by that name only (a relocation resolved when the
    code is loaded, from the cache too), never by its address, which changes from process to
    process.

    Raises:
        RuntimeError: none resolves (numpy without an ILP64 OpenBLAS).
    """
    lib = ctypes.CDLL(_multiarray_umath.__file__)
    for name in names:
        try:
            address = ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
        except AttributeError:
            continue
        llvm.add_symbol(name, address)
        return name, _library_of(address)
    raise RuntimeError(f"numpy's BLAS has none of {', '.join(names)}")


(_DGEMV, _DGEMV_LIB) = _blas_symbol("cblas_dgemv64_", "scipy_cblas_dgemv64_")
(_DDOT, _DDOT_LIB) = _blas_symbol("cblas_ddot64_", "scipy_cblas_ddot64_")


def blas_binding() -> tuple[str, ...]:
    """What the compiled code is bound to besides numba's own: numpy's version and extension
    module, the BLAS functions' names (the compiled calls' targets) and their libraries."""
    return (
        np.__version__,
        os.path.realpath(_multiarray_umath.__file__),
        _DGEMV,
        _DGEMV_LIB,
        _DDOT,
        _DDOT_LIB,
    )


#: A short hash of :func:`blas_binding`, in every cache entry's file name and index key
#: (:mod:`mission._numba_cache`): code compiled against another numpy's BLAS is never loaded.
BLAS_FINGERPRINT = "blas" + fingerprint(*blas_binding())
_jit = keyed_njit(BLAS_FINGERPRINT, error_model="numpy", nogil=True)


_COL_MAJOR = 102
_TRANS = 112


@intrinsic
def _fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's ``llvm.fma``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@intrinsic
def _gemv_call(typingctx, m, n, a, x, y):
    """``y = a @ x`` for a C-contiguous (m, n) ``a`` as numpy's matmul asks OpenBLAS for it:
    ``cblas_dgemv(ColMajor, Trans, n, m, 1, a, n, x, 1, 0, y, 1)``."""
    sig = types.void(types.int64, types.int64, a, x, y)

    def codegen(context, builder, signature, args):
        i32, i64, d = ir.IntType(32), ir.IntType(64), ir.DoubleType()
        ptr = d.as_pointer()
        fnty = ir.FunctionType(
            ir.VoidType(), [i32, i32, i64, i64, d, ptr, i64, ptr, i64, d, ptr, i64]
        )
        fn = cgutils.get_or_insert_function(builder.module, fnty, _DGEMV)
        mm, nn, aa, xx, yy = args
        data = [
            cgutils.create_struct_proxy(t)(context, builder, value=v).data
            for t, v in zip(signature.args[2:], (aa, xx, yy), strict=True)
        ]
        one, zero = ir.Constant(d, 1.0), ir.Constant(d, 0.0)
        inc = ir.Constant(i64, 1)
        builder.call(
            fn,
            [
                ir.Constant(i32, _COL_MAJOR),
                ir.Constant(i32, _TRANS),
                nn,
                mm,
                one,
                data[0],
                nn,
                data[1],
                inc,
                zero,
                data[2],
                inc,
            ],
        )
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _ddot_call(typingctx, n, x, y):
    """``x @ y`` of two contiguous vectors as numpy asks OpenBLAS for it:
    ``cblas_ddot(n, x, 1, y, 1)``."""
    sig = types.float64(types.int64, x, y)

    def codegen(context, builder, signature, args):
        i64, d = ir.IntType(64), ir.DoubleType()
        ptr = d.as_pointer()
        fnty = ir.FunctionType(d, [i64, ptr, i64, ptr, i64])
        fn = cgutils.get_or_insert_function(builder.module, fnty, _DDOT)
        nn, xx, yy = args
        xd = cgutils.create_struct_proxy(signature.args[1])(context, builder, value=xx).data
        yd = cgutils.create_struct_proxy(signature.args[2])(context, builder, value=yy).data
        inc = ir.Constant(i64, 1)
        return builder.call(fn, [nn, xd, inc, yd, inc])

    return sig, codegen


@_jit
def gemv(a, x):
    """``a @ x`` (numpy's bits) for a C-contiguous (m, n) ``a`` and a contiguous (n,) ``x``."""
    m, n = a.shape
    y = np.empty(m)
    _gemv_call(m, n, a, x, y)
    return y


@_jit
def ddot(x, y):
    """``x @ y`` (numpy's bits) of two contiguous vectors of the same length."""
    return _ddot_call(x.shape[0], x, y)


@_jit
def _ein3(a0, a1, a2, b0, b1, b2):
    """One element of ``einsum("nkc,nkc->nk")`` with c = 3 (module doc)."""
    return (a0 * b0 + a2 * b2) + a1 * b1


# ---------------------------------------------------------------------------------------------
# The threat test of mission.flight._threats


@_jit
def threats(times, pts, positions, velocities, reach, seen):
    """``seen & (closest approach < reach)`` of :func:`mission.flight._threats` for a planned
    future of at least two rows: ``times`` (M,) s from now, ``pts`` (M, 3), the tick's
    ``positions``/``velocities`` (K, 3) and ``reach`` (K,); ``seen`` (K,) the rows seen (left
    alone: the result is a new array)."""
    m = times.shape[0]
    k = positions.shape[0]
    out = np.zeros(k, dtype=np.bool_)
    for j in range(k):
        if not seen[j]:
            continue
        px, py, pz = positions[j, 0], positions[j, 1], positions[j, 2]
        vx, vy, vz = velocities[j, 0], velocities[j, 1], velocities[j, 2]
        best = np.inf
        for i in range(m - 1):
            t0 = times[i]
            dt = max(times[i + 1] - t0, 1e-12)
            sx = (pts[i + 1, 0] - pts[i, 0]) / dt
            sy = (pts[i + 1, 1] - pts[i, 1]) / dt
            sz = (pts[i + 1, 2] - pts[i, 2]) / dt
            r0x = pts[i, 0] - (px + vx * t0)
            r0y = pts[i, 1] - (py + vy * t0)
            r0z = pts[i, 2] - (pz + vz * t0)
            rvx, rvy, rvz = sx - vx, sy - vy, sz - vz
            vv = _ein3(rvx, rvy, rvz, rvx, rvy, rvz)
            rv = _ein3(r0x, r0y, r0z, rvx, rvy, rvz)
            tau = min(max(-rv / max(vv, 1e-12), 0.0), dt)
            cx = r0x + rvx * tau
            cy = r0y + rvy * tau
            cz = r0z + rvz * tau
            d = math.sqrt(_ein3(cx, cy, cz, cx, cy, cz))
            if d < best:
                best = d
        out[j] = best < reach[j]
    return out


# ---------------------------------------------------------------------------------------------
# A global path's arc-length queries (mission.flight._Route) and the threat test before it


@_jit
def _pymax(a, b):
    """Python's ``max(a, b)`` (``a`` unless ``b > a``: the same zero's sign)."""
    return b if b > a else a


@_jit
def _pymin(a, b):
    """Python's ``min(a, b)``."""
    return b if b < a else a


@_jit
def route_at(arc, pts, s, out):
    """:meth:`mission.flight._Route.at` into ``out`` (3,): the position at arc length ``s``."""
    n = arc.shape[0]
    s = _pymin(_pymax(s, 0.0), arc[n - 1])
    j = np.searchsorted(arc, s, side="right") - 1
    if j >= n - 1:
        out[:] = pts[n - 1]
        return
    s0 = arc[j]
    if s0 == s:
        out[:] = pts[j]
        return
    ds = arc[j + 1] - s0
    off = s - s0
    for c in range(3):
        a = pts[j, c]
        out[c] = (pts[j + 1, c] - a) / ds * off + a


@_jit
def route_stretch(arc, pts, s0, s1, lead):
    """:meth:`mission.flight._Route.stretch`: arc lengths (n,) and points (n, 3) of [s0, s1]
    after ``lead`` rows (their points left for the caller)."""
    length = arc[arc.shape[0] - 1]
    s0 = _pymin(_pymax(s0, 0.0), length)
    s1 = _pymin(_pymax(s1, s0), length)
    i0 = np.searchsorted(arc, s0, side="right")
    i1 = max(np.searchsorted(arc, s1, side="left"), i0)
    n = lead + i1 - i0 + 2
    arcs = np.empty(n)
    out = np.empty((n, 3))
    for r in range(i1 - i0):
        arcs[lead + 1 + r] = arc[i0 + r]
        out[lead + 1 + r] = pts[i0 + r]
    for r in range(lead + 1):
        arcs[r] = s0
    arcs[n - 1] = s1
    route_at(arc, pts, s0, out[lead])
    route_at(arc, pts, s1, out[n - 1])
    return arcs, out


@_jit
def project(arc, pts, s_from, s_to, point):
    """:meth:`mission.flight._Route.project` (``closest_on_stretch`` of the stretch): the arc
    length of the closest point of [s_from, s_to] to ``point`` and its distance."""
    arcs, spts = route_stretch(arc, pts, s_from, s_to, 0)
    n = arcs.shape[0]
    if n < 2 or arcs[n - 1] - arcs[0] < 1e-12:
        off = np.empty(3)
        for c in range(3):
            off[c] = spts[0, c] - point[c]
        return arcs[0], math.sqrt(ddot(off, off))
    best = np.inf
    best_arc = 0.0
    for i in range(n - 1):
        ax, ay, az = spts[i, 0], spts[i, 1], spts[i, 2]
        abx, aby, abz = spts[i + 1, 0] - ax, spts[i + 1, 1] - ay, spts[i + 1, 2] - az
        ab2 = max(_ein3(abx, aby, abz, abx, aby, abz), 1e-18)
        u = _ein3(point[0] - ax, point[1] - ay, point[2] - az, abx, aby, abz) / ab2
        u = min(max(u, 0.0), 1.0)
        cx = ax + abx * u - point[0]
        cy = ay + aby * u - point[1]
        cz = az + abz * u - point[2]
        d = math.sqrt((cx * cx + cy * cy) + cz * cz)
        if d < best or i == 0:
            best = d
            best_arc = arcs[i] + u * (arcs[i + 1] - arcs[i])
    return best_arc, best


@_jit
def follow(arc, pts, s, off_path, position, t0, t1, speed):
    """:meth:`mission.flight._Uav.follow` from arc length ``s`` at ``position`` over the tick
    [t0, t1]: the new track rows (n, 4) ``[t, x, y, z]``, the end position (3,), the velocity
    flown (3,) and the end's arc length."""
    n_arc = arc.shape[0]
    length = arc[n_arc - 1]
    s_new = s + speed * (t1 - t0)
    if off_path:
        end_s = _pymin(s_new, length)
        arcs = np.empty(2)
        fpts = np.empty((2, 3))
        arcs[0] = s
        arcs[1] = end_s
        fpts[0] = position
        route_at(arc, pts, end_s, fpts[1])
    else:
        s0 = _pymin(_pymax(s, 0.0), length)
        s1 = _pymin(_pymax(s_new, s0), length)
        i0 = np.searchsorted(arc, s0, side="right")
        i1 = max(np.searchsorted(arc, s1, side="left"), i0)
        n = i1 - i0 + 2
        arcs = np.empty(n)
        fpts = np.empty((n, 3))
        arcs[0] = s0
        arcs[n - 1] = s1
        for r in range(i1 - i0):
            arcs[1 + r] = arc[i0 + r]
            fpts[1 + r] = pts[i0 + r]
        route_at(arc, pts, s0, fpts[0])
        route_at(arc, pts, s1, fpts[n - 1])
    n = arcs.shape[0]
    rows = np.empty((n - 1, 4))
    t_end = t0
    for r in range(1, n):
        t = t0 + (arcs[r] - s) / speed
        rows[r - 1, 0] = t
        rows[r - 1, 1:] = fpts[r]
        t_end = t
    span = max(t_end - t0, 1e-12)
    end = fpts[n - 1].copy()
    velocity = np.empty(3)
    for c in range(3):
        velocity[c] = (end[c] - position[c]) / span
    return rows, end, velocity, arcs[n - 1]


@_jit
def visible(positions, radii, own, position, sensor_range):
    """:func:`mission.flight._visible`: the rows (K,) whose surface is within
    ``sensor_range`` of ``position``, but row ``own`` (-1: none)."""
    k = positions.shape[0]
    seen = np.empty(k, dtype=np.bool_)
    for j in range(k):
        ox = positions[j, 0] - position[0]
        oy = positions[j, 1] - position[1]
        oz = positions[j, 2] - position[2]
        seen[j] = math.sqrt((ox * ox + oy * oy) + oz * oz) - radii[j] <= sensor_range
    if own >= 0:
        seen[own] = False
    return seen


@_jit
def future_threats(
    arc, pts, s, off_path, period, speed, horizon, position, positions, velocities, reach, seen
):
    """:func:`mission.flight._threats` from the seen rows on: the planned future of
    :meth:`mission.flight._Uav.future` (the route ``arc``/``pts``, arc length ``s``, back from
    an episode when ``off_path``), cut at ``horizon``, then :func:`threats`. Returns ``(True,
    threat)``, or ``(False, seen)`` when the future has fewer than two rows (the caller's
    case)."""
    s0 = s + (speed * period if off_path else 0.0)
    lead = 1 if off_path else 0
    arcs, fpts = route_stretch(arc, pts, s0, s + speed * horizon, lead)
    n = arcs.shape[0]
    times = np.empty(n)
    for i in range(n):
        times[i] = (arcs[i] - s) / speed
    times[0] = 0.0
    fpts[0] = position
    if n > 1 and times[n - 1] > horizon + 1e-9:
        m = 0
        for i in range(n):
            if times[i] <= horizon + 1e-9:
                times[m] = times[i]
                fpts[m] = fpts[i]
                m += 1
        times = times[:m]
        fpts = fpts[:m]
    if times.shape[0] < 2:
        return False, seen
    return True, threats(times, fpts, positions, velocities, reach, seen)


@_jit
def first_threat(
    arc,
    pts,
    s,
    off_path,
    period,
    speed,
    horizon,
    position,
    positions,
    velocities,
    radii,
    reach,
    own,
    sensor_range,
    seen,
    have_seen,
):
    """The first threatening row of :func:`mission.flight._threats` (``argmax`` of its
    mask), -1 when none, -2 when the planned future has fewer than two rows (the caller's
    case). ``seen`` the visible rows when ``have_seen``, else computed here (:func:`visible`
    with ``radii``, ``own`` and ``sensor_range``)."""
    if not have_seen:
        seen = visible(positions, radii, own, position, sensor_range)
    if not seen.any():
        return -1
    enough, threat = future_threats(
        arc, pts, s, off_path, period, speed, horizon, position, positions, velocities, reach, seen
    )
    if not enough:
        return -2
    for j in range(threat.shape[0]):
        if threat[j]:
            return j
    return -1


# ---------------------------------------------------------------------------------------------
# The flight report's distances between two tracks (mission.flight_report.pair_distances)


@_jit
def _interp_into(times, xp, fp, out):
    """``numpy.interp(times, xp, fp)`` into ``out``, numpy's formula and special cases (no
    NaN times): the end values outside, the vertex value on a vertex, else
    ``slope * (x - xp[j]) + fp[j]`` (from the other end when that is NaN)."""
    n = xp.shape[0]
    for i in range(times.shape[0]):
        x = times[i]
        j = np.searchsorted(xp, x, side="right") - 1
        if j < 0:
            out[i] = fp[0]
        elif j >= n - 1:
            out[i] = fp[n - 1]
        elif xp[j] == x:
            out[i] = fp[j]
        else:
            slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
            r = slope * (x - xp[j]) + fp[j]
            if np.isnan(r):
                r = slope * (x - xp[j + 1]) + fp[j + 1]
                if np.isnan(r) and fp[j] == fp[j + 1]:
                    r = fp[j]
            out[i] = r


@_jit
def pair_distances(a, b):
    """:func:`mission.flight_report.pair_distances` of the tracks ``a`` and ``b`` (rows ``[t,
    x, y, z]``): the merged times of their overlap and the smallest distance per stretch."""
    na, nb_ = a.shape[0], b.shape[0]
    t0 = max(a[0, 0], b[0, 0])
    t1 = min(a[na - 1, 0], b[nb_ - 1, 0])
    if t1 < t0:
        return np.zeros(0), np.zeros(0)
    merged = np.unique(np.concatenate((a[:, 0], b[:, 0])))
    inner = merged[(merged > t0) & (merged < t1)]
    times = np.unique(np.concatenate((inner, np.array([t0, t1]))))
    m = times.shape[0]
    ra = np.empty((3, m))
    rb = np.empty((3, m))
    for c in range(3):
        _interp_into(times, np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1 + c]), ra[c])
        _interp_into(times, np.ascontiguousarray(b[:, 0]), np.ascontiguousarray(b[:, 1 + c]), rb[c])
    rel = ra - rb
    if m == 1:
        out = np.empty(1)
        out[0] = math.sqrt((rel[0, 0] * rel[0, 0] + rel[1, 0] * rel[1, 0]) + rel[2, 0] * rel[2, 0])
        return times, out
    out = np.empty(m - 1)
    for i in range(m - 1):
        d0x, d0y, d0z = rel[0, i], rel[1, i], rel[2, i]
        dvx, dvy, dvz = rel[0, i + 1] - d0x, rel[1, i + 1] - d0y, rel[2, i + 1] - d0z
        vv = max(_ein3(dvx, dvy, dvz, dvx, dvy, dvz), 1e-18)
        u = min(max(-_ein3(d0x, d0y, d0z, dvx, dvy, dvz) / vv, 0.0), 1.0)
        cx, cy, cz = d0x + dvx * u, d0y + dvy * u, d0z + dvz * u
        out[i] = math.sqrt((cx * cx + cy * cy) + cz * cz)
    return times, out


@_jit
def terrain_clearance(track, sample, base, peaks):
    """:func:`mission.flight_report.terrain_clearance` over a peaks terrain (``base``,
    ``peaks`` rows ``x, y, height, 1/sx, 1/sy``): the times and heights above the ground of
    the samples every ``sample`` units along the track (at least one per row)."""
    n = track.shape[0]
    if n < 2:
        times = np.empty(1)
        heights = np.empty(1)
        times[0] = track[0, 0]
        heights[0] = track[0, 3] - _ground(track[0, 1], track[0, 2], base, peaks)
        return times, heights
    counts = np.empty(n - 1, dtype=np.int64)
    total = 0
    for i in range(n - 1):
        dx = track[i + 1, 1] - track[i, 1]
        dy = track[i + 1, 2] - track[i, 2]
        dz = track[i + 1, 3] - track[i, 3]
        seg = math.sqrt((dx * dx + dy * dy) + dz * dz)
        c = max(math.ceil(seg / sample), 1)
        counts[i] = c
        total += c
    times = np.empty(total + 1)
    heights = np.empty(total + 1)
    r = 0
    for i in range(n - 1):
        c = counts[i]
        for k in range(c):
            frac = k / c
            times[r] = track[i, 0] + (track[i + 1, 0] - track[i, 0]) * frac
            x = track[i, 1] + (track[i + 1, 1] - track[i, 1]) * frac
            y = track[i, 2] + (track[i + 1, 2] - track[i, 2]) * frac
            z = track[i, 3] + (track[i + 1, 3] - track[i, 3]) * frac
            heights[r] = z - _ground(x, y, base, peaks)
            r += 1
    i = n - 2
    times[r] = track[i, 0] + (track[i + 1, 0] - track[i, 0]) * 1.0
    x = track[i, 1] + (track[i + 1, 1] - track[i, 1]) * 1.0
    y = track[i, 2] + (track[i + 1, 2] - track[i, 2]) * 1.0
    z = track[i, 3] + (track[i + 1, 3] - track[i, 3]) * 1.0
    heights[r] = z - _ground(x, y, base, peaks)
    return times, heights


@_jit
def _ground(x, y, base, peaks):
    """:meth:`mission.terrain.Terrain.height` of a peaks terrain at one point."""
    npk = peaks.shape[0]
    if npk == 0:
        return base
    s = 0.0
    for q in range(npk):
        dx = (x - peaks[q, 0]) * peaks[q, 3]
        dy = (y - peaks[q, 1]) * peaks[q, 4]
        term = peaks[q, 2] * math.exp(-(dx * dx) - dy * dy)
        s = term if q == 0 else s + term
    return base + s


# ---------------------------------------------------------------------------------------------
# The BINN step of mission.binn._step

# Rows of the scalar table ``sc`` of :func:`binn_step` (see ``mission.binn._kernel_tables``).
(
    P_PERIOD,
    P_A,
    P_B,
    P_D,
    P_E,
    P_PATH_GAIN,
    P_SAFETY,
    P_HORIZON,
    P_DEPTH,
    P_FLOOR,
    P_THREAT_MARGIN,
    P_EMERGENCY,
    P_SETTLE,
    P_SUBSTEPS,
) = range(14)
N_PARAMS = 14

# Rows of the world table ``wd`` (see ``mission.binn._kernel_world``).
(W_HAS_TERRAIN, W_BASE, W_CLEARANCE, W_HAS_SIZE, W_SX, W_SY, W_SZ) = range(7)
N_WORLD = 7


@_jit
def _time_factor(start, period, end, floor):
    share = min(max((end - start) / (end - period), 0.0), 1.0)
    return floor + (1.0 - floor) * share


@_jit
def _margins(pts, wd, peaks, centres, radii, threat_margin, clearance, out):
    """:meth:`mission.binn.StaticWorld.margins` of the (N, 3) ``pts`` (peaks terrain or none)
    into ``out`` (N,)."""
    n = pts.shape[0]
    nt = radii.shape[0]
    has_terrain = wd[W_HAS_TERRAIN] != 0.0
    has_size = wd[W_HAS_SIZE] != 0.0
    for i in range(n):
        x, y, z = pts[i, 0], pts[i, 1], pts[i, 2]
        m = np.inf
        first = True
        if has_terrain:
            m = z - _ground(x, y, wd[W_BASE], peaks) - clearance
            first = False
        if nt:
            nearest = np.inf
            for q in range(nt):
                ox = x - centres[q, 0]
                oy = y - centres[q, 1]
                oz = z - centres[q, 2]
                d = math.sqrt((ox * ox + oy * oy) + oz * oz) - radii[q] - threat_margin
                if d < nearest or q == 0:
                    nearest = d
            m = nearest if first else min(m, nearest)
            first = False
        if has_size:
            inside = min(min(min(x, wd[W_SX] - x), min(y, wd[W_SY] - y)), min(z, wd[W_SZ] - z))
            m = inside if first else min(m, inside)
        out[i] = m


@_jit
def binn_step(
    p,
    frame,
    speed,
    tgt,
    obs_pos,
    obs_vel,
    obs_radii,
    path_pts,
    sc,
    static_times,
    later_factors,
    back_fractions,
    weights,
    unit,
    has_world,
    wd,
    peaks,
    centres,
    radii,
):
    """:func:`mission.binn._step` without ``target_way``, for a static world of a peaks
    terrain (or none), threats and a space (``has_world`` False: no world at all).

    ``p``, ``tgt`` (3,), ``frame`` (3, 3) the grid frame, ``obs_*`` the obstacles, ``path_pts``
    (P, 3) the path points (P = 0: none), ``sc`` the parameters (rows ``P_*``), the cached
    tables of :mod:`mission.binn` (``unit`` the candidates' unit directions in grid axes) and
    the world (``wd`` rows ``W_*``, ``peaks`` (Q, 5) rows
    ``x, y, height, 1/sx, 1/sy``, threat ``centres`` and ``radii``). Returns ``(chosen,
    candidates, directions, activities, inputs, reference_inputs, occupied, blocked, gaps)``.
    """
    nc = 17
    period = sc[P_PERIOD]
    e = sc[P_E]
    step = speed * period
    # The unit directions: _UNIT_DIRECTIONS @ frame, OpenBLAS dgemm's fused chain.
    dirs = np.empty((nc, 3))
    for i in range(nc):
        for j in range(3):
            acc = unit[i, 0] * frame[0, j]
            acc = _fma(unit[i, 1], frame[1, j], acc)
            dirs[i, j] = _fma(unit[i, 2], frame[2, j], acc)
    ns = static_times.shape[0]
    along = np.empty((ns, nc, 3))
    for s in range(ns):
        st = speed * static_times[s]
        for i in range(nc):
            for c in range(3):
                along[s, i, c] = p[c] + st * dirs[i, c]
    if has_world:
        cand = along[0].copy()
    else:
        cand = np.empty((nc, 3))
        for i in range(nc):
            for c in range(3):
                cand[i, c] = p[c] + step * dirs[i, c]

    k = obs_radii.shape[0]
    gap = np.full(nc, np.inf)
    severity = np.zeros(nc)
    escape = np.full(nc, np.inf)
    if k:
        end = 2.0 * period + sc[P_HORIZON]
        floor = sc[P_FLOOR]
        depth_scale = sc[P_DEPTH]
        vel = np.empty((nc, 3))
        for i in range(nc):
            for c in range(3):
                vel[i, c] = dirs[i, c] * speed
        rel0 = np.empty((k, 3))
        for j in range(k):
            for c in range(3):
                rel0[j, c] = p[c] - obs_pos[j, c]
        vo = np.empty(nc * k).reshape(nc, k)
        vr = np.empty(nc * k).reshape(nc, k)
        if k == 1:
            # (17, 3) @ (3, 1): numpy takes dgemv.
            vo[:, 0] = gemv(vel, obs_vel[0].copy())
            vr[:, 0] = gemv(vel, rel0[0].copy())
        else:
            for i in range(nc):
                for j in range(k):
                    acc = vel[i, 0] * obs_vel[j, 0]
                    acc = _fma(vel[i, 1], obs_vel[j, 1], acc)
                    vo[i, j] = _fma(vel[i, 2], obs_vel[j, 2], acc)
                    acc = vel[i, 0] * rel0[j, 0]
                    acc = _fma(vel[i, 1], rel0[j, 1], acc)
                    vr[i, j] = _fma(vel[i, 2], rel0[j, 2], acc)
        for i in range(nc):
            vv = (vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1]) + vel[i, 2] * vel[i, 2]
            g = np.inf
            sev = 0.0
            esc = np.inf
            for j in range(k):
                ovx, ovy, ovz = obs_vel[j, 0], obs_vel[j, 1], obs_vel[j, 2]
                r0x, r0y, r0z = rel0[j, 0], rel0[j, 1], rel0[j, 2]
                ovsq = (ovx * ovx + ovy * ovy) + ovz * ovz
                a = max(vv - 2.0 * vo[i, j] + ovsq, 1e-12)
                b = vr[i, j] - ((ovx * r0x + ovy * r0y) + ovz * r0z)
                d0 = (r0x * r0x + r0y * r0y) + r0z * r0z
                reach = obs_radii[j] + sc[P_SAFETY]
                minus_b = -b
                t_cpa = minus_b / a
                two_b = 2.0 * b
                t = min(max(t_cpa, 0.0), period)
                d_step = math.sqrt(max(d0 + t * (two_b + a * t), 0.0))
                t = min(max(t_cpa, period), end)
                closest = math.sqrt(max(d0 + t * (two_b + a * t), 0.0))
                t = min(max(t_cpa, 0.0), 2.0 * period)
                d_esc = math.sqrt(max(d0 + t * (two_b + a * t), 0.0))
                gj = d_step - reach
                if gj < g or j == 0:
                    g = gj
                depth = min(max((reach - closest) / depth_scale, 0.0), 1.0)
                disc = max(b * b - a * (d0 - reach * reach), 0.0)
                t_in = max((minus_b - math.sqrt(disc)) / a, period)
                sj = depth * _time_factor(t_in, period, end, floor)
                if sj > sev or j == 0:
                    sev = sj
                ej = d_esc - obs_radii[j]
                if ej < esc or j == 0:
                    esc = ej
            gap[i] = g
            severity[i] = sev
            escape[i] = esc

    to_target = np.empty(3)
    for c in range(3):
        to_target[c] = tgt[c] - p[c]
    target_index = 0
    if ddot(to_target, to_target) > 1e-18:
        target_index = int(np.argmax(gemv(dirs, to_target)))

    if has_world:
        ti = target_index
        nb = back_fractions.shape[0]
        back = np.empty(3)
        for c in range(3):
            back[c] = tgt[c] - cand[ti, c]
        for r in range(min(nb, ns - 1)):
            f = back_fractions[r]
            for c in range(3):
                along[1 + r, ti, c] = cand[ti, c] + f * back[c]
        margin = np.empty(ns * nc)
        _margins(
            along.reshape(ns * nc, 3),
            wd,
            peaks,
            centres,
            radii,
            sc[P_THREAT_MARGIN],
            wd[W_CLEARANCE],
            margin,
        )
        margin = margin.reshape(ns, nc)
        for i in range(nc):
            gap[i] = min(gap[i], margin[0, i])
        any_broken = False
        for s in range(1, ns):
            for i in range(nc):
                if margin[s, i] < 0:
                    any_broken = True
        if any_broken:
            end = 2.0 * period + sc[P_HORIZON]
            floor = sc[P_FLOOR]
            for i in range(nc):
                first = -1
                limit = ns - 1 if i != ti else min(nb, ns - 1)
                for s in range(limit):
                    if margin[1 + s, i] < 0:
                        first = s
                        break
                if first < 0:
                    continue
                if i == ti:
                    back_len = math.sqrt(ddot(back, back))
                    start = period + back_fractions[first] * back_len / speed
                    factor = _time_factor(start, period, end, floor)
                else:
                    factor = later_factors[first]
                severity[i] = max(severity[i], factor)
    occupied = np.empty(nc, dtype=np.bool_)
    for i in range(nc):
        occupied[i] = gap[i] < 0

    inputs = np.empty(nc)
    npath = path_pts.shape[0]
    if npath:
        gain = sc[P_PATH_GAIN] * e
        step2 = step * step
        for i in range(nc):
            near2 = np.inf
            for q in range(npath):
                ox = cand[i, 0] - path_pts[q, 0]
                oy = cand[i, 1] - path_pts[q, 1]
                oz = cand[i, 2] - path_pts[q, 2]
                d2 = (ox * ox + oy * oy) + oz * oz
                if d2 < near2 or q == 0:
                    near2 = d2
            inputs[i] = e + gain * math.exp(-near2 / step2)
    else:
        inputs[:] = e
    inputs[target_index] = 2.0 * e
    for i in range(nc):
        if occupied[i]:
            inputs[i] = -2.0 * e
    reference = np.empty(nc)
    for i in range(nc):
        reference[i] = -2.0 * e * severity[i]
    if severity[target_index] == 0:
        reference[target_index] = 2.0 * e

    activities = _settle(inputs, reference, sc, weights)
    blocked = True
    for i in range(nc):
        if not occupied[i]:
            blocked = False
    if blocked:
        hard = escape.copy()
        if has_world:
            two = np.empty(2 * nc)
            _margins(
                along[:2].copy().reshape(2 * nc, 3),
                wd,
                peaks,
                centres,
                radii,
                0.0,
                sc[P_EMERGENCY],
                two,
            )
            for i in range(nc):
                hard[i] = min(hard[i], min(two[i], two[nc + i]))
        chosen = int(np.argmax(hard))
    else:
        chosen = int(np.argmax(activities))
    return chosen, cand, dirs, activities, inputs, reference, occupied, blocked, gap


@_jit
def binn_next(
    p,
    frame,
    speed,
    tgt,
    obs_pos,
    obs_vel,
    obs_radii,
    path_pts,
    sc,
    static_times,
    later_factors,
    back_fractions,
    weights,
    unit,
    has_world,
    wd,
    peaks,
    centres,
    radii,
):
    """:func:`binn_step`'s next position only (3,): the flight simulation's step, which
    returns one array instead of seven (each returned array costs a conversion)."""
    out = binn_step(
        p,
        frame,
        speed,
        tgt,
        obs_pos,
        obs_vel,
        obs_radii,
        path_pts,
        sc,
        static_times,
        later_factors,
        back_fractions,
        weights,
        unit,
        has_world,
        wd,
        peaks,
        centres,
        radii,
    )
    return out[1][out[0]].copy()


@_jit
def _settle(inputs, reference, sc, weights):
    """:func:`mission.binn._settle`."""
    n = inputs.shape[0]
    steps = int(sc[P_SUBSTEPS])
    h = sc[P_SETTLE] / steps
    a_rate, b, d = sc[P_A], sc[P_B], sc[P_D]
    base_rate = np.empty(n)
    base_drive = np.empty(n)
    x = np.empty(n)
    for i in range(n):
        inh = max(-inputs[i], 0.0) + max(-reference[i], 0.0)
        exc = max(inputs[i], 0.0) + max(reference[i], 0.0)
        base_rate[i] = a_rate + exc + inh
        base_drive[i] = b * exc - d * inh
        target = base_drive[i] / base_rate[i]
        x[i] = target - target * math.exp(-h * base_rate[i])
    pos = np.empty(n)
    for _ in range(steps - 1):
        for i in range(n):
            pos[i] = x[i] if x[i] > 0.0 else 0.0
        lateral = gemv(weights, pos)
        for i in range(n):
            rate = base_rate[i] + lateral[i]
            target = (base_drive[i] + b * lateral[i]) / rate
            x[i] = target + (x[i] - target) * math.exp(-h * rate)
    return x


# ---------------------------------------------------------------------------------------------
# The check against the numpy code


def self_check(cases: int = 40) -> str:
    """Run both kernels against the numpy code they replace on seeded random inputs (around a
    world of hills, threat zones and a box, with 0-6 obstacles and other UAVs, with and
    without path points and heading); ``""`` when every output is the same to the bit, else
    what differs. Compiles (or loads from the cache) the kernels on the way."""
    from mission.binn import BinnParams, Obstacles, StaticWorld, UavState, _step, binn_next_position
    from mission.flight import _threats_numpy
    from mission.scenario import Space, Threat
    from mission.terrain import Peak, Terrain

    rng = np.random.default_rng(20261216)
    terrain = Terrain.peaks(
        0.5, [Peak(*rng.uniform([0, 0, 2, 5, 5], [150, 100, 12, 14, 14])) for _ in range(7)]
    )
    threats_ = tuple(
        Threat(tuple(rng.uniform([0, 0, 0], [150, 100, 0]).tolist()), float(rng.uniform(5, 14)))
        for _ in range(3)
    )
    space = Space((150.0, 100.0, 20.0))
    worlds = (StaticWorld(terrain, 5.0, threats_, space), StaticWorld(space=space), None)
    names = (
        "chosen",
        "candidates",
        "directions",
        "activities",
        "inputs",
        "reference_inputs",
        "occupied",
        "blocked",
        "gaps",
    )
    for i in range(cases):
        params = BinnParams() if i % 4 else BinnParams(period_s=0.5, static_horizon_s=2.0)
        position = rng.uniform([5.0, 5.0, 2.0], [145.0, 95.0, 18.0])
        velocity = rng.normal(size=3) * 1.7 if i % 11 else np.zeros(3)
        k = int(rng.integers(0, 7))
        state = UavState(position, velocity, float(rng.uniform(0.5, 3.0)))
        obstacles = Obstacles(
            position + rng.normal(size=(k, 3)) * rng.uniform(2.0, 15.0),
            rng.normal(size=(k, 3)) * 2.0,
            rng.choice([1.0, 3.0, 8.0], size=k),
        )
        target = position + rng.normal(size=3) * 5.0
        path = np.linspace(position + rng.normal(size=3), target, int(rng.integers(1, 9)))
        path = path if i % 5 else None
        world = worlds[i % 3]
        want = _step(state, obstacles, params, target, path, world)
        got = _step(state, obstacles, params, target, path, world, nb=_Module)
        for name, a, b in zip(names, got, want, strict=True):
            if not np.array_equal(a, b):
                return f"the compiled BINN step differs from numpy's in {name} (case {i})"
        nxt = binn_next_position(
            state, obstacles, params, target=target, path_points=path, world=world, nb=_Module
        )
        if not np.array_equal(nxt, want[1][want[0]]):
            return f"the compiled BINN step's next position differs from numpy's (case {i})"
        m = int(rng.integers(2, 9))
        times = np.sort(rng.uniform(0.0, 12.0, size=m))
        times[0] = 0.0
        pts = position + np.cumsum(rng.normal(size=(m, 3)), axis=0)
        reach = obstacles.radii + 1.5
        seen = rng.random(k) < 0.8
        want = _threats_numpy(times, pts, obstacles.positions, obstacles.velocities, reach, seen)
        got = threats(times, pts, obstacles.positions, obstacles.velocities, reach, seen)
        if not np.array_equal(got, want):
            return f"the compiled threat test differs from numpy's (case {i})"
    return _check_routes(rng, cases)


def _check_routes(rng: np.random.Generator, cases: int) -> str:
    """:func:`self_check` of the route queries, the visibility and the whole threat test of
    :mod:`mission.flight` (the UAV back from an episode or not, near its path's ends)."""
    from mission.binn import BinnParams
    from mission.flight import GlobalPath, _first_threat, _Tick, _Uav, _visible

    params = BinnParams()
    for i in range(cases):
        m = int(rng.integers(3, 12))
        points = np.cumsum(rng.normal(size=(m, 3)) * rng.uniform(0.2, 6.0), axis=0)
        if i % 6 == 0:
            points[1] = points[0]  # a duplicate vertex, dropped by Polyline.through
        uav = _Uav(GlobalPath(i, points + 50.0), float(rng.choice([0.5, 1.0])))
        route = uav.route
        length = route.length
        s0, s1 = np.sort(rng.uniform(-0.2 * length, 1.2 * length, size=2)).tolist()
        if i % 5 == 0:
            s0 = float(route.arc[int(rng.integers(0, len(route.arc)))])  # on a vertex
        for lead in (0, 1):
            want_a, want_p = route.stretch(s0, s1, lead)
            got_a, got_p = route_stretch(route.arc, route.points, s0, s1, lead)
            if not (np.array_equal(got_a, want_a) and np.array_equal(got_p[lead:], want_p[lead:])):
                return f"the compiled route stretch differs from numpy's (case {i})"
        point = route.at(s0) + rng.normal(size=3) * 2.0
        if route.project(point, s0, s1) != project(route.arc, route.points, s0, s1, point):
            return f"the compiled route projection differs from numpy's (case {i})"
        k = int(rng.integers(0, 8))
        uav.s = float(rng.uniform(0.0, length))
        uav.off_path = bool(i % 2)
        uav.position = np.array(route.at(uav.s)) + rng.normal(size=3) * (2.0 if i % 2 else 0.0)
        uav.velocity = rng.normal(size=3)
        positions = uav.position + rng.normal(size=(k, 3)) * rng.uniform(3.0, 40.0)
        radii = rng.choice([1.0, 3.0, 8.0], size=k)
        rows = {i: k - 1} if k and i % 3 else {}
        tick = _Tick(positions, rng.normal(size=(k, 3)) * 2.0, radii, rows, [], radii + 1.5)
        if not np.array_equal(_visible(uav, tick, params, _Module), _visible(uav, tick, params)):
            return f"the compiled visibility differs from numpy's (case {i})"
        speed = float(rng.uniform(0.5, 3.0))
        seen = _visible(uav, tick, params) if i % 2 else None
        if _first_threat(uav, tick, params, speed, seen, _Module) != _first_threat(
            uav, tick, params, speed, seen, None
        ):
            return f"the compiled first threat differs from numpy's (case {i})"
        twin = _Uav(GlobalPath(i, points + 50.0), uav.period)
        for name in ("s", "off_path", "position", "velocity"):
            setattr(twin, name, getattr(uav, name))
        t0 = float(rng.uniform(0.0, 100.0))
        t1 = t0 + uav.period * float(rng.choice([1.0, 0.5, 3.0]))
        uav.follow(t0, t1, speed)
        twin.follow(t0, t1, speed, _Module)
        same = (uav.track, uav.s, uav.mode, uav.off_path) == (
            twin.track,
            twin.s,
            twin.mode,
            twin.off_path,
        )
        for name in ("position", "velocity"):
            same = same and np.array_equal(getattr(uav, name), getattr(twin, name))
        if not same:
            return f"the compiled path following differs from numpy's (case {i})"
    return _check_report(rng, cases)


def _check_report(rng: np.random.Generator, cases: int) -> str:
    """:func:`self_check` of the flight report's track distances and terrain clearances."""
    from mission.flight_report import TERRAIN_SAMPLE
    from mission.flight_report import pair_distances as pair_numpy
    from mission.flight_report import terrain_clearance as clearance_numpy
    from mission.scenario import load_scenario

    scenario = load_scenario("paper:dynamic-1")
    base, peaks = scenario.terrain_model().peak_table()
    for i in range(cases):
        tracks = []
        for _ in range(2):
            n = int(rng.integers(1, 30))
            times = np.sort(rng.uniform(0.0, 50.0, n)) + rng.uniform(-10.0, 10.0)
            if i % 4 == 0 and tracks:
                times = np.sort(np.concatenate([times, tracks[0][: n // 2, 0]]))[:n]
            steps = rng.normal(size=(n, 3)) * rng.uniform(0.01, 3.0)
            tracks.append(
                np.column_stack([times, np.cumsum(steps, axis=0) + np.array([50.0, 50.0, 8.0])])
            )
        want, got = pair_numpy(*tracks), pair_distances(*tracks)
        if not (np.array_equal(want[0], got[0]) and np.array_equal(want[1], got[1])):
            return f"the compiled track distances differ from numpy's (case {i})"
        track = tracks[0]
        times, heights = clearance_numpy(track, scenario)
        got = terrain_clearance(track, TERRAIN_SAMPLE, base, peaks)
        if not (np.array_equal(got[0], times) and np.array_equal(got[1], heights)):
            return f"the compiled terrain clearance differs from numpy's (case {i})"
    return ""


class _Module:
    """This module's kernels as :func:`mission.binn._step` takes them (``nb``)."""

    binn_step = binn_step
    binn_next = binn_next
    threats = threats
    first_threat = first_threat
    project = project
    visible = visible
    route_stretch = route_stretch
    follow = follow
    pair_distances = pair_distances
    terrain_clearance = terrain_clearance
