"""numba-compiled loops for the path cost and the optimizers' steps (optional; see
:mod:`mission.kernels`).

Each function computes, one path (or hawk, particle, sparrow) at a time, exactly the formulas of
the numpy code it replaces (:mod:`mission.cost`, :mod:`mission.paths`, :mod:`mission.optim`), with the
operations in the same order where numpy works elementwise, so that the results agree to
rounding (sums over legs may be added in another order; ``atan2`` may differ in the last bit).
Compiled with ``error_model="numpy"`` (a division by zero gives ``inf``/``nan`` as in numpy,
no exception) and without fast-math (no reassociation, so the rounding is IEEE's); cached on
disk per numpy version (:data:`NUMPY_KEY`).

Only :mod:`mission.kernels` imports this module (it imports numba).
"""

from __future__ import annotations

import math

import numpy as np

from mission._numba_cache import keyed_njit

#: The cache key beside numba's own (:mod:`mission._numba_cache`): these kernels call no
#: library outside numba (no symbol that another numpy names differently), but numba lowers a
#: few numpy functions by numpy's version, so each numpy version has its own cache entries.
NUMPY_KEY = "numpy" + "".join(c if c.isalnum() or c == "." else "_" for c in np.__version__)
_jit = keyed_njit(NUMPY_KEY, error_model="numpy", nogil=True)

# Rows of the scalar table ``sc`` of :func:`path_costs` (see ``PathCost._kernel_scalars``).
(
    S_INV_CELL,
    S_ROW,
    S_PER_UNIT,
    S_MAX_LENGTH,
    S_GOAL_MARGIN,
    S_SIZE_X,
    S_SIZE_Y,
    S_SIZE_Z,
    S_MAX_SLOPE,
    S_W_LENGTH,
    S_W_ZSUM,
    S_W_THREAT,
    S_OFFSET,
    S_PENALTY,
    S_DEPARTURE,
    S_SPEED,
    S_SEPARATION,
    S_SERIES,
    S_OTHER_TMIN,
    S_OTHER_TMAX,
    S_CELLS_X,
    S_CELLS_Y,
) = range(22)
N_SCALARS = 22

# Rows of the output table ``out`` of :func:`path_costs`.
(
    O_COST,
    O_FEASIBLE,
    O_LENGTH,
    O_VIOLATION,
    O_ZSUM,
    O_THREAT_INTEGRAL,
    O_TERRAIN,
    O_THREAT,
    O_SEPARATION,
    O_LENGTH_MARGIN,
    O_CLIMB,
    O_SPACE,
) = range(12)
N_OUT = 12


# Layout of the decoder table ``dec`` (:func:`decode_table`) for K waypoints: start (3), goal
# (3), half slot, axis (2), normal (2), space size (3), then the slot centres' x (K) and y (K),
# the room to the left (K) and to the right (K).
D_START, D_GOAL, D_HALF_SLOT, D_AXIS, D_NORMAL, D_SIZE, D_SLOTS = 0, 3, 6, 7, 9, 11, 14

# Columns of the earlier flights' table ``flights`` ``(U, n + 1, 7)`` of :func:`path_costs`:
# entry e's start time (s), start point (3, units) and velocity (3, units/s).
F_T, F_POS, F_RATE = 0, 1, 4
F_COLUMNS = 7


def decode_table(
    start: np.ndarray,
    goal: np.ndarray,
    half_slot: float,
    axis: np.ndarray,
    normal: np.ndarray,
    size: np.ndarray,
    centres: np.ndarray,
    room_left: np.ndarray,
    room_right: np.ndarray,
) -> np.ndarray:
    """The ``"axis"`` decoder's numbers packed into one float64 array (layout ``D_*``);
    ``centres`` ``(2, K)``, ``room_left``/``room_right`` ``(K,)``."""
    parts = [start, goal, [half_slot], axis, normal, size, centres[0], centres[1]]
    parts += [room_left, room_right]
    return np.concatenate([np.asarray(a, dtype=float).ravel() for a in parts])


@_jit
def _decode_into(x, dec, out):
    p_count = x.shape[0]
    k_count = x.shape[1] // 3
    half_slot = dec[D_HALF_SLOT]
    left = D_SLOTS + 2 * k_count
    right = left + k_count
    for p in range(p_count):
        for c in range(3):
            out[c, p, 0] = dec[D_START + c]
            out[c, p, k_count + 1] = dec[D_GOAL + c]
        for k in range(k_count):
            u = x[p, 3 * k]
            v = x[p, 3 * k + 1]
            w = x[p, 3 * k + 2]
            offset = max(v, 0.0) * dec[left + k]
            offset += min(v, 0.0) * dec[right + k]
            hu = u * half_slot
            for c in range(2):
                q = hu * dec[D_AXIS + c]
                q += dec[D_SLOTS + c * k_count + k]
                q += offset * dec[D_NORMAL + c]
                q = max(q, 0.0)
                out[c, p, k + 1] = min(q, dec[D_SIZE + c])
            out[2, p, k + 1] = (w + 1.0) * (0.5 * dec[D_SIZE + 2])


@_jit
def decode_axis(x, dec, out):
    """The ``"axis"`` decoder of :class:`mission.paths.PathCodec`: ``x`` ``(P, 3K)`` -> ``out``
    ``(3, P, K + 2)`` vertex coordinates (units); ``dec`` its table (:func:`decode_table`)."""
    _decode_into(x, dec, out)


