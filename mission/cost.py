"""Path cost (Eq. 6-7) and constraints (Eq. 4, 5, 8, 9, 10), vectorized over a population.

For a path with vertices ``v_0 = start, ..., v_{K+1} = goal`` (flown as straight legs) the
cost is ``F = w1 * length + w2 * height + w3 * threat`` with the normalized terms

* ``length = L / L0``: path length over the straight start-goal distance (>= 1);
* ``height = (1 / L) * integral of z ds / Z``: mean altitude along the path (exact for a
  polyline) over the space height Z, in [0, 1] inside the space;
* ``threat = (1 / L) * integral of sum_j min(R_j / D_j, 1)^4 ds``: the paper's composite
  threat index ``Q_j / D_j^4`` with ``Q_j = R_j^4`` (every threat is worth 1 on its boundary),
  averaged along the path (integrated exactly per leg); each threat's integral over a leg is
  capped at the leg's length, which changes nothing for a path that stays outside every threat.

Constraints, each with a *margin* (>= 0, or > 0 for the strict ones, when satisfied):

* ``terrain`` (Eq. 9): certified clearance above the required clearance, in units: the
  smallest ``z - floor(x, y)`` over samples at most ``spacing`` apart, where the floor
  (:mod:`mission.floor`) is ``min_clearance`` above the terrain outside the take-off and
  landing disks (``exempt_radius`` horizontally around start and goal), 0 inside them, plus a
  proven bound on what the sampling and the lookup table can miss;
* ``threat`` (Eq. 4, strict): smallest distance from the path to a threat centre minus its
  radius (exact per leg);
* ``separation`` (Eq. 5, strict): smallest distance over time to an earlier UAV's timed
  flight minus ``R2``, exact (``inf`` without other UAVs);
* ``length`` (Eq. 8): ``L_max - L``;
* ``climb_deg`` (Eq. 10): ``theta_max`` minus the steepest leg's climb angle, in degrees;
* ``space``: the smallest distance from a vertex to the faces of the space box (negative
  outside).

Penalty: with ``F_max = w1 L_max / L0 + w2 + w3 m`` (m threats), every feasible path has
``0 <= F <= F_max``. An infeasible path costs ``F + F_max + 1 + penalty * V`` where ``V >= 0``
is the violation: the sum over constraints of how far (units) the worst point misses
(``-margin`` where negative; the climb constraint counts the steepest leg's excess rise), so
every feasible path beats every infeasible one, and among infeasible paths a smaller violation
usually wins.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import ModuleType

import numpy as np

from mission import kernels
from mission.floor import AltitudeFloor
from mission.paths import PathEncoding
from mission.scenario import Scenario
from mission.tracks import TimedTrack

TERMS = ("length", "height", "threat")
MARGINS = ("terrain", "threat", "separation", "length", "climb_deg", "space")

_TERRAIN, _THREAT, _SEPARATION, _LENGTH, _CLIMB, _SPACE = range(6)

_FLOAT64 = np.dtype(np.float64)
_N_OUT = 12
"""Rows of the compiled kernel's output table (``mission._numba_kernels.N_OUT``, checked when
the kernel loads; the cost is row 0)."""


@dataclass(frozen=True)
class CostParams:
    """Evaluation settings.

    Attributes:
        spacing: largest distance (units) between consecutive terrain samples along a leg.
        exempt_radius: horizontal radius (units) around start and goal in which the path may
            fly below ``min_clearance`` (never below the terrain).
        penalty: cost per unit of violation on top of the infeasibility offset.
    """

    spacing: float = 1.0
    exempt_radius: float = 5.0
    penalty: float = 10.0

    def __post_init__(self) -> None:
        for name in ("spacing", "penalty"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        if not (math.isfinite(self.exempt_radius) and self.exempt_radius >= 0):
            raise ValueError(f"exempt_radius must be non-negative, got {self.exempt_radius!r}")


@dataclass(frozen=True)
class PathEvaluation:
    """Everything computed for a population of P paths (every array is ``(P,)``)."""

    cost: np.ndarray
    feasible: np.ndarray
    length: np.ndarray
    violation: np.ndarray
    terms: dict[str, np.ndarray]
    margins: dict[str, np.ndarray]


@dataclass(frozen=True)
class PathReport:
    """One path's evaluation: ``length`` (units), ``cost``, ``cost_terms`` (the normalized
    length / height / threat terms, before weighting), ``feasible``, ``margins`` (see the
    module docstring; units, ``climb_deg`` in degrees) and ``violation`` (0 when feasible)."""

    length: float
    cost: float
    cost_terms: dict[str, float]
    feasible: bool
    margins: dict[str, float]
    violation: float
    vertices: np.ndarray = field(repr=False, compare=False)


class PathCost:
    """The objective for one UAV flying ``start`` -> ``goal`` in ``scenario``.

    ``others`` are the timed flights of UAVs planned before this one; ``departure_s`` is this
    UAV's departure time on the same clock. Call the object with a ``(P, D)`` array of decision
    vectors (decoded by ``encoding``) to get ``(P,)`` costs.

    ``kernel`` picks the implementation (:mod:`mission.kernels`: ``"auto"``, ``"numba"`` or
    ``"numpy"``; default ``$MISSION_KERNEL``, else ``"auto"``); both give the same numbers (to
    the bit where numpy calls the C library's ``atan2``, see ``docs/planning.md``), and
    ``self.kernel`` tells which one runs.
    """

    def __init__(
        self,
        scenario: Scenario,
        start: np.ndarray,
        goal: np.ndarray,
        *,
        encoding: PathEncoding | None = None,
        others: Sequence[TimedTrack] = (),
        departure_s: float = 0.0,
        params: CostParams | None = None,
        kernel: str | None = None,
    ) -> None:
        self.scenario = scenario
        self.params = params or CostParams()
        self.encoding = encoding or PathEncoding.for_dimension(scenario.planner.dimension)
        self.start = np.array(start, dtype=float)
        self.goal = np.array(goal, dtype=float)
        self.codec = self.encoding.codec(self.start, self.goal, scenario.space)
        self.lower, self.upper = self.codec.lower, self.codec.upper
        self.size = np.asarray(scenario.space.size, dtype=float)
        self._size3 = self.size[:, None, None]
        self.straight = float(np.linalg.norm(self.goal - self.start))
        if self.straight <= 0:
            raise ValueError("start and goal must differ")
        c = scenario.constraints
        self.max_length = c.max_length
        self.max_climb_deg = c.max_climb_deg
        self._max_slope = (
            math.tan(math.radians(c.max_climb_deg)) if c.max_climb_deg < 90.0 else math.inf
        )
        w1, w2, w3 = scenario.cost.weights
        self.weights = (w1, w2, w3)
        # Weights folded with the normalizations: F = a L + (b int z ds + c int f ds) / L.
        self._w_length = w1 / self.straight
        self._w_zsum = w2 / (2.0 * self.size[2])
        self._w_threat = w3
        centers = np.array([t.center for t in scenario.threats], dtype=float).reshape(-1, 3)
        self.threat_centers = centers
        self.threat_radii = np.array([t.radius for t in scenario.threats], dtype=float)
        self._threat_c = centers.T[:, :, None, None]  # (3, m, 1, 1)
        self._threat_r_col = self.threat_radii[:, None]
        self._threat_r4 = (self.threat_radii**4)[:, None, None]
        self._ramp_cache = np.arange(4096, dtype=float)
        self.floor = AltitudeFloor.for_scenario(
            scenario,
            np.stack([self.start, self.goal]),
            spacing=self.params.spacing,
            exempt_radius=self.params.exempt_radius,
        )
        self._goal_margin = float(
            self.goal[2] - self.floor.lookup(self.goal[:1], self.goal[1:2])[0]
        )
        self.feasible_cost_bound = float(
            w1 * self.max_length / self.straight + w2 + w3 * len(self.threat_radii)
        )
        """``F_max``: no feasible path costs more; every infeasible one costs more than
        ``F_max + 1``."""
        self._infeasible_offset = self.feasible_cost_bound + 1.0
        self.departure_s = float(departure_s)
        self.speed = scenario.uavs.speed
        self.separation = scenario.uavs.separation
        self._setup_separation(list(others))
        self._dimension = self.lower.size
        self._k_axis = None
        self._nb = kernels.numba_kernels(kernel)
        self.kernel = "numpy" if self._nb is None else "numba"
        if self._nb is not None:
            self._setup_kernel()

    # -- public entry points ----------------------------------------------------------------

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``(P, D)`` decision vectors -> ``(P,)`` penalized costs."""
        fused = self._k_axis
        if fused is not None:
            # The optimizers' call: one compiled call decodes and evaluates. The checks take
            # the common case, a writable, aligned, C-contiguous float64 (P, D) array, as it
            # is (the kernel is compiled for that type only), anything else through a copy.
            if not (
                type(x) is np.ndarray
                and x.dtype is _FLOAT64
                and x.ndim == 2
                and x.shape[1] == self._dimension
                and _fits_the_kernel(x)
            ):
                x = self._checked(x)
            out = np.empty((_N_OUT, x.shape[0]))
            fused(x, self._k_decode, *self._k_tables, False, out)
            return out[0]
        if self._nb is not None:
            return self._run_kernel(self._decode(x))[self._nb.O_COST]
        return self._evaluate(self.codec.decode_components(x)).cost

    def evaluate(self, x: np.ndarray) -> PathEvaluation:
        """Full evaluation of ``(P, D)`` decision vectors."""
        if self._nb is not None:
            return self._kernel_evaluation(self._decode(x))
        return self._evaluate(self.codec.decode_components(x), full=True)

    def evaluate_vertices(self, verts: np.ndarray) -> PathEvaluation:
        """Full evaluation of ``(P, V, 3)`` paths (vertex 0 should be the start, the last the
        goal; the take-off and landing disks are those of this object's start and goal)."""
        comps = np.ascontiguousarray(np.moveaxis(np.asarray(verts, dtype=float), 2, 0))
        if self._nb is not None:
            return self._kernel_evaluation(comps)
        return self._evaluate(comps, full=True)

    def report(self, vertices: np.ndarray) -> PathReport:
        """Evaluation of one path given by its ``(V, 3)`` vertices (start and goal included;
        any number of waypoints)."""
        v = np.asarray(vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 2:
            raise ValueError(f"vertices must have shape (V >= 2, 3), got {v.shape}")
        e = self.evaluate_vertices(v[None])
        return PathReport(
            length=float(e.length[0]),
            cost=float(e.cost[0]),
            cost_terms={k: float(a[0]) for k, a in e.terms.items()},
            feasible=bool(e.feasible[0]),
            margins={k: float(a[0]) for k, a in e.margins.items()},
            violation=float(e.violation[0]),
            vertices=v.copy(),
        )

    # -- the compiled kernel (mission._numba_kernels) ------------------------------------------

    def _setup_kernel(self) -> None:
        """Tables of :func:`mission._numba_kernels.path_costs` (the same numbers the numpy code
        uses, packed as contiguous float64 arrays)."""
        nb = self._nb
        if (nb.N_OUT, nb.O_COST) != (_N_OUT, 0):
            raise RuntimeError("mission._numba_kernels' output rows changed; update _N_OUT")
        sc = np.zeros(nb.N_SCALARS)
        sc[nb.S_INV_CELL] = self.floor.inv_cell
        sc[nb.S_ROW] = self.floor._row
        sc[nb.S_PER_UNIT] = self.max_length / self.params.spacing
        sc[nb.S_MAX_LENGTH] = self.max_length
        sc[nb.S_GOAL_MARGIN] = self._goal_margin
        sc[nb.S_SIZE_X : nb.S_SIZE_Z + 1] = self.size
        sc[nb.S_MAX_SLOPE] = self._max_slope
        sc[nb.S_W_LENGTH] = self._w_length
        sc[nb.S_W_ZSUM] = self._w_zsum
        sc[nb.S_W_THREAT] = self._w_threat
        sc[nb.S_OFFSET] = self._infeasible_offset
        sc[nb.S_PENALTY] = self.params.penalty
        sc[nb.S_DEPARTURE] = self.departure_s
        sc[nb.S_SPEED] = self.speed
        sc[nb.S_SEPARATION] = self.separation
        sc[nb.S_SERIES] = SERIES_RATIO2
        if self._has_others:
            sc[nb.S_OTHER_TMIN] = self._other_tmin
            sc[nb.S_OTHER_TMAX] = self._other_tmax
        cells_y, cells_x = self.floor.nodes.shape
        sc[nb.S_CELLS_X] = cells_x
        sc[nb.S_CELLS_Y] = cells_y
        self._k_scalars = sc
        self._k_tops = _floor_tops(self.floor, nb)
        r = self.threat_radii
        self._k_threats = np.ascontiguousarray(
            np.column_stack([self.threat_centers, r, r**4]).reshape(-1, 5)
        )
        if self._has_others:
            u, n = self._other_times.shape
            self._k_flights = np.ascontiguousarray(
                np.concatenate(
                    [
                        self._other_t.reshape(u, n + 1, 1),
                        self._other_pos.T.reshape(u, n + 1, 3),
                        self._other_rate.T.reshape(u, n + 1, 3),
                    ],
                    axis=2,
                )
            )
        else:
            self._k_flights = np.zeros((0, 2, nb.F_COLUMNS))
        tables = (sc, self.floor.padded_nodes, self._k_tops, self._k_threats, self._k_flights)
        self._k_tables = tables
        codec = self.codec
        if codec.encoding.kind == "axis":
            self._k_decode = nb.decode_table(
                codec.start,
                codec.goal,
                float(codec._half_slot),
                codec.axis,
                codec.normal,
                codec.size,
                codec._slot_centres[:, 0, :],
                codec._room_left,
                codec._room_right,
            )
            self._k_axis = nb.axis_costs
        else:
            self._k_decode = None
            self._k_axis = None

    def _decode(self, x: np.ndarray) -> np.ndarray:
        """``(P, D)`` -> ``(3, P, V)`` vertex planes, by the compiled decoder when it applies."""
        if self._k_decode is None:
            return self.codec.decode_components(x)
        x = self._checked(x)
        comps = np.empty((3, x.shape[0], self.lower.size // 3 + 2))
        self._nb.decode_axis(x, self._k_decode, comps)
        return comps

    def _checked(self, x: np.ndarray) -> np.ndarray:
        """``x`` as a writable, aligned, C-contiguous float64 ``(P, D)`` array (a copy only
        when needed)."""
        x = np.require(np.asarray(x, dtype=np.float64), requirements=("C", "A", "W"))
        if x.ndim != 2 or x.shape[1] != self._dimension:
            raise ValueError(f"x must have shape (P, {self._dimension}), got {x.shape}")
        return x

    def _run_kernel(self, comps: np.ndarray, full: bool = False) -> np.ndarray:
        """The kernel's ``(N_OUT, P)`` table for ``(3, P, V)`` paths (without ``full`` the
        terrain margin is exact only where negative; the costs are exact)."""
        out = np.empty((self._nb.N_OUT, comps.shape[1]))
        self._nb.path_costs(comps, *self._k_tables, full, out)
        return out

    def _kernel_evaluation(self, comps: np.ndarray) -> PathEvaluation:
        """:meth:`_evaluate` with ``full=True`` from the kernel's table."""
        nb = self._nb
        out = self._run_kernel(comps, full=True)
        feasible = out[nb.O_FEASIBLE] > 0.5
        length = out[nb.O_LENGTH]
        safe_length = np.maximum(length, 1e-12)
        named = {
            "terrain": out[nb.O_TERRAIN].copy(),
            "threat": out[nb.O_THREAT].copy(),
            "separation": out[nb.O_SEPARATION].copy(),
            "length": out[nb.O_LENGTH_MARGIN].copy(),
            "climb_deg": self._climb_deg_margin(comps),
            "space": out[nb.O_SPACE].copy(),
        }
        return PathEvaluation(
            cost=out[nb.O_COST].copy(),
            feasible=feasible,
            length=length.copy(),
            violation=np.where(feasible, 0.0, out[nb.O_VIOLATION]),
            terms={
                "length": length / self.straight,
                "height": out[nb.O_ZSUM] / (2.0 * self.size[2] * safe_length),
                "threat": out[nb.O_THREAT_INTEGRAL] / safe_length,
            },
            margins=named,
        )

    def _climb_deg_margin(self, comps: np.ndarray) -> np.ndarray:
        """``theta_max`` minus the steepest leg's climb angle (degrees), per path."""
        d = comps[:, :, 1:] - comps[:, :, :-1]
        horiz = np.sqrt(d[0] * d[0] + d[1] * d[1])
        return self.max_climb_deg - np.degrees(np.arctan2(np.abs(d[2]), horiz)).max(axis=1)

    # -- the evaluation -----------------------------------------------------------------------

    def _evaluate(self, comps: np.ndarray, full: bool = False) -> PathEvaluation:
        """Evaluation of paths given as ``(3, P, V)`` coordinate planes (x, y, z).

        ``full`` adds what only reports need (the climb margin in degrees); the cost and the
        feasibility never depend on it.
        """
        p = comps.shape[1]
        d = comps[:, :, 1:] - comps[:, :, :-1]  # (3, P, L) leg vectors
        sq = d * d
        horiz2 = sq[0] + sq[1]
        leg = np.sqrt(horiz2 + sq[2])
        length = leg.sum(axis=1)
        z = comps[2]
        zsum = (leg * (z[:, 1:] + z[:, :-1])).sum(axis=1)  # twice the integral of z ds
        np.maximum(zsum, 0.0, out=zsum)  # only paths leaving the space go below z = 0

        # Margins in units, one row per constraint (climb: the worst leg's spare rise).
        margins = np.empty((6, p))
        margins[_TERRAIN] = self._terrain(comps, d, leg, length)
        threat_integral = self._threats(comps, d, leg, margins[_THREAT])
        if self._has_others:
            margins[_SEPARATION] = self._separation(comps, d, leg)
        else:
            margins[_SEPARATION] = math.inf
        np.subtract(self.max_length, length, out=margins[_LENGTH])
        if self._max_slope < math.inf:
            spare = self._max_slope * np.sqrt(horiz2) - np.abs(d[2])
            margins[_CLIMB] = spare.min(axis=1)
        else:
            margins[_CLIMB] = math.inf
        inside = np.minimum(comps, self._size3 - comps)
        margins[_SPACE] = inside.min(axis=(0, 2))

        shortfall = np.minimum(margins, 0.0)
        violation = -shortfall.sum(axis=0)  # 0 exactly when every margin is >= 0
        feasible = (violation == 0.0) & (margins[_THREAT] > 0)
        if self._has_others:
            feasible &= margins[_SEPARATION] > 0
        f = self._w_length * length
        f += (self._w_zsum * zsum + self._w_threat * threat_integral) / np.maximum(length, 1e-12)
        cost = np.where(feasible, f, f + self._infeasible_offset + self.params.penalty * violation)
        if not full:
            return PathEvaluation(cost, feasible, length, violation, {}, {})

        safe_length = np.maximum(length, 1e-12)
        named = {name: margins[i].copy() for i, name in enumerate(MARGINS)}
        named["climb_deg"] = self._climb_deg_margin(comps)
        return PathEvaluation(
            cost=cost,
            feasible=feasible,
            length=length,
            violation=np.where(feasible, 0.0, violation),
            terms={
                "length": length / self.straight,
                "height": zsum / (2.0 * self.size[2] * safe_length),
                "threat": threat_integral / safe_length,
            },
            margins=named,
        )

    def _threats(
        self, comps: np.ndarray, d: np.ndarray, leg: np.ndarray, margin_out: np.ndarray
    ) -> np.ndarray:
        """Integral along each path (units) of the threat index, exact per leg; writes the
        smallest distance to a threat minus its radius into ``margin_out``.

        For a leg of length ``l`` from vertex ``v0`` to ``v1`` and a centre ``c``:
        ``D0^2 = |c - v0|^2`` and ``D1^2 = |c - v1|^2`` are the squared distances at the ends,
        ``s_f = (c - v0) . d / l`` the foot of the perpendicular from the centre (distance
        along the leg) and ``h^2 = D0^2 - s_f^2`` the squared distance from the centre to the
        leg's line. The leg's closest point is the foot when ``0 < s_f < l``, else an end.
        """
        p = comps.shape[1]
        if len(self.threat_radii) == 0:
            margin_out[:] = math.inf
            return np.zeros(p)
        a = self._threat_c - comps[:, None]  # (3, m, P, V): vertex -> centre
        dist2 = np.einsum("kmpv,kmpv->mpv", a, a)  # (m, P, V)
        ell = leg[None]  # (1, P, L)
        foot = np.einsum("kmpl,kpl->mpl", a[..., :-1], d)
        foot /= np.maximum(ell, 1e-300)
        d0 = dist2[..., :-1]
        d1 = dist2[..., 1:]
        h2 = d0 - foot * foot
        np.maximum(h2, 0.0, out=h2)
        across = (foot > 0.0) & (foot < ell)
        nearest2 = np.minimum(np.where(across, h2, np.inf).min(axis=2), dist2.min(axis=2))
        ends_clear = nearest2.min() > 1e-100  # no vertex on a threat centre
        nearest = np.sqrt(nearest2, out=nearest2)  # (m, P)
        nearest -= self._threat_r_col
        nearest.min(axis=0, out=margin_out)
        # Q_j / D^4 with Q_j = R_j^4, capped at 1 per threat (the cap never binds outside).
        index = inverse_fourth_integral(foot, ell, h2, d0, d1, ends_clear=ends_clear)
        index *= self._threat_r4
        np.minimum(index, ell, out=index)
        return index.sum(axis=(0, 2))

    def _terrain(
        self, comps: np.ndarray, d: np.ndarray, leg: np.ndarray, length: np.ndarray
    ) -> np.ndarray:
        """Certified clearance margin over the floor (units) for each path.

        Each leg is sampled at ``n = ceil(length / h)`` equal steps (its start vertex
        included; the goal is checked once in ``__init__``); ``h`` is ``spacing``, stretched
        by ``L / L_max`` for paths already longer than ``L_max`` (infeasible anyway) to bound
        the work.
        """
        p, nl = leg.shape
        per_unit = (self.max_length / self.params.spacing) / np.maximum(length, self.max_length)
        n = np.ceil(leg * per_unit[:, None]).astype(np.intp).ravel()
        np.maximum(n, 1, out=n)
        first = np.cumsum(n)
        total = int(first[-1])
        first -= n
        # One column per leg: start vertex, step vector (x and y in floor-table cells), index of
        # its first sample.
        cols = np.empty((7, p * nl))
        cols[0:3] = comps[:, :, :-1].reshape(3, -1)
        np.divide(d.reshape(3, -1), n, out=cols[3:6])
        cols[0:2] *= self.floor.inv_cell
        cols[3:5] *= self.floor.inv_cell
        cols[6] = first
        per_sample = np.repeat(cols, n, axis=1)
        k = self._ramp(total) - per_sample[6]
        pos = per_sample[3:6] * k
        pos += per_sample[0:3]
        above = pos[2] - self.floor.lookup_cells(pos[0], pos[1])
        margin = np.minimum.reduceat(above, first[::nl])
        return np.minimum(margin, self._goal_margin, out=margin)

    def _ramp(self, n: int) -> np.ndarray:
        """``0., 1., ..., n - 1.`` (a cached float array grown on demand)."""
        if len(self._ramp_cache) < n:
            self._ramp_cache = np.arange(max(n, 2 * len(self._ramp_cache)), dtype=float)
        return self._ramp_cache[:n]

    # -- separation against earlier flights -------------------------------------------------

    def _setup_separation(self, others: list[TimedTrack]) -> None:
        """Tables of the earlier flights for :meth:`_separation`.

        Every flight is padded (its last time and vertex repeated) to the same number n of
        vertices. Its table has n + 1 entries: entry 0 is the wait before departure, entry
        ``g + 1`` the leg that starts at vertex g (the last one the hold after arrival). For an
        entry: ``_other_t`` ``(U (n + 1),)`` its start time (s), ``_other_pos`` ``(3, U (n + 1))``
        its start point (units) and ``_other_rate`` ``(3, U (n + 1))`` its velocity (units/s;
        0 for waits, holds, padding and zero-length legs), so that the flight's position at a
        time ``t`` in entry j is ``pos[j] + (t - time[j]) * rate[j]``.
        """
        self.others = others
        self._has_others = bool(others)
        if not others:
            return
        n = max(len(o.times) for o in others)
        times = np.stack([_pad_edge(o.times, n) for o in others])
        verts = np.stack([_pad_edge(o.vertices, n) for o in others])  # (U, n, 3)
        dt = np.diff(times, axis=1)
        rate = np.zeros((len(others), n + 1, 3))
        rate[:, 1:-1] = np.diff(verts, axis=1) / np.where(dt > 0, dt, np.inf)[:, :, None]
        u = len(others)
        self._other_n = n
        self._other_times = times  # (U, n)
        self._other_t_cols = times[:, None, :]  # (U, 1, n)
        self._other_t = np.concatenate([times[:, :1], times], axis=1).ravel()
        pos = np.concatenate([verts[:, :1], verts], axis=1)  # (U, n + 1, 3)
        self._other_pos = np.ascontiguousarray(pos.reshape(-1, 3).T)
        self._other_rate = np.ascontiguousarray(rate.reshape(-1, 3).T)
        self._other_vertices = np.ascontiguousarray(np.moveaxis(verts, 2, 0))[:, :, None, :]
        self._other_entry = (np.arange(u) * (n + 1))[:, None, None]  # (U, 1, 1)
        self._other_row = (np.arange(u) * n)[:, None, None]
        self._other_tmin = float(times.min())
        self._other_tmax = float(times.max())
        self._merge_cache: dict[tuple[int, int], _MergeIndices] = {}

    def _separation(self, comps: np.ndarray, d: np.ndarray, leg: np.ndarray) -> np.ndarray:
        """Exact smallest distance over time to an earlier flight minus ``R2`` (units), per
        path.

        For every pair (candidate p, earlier flight u) the candidate's V vertex times and the
        flight's n vertex times are merged; between consecutive merged breakpoints both UAVs
        move linearly (or hold), so the relative position is linear in time and its smallest
        norm there is that of the segment between its values at the two breakpoints. The merge
        goes by rank: candidate vertex k, with ``c_k`` flight times at or before it (one
        ``searchsorted`` over all rows, shifted apart in time), takes slot ``k + c_k``; flight
        vertex g, with ``e_g = #{k : c_k <= g}`` candidate times before it (a histogram of the
        ``c_k``), takes slot ``g + e_g``. Shapes: ``comps`` ``(3, P, V)`` vertices, ``d``
        ``(3, P, V - 1)`` leg vectors and ``leg`` ``(P, V - 1)`` leg lengths (units); result
        ``(P,)``; B = V + n breakpoints per pair.
        """
        p, nv = comps.shape[1], comps.shape[2]
        n, u = self._other_n, len(self.others)
        ix = self._merge_indices(p, nv)
        own_t = np.empty((p, nv))  # (P, V) s
        own_t[:, 0] = self.departure_s
        np.cumsum(leg * (1.0 / self.speed), axis=1, out=own_t[:, 1:])
        own_t[:, 1:] += self.departure_s

        # Ranks: c (U, P, V) flight times <= each candidate time; e (U, P, n) candidate times
        # < each flight time.
        lo = min(self._other_tmin, self.departure_s)
        span = max(self._other_tmax, float(own_t[:, -1].max())) - lo + 1.0
        shift = (np.arange(u) * span - lo)[:, None, None]  # rows apart in time
        flat_flights = (self._other_times + shift[:, :, 0]).ravel()
        c = np.searchsorted(flat_flights, own_t + shift, "right")
        c -= self._other_row
        hist = np.bincount((c + ix.hist_row).ravel(), minlength=u * p * (n + 1))
        e = np.cumsum(hist.reshape(u, p, n + 1), axis=2)[:, :, :n]

        # Relative positions (candidate minus flight) at all breakpoints, unmerged: first the
        # candidate's vertex times (U, P, V), then the flights' (U, P, n).
        upv = u * p * nv
        rel = np.empty((3, upv + u * p * n))
        # The flights at the candidate's vertex times: entry c_k of their tables.
        entry = c + self._other_entry
        t = own_t - self._other_t.take(entry)
        theirs = self._other_rate.take(entry, axis=1)
        theirs *= t
        theirs += self._other_pos.take(entry, axis=1)
        np.subtract(comps[:, None], theirs, out=rel[:, :upv].reshape(3, u, p, nv))
        # The candidate at the flights' vertex times (on its leg e_g - 1; waiting before its
        # departure, holding after its arrival).
        rate = np.zeros_like(comps)  # (3, P, V) velocity (units/s) on the leg from each vertex
        np.multiply(d, self.speed / np.maximum(leg, 1e-300), out=rate[:, :, :-1])
        k = np.maximum(e - 1, 0)
        k += ix.path_row
        t = np.maximum(self._other_t_cols, self.departure_s)  # (U, 1, n)
        t = t - own_t.ravel().take(k)  # (U, P, n)
        mine = rate.reshape(3, -1).take(k, axis=1)
        mine *= t
        mine += comps.reshape(3, -1).take(k, axis=1)
        np.subtract(mine, self._other_vertices, out=rel[:, upv:].reshape(3, u, p, n))

        # Merge (a gather through the inverse of the slot map), then the closest point of
        # every segment between consecutive breakpoints.
        b = nv + n
        order = np.empty(u * p * b, dtype=np.intp)
        c += ix.own_slot
        order[c.ravel()] = ix.own_source
        e = e + ix.flight_slot
        order[e.ravel()] = ix.flight_source
        merged = rel.take(order, axis=1).reshape(3, u * p, b)
        r0 = merged[:, :, :-1]
        dr = merged[:, :, 1:] - r0
        dd = (dr * dr).sum(axis=0)
        back = (r0 * dr).sum(axis=0)  # minus the fraction of dr to the closest point, times dd
        back /= np.maximum(dd, 1e-300)
        np.maximum(back, -1.0, out=back)
        np.minimum(back, 0.0, out=back)
        dr *= back
        closest = np.subtract(r0, dr, out=dr)
        dist2 = (closest * closest).sum(axis=0).min(axis=1)  # (U P,)
        return np.sqrt(dist2.reshape(u, p).min(axis=0)) - self.separation

    def _merge_indices(self, p: int, nv: int) -> _MergeIndices:
        """Index tables of :meth:`_separation` for P candidates of V vertices (cached)."""
        key = (p, nv)
        ix = self._merge_cache.get(key)
        if ix is None:
            ix = _MergeIndices(len(self.others), p, nv, self._other_n)
            if len(self._merge_cache) > 64:
                self._merge_cache.clear()
            self._merge_cache[key] = ix
        return ix


def _fits_the_kernel(x: np.ndarray) -> bool:
    """Whether ``x``'s memory is of the kind the compiled kernels are built for."""
    flags = x.flags
    return flags.c_contiguous and flags.aligned and flags.writeable


def _pad_edge(a: np.ndarray, n: int) -> np.ndarray:
    """``a`` with its last row repeated up to ``n`` rows (``np.pad(..., "edge")`` along the
    first axis, without its cost when nothing is missing)."""
    missing = n - len(a)
    if missing == 0:
        return a
    return np.concatenate([a, np.repeat(a[-1:], missing, axis=0)])


@functools.lru_cache(maxsize=32)
def _floor_tops(floor: AltitudeFloor, nb: ModuleType) -> np.ndarray:
    """The compiled kernels' (``nb``) block maxima of a floor (floors are cached and shared,
    so every ``PathCost`` of the same UAV reuses them; read-only)."""
    tops = nb.floor_tops(floor.nodes)
    tops.flags.writeable = False
    return tops


class _MergeIndices:
    """Flat index tables for merging U flights of n vertices with P candidates of V vertices.

    ``own_slot`` ``(U, P, V)`` and ``flight_slot`` ``(U, P, n)``: the slot of candidate vertex
    k (flight vertex g) in its merged row of B = V + n before adding its rank; ``own_source``
    and ``flight_source``: where their relative positions are in the unmerged array (all
    candidate entries first, then all flight entries); ``hist_row`` ``(U, P, 1)``: the first bin
    of each row's rank histogram; ``path_row`` ``(P, 1)``: the flat index of each candidate's
    first vertex.
    """

    def __init__(self, u: int, p: int, nv: int, n: int) -> None:
        b = nv + n
        row = np.arange(0, u * p * b, b).reshape(u, p, 1)
        self.own_slot = row + np.arange(nv)
        self.flight_slot = row + np.arange(n)
        self.own_source = np.arange(u * p * nv)
        self.flight_source = np.arange(u * p * nv, u * p * b)
        self.hist_row = np.arange(0, u * p * (n + 1), n + 1).reshape(u, p, 1)
        self.path_row = np.arange(0, p * nv, nv)[:, None]


SERIES_RATIO2 = 1e-4
"""Below this ``h^2 / s^2`` the closed form loses digits; a series takes over."""


def inverse_fourth_integral(
    foot: np.ndarray,
    ell: np.ndarray,
    h2: np.ndarray,
    d0: np.ndarray,
    d1: np.ndarray,
    *,
    ends_clear: bool = False,
) -> np.ndarray:
    """``integral over s from 0 to l of ds / ((s - s_f)^2 + h^2)^2`` along straight legs
    (elementwise; 1/units^3): ``foot`` = ``s_f``, ``ell`` = ``l``, ``h2`` = ``h^2``, and
    ``d0``, ``d1`` the squared distances at the ends (``s_f^2 + h^2`` and ``(l - s_f)^2 + h^2``).

    With ``s1 = -s_f`` and ``s2 = l - s_f`` the antiderivative is
    ``s / (2 h^2 (s^2 + h^2)) + atan(s / h) / (2 h^3)``, the arctangent difference taken as one
    ``atan2(h l, h^2 + s1 s2)`` (the angle the leg subtends). When ``h`` is tiny against both
    ends, both parts grow like ``1 / h^2`` and cancel; there a leg on one side of the foot uses
    the series ``-1/(3 s^3) + 2 h^2/(5 s^5) - 3 h^4/(7 s^7)`` (relative error below 1e-12) and a
    leg that reaches the foot gives ``inf`` (its true value exceeds ``1e6 / h^3``).

    ``ends_clear`` tells that every ``d0`` and ``d1`` exceeds 1e-100 (the caller knows; it
    saves two reductions), else it is checked here.
    """
    bad = h2 < SERIES_RATIO2 * np.minimum(d0, d1) + 1e-300
    if not bad.any() and (ends_clear or (d0.min() > 1e-100 and d1.min() > 1e-100)):
        # h^2 >= 1e-104 and both ends away from the centre: nothing below divides by zero or
        # overflows, so numpy's error state need not be touched (it costs a few us per call).
        return _closed_form(foot, ell, h2, d0, d1)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        out = _closed_form(foot, ell, h2, d0, d1)
        if bad.any():
            s1 = -foot[bad]
            s2 = s1 + np.broadcast_to(ell, foot.shape)[bad]
            bh2 = h2[bad]
            series = _series_antiderivative(s2, s2 * s2, bh2) - _series_antiderivative(
                s1, s1 * s1, bh2
            )
            out[bad] = np.where(s1 * s2 > 0, series, np.inf)
    return out


def _closed_form(
    foot: np.ndarray, ell: np.ndarray, h2: np.ndarray, d0: np.ndarray, d1: np.ndarray
) -> np.ndarray:
    """The closed form of :func:`inverse_fourth_integral` (no series, no error handling)."""
    h = np.sqrt(h2)
    angle = np.arctan2(h * ell, d0 - foot * ell)
    angle /= h
    out = (ell - foot) / d1
    out += foot / d0
    out += angle
    out /= 2.0 * h2
    return out


def _series_antiderivative(s: np.ndarray, q: np.ndarray, h2: np.ndarray) -> np.ndarray:
    e = h2 / q
    return (-1.0 / 3.0 + e * (2.0 / 5.0 - e * (3.0 / 7.0))) / (q * s)