@_jit
def _block_sum(a, lo, n):
    """numpy's pairwise summation of ``a[lo:lo + n]`` for ``n <= 128``: plain below 8 terms,
    else 8 running sums combined as a tree, then the rest one by one."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0 = a[lo]
    r1 = a[lo + 1]
    r2 = a[lo + 2]
    r3 = a[lo + 3]
    r4 = a[lo + 4]
    r5 = a[lo + 5]
    r6 = a[lo + 6]
    r7 = a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@_jit
def _pairwise_sum(a, lo, n):
    """``a[lo:lo + n].sum()`` added in numpy's order, so that the result is numpy's to the bit:
    blocks of at most 128 terms (:func:`_block_sum`), longer runs split in two halves (the first
    a multiple of 8 terms) added recursively. The recursion runs on an explicit stack (numba
    cannot cache recursive functions: loading one from the cache crashed)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    los = np.empty(64, dtype=np.int64)
    ns = np.empty(64, dtype=np.int64)
    phase = np.zeros(64, dtype=np.int64)
    part = np.empty(64)
    top = 0
    los[0] = lo
    ns[0] = n
    ret = 0.0
    returned = False
    while True:
        if returned:
            if top < 0:
                return ret
            if phase[top] == 1:  # the left half is done: keep it, do the right half
                part[top] = ret
                phase[top] = 2
                half = ns[top] // 2
                half -= half % 8
                los[top + 1] = los[top] + half
                ns[top + 1] = ns[top] - half
                phase[top + 1] = 0
                top += 1
                returned = False
            else:  # both halves done
                ret = part[top] + ret
                top -= 1
            continue
        m = ns[top]
        if m <= 128:
            ret = _block_sum(a, los[top], m)
            top -= 1
            returned = True
            continue
        phase[top] = 1
        half = m // 2
        half -= half % 8
        los[top + 1] = los[top]
        ns[top + 1] = half
        phase[top + 1] = 0
        top += 1


@_jit
def _inverse_fourth(foot, ell, h2, d0, d1, series_ratio2):
    """One value of :func:`mission.cost.inverse_fourth_integral` (closed form or series)."""
    if h2 < series_ratio2 * min(d0, d1) + 1e-300:
        s1 = -foot
        s2 = s1 + ell
        if not s1 * s2 > 0:
            return math.inf
        q2 = s2 * s2
        e2 = h2 / q2
        q1 = s1 * s1
        e1 = h2 / q1
        a2 = (-1.0 / 3.0 + e2 * (2.0 / 5.0 - e2 * (3.0 / 7.0))) / (q2 * s2)
        a1 = (-1.0 / 3.0 + e1 * (2.0 / 5.0 - e1 * (3.0 / 7.0))) / (q1 * s1)
        return a2 - a1
    h = math.sqrt(h2)
    angle = math.atan2(h * ell, d0 - foot * ell)
    angle /= h
    out = (ell - foot) / d1
    out += foot / d0
    out += angle
    return out / (2.0 * h2)


TOP_BLOCK = 8
"""Cells per side of a block of :func:`floor_tops`."""


def floor_tops(nodes: np.ndarray) -> np.ndarray:
    """``(ceil(ny / 8), ceil(nx / 8))``: the highest floor node of each 8 x 8 block of table
    cells (the nodes of a cell are its corner and the next ones in x and y, as the floor's
    bilinear coefficients use them; edges repeated), an upper bound of the interpolated floor
    anywhere in the block."""
    b = TOP_BLOCK
    ny, nx = nodes.shape
    nby, nbx = -(-ny // b), -(-nx // b)
    padded = np.pad(nodes, ((0, nby * b + 1 - ny), (0, nbx * b + 1 - nx)), mode="edge")
    width = padded.shape[1]
    rows = np.maximum(padded[:-1].reshape(nby, b, width).max(axis=1), padded[b::b])
    return np.ascontiguousarray(
        np.maximum(rows[:, :-1].reshape(nby, nbx, b).max(axis=2), rows[:, b::b])
    )


@_jit
def _clear_leg(xs, ys, zs, j, inv_cell, tops, cells_x, cells_y):
    """Whether leg j is certainly above the floor everywhere: its lower end clears (by more
    than rounding) the highest node of every block its samples' cells can fall in (its
    bounding box in cells, one cell wider on each side)."""
    gx0 = min(xs[j], xs[j + 1]) * inv_cell - 1.0
    gx1 = max(xs[j], xs[j + 1]) * inv_cell + 1.0
    gy0 = min(ys[j], ys[j + 1]) * inv_cell - 1.0
    gy1 = max(ys[j], ys[j + 1]) * inv_cell + 1.0
    if not (gx0 >= 0.0 and gy0 >= 0.0 and gx1 < cells_x and gy1 < cells_y):
        return False
    zmin = min(zs[j], zs[j + 1])
    top = -math.inf
    for by in range(int(gy0) // TOP_BLOCK, int(gy1) // TOP_BLOCK + 1):
        for bx in range(int(gx0) // TOP_BLOCK, int(gx1) // TOP_BLOCK + 1):
            top = max(top, tops[by, bx])
    return zmin - top > 1e-9 * (1.0 + abs(zmin) + abs(top))


@_jit
def _distinct_rows(x, first):
    """Indices of the rows of ``x`` ``(P, D)`` that repeat no earlier row (bitwise), in order;
    ``first[p]`` receives the position in that list of the row that row p repeats (itself
    when it is new)."""
    p_count, dim = x.shape
    bits = x.view(np.int64)
    rows = np.empty(p_count, dtype=np.int64)
    count = 0
    for p in range(p_count):
        same = -1
        for i in range(count):
            q = rows[i]
            if bits[q, 0] == bits[p, 0]:
                j = 1
                while j < dim and bits[q, j] == bits[p, j]:
                    j += 1
                if j == dim:
                    same = i
                    break
        if same < 0:
            rows[count] = p
            same = count
            count += 1
        first[p] = same
    return rows[:count]


@_jit
def axis_costs(x, dec, sc, nodes, tops, threats, flights, full, out):
    """:func:`decode_axis` and :func:`path_costs` in one call: ``x`` ``(P, 3K)`` decision
    vectors, ``dec`` the decoder's table, the rest as for :func:`path_costs`.

    A row that repeats an earlier row of the batch bit for bit (HHO-PD's hawks that land on the
    same point, SSA's sparrows clipped into a corner: about 8 % of their rows) is evaluated once
    and its results copied: a path's numbers do not depend on the other rows of the batch,
    except through the batch's size (one path's threat sum is added in another order, see
    :func:`_path_costs`) and the largest arrival time (the merge's time shift), which the
    distinct rows share with the whole batch."""
    p_count = x.shape[0]
    nv = x.shape[1] // 3 + 2
    first = np.empty(p_count, dtype=np.int64)
    rows = _distinct_rows(x, first)
    n = rows.size
    if n == p_count:
        comps = np.empty((3, p_count, nv))
        _decode_into(x, dec, comps)
        _path_costs(comps, sc, nodes, tops, threats, flights, full, p_count == 1, out)
        return
    distinct = np.empty((n, x.shape[1]))
    for i in range(n):
        distinct[i] = x[rows[i]]
    comps = np.empty((3, n, nv))
    _decode_into(distinct, dec, comps)
    table = np.empty((out.shape[0], n))
    _path_costs(comps, sc, nodes, tops, threats, flights, full, False, table)
    for p in range(p_count):
        i = first[p]
        for r in range(out.shape[0]):
            out[r, p] = table[r, i]


@_jit
def _leg_clearance(nodes, row, x0, y0, z0, sx, sy, sz, n):
    """Smallest height above the floor of the samples ``k = 0 .. n - 1`` of a leg at
    ``(x0 + k sx, y0 + k sy)`` (table cells) and ``z0 + k sz`` (units), interpolated from the
    floor's ``padded_nodes`` as :meth:`mission.floor.AltitudeFloor.lookup_cells` does. (A
    function of its own: inline in :func:`_path_costs` the loop ran 10-15 % slower.)"""
    rows = nodes.shape[0] - 1  # cells of the floor table in y and x
    cols = nodes.shape[1] - 1
    n_cells = rows * cols
    terrain = math.inf
    for k in range(n):
        fk = float(k)
        gx = sx * fk + x0
        gy = sy * fk + y0
        gz = sz * fk + z0
        ix = math.floor(gx)
        iy = math.floor(gy)
        fx = gx - ix
        fy = gy - iy
        if ix >= 0 and ix < cols and iy >= 0 and iy < rows:
            r = iy
            cc = ix
        else:  # the cell numpy's take picks: wrap negatives, else raise
            cell = int(iy * row + ix)
            if cell < 0 or cell >= n_cells:
                cell += n_cells
                if cell < 0 or cell >= n_cells:
                    raise IndexError("path sample outside the floor table (outside the space)")
            r = cell // cols
            cc = cell - r * cols
        # The cell's bilinear coefficients (AltitudeFloor's, in its order).
        v00 = nodes[r, cc]
        v10 = nodes[r, cc + 1]
        v01 = nodes[r + 1, cc]
        floor = (((nodes[r + 1, cc + 1] - v10) - v01) + v00) * fx
        floor += v01 - v00
        floor *= fy
        floor += fx * (v10 - v00)
        floor += v00
        terrain = min(terrain, gz - floor)
    return terrain


@_jit
def _closest_approach(xs, ys, zs, own_t, rx, ry, rz, base, nv, flights, shifts, shifted, held):
    """Smallest squared distance over time between the candidate whose V vertices start at
    ``base`` of the flat tables and every earlier flight (``PathCost._separation``): per
    flight, the two timelines merged as numpy merges them (on the shifted times ``shifted``,
    a near-tie goes to the flight), and between consecutive breakpoints the closest point of
    the relative motion's segment. ``held`` ``(U, n)``: the flights' vertex times, or this
    UAV's departure when later. (Measured: a merge by ranks into a table followed by one SIMD
    loop over all segments, and ranks by branch-free binary search, were both slower.)"""
    u_count = flights.shape[0]
    n_other = flights.shape[1] - 1
    best2 = math.inf
    for u in range(u_count):
        shift = shifts[u]
        k = 0
        g = 0
        first = True
        p0 = 0.0
        p1 = 0.0
        p2 = 0.0
        while k < nv or g < n_other:
            if k < nv and (g >= n_other or own_t[base + k] + shift < shifted[u, g]):
                # Candidate vertex k; the flight is in its table entry g.
                tt = own_t[base + k] - flights[u, g, F_T]
                r0 = xs[base + k] - (flights[u, g, F_RATE] * tt + flights[u, g, F_POS])
                r1 = ys[base + k] - (flights[u, g, F_RATE + 1] * tt + flights[u, g, F_POS + 1])
                r2 = zs[base + k] - (flights[u, g, F_RATE + 2] * tt + flights[u, g, F_POS + 2])
                k += 1
            else:
                # Flight vertex g; the candidate is on its leg from vertex k - 1.
                kk = base + max(k - 1, 0)
                tt = held[u, g] - own_t[kk]
                r0 = (rx[kk] * tt + xs[kk]) - flights[u, g + 1, F_POS]
                r1 = (ry[kk] * tt + ys[kk]) - flights[u, g + 1, F_POS + 1]
                r2 = (rz[kk] * tt + zs[kk]) - flights[u, g + 1, F_POS + 2]
                g += 1
            if not first:
                e0 = r0 - p0
                e1 = r1 - p1
                e2 = r2 - p2
                dd = e0 * e0 + e1 * e1 + e2 * e2
                back = (p0 * e0 + p1 * e1 + p2 * e2) / max(dd, 1e-300)
                back = min(max(back, -1.0), 0.0)
                q0 = p0 - e0 * back
                q1 = p1 - e1 * back
                q2 = p2 - e2 * back
                best2 = min(best2, q0 * q0 + q1 * q1 + q2 * q2)
            first = False
            p0 = r0
            p1 = r1
            p2 = r2
    return best2


@_jit
def path_costs(comps, sc, nodes, tops, threats, flights, full, out):
    """Cost, feasibility, length and margins of ``P`` paths (``PathCost._evaluate``).

    ``comps`` ``(3, P, V)`` vertex coordinates (units, C-contiguous); ``sc`` the scalar table
    (rows ``S_*``); ``nodes`` the floor's ``padded_nodes`` and ``tops`` its
    :func:`floor_tops`; ``threats`` ``(m, 5)`` centre x, y, z, radius, radius^4; ``flights``
    ``(U, n + 1, 7)`` the earlier flights' tables (columns ``F_*``; ``U = 0``: no
    separation); ``out`` ``(N_OUT, P)`` receives the rows ``O_*`` (the climb margin in units
    of spare rise, as the penalty uses it). Without ``full`` the legs that :func:`_clear_leg`
    certifies are not sampled, so ``O_TERRAIN`` is then exact only where it is negative (the
    cost and the feasibility are exact, and the same, either way).
    """
    _path_costs(comps, sc, nodes, tops, threats, flights, full, comps.shape[1] == 1, out)


@_jit
def _path_costs(comps, sc, nodes, tops, threats, flights, full, single, out):
    """:func:`path_costs`; ``single`` tells that the batch holds one path (the threat sum is
    then added as numpy adds one path's: one run of m L terms)."""
    p_count = comps.shape[1]
    if p_count == 0:
        return
    nv = comps.shape[2]
    nl = nv - 1
    flat = p_count * nv
    # The P paths' vertices as one run of P V points; "leg" q joins point q to q + 1 (the
    # P - 1 legs from a path's goal to the next path's start are computed and never used), so
    # that the loops over legs and threats run over one long array (SIMD).
    nq = flat - 1
    xs = comps[0].reshape(flat)
    ys = comps[1].reshape(flat)
    zs = comps[2].reshape(flat)
    cells_x = sc[S_CELLS_X]
    cells_y = sc[S_CELLS_Y]
    inv_cell = sc[S_INV_CELL]
    row = sc[S_ROW]
    max_length = sc[S_MAX_LENGTH]
    max_slope = sc[S_MAX_SLOPE]
    departure = sc[S_DEPARTURE]
    series = sc[S_SERIES]
    u_count = flights.shape[0]
    n_other = flights.shape[1] - 1
    m_count = threats.shape[0]

    legs = np.empty((6, flat))
    dx, dy, dz, leg, horiz2, term = legs[0], legs[1], legs[2], legs[3], legs[4], legs[5]
    for q in range(nq):
        ax = xs[q + 1] - xs[q]
        ay = ys[q + 1] - ys[q]
        az = zs[q + 1] - zs[q]
        h2 = ax * ax + ay * ay
        dx[q] = ax
        dy[q] = ay
        dz[q] = az
        horiz2[q] = h2
        ell = math.sqrt(h2 + az * az)
        leg[q] = ell
        term[q] = ell * (zs[q + 1] + zs[q])
    length = np.empty(p_count)
    zsum = np.empty(p_count)
    for p in range(p_count):
        length[p] = _pairwise_sum(leg, p * nv, nl)
        zsum[p] = max(_pairwise_sum(term, p * nv, nl), 0.0)

    # Threats: exact nearest distance and the integral of (R / D)^4 per leg, one threat at a
    # time over all legs: the arithmetic in SIMD loops, atan2 in a loop of its own.
    threat_margin = np.full(p_count, math.inf)
    threat_integral = np.zeros(p_count)
    work = np.empty((8, flat))
    dist2, foots, h2s, hs = work[0], work[1], work[2], work[3]
    ys_, xs_, angles, across = work[4], work[5], work[6], work[7]
    cut = np.empty((max(m_count, 1), flat))
    for t in range(m_count):
        cx = threats[t, 0]
        cy = threats[t, 1]
        cz = threats[t, 2]
        r4 = threats[t, 4]
        for q in range(flat):
            ax = cx - xs[q]
            ay = cy - ys[q]
            az = cz - zs[q]
            dist2[q] = ax * ax + ay * ay + az * az
        n_bad = 0
        for q in range(nq):
            ax = cx - xs[q]
            ay = cy - ys[q]
            az = cz - zs[q]
            ell = leg[q]
            foot = (ax * dx[q] + ay * dy[q] + az * dz[q]) / max(ell, 1e-300)
            d0 = dist2[q]
            h2 = max(d0 - foot * foot, 0.0)
            foots[q] = foot
            h2s[q] = h2
            h = math.sqrt(h2)
            hs[q] = h
            ys_[q] = h * ell
            xs_[q] = d0 - foot * ell
            # The squared distance to the leg's line where its foot is inside the leg.
            across[q] = h2 if (foot > 0.0) & (foot < ell) else math.inf
            n_bad += h2 < series * min(d0, dist2[q + 1]) + 1e-300
        for p in range(p_count):  # the real legs only: atan2 is most of the time here
            for q in range(p * nv, p * nv + nl):
                angles[q] = math.atan2(ys_[q], xs_[q])
        cut_t = cut[t]
        for q in range(nq):
            # _inverse_fourth's closed form, then Q / D^4 capped at the leg's length.
            ell = leg[q]
            foot = foots[q]
            angle = angles[q] / hs[q]
            index = (ell - foot) / dist2[q + 1]
            index += foot / dist2[q]
            index += angle
            index = index / (2.0 * h2s[q])
            cut_t[q] = min(index * r4, ell)
        if n_bad:
            for q in range(nq):
                d0 = dist2[q]
                d1 = dist2[q + 1]
                if h2s[q] < series * min(d0, d1) + 1e-300:
                    index = _inverse_fourth(foots[q], leg[q], h2s[q], d0, d1, series)
                    cut_t[q] = min(index * r4, leg[q])
        radius = threats[t, 3]
        for p in range(p_count):
            base = p * nv
            nearest2 = math.inf
            for j in range(base, base + nv):
                nearest2 = min(nearest2, dist2[j])
            for j in range(base, base + nl):
                nearest2 = min(nearest2, across[j])
            if not single:
                threat_integral[p] += _pairwise_sum(cut_t, base, nl)
            threat_margin[p] = min(threat_margin[p], math.sqrt(nearest2) - radius)
    if single and m_count:
        # numpy sums one path's (m, 1, L) values as one run of m L terms, several paths'
        # threat by threat.
        run = np.empty(m_count * nl)
        for t in range(m_count):
            for j in range(nl):
                run[t * nl + j] = cut[t, j]
        threat_integral[0] = _pairwise_sum(run, 0, m_count * nl)

    # Separation: the candidates' vertex times and velocities; the flights' vertex times
    # shifted as numpy's merge shifts them (near-ties are decided on the shifted times).
    if u_count:
        speed = sc[S_SPEED]
        inv_speed = 1.0 / speed
        lo = min(sc[S_OTHER_TMIN], departure)
        last = sc[S_OTHER_TMAX]
        own_t = np.empty(flat)
        for p in range(p_count):
            base = p * nv
            own_t[base] = departure
            acc = 0.0
            for j in range(nl):
                acc += leg[base + j] * inv_speed
                own_t[base + j + 1] = acc + departure
            last = max(last, acc + departure)
        span = last - lo + 1.0
        rates = np.empty((3, flat))
        rx, ry, rz = rates[0], rates[1], rates[2]
        for q in range(nq):
            scale = speed / max(leg[q], 1e-300)
            rx[q] = dx[q] * scale
            ry[q] = dy[q] * scale
            rz[q] = dz[q] * scale
        for p in range(p_count):  # holding at the goal after arrival
            rx[p * nv + nl] = 0.0
            ry[p * nv + nl] = 0.0
            rz[p * nv + nl] = 0.0
        shifts = np.empty(u_count)
        shifted = np.empty((u_count, n_other))
        for u in range(u_count):
            shift = float(u) * span - lo
            shifts[u] = shift
            for g in range(n_other):
                shifted[u, g] = flights[u, g + 1, F_T] + shift
        held = np.empty((u_count, n_other))  # when the flights' vertices are reached, or later
        for u in range(u_count):
            for g in range(n_other):
                held[u, g] = max(flights[u, g + 1, F_T], departure)

    for p in range(p_count):
        base = p * nv

        # Terrain: n = ceil(l * per_unit) equal steps per leg, start vertex included.
        per_unit = sc[S_PER_UNIT] / max(length[p], max_length)
        terrain = math.inf
        for j in range(base, base + nl):
            if not full and _clear_leg(xs, ys, zs, j, inv_cell, tops, cells_x, cells_y):
                continue  # its samples are all >= 0: they cannot change min(margin, 0)
            n = max(math.ceil(leg[j] * per_unit), 1)
            fn = float(n)
            sx = (dx[j] / fn) * inv_cell
            sy = (dy[j] / fn) * inv_cell
            sz = dz[j] / fn
            x0 = xs[j] * inv_cell
            y0 = ys[j] * inv_cell
            terrain = min(terrain, _leg_clearance(nodes, row, x0, y0, zs[j], sx, sy, sz, n))
        terrain = min(terrain, sc[S_GOAL_MARGIN])

        # Separation: exact closest approach to every earlier flight over time.
        separation = math.inf
        if u_count:
            best2 = _closest_approach(
                xs, ys, zs, own_t, rx, ry, rz, base, nv, flights, shifts, shifted, held
            )
            separation = math.sqrt(best2) - sc[S_SEPARATION]

        climb = math.inf
        if max_slope < math.inf:
            for j in range(base, base + nl):
                climb = min(climb, max_slope * math.sqrt(horiz2[j]) - abs(dz[j]))
        space = math.inf
        for j in range(base, base + nv):
            space = min(space, xs[j], sc[S_SIZE_X] - xs[j])
            space = min(space, ys[j], sc[S_SIZE_Y] - ys[j])
            space = min(space, zs[j], sc[S_SIZE_Z] - zs[j])

        length_p = length[p]
        threat_p = threat_margin[p]
        length_margin = max_length - length_p
        shortfall = min(terrain, 0.0)
        shortfall += min(threat_p, 0.0)
        shortfall += min(separation, 0.0)
        shortfall += min(length_margin, 0.0)
        shortfall += min(climb, 0.0)
        shortfall += min(space, 0.0)
        violation = -shortfall
        feasible = violation == 0.0 and threat_p > 0
        if u_count:
            feasible = feasible and separation > 0
        f = sc[S_W_LENGTH] * length_p
        f += (sc[S_W_ZSUM] * zsum[p] + sc[S_W_THREAT] * threat_integral[p]) / max(length_p, 1e-12)
        if not feasible:
            f = f + sc[S_OFFSET] + sc[S_PENALTY] * violation
        out[O_COST, p] = f
        out[O_FEASIBLE, p] = 1.0 if feasible else 0.0
        out[O_LENGTH, p] = length_p
        out[O_VIOLATION, p] = violation
        out[O_ZSUM, p] = zsum[p]
        out[O_THREAT_INTEGRAL, p] = threat_integral[p]
        out[O_TERRAIN, p] = terrain
        out[O_THREAT, p] = threat_p
        out[O_SEPARATION, p] = separation
        out[O_LENGTH_MARGIN, p] = length_margin
        out[O_CLIMB, p] = climb
        out[O_SPACE, p] = space


# -- HHO (mission.optim.hho) -------------------------------------------------------------------

# Rows of the per-hawk uniform draw (mission.optim.hho): E0, q, r1, r2, r3, r4, escape, r5, pick.
_E0, _Q, _R1, _R2, _R3, _R4, _ESCAPE, _R5, _PICK = range(9)


@_jit
def hho_moves(x, r, scale, energies, prey, lower, upper, span, moved, divers):
    """The moves of one HHO iteration (``HHO._step`` up to the clipping): Eq. 13 for the
    exploring hawks (``|E| >= 1``), Eq. 15, 18 and the dives' Y (Eq. 19, 22) for the others,
    clipped into ``moved`` ``(n, D)``. ``r`` ``(9, n, 1)`` the iteration's draws; every hawk's
    escape energy is ``E = scale * E0`` with ``E0 = 2 r[E0] - 1`` (``scale`` the schedule of
    Eq. 11 or 23 at this iteration), or ``energies[i, 0]`` when ``energies`` ``(n, 1)`` is not
    empty. Writes the diving hawks' indices into ``divers``
    (ascending) and returns their count."""
    n, dim = x.shape
    mean = np.zeros(dim)
    for i in range(n):
        for j in range(dim):
            mean[j] += x[i, j]
    inv_n = 1.0 / n
    for j in range(dim):
        mean[j] *= inv_n
    count = 0
    for i in range(n):
        energy = energies[i, 0] if energies.shape[0] else scale * (2.0 * r[_E0, i, 0] - 1.0)
        abs_e = abs(energy)
        if abs_e >= 1.0:
            pick = min(int(r[_PICK, i, 0] * n), n - 1)
            r1 = r[_R1, i, 0]
            r2 = 2.0 * r[_R2, i, 0]
            r3 = r[_R3, i, 0]
            r4 = r[_R4, i, 0]
            family = r[_Q, i, 0] < 0.5
            for j in range(dim):
                if family:
                    v = (prey[j] - mean[j]) - r3 * (lower[j] + r4 * span[j])
                else:
                    xr = x[pick, j]
                    v = xr - r1 * abs(xr - r2 * x[i, j])
                v = max(v, lower[j])
                moved[i, j] = min(v, upper[j])
            continue
        soft = abs_e >= 0.5
        dive = r[_ESCAPE, i, 0] < 0.5
        jump = 2.0 - 2.0 * r[_R5, i, 0] if soft or dive else 1.0
        hard_dive = dive and not soft
        soft_plain = soft and not dive
        for j in range(dim):
            ref = mean[j] if hard_dive else x[i, j]
            pull = abs(jump * prey[j] - ref) * energy
            base = prey[j] - x[i, j] if soft_plain else prey[j]
            v = max(base - pull, lower[j])
            moved[i, j] = min(v, upper[j])
        if dive:
            divers[count] = i
            count += 1
    return count


@_jit
def hho_dives(y, rows, uniform, normal, scale, beta, lower, upper, z):
    """Z = Y + S * LF (Eq. 19-22) for the hawks ``rows`` of ``y``, clipped, into ``z``
    ``(len(rows), D)``; ``uniform`` ``(k, D)`` is S and ``normal`` ``(2, k, D)`` Levy's u, v;
    ``scale`` is ``levy_scale * sigma``."""
    dim = y.shape[1]
    inv_beta = 1.0 / beta
    for i in range(rows.shape[0]):
        h = rows[i]
        for j in range(dim):
            v = normal[1, i, j]
            root = np.cbrt(v * v) if beta == 1.5 else abs(v) ** inv_beta
            levy = (scale * normal[0, i, j]) / root
            q = uniform[i, j] * levy + y[h, j]
            q = max(q, lower[j])
            z[i, j] = min(q, upper[j])


@_jit
def hho_failed(divers, count, f_moved, fx, failed):
    """The divers (first ``count`` of ``divers``) whose Y did not beat their cost, into
    ``failed``; returns their count."""
    k = 0
    for i in range(count):
        h = divers[i]
        if f_moved[h] >= fx[h]:
            failed[k] = h
            k += 1
    return k


@_jit
def hho_settle(x, fx, moved, f_moved, hawks, count, z, f_z, check_y, divers, n_divers, greedy):
    """Acceptance of one HHO iteration, in place on ``moved``/``f_moved``: each of the first
    ``count`` ``hawks`` (with ``check_y``: only those whose Y failed) takes its Z row if
    ``f_z`` beats its cost, else stays; with ``greedy``, every non-diving hawk whose move did
    not beat its cost stays too."""
    dim = x.shape[1]
    for i in range(count):
        h = hawks[i]
        if check_y and f_moved[h] < fx[h]:
            continue
        if f_z[i] < fx[h]:
            for j in range(dim):
                moved[h, j] = z[i, j]
            f_moved[h] = f_z[i]
        else:
            for j in range(dim):
                moved[h, j] = x[h, j]
            f_moved[h] = fx[h]
    if greedy:
        n = x.shape[0]
        diving = np.zeros(n, dtype=np.bool_)
        for i in range(n_divers):
            diving[divers[i]] = True
        for h in range(n):
            if not diving[h] and f_moved[h] >= fx[h]:
                for j in range(dim):
                    moved[h, j] = x[h, j]
                f_moved[h] = fx[h]


def warm_up() -> None:
    """Compile (or load from the cache) every kernel for the argument types the callers pass,
    on a tiny problem: two paths of three vertices, one threat, one earlier flight."""
    warm_up_swarms()  # SSA and PSO (the section at the end of this module)
    x = np.zeros((2, 3))
    comps = np.empty((3, 2, 3))
    v2 = np.array([1.0, 0.0])
    dec = decode_table(
        np.array([1.0, 1.0, 1.0]),
        np.array([3.0, 1.0, 1.0]),
        0.5,
        v2,
        v2[::-1],
        np.full(3, 4.0),
        np.ones((2, 1)),
        np.ones(1),
        np.ones(1),
    )
    decode_axis(x, dec, comps)
    sc = np.zeros(N_SCALARS)
    sc[[S_INV_CELL, S_ROW, S_PER_UNIT, S_MAX_LENGTH, S_SPEED]] = (1.0, 5.0, 5.0, 5.0, 1.0)
    nodes = np.zeros((6, 6))
    nodes.flags.writeable = False  # the floor tables are read-only
    tops = floor_tops(np.zeros((5, 5)))
    tops.flags.writeable = False
    sc[[S_CELLS_X, S_CELLS_Y]] = 5.0
    threats = np.array([[2.0, 3.0, 0.0, 1.0, 1.0]])
    out = np.empty((N_OUT, 2))
    n = 4
    hx = np.zeros((n, 3))
    fx = np.zeros(n)
    lo, hi = -np.ones(3), np.ones(3)
    moved = np.empty((2 * n, 3))
    divers = np.empty(n, dtype=np.intp)
    count = hho_moves(hx, np.full((9, n, 1), 0.25), 0.5, np.empty((0, 1)), lo, lo, hi, hi - lo,
                      moved, divers)
    hho_dives(moved, divers[:count], np.zeros((count, 3)), np.ones((2, count, 3)), 0.01, 1.5,
              lo, hi, moved[n:n + count])
    failed = np.empty(n, dtype=np.intp)
    k = hho_failed(divers, count, fx, fx, failed)
    hho_settle(hx, fx, moved, fx, failed, k, moved[n:], fx, True, divers, count, True)
    for u in (0, 1):
        flights = np.zeros((u, 3, F_COLUMNS))
        path_costs(comps, sc, nodes, tops, threats, flights, u == 0, out)
        axis_costs(x, dec, sc, nodes, tops, threats, flights, u == 1, out)


# -- SSA and PSO steps (mission.optim.ssa, mission.optim.pso) ------------------------------------
#
# Kept apart from the path cost above. Each kernel computes, row by row, the elementwise
# formulas of the numpy step it replaces in numpy's order (``math.exp`` is the same libm ``exp``
# numpy calls for float64 on this machine, checked bitwise in tests/mission/test_kernels.py), so
# that the compiled runs are the numpy runs; the random draws stay in numpy, in the same order.

# Rows of SSA's per-sparrow uniform draw (mission.optim.ssa): alpha, K, scout key.
_SSA_ALPHA, _SSA_K, _SSA_SCOUT_KEY = range(3)


@_jit
def _cost_less(a, b):
    """numpy's sort order of floats: ``a`` before ``b`` (NaN last)."""
    return a < b or (b != b and a == a)


@_jit
def ssa_rank(positions, costs, key, n_scout, n_prod, x, f, scout):
    """The start of one SSA iteration (``SSA._step``): ``x``/``f`` the sparrows in rank order
    (a stable sort of ``costs``, as ``argsort(kind="stable")``); ``scout`` ``(n,)`` marks the
    ranks whose ``key`` is among the ``n_scout`` smallest (the set ``argpartition`` selects).
    Returns ``(producers, near)``: how many of the first ``n_prod`` ranks are not scouts and
    how many scroungers are near (rank ``i + 1 <= n / 2``); ``(-1, -1)`` without touching
    anything when two keys tie at the edge of the selection (then ``argpartition``'s choice is
    its own: the caller fills ``scout`` with it and calls again with ``n_scout = -1``, which
    keeps ``scout`` as given)."""
    n, dim = positions.shape
    if n_scout > 0:
        ordered = np.sort(key)
        edge = ordered[n_scout - 1]
        if n_scout < n and ordered[n_scout] == edge:
            return -1, -1
        for i in range(n):
            scout[i] = key[i] <= edge  # exactly n_scout keys: none above the edge equals it
    elif n_scout == 0:
        for i in range(n):
            scout[i] = False
    nan = False
    for i in range(n):
        nan = nan or costs[i] != costs[i]
    if n > 32 and not nan:
        order = np.argsort(costs, kind="mergesort")  # stable
    else:  # a stable insertion sort, NaN last as numpy's
        order = np.empty(n, dtype=np.intp)
        for i in range(n):
            c = costs[i]
            k = i
            while k > 0 and _cost_less(c, costs[order[k - 1]]):
                order[k] = order[k - 1]
                k -= 1
            order[k] = i
    for i in range(n):
        o = order[i]
        f[i] = costs[o]
        for j in range(dim):
            x[i, j] = positions[o, j]
    producers = 0
    for i in range(min(n_prod, n)):
        if not scout[i]:
            producers += 1
    near = 0
    half = n / 2.0
    seen = 0
    for i in range(n):
        if scout[i]:
            continue
        seen += 1
        if seen > producers and i + 1.0 <= half:
            near += 1
    return producers, near


@_jit
def ssa_produce(x, scout, n_prod, u, q, exploit, horizon, lower, upper, moved):
    """The producers' moves of Eq. 3 (the first ``n_prod`` ranks that are not scouts, in rank
    order), clipped, into the first rows of ``moved``: ``X exp(-i / (alpha T))`` with
    ``alpha = 1 - u[0]`` when ``exploit`` (the alarm value was below ST), else ``X + Q``."""
    dim = x.shape[1]
    row = 0
    for i in range(n_prod):
        if scout[i]:
            continue
        if exploit:
            alpha = 1.0 - u[_SSA_ALPHA, i]
            factor = math.exp(-(i + 1.0) / (alpha * horizon))
            for j in range(dim):
                v = max(x[i, j] * factor, lower[j])
                moved[row, j] = min(v, upper[j])
        else:
            step = q[i]
            for j in range(dim):
                v = max(x[i, j] + step, lower[j])
                moved[row, j] = min(v, upper[j])
        row += 1


@_jit
def ssa_follow(
    x, f, scout, n_prod, producers, moved_p, f_moved_p, u, q, signs, normal, best_x, best_cost,
    lower, upper, moved, to_move
):
    """The rest of one SSA iteration up to the second evaluation: the producers' greedy
    acceptance (``moved_p``/``f_moved_p``, ``producers`` rows), then the scroungers' moves of
    Eq. 4 (far ones, then near ones, in rank order; ``signs`` ``(near, D)`` the uniform draw
    that gives A) and the scouters' of Eq. 5 (``normal`` ``(scouts, D)`` is beta), clipped, into
    ``moved``, their ranks into ``to_move``. ``best_x``/``best_cost`` the best-so-far after the
    producers' evaluation. Returns the number of rows."""
    n, dim = x.shape
    x_p = np.empty(dim)
    if producers:
        top = 0
        for r in range(1, producers):
            if f_moved_p[r] < f_moved_p[top]:
                top = r
        for j in range(dim):
            x_p[j] = moved_p[top, j]
        row = 0
        for i in range(n_prod):
            if scout[i]:
                continue
            if f_moved_p[row] < f[i]:
                for j in range(dim):
                    x[i, j] = moved_p[row, j]
                f[i] = f_moved_p[row]
            row += 1
    else:
        for j in range(dim):
            x_p[j] = best_x[j]
    worst = 0
    for i in range(1, n):
        if f[i] > f[worst]:
            worst = i
    f_worst = f[worst]

    half = n / 2.0
    count = 0
    seen = 0
    for i in range(n):  # far scroungers
        if scout[i]:
            continue
        seen += 1
        if seen > producers and i + 1.0 > half:
            to_move[count] = i
            count += 1
    n_far = count
    seen = 0
    for i in range(n):  # near scroungers
        if scout[i]:
            continue
        seen += 1
        if seen > producers and i + 1.0 <= half:
            to_move[count] = i
            count += 1
    n_rest = count
    for i in range(n):
        if scout[i]:
            to_move[count] = i
            count += 1

    for r in range(n_far):
        i = to_move[r]
        rank2 = (i + 1.0) * (i + 1.0)
        for j in range(dim):
            moved[r, j] = q[i] * math.exp((x[worst, j] - x[i, j]) / rank2)
    gap = np.empty(dim)
    for r in range(n_far, n_rest):
        i = to_move[r]
        s = r - n_far
        for j in range(dim):
            g = abs(x[i, j] - x_p[j])
            gap[j] = -g if signs[s, j] < 0.5 else g
        shift = (0.0 + _pairwise_sum(gap, 0, dim)) / dim
        for j in range(dim):
            moved[r, j] = x_p[j] + shift
    scaled = math.isfinite(f_worst)
    for r in range(n_rest, count):
        i = to_move[r]
        s = r - n_rest
        if f[i] <= best_cost:
            if scaled:
                k = 2.0 * u[_SSA_K, i] - 1.0
                step = k / (f[i] - f_worst + 1e-50)
                for j in range(dim):
                    moved[r, j] = x[i, j] + step * abs(x[i, j] - x[worst, j])
            else:
                for j in range(dim):
                    moved[r, j] = x[i, j]
        else:
            for j in range(dim):
                moved[r, j] = best_x[j] + normal[s, j] * abs(x[i, j] - best_x[j])
    for r in range(count):
        for j in range(dim):
            v = max(moved[r, j], lower[j])
            moved[r, j] = min(v, upper[j])
    return count


@_jit
def greedy_accept(x, f, rows, count, moved, f_moved):
    """Rows ``rows[:count]`` of ``x``/``f`` take the rows of ``moved`` that cost less."""
    dim = x.shape[1]
    for r in range(count):
        i = rows[r]
        if f_moved[r] < f[i]:
            for j in range(dim):
                x[i, j] = moved[r, j]
            f[i] = f_moved[r]


@_jit
def pso_move(x, v, best_positions, best_x, r, w, c1, c2, vmax, lower, upper):
    """One PSO move (``PSO._step`` up to the evaluation), in place on ``x`` and ``v``: the
    inertia-weight velocity update, clamped to ``vmax``; the step, clipped to the bounds; the
    velocity zeroed where the step left them. ``r`` ``(2, P, D)`` are r1, r2."""
    n, dim = x.shape
    for i in range(n):
        for j in range(dim):
            xi = x[i, j]
            vi = v[i, j] * w
            vi += c1 * r[0, i, j] * (best_positions[i, j] - xi)
            vi += c2 * r[1, i, j] * (best_x[j] - xi)
            vi = min(max(vi, -vmax[j]), vmax[j])
            xi += vi
            if xi < lower[j] or xi > upper[j]:
                vi = 0.0
            v[i, j] = vi
            xi = max(xi, lower[j])
            x[i, j] = min(xi, upper[j])


@_jit
def pso_accept(x, costs, best_positions, best_costs):
    """Each particle's best position and cost take its new ones where they cost less."""
    n, dim = x.shape
    for i in range(n):
        if costs[i] < best_costs[i]:
            for j in range(dim):
                best_positions[i, j] = x[i, j]
            best_costs[i] = costs[i]


def warm_up_swarms() -> None:
    """Compile (or load) the SSA and PSO kernels for the argument types their callers pass."""
    n, dim = 4, 3
    pos = np.zeros((n, dim))
    costs = np.arange(n, dtype=float)
    x, f = np.empty((n, dim)), np.empty(n)
    scout = np.zeros(n, dtype=np.bool_)
    lo, hi = -np.ones(dim), np.ones(dim)
    u = np.full((3, n), 0.5)
    q = np.zeros(n)
    for given in (1, -1):
        ssa_rank(pos, costs, costs, given, 1, x, f, scout)
    moved = np.empty((n, dim))
    ssa_produce(x, scout, 1, u, q, True, 200.0, lo, hi, moved)
    rows = np.empty(n, dtype=np.intp)
    m = ssa_follow(
        x, f, scout, 1, 1, moved, costs, u, q, np.zeros((n, dim)), np.zeros((n, dim)), lo, 0.0,
        lo, hi, moved, rows,
    )
    greedy_accept(x, f, rows, m, moved, costs)
    v = np.zeros((n, dim))
    pso_move(x, v, pos, lo, np.zeros((2, n, dim)), 0.9, 2.0, 2.0, hi, lo, hi)
    pso_accept(x, costs, pos, f)
