"""BINN local planner: one step of the bio-inspired neural network of BINN-HHO (paper 3.1, 5.2).

Everything is in scenario units (local ENU, x east, y north, z up), speeds in units/s, times in
seconds. The step is a pure function: the UAV state, the moving obstacles and the static world go
in; the next position, the 17 candidate cells and their neuron activities come out. The companion
calls it once per update period while an obstacle threatens; the offline flight simulation
(:mod:`mission.flight`) does the same.

The network (details and the reasoning in ``docs/binn.md``):

- A 3 x 3 x 3 grid oriented along the current flight direction ``f`` with lateral axes ``u``
  (left, horizontal) and ``w`` (up). Cell (l, i, j) lies at ``l f + i u + j w`` cells from the UAV,
  which sits at (0, 0, 0). Its 8 neighbours in layer 0 and the 9 cells of layer 1 are the 17
  candidate neurons Na; the cell of one step is ``speed * period_s`` units, and a candidate's move
  is one step along its direction, so every candidate is reachable in one period at cruise speed.
- Each candidate has a reference neuron Nr behind it: the cell one more step along its direction
  (for the 9 forward candidates that is the grid's third layer). Its prediction window reaches
  ``reference_horizon_s`` beyond, which makes it the paper's "buffer".
- External inputs (Eq. 2 and 3): E for a free candidate, 2E for the target candidate (the one
  pointing closest to the target), -2E for an occupied one; free candidates near the global path
  are enhanced by up to ``path_gain * E``. A reference neuron carries -2E when occupied, 2E behind
  the target candidate, 0 otherwise.
- Occupancy: an obstacle (a sphere), predicted at constant velocity, comes within its radius plus
  ``safety_margin`` of the UAV flying the candidate's step (Na) or its continuation (Nr); or the
  cell breaks the terrain clearance, enters a threat hemisphere or leaves the space.
- Shunting dynamics (Eq. 24 with the sign fix of DESIGN.md, Eq. 25, 26):
  ``dx/dt = -A x + (B - x) S_e - (D + x) S_i`` with ``S_e = [I]+ + sum_j w_ij [x_j]+ + [R]+`` and
  ``S_i = [I]- + [R]-``. Integrated from rest over ``settle_s`` in ``substeps`` exact exponential
  steps: within a sub-step the inputs are held, so the linear ODE is solved in closed form.
- Lateral weights ``w_ij = weight_gain * max(cos(angle_ij), 0) ** weight_power`` between the
  candidates' directions: the smaller the angle, the larger the weight.
- The next step is the most active candidate (Eq. 27).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from mission.scenario import Space, Threat
from mission.terrain import Terrain

CANDIDATE_CELLS = np.array(
    [(1, 0, 0)]
    + [(1, i, j) for i in (1, -1, 0) for j in (0, 1, -1) if (i, j) != (0, 0)]
    + [(0, i, j) for i in (1, -1, 0) for j in (0, 1, -1) if (i, j) != (0, 0)],
    dtype=float,
)
"""The 17 candidate cells Na as (forward, left, up) grid indices; layer 1 first, straight ahead
first (Eq. 27 breaks ties by this order)."""

REFERENCE_CELLS = 2.0 * CANDIDATE_CELLS
"""The reference cell Nr behind each candidate, one more step along its direction (before the
normalisation to one step per period): the third layer for the 9 forward candidates."""

CANDIDATE_COUNT = len(CANDIDATE_CELLS)

_UNIT_DIRECTIONS = CANDIDATE_CELLS / np.linalg.norm(CANDIDATE_CELLS, axis=1, keepdims=True)


@dataclass(frozen=True)
class BinnParams:
    """Parameters of the local planner; every field is validated (``ValueError`` names it).

    Distances in scenario units, times in seconds. Defaults are the ones used in the paper's
    dynamic scenarios (``docs/binn.md`` explains each choice).
    """

    period_s: float = 1.0
    """Update period: the UAV flies one step (one cell, ``speed * period_s``) per period."""
    A: float = 10.0
    """Passive decay rate of a neuron (1/s)."""
    B: float = 1.0
    """Upper bound of the activity."""
    D: float = 1.0
    """Lower bound of the activity is ``-D``."""
    E: float = 10.0
    """External stimulus of a free cell (Eq. 2, 3); target 2E, obstacle -2E."""
    weight_gain: float = 0.2
    """Lateral weight between two candidates pointing the same way (angle 0)."""
    weight_power: float = 2.0
    """Lateral weight falls as ``cos(angle) ** weight_power``, zero beyond 90 degrees."""
    path_gain: float = 0.5
    """A free candidate on the global path gets up to ``(1 + path_gain) E`` (must stay below 1
    so that the target candidate's 2E wins in free space)."""
    safety_margin: float = 1.5
    """Added to every obstacle radius for occupancy and threat tests (units)."""
    reference_horizon_s: float = 10.0
    """How long beyond the reference cell its prediction window reaches (s)."""
    static_horizon_s: float = 1.0
    """How far beyond the reference cell its straight continuation is checked against the
    terrain, threat zones and space (s): they do not move, so only the next cells matter."""
    depth_scale: float = 2.0
    """A continuation that comes this far (units) or more inside an obstacle's reach counts at
    full depth; shallower ones proportionally."""
    reference_floor: float = 0.25
    """Time factor of a conflict at the far end of the reference window (1 right after the
    step); the reference input is ``-2E * time factor * depth``."""
    sensor_range: float = 40.0
    """Obstacles whose surface is farther than this are not seen (units)."""
    threat_horizon_s: float = 12.0
    """An obstacle threatens when its predicted closest approach within this time is inside its
    radius plus ``safety_margin`` (s)."""
    threat_margin: float = 0.25
    """Cells closer than a threat zone's radius plus this to its centre are occupied (units)."""
    emergency_clearance: float = 1.0
    """Height above ground (units) the step still keeps when every candidate is blocked and it
    drops the margins (the scenario's minimum clearance is a planning margin, not a wall)."""
    settle_s: float = 1.0
    """Neural integration time per update (s of the network's own time)."""
    substeps: int = 3
    """Exact exponential sub-steps per update (inputs held within a sub-step)."""
    target_way: bool = False
    """Judge the target candidate's reference neuron against the moving obstacles on the way
    to the target (from the candidate's cell straight towards the target, at the step's speed,
    over the reference window), as it is judged against the static world, instead of on the
    candidate's straight continuation. Off: the semantics of the offline flights in the
    committed experiment results. On (the companion's choice): a target that an obstacle will
    cross no longer looks safe because the straight continuation dives under it."""
    escape_ties: bool = False
    """When every candidate is blocked, break ties of the escape (the candidates that keep
    equally far from a contact over the two steps: the start is already the closest point,
    e.g. a neighbour inside the reach that nobody approaches) in favour of the one that ends
    the two steps farthest from the obstacles' surfaces. Off: the first of them in
    :data:`CANDIDATE_CELLS` order, straight ahead, which keeps two vehicles that avoid each
    other side by side (both climbing, say) for as long as nothing else breaks the tie; the
    semantics of the committed offline flights. On: the companion's choice."""
    level_continuations: bool = False
    """Judge each candidate's continuation (its reference window) against the moving obstacles
    as levelling off where it would leave the height band the UAV can fly in -- the ground
    under its reference cell plus the world's ``min_clearance``, up to the space's ceiling --
    and going on horizontally, instead of straight on into the ground or through the ceiling.
    Needs a static world. Off: the straight continuation, which can pass under (or over) an
    obstacle through the ground and so make a descending candidate look free; the semantics
    of the committed offline flights. On: the companion's choice."""
    escape_accel: float = 0.0
    """When every candidate is blocked, judge the escape's flights (units/s^2) as turning from
    the UAV's current velocity to the candidate's at this acceleration, not at once: a
    multirotor at the local speed needs well over a second for a right-angle turn, so the
    straight flights overrate the candidates that turn hardest and the escape chosen against
    them can run into the obstacle it meant to leave. 0 (the default): the straight flights,
    the semantics of the committed offline flights; the companion gives the acceleration it
    assumes its vehicles have (:attr:`companion.avoidance.AvoidanceParams.accel_per_speed`)."""

    @property
    def extended(self) -> bool:
        """Is any of the companion's extensions on (then only the numpy step covers it)?"""
        return (
            self.target_way or self.escape_ties or self.level_continuations or self.escape_accel > 0
        )

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("target_way", "escape_ties", "level_continuations"):
                if not isinstance(value, bool):
                    raise ValueError(f"BinnParams.{f.name} must be True or False, got {value!r}")
                continue
            if f.name == "substeps":
                if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                    raise ValueError(
                        f"BinnParams.substeps must be a positive integer, got {value!r}"
                    )
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"BinnParams.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"BinnParams.{f.name} must be finite, got {value!r}")
            nonneg = f.name in (
                "weight_gain",
                "path_gain",
                "safety_margin",
                "threat_margin",
                "emergency_clearance",
                "escape_accel",
            )
            if (value < 0) if nonneg else (value <= 0):
                kind = "non-negative" if nonneg else "positive"
                raise ValueError(f"BinnParams.{f.name} must be {kind}, got {value!r}")
        if self.path_gain >= 1.0:
            raise ValueError(
                f"BinnParams.path_gain must be below 1 (the target's 2E must win), got {self.path_gain}"
            )


@dataclass(frozen=True)
class UavState:
    """Where the UAV is and where it is going.

    ``position`` (3,) units; ``velocity`` (3,) units/s, its direction orients the grid (a zero
    velocity orients it towards the target); ``speed`` is the cruise speed (units/s) that sets the
    step length ``speed * period_s``.
    """

    position: np.ndarray
    velocity: np.ndarray
    speed: float

    def __post_init__(self) -> None:
        p = np.asarray(self.position, dtype=float)
        v = np.asarray(self.velocity, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"UavState.position must be 3 finite numbers, got {self.position!r}")
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"UavState.velocity must be 3 finite numbers, got {self.velocity!r}")
        if not (
            isinstance(self.speed, int | float) and math.isfinite(self.speed) and self.speed > 0
        ):
            raise ValueError(f"UavState.speed must be positive, got {self.speed!r}")
        object.__setattr__(self, "position", p)
        object.__setattr__(self, "velocity", v)


@dataclass(frozen=True)
class Obstacles:
    """Moving spheres seen now: ``positions`` (K, 3) units, ``velocities`` (K, 3) units/s,
    ``radii`` (K,) units. Other UAVs enter as spheres of the separation radius."""

    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.positions, dtype=float).reshape(-1, 3)
        v = np.asarray(self.velocities, dtype=float).reshape(-1, 3)
        r = np.asarray(self.radii, dtype=float).reshape(-1)
        if not (len(p) == len(v) == len(r)):
            raise ValueError(
                f"Obstacles: positions, velocities and radii disagree in count "
                f"({len(p)}, {len(v)}, {len(r)})"
            )
        if np.any(r < 0) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            raise ValueError("Obstacles: radii must be non-negative and all values finite")
        object.__setattr__(self, "positions", p)
        object.__setattr__(self, "velocities", v)
        object.__setattr__(self, "radii", r)

    @classmethod
    def none(cls) -> Obstacles:
        """No obstacles."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.radii)

    def concat(self, other: Obstacles) -> Obstacles:
        """Both sets of obstacles together."""
        return Obstacles(
            np.concatenate([self.positions, other.positions]),
            np.concatenate([self.velocities, other.velocities]),
            np.concatenate([self.radii, other.radii]),
        )


@dataclass(frozen=True)
class StaticWorld:
    """What the step must respect besides the moving obstacles; any part may be absent.

    ``terrain`` with ``min_clearance`` (units above ground), ``threats`` (radar hemispheres) and
    the ``space`` box. Build once per scenario: it keeps the threats as arrays.
    """

    terrain: Terrain | None = None
    min_clearance: float = 0.0
    threats: tuple[Threat, ...] = ()
    space: Space | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.min_clearance) or self.min_clearance < 0:
            raise ValueError(f"StaticWorld.min_clearance must be >= 0, got {self.min_clearance!r}")
        centres = np.array([t.center for t in self.threats], dtype=float).reshape(-1, 3)
        radii = np.array([t.radius for t in self.threats], dtype=float)
        object.__setattr__(self, "_threat_centres", centres)
        object.__setattr__(self, "_threat_radii", radii)
        size = None if self.space is None else np.asarray(self.space.size, dtype=float)
        object.__setattr__(self, "_size", size)
        object.__setattr__(self, "_kernel_tables", self._tables_for_kernel())

    def _tables_for_kernel(self) -> tuple | None:
        """The world as :func:`mission._numba_flight.binn_step` takes it: ``(True, wd, peaks,
        centres, radii)``; None when its terrain is a heightmap (the compiled step has only
        the peaks)."""
        peaks = np.zeros((0, 5))
        has_terrain = self.terrain is not None
        base = 0.0
        if has_terrain:
            table = self.terrain.peak_table()
            if table is None:
                return None
            base, peaks = table
        size = (0.0, 0.0, 0.0) if self._size is None else tuple(self._size.tolist())
        wd = np.array(
            [float(has_terrain), base, self.min_clearance, float(self._size is not None), *size]
        )
        return True, wd, peaks, self._threat_centres.copy(), self._threat_radii.copy()

    @property
    def threat_centres(self) -> np.ndarray:
        """(T, 3) centres of the threat hemispheres."""
        return self._threat_centres

    @property
    def threat_radii(self) -> np.ndarray:
        """(T,) radii of the threat hemispheres."""
        return self._threat_radii

    def margins(
        self, points: np.ndarray, threat_margin: float = 0.0, clearance: float | None = None
    ) -> np.ndarray:
        """Signed margin (units) of the ``(N, 3)`` points against the world, negative where
        broken: the smallest of the height above the ground minus ``clearance`` (default
        ``min_clearance``), the distance outside each threat radius plus ``threat_margin``, and
        the distance inside the space's walls."""
        pts = np.asarray(points, dtype=float)
        # Each part is taken as it is where it comes first: min(inf, x) is x, bit for bit.
        margin = None
        if self.terrain is not None:
            floor = self.min_clearance if clearance is None else clearance
            ground = self.terrain.height(pts[:, 0], pts[:, 1])
            margin = pts[:, 2] - ground - floor
        if len(self._threat_radii):
            off = pts[:, None, :] - self._threat_centres
            d = np.sqrt((off * off).sum(-1)) - self._threat_radii - threat_margin
            nearest = np.minimum.reduce(d, axis=1)
            margin = nearest if margin is None else np.minimum(margin, nearest)
        if self._size is not None:
            inside = np.minimum.reduce(np.minimum(pts, self._size - pts), axis=1)
            margin = inside if margin is None else np.minimum(margin, inside)
        return np.full(len(pts), np.inf) if margin is None else margin

    def height_band(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lowest and highest height (units, (N,) each) a UAV may fly at above the ``(N, 3)``
        points' horizontal positions: the ground plus ``min_clearance`` (without terrain the
        space's floor 0, or -inf without a space either) and the space's ceiling (inf
        without a space)."""
        pts = np.asarray(points, dtype=float)
        if self.terrain is not None:
            low = self.terrain.height(pts[:, 0], pts[:, 1]) + self.min_clearance
        else:
            low = np.full(len(pts), -np.inf if self._size is None else 0.0)
        high = np.full(len(pts), np.inf if self._size is None else float(self._size[2]))
        return low, high

    def violations(self, points: np.ndarray, threat_margin: float = 0.0) -> np.ndarray:
        """Boolean mask of the ``(N, 3)`` points whose :meth:`margins` are negative."""
        return self.margins(points, threat_margin) < 0


@dataclass(frozen=True)
class BinnStep:
    """The result of one update.

    ``next_position`` (3,) where the UAV should be one period from now; ``velocity`` (3,) the
    command that gets it there (units/s); ``chosen`` the index of the winning candidate;
    ``candidates`` (17, 3) the positions of all candidates; ``directions`` (17, 3) unit vectors;
    ``activities`` (17,) the neuron activities after integration; ``inputs`` (17,) the external
    inputs I (Eq. 2); ``reference_inputs`` (17,) the inputs R of the reference neurons (Eq. 3);
    ``occupied`` (17,) the candidates that are blocked; ``blocked`` True when all are (then the
    candidate farthest from a real contact is taken, see :func:`binn_step`); ``gaps`` (17,) each
    step's smallest margin to an obstacle's reach or the static world (units, negative when
    occupied).
    """

    next_position: np.ndarray
    velocity: np.ndarray
    chosen: int
    candidates: np.ndarray
    directions: np.ndarray
    activities: np.ndarray
    inputs: np.ndarray
    reference_inputs: np.ndarray
    occupied: np.ndarray
    blocked: bool
    gaps: np.ndarray


# ---------------------------------------------------------------------------------------------
# Geometry


def grid_frame(heading: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Rows ``(f, u, w)``: forward along ``heading``, ``u`` horizontal to the left, ``w`` up.

    A zero heading uses ``fallback`` (then east); a vertical heading takes ``u`` from the
    horizontal part of ``fallback`` (then north).
    """
    f = _unit(heading)
    if f is None:
        f = _unit(fallback) if fallback is not None else None
        if f is None:
            f = (1.0, 0.0, 0.0)
    fx, fy, fz = f
    horizontal = math.hypot(fx, fy)
    if horizontal > 1e-9:
        ux, uy = -fy / horizontal, fx / horizontal
    else:
        side = None
        if fallback is not None:
            fb = np.asarray(fallback, dtype=float)
            side = _unit(np.array([-fb[1], fb[0], 0.0]))
        ux, uy = (side[0], side[1]) if side is not None else (0.0, 1.0)
    # w = f x u with u horizontal (u_z = 0).
    w = (-fz * uy, fz * ux, fx * uy - fy * ux)
    return np.array([[fx, fy, fz], [ux, uy, 0.0], w])


def _unit(v: np.ndarray | None) -> tuple[float, float, float] | None:
    if v is None:
        return None
    x, y, z = np.asarray(v, dtype=float).tolist()
    n = math.sqrt(x * x + y * y + z * z)
    return (x / n, y / n, z / n) if n > 1e-12 else None


def closest_approach(
    start: np.ndarray,
    velocity: np.ndarray,
    t0: np.ndarray | float,
    duration: np.ndarray | float,
    obstacles: Obstacles,
) -> tuple[np.ndarray, np.ndarray]:
    """Closest approach between straight UAV motions and the obstacles at constant velocity.

    UAV ray ``n`` is at ``start[n]`` at time ``t0[n]`` and moves with ``velocity[n]`` until
    ``t0[n] + duration[n]`` (scalars broadcast); obstacle ``k`` is at
    ``positions[k] + velocities[k] * t`` (t from now). Returns ``(distance, time)``, each (N, K):
    the smallest centre distance in the window and when it happens (s from now).
    """
    t0 = np.broadcast_to(np.asarray(t0, dtype=float), (len(start),))[:, None]
    span = np.broadcast_to(np.asarray(duration, dtype=float), (len(start),))[:, None]
    rel0 = start[:, None, :] - obstacles.positions - obstacles.velocities * t0[..., None]
    rel_v = velocity[:, None, :] - obstacles.velocities
    vv = (rel_v * rel_v).sum(-1)
    rv = (rel0 * rel_v).sum(-1)
    tau = np.minimum(np.maximum(-rv / np.maximum(vv, 1e-12), 0.0), span)
    closest = rel0 + rel_v * tau[..., None]
    return np.sqrt((closest * closest).sum(-1)), tau + t0


# ---------------------------------------------------------------------------------------------
# Neuron dynamics


def steady_state(excitation: np.ndarray, inhibition: np.ndarray, params: BinnParams) -> np.ndarray:
    """Closed-form equilibrium of Eq. 24 for held inputs: ``(B S_e - D S_i) / (A + S_e + S_i)``."""
    se = np.asarray(excitation, dtype=float)
    si = np.asarray(inhibition, dtype=float)
    return (params.B * se - params.D * si) / (params.A + se + si)


@lru_cache(maxsize=8)
def _lateral_weights(gain: float, power: float) -> np.ndarray:
    cos = np.clip(_UNIT_DIRECTIONS @ _UNIT_DIRECTIONS.T, -1.0, 1.0)
    w = gain * np.maximum(cos, 0.0) ** power
    np.fill_diagonal(w, 0.0)
    w.setflags(write=False)
    return w


def lateral_weights(params: BinnParams) -> np.ndarray:
    """(17, 17) connection weights between the candidates; symmetric, zero diagonal."""
    return _lateral_weights(params.weight_gain, params.weight_power)


def integrate_activities(
    inputs: np.ndarray,
    reference_inputs: np.ndarray,
    params: BinnParams,
    *,
    weights: np.ndarray | None = None,
    initial: np.ndarray | None = None,
    duration: float | None = None,
    substeps: int | None = None,
) -> np.ndarray:
    """Integrate Eq. 24-26 for the candidates and return their activities.

    ``inputs`` I (n,) and ``reference_inputs`` R (n,) are the external stimuli; ``weights`` (n, n)
    the lateral connections (default: the 17-candidate weights). Over each of ``substeps`` steps
    of ``h = duration / substeps`` the stimuli S_e, S_i are held, so
    ``x(t + h) = x* + (x(t) - x*) exp(-(A + S_e + S_i) h)`` is the exact solution, with ``x*``
    the :func:`steady_state`. Starts from ``initial`` (default rest, 0).
    """
    i_ext = np.asarray(inputs, dtype=float)
    r_ext = np.asarray(reference_inputs, dtype=float)
    w = lateral_weights(params) if weights is None else np.asarray(weights, dtype=float)
    n_steps = params.substeps if substeps is None else substeps
    h = (params.settle_s if duration is None else duration) / n_steps
    x = np.zeros_like(i_ext) if initial is None else np.array(initial, dtype=float)
    inh = np.maximum(-i_ext, 0.0) + np.maximum(-r_ext, 0.0)
    exc_ext = np.maximum(i_ext, 0.0) + np.maximum(r_ext, 0.0)
    # With S_e = exc_ext + lateral: rate = A + S_e + S_i, x* = (B S_e - D S_i) / rate.
    base_rate = params.A + exc_ext + inh
    base_drive = params.B * exc_ext - params.D * inh
    b = params.B
    for _ in range(n_steps):
        lateral = w @ np.maximum(x, 0.0)
        rate = base_rate + lateral
        target = (base_drive + b * lateral) / rate
        x = target + (x - target) * np.exp(-h * rate)
    return x


def _settle(inputs: np.ndarray, reference_inputs: np.ndarray, params: BinnParams) -> np.ndarray:
    """:func:`integrate_activities` from rest over ``settle_s`` with the candidates' weights,
    bit for bit: the first sub-step starts at x = 0, where the lateral input is 0 and
    ``x* + (0 - x*) exp(-h rate)`` is ``x* - x* exp(-h rate)``."""
    w = lateral_weights(params)
    h = params.settle_s / params.substeps
    inh = np.maximum(-inputs, 0.0) + np.maximum(-reference_inputs, 0.0)
    exc_ext = np.maximum(inputs, 0.0) + np.maximum(reference_inputs, 0.0)
    base_rate = params.A + exc_ext + inh
    base_drive = params.B * exc_ext - params.D * inh
    b = params.B
    target = base_drive / base_rate
    x = target - target * np.exp(-h * base_rate)
    for _ in range(params.substeps - 1):
        lateral = w @ np.maximum(x, 0.0)
        rate = base_rate + lateral
        target = (base_drive + b * lateral) / rate
        x = target + (x - target) * np.exp(-h * rate)
    return x


# ---------------------------------------------------------------------------------------------
# The step


def _world_arrays(
    world: StaticWorld | None,
    terrain: Terrain | None,
    min_clearance: float,
    threats: Sequence[Threat],
    space: Space | None,
) -> StaticWorld | None:
    if world is not None:
        return world
    if terrain is None and not threats and space is None:
        return None
    return StaticWorld(terrain, min_clearance, tuple(threats), space)


def _obstacle_conflicts(
    p: np.ndarray,
    velocities: np.ndarray,
    positions: np.ndarray,
    obstacle_velocities: np.ndarray,
    radii: np.ndarray,
    params: BinnParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step gaps and reference severities of the straight flights ``p + velocities[n] t``
    against the obstacles (``positions``, ``obstacle_velocities``, ``radii``, K of each).

    ``gap`` (n,): the smallest distance from the step (window [0, T]) to any obstacle's reach
    (radius + margin), negative when the step is occupied. ``severity`` (n,) in [0, 1]: how badly
    the continuation (window [T, 2T + H], the reference neuron's) runs into an obstacle, the
    largest over obstacles of (time factor of when it enters the reach, :func:`_time_factor`) x
    (depth: how far inside the reach it comes, over ``depth_scale``, at most 1); 0 when it
    stays clear. ``escape`` (n,): the smallest distance to any obstacle's surface (radius only)
    over two periods, for the choice when every step is blocked.
    """
    period = params.period_s
    end = 2.0 * period + params.reference_horizon_s
    reach = radii + params.safety_margin
    rel0 = p - positions  # (K, 3)
    ov = obstacle_velocities
    # rel_v = v_n - v_k, so |rel_v|^2 and rel_v . rel0 come from two small matrix products.
    vv = (velocities * velocities).sum(-1)[:, None]  # (N, 1)
    a = np.maximum(vv - 2.0 * (velocities @ ov.T) + (ov * ov).sum(-1), 1e-12)  # (N, K)
    b = velocities @ rel0.T - (ov * rel0).sum(-1)  # (N, K)
    d0 = (rel0 * rel0).sum(-1)  # (K,)
    # |rel0 + rel_v t|^2 = d0 + 2 b t + a t^2, closest at t = -b / a: within the step [0, T],
    # the reference window [T, 2T + H] and the escape window [0, 2T], all three at once.
    minus_b = -b
    t_cpa = minus_b / a
    lo, hi = _windows(period, end)
    t_win = np.minimum(np.maximum(t_cpa, lo), hi)  # (3, N, K)
    dist = np.sqrt(np.maximum(d0 + t_win * (2.0 * b + a * t_win), 0.0))
    gap = np.minimum.reduce(dist[0] - reach, axis=1)
    closest = dist[1]
    depth = np.minimum(np.maximum((reach - closest) / params.depth_scale, 0.0), 1.0)
    # Entry into the reach: the first root of |rel0 + rel_v t| = reach, not before T.
    disc = np.maximum(b * b - a * (d0 - reach * reach), 0.0)
    t_in = np.maximum((minus_b - np.sqrt(disc)) / a, period)
    severity = np.maximum.reduce(depth * _time_factor(t_in, params), axis=1)
    escape = np.minimum.reduce(dist[2] - radii, axis=1)
    return gap, severity, escape


@lru_cache(maxsize=8)
def _windows(period: float, end: float) -> tuple[np.ndarray, np.ndarray]:
    """Starts and ends (3, 1, 1) of the step, reference and escape windows (s)."""
    lo = np.array([0.0, period, 0.0]).reshape(3, 1, 1)
    hi = np.array([period, end, 2.0 * period]).reshape(3, 1, 1)
    lo.setflags(write=False)
    hi.setflags(write=False)
    return lo, hi


def _time_factor(start: np.ndarray, params: BinnParams) -> np.ndarray:
    """Weight of a conflict starting at ``start`` s: 1 at T, falling linearly to
    ``reference_floor`` at the end of the reference window 2T + H (inf gives the floor too;
    callers multiply by a zero depth or mask it)."""
    period = params.period_s
    end = 2.0 * period + params.reference_horizon_s
    floor = params.reference_floor
    share = np.minimum(np.maximum((end - start) / (end - period), 0.0), 1.0)
    return floor + (1.0 - floor) * share


def _way_severity(
    start: np.ndarray,
    target: np.ndarray,
    speed: float,
    obstacles: Obstacles,
    params: BinnParams,
    onward: np.ndarray | None = None,
    onward_speed: float | None = None,
) -> float:
    """Reference severity (see :func:`_obstacle_conflicts`) of the flight that reaches
    ``start`` at the end of the step (T) and then heads straight for ``target`` at ``speed``
    units/s. Without ``onward`` it goes straight on past the target (a target reached already
    leaves the UAV holding there); with ``onward`` (W, 3) it follows those points from the
    target at ``onward_speed`` (default ``speed``) and holds at the last one."""
    if onward is None:
        way = np.asarray(target, dtype=float) - start
        length = math.sqrt(float(way @ way))
        velocity = way * (speed / length) if length > 1e-9 else np.zeros(3)
        # The line start + v (t - T) is the line (start - v T) + v t: the same closed form.
        _, severity, _ = _obstacle_conflicts(
            start - velocity * params.period_s,
            velocity[None],
            obstacles.positions,
            obstacles.velocities,
            obstacles.radii,
            params,
        )
        return float(severity[0])
    points = np.vstack([start, target, np.asarray(onward, dtype=float).reshape(-1, 3)])
    legs = np.linalg.norm(np.diff(points, axis=0), axis=1)
    leg_speed = np.full(len(legs), float(speed if onward_speed is None else onward_speed))
    leg_speed[0] = speed
    times = params.period_s + np.concatenate([[0.0], np.cumsum(legs / leg_speed)])
    return _track_severity(points, times, obstacles, params)


def _track_severity(
    points: np.ndarray, times: np.ndarray, obstacles: Obstacles, params: BinnParams
) -> float:
    """Reference severity of the timed track through ``points`` (S, 3) at ``times`` (S,)
    (seconds from now, increasing), linear between them and holding at the last point, over
    the reference window [T, 2T + H]: the largest over its legs and the obstacles of
    (time factor of the entry into the reach) x (depth), as :func:`_obstacle_conflicts`."""
    period = params.period_s
    end = 2.0 * period + params.reference_horizon_s
    # Legs (and the hold after the last point, to the window's end).
    starts = np.append(times[:-1], times[-1])
    stops = np.append(times[1:], max(end, times[-1]))
    span = np.maximum(stops - starts, 1e-12)
    velocity = np.vstack([np.diff(points, axis=0), np.zeros((1, 3))]) / span[:, None]
    origin = points - velocity * starts[:, None]  # where each leg's line is at t = 0
    lo = np.maximum(starts, period)
    hi = np.minimum(stops, end)
    depth, t_in = _leg_conflicts(origin, velocity, lo, hi, obstacles, params)
    severity = np.where(hi[:, None] > lo[:, None], depth * _time_factor(t_in, params), 0.0)
    return float(severity.max()) if severity.size else 0.0


def _leg_conflicts(
    origin: np.ndarray,
    velocity: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    obstacles: Obstacles,
    params: BinnParams,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and entry time (L, K each) of each leg ``origin + velocity t`` (L, 3 each) flown
    over ``[lo, hi]`` (L,) s from now against each obstacle's reach: how far inside it the
    closest approach within the window comes (over ``depth_scale``, in [0, 1]) and when the
    leg's line enters it (not before ``lo``; meaningless where the depth is 0). The closed
    form of :func:`_obstacle_conflicts`."""
    lo = lo[:, None]
    hi = hi[:, None]
    reach = obstacles.radii + params.safety_margin
    rel0 = origin[:, None, :] - obstacles.positions[None]  # (L, K, 3)
    rel_v = velocity[:, None, :] - obstacles.velocities[None]
    a = np.maximum((rel_v * rel_v).sum(-1), 1e-12)
    b = (rel0 * rel_v).sum(-1)
    d0 = (rel0 * rel0).sum(-1)
    t_cpa = np.minimum(np.maximum(-b / a, lo), hi)
    closest = np.sqrt(np.maximum(d0 + t_cpa * (2.0 * b + a * t_cpa), 0.0))
    depth = np.minimum(np.maximum((reach - closest) / params.depth_scale, 0.0), 1.0)
    disc = np.maximum(b * b - a * (d0 - reach * reach), 0.0)
    t_in = np.maximum((-b - np.sqrt(disc)) / a, lo)
    return depth, t_in


def _levelled_severity(
    p: np.ndarray,
    velocities: np.ndarray,
    reference_points: np.ndarray,
    severity: np.ndarray,
    obstacles: Obstacles,
    world: StaticWorld,
    params: BinnParams,
) -> np.ndarray:
    """The reference severities (N,) of the flights ``p + velocities[n] t`` with each
    continuation levelling off where it leaves the height band over its reference point
    (``reference_points`` (N, 3), :meth:`StaticWorld.height_band`) and going on with the
    horizontal part of its velocity (:attr:`BinnParams.level_continuations`); ``severity``
    holds the straight ones, kept for continuations that stay in the band."""
    period = params.period_s
    end = 2.0 * period + params.reference_horizon_s
    sloped = np.flatnonzero(velocities[:, 2])  # only these can leave the band
    if not len(sloped):
        return severity
    low, high = world.height_band(reference_points[sloped])
    vz = velocities[sloped, 2]
    # A bound of -inf or inf (no floor, no ceiling) gives inf: never reached.
    t_level = np.maximum((np.where(vz < 0, low, high) - p[2]) / vz, period)
    leaves = t_level < end
    if not leaves.any():
        return severity
    bent = sloped[leaves]
    t_knee = t_level[leaves]
    v = velocities[bent]
    flat = v.copy()
    flat[:, 2] = 0.0
    count = len(bent)
    depth, t_in = _leg_conflicts(
        np.concatenate([np.broadcast_to(p, v.shape), p + (v - flat) * t_knee[:, None]]),
        np.concatenate([v, flat]),
        np.concatenate([np.full(count, period), t_knee]),
        np.concatenate([t_knee, np.full(count, end)]),
        obstacles,
        params,
    )
    # Per obstacle: the deeper of the two legs, entered when the first leg that enters does.
    entry = np.where(depth[:count] > 0, t_in[:count], t_in[count:])
    deepest = np.maximum(depth[:count], depth[count:])
    out = severity.copy()
    out[bent] = (deepest * _time_factor(entry, params)).max(axis=1)
    return out


_BACK_FRACTIONS = np.array([0.5, 1.0])
"""Where the target candidate's way to the target is checked against the static world."""


@lru_cache(maxsize=8)
def _static_times(period: float, horizon: float) -> np.ndarray:
    """Times (s) at which a candidate is checked against the static world: its step's end T,
    then its continuation every period from 2T to 2T + ``horizon``."""
    count = max(1, math.ceil(horizon / period - 1e-9)) + 1
    later = 2.0 * period + period * np.arange(count)
    later[-1] = min(later[-1], 2.0 * period + horizon)
    times = np.concatenate([[period], later])
    times.setflags(write=False)
    return times


_NO_WORLD = (False, np.zeros(7), np.zeros((0, 5)), np.zeros((0, 3)), np.zeros(0))
"""The world tables of the compiled step for no static world."""
_NO_PATH = np.zeros((0, 3))


@lru_cache(maxsize=8)
def _kernel_tables(params: BinnParams) -> tuple[np.ndarray, ...]:
    """The parameters and cached tables as :func:`mission._numba_flight.binn_step` takes
    them (writable contiguous copies: one compiled version for all)."""
    sc = np.array(
        [
            params.period_s,
            params.A,
            params.B,
            params.D,
            params.E,
            params.path_gain,
            params.safety_margin,
            params.reference_horizon_s,
            params.depth_scale,
            params.reference_floor,
            params.threat_margin,
            params.emergency_clearance,
            params.settle_s,
            float(params.substeps),
        ]
    )
    return (
        sc,
        _static_times(params.period_s, params.static_horizon_s).copy(),
        _later_factors(params).copy(),
        _BACK_FRACTIONS.copy(),
        lateral_weights(params).copy(),
        _UNIT_DIRECTIONS.copy(),
    )


_TABLES: dict[int, tuple[BinnParams, tuple[np.ndarray, ...]]] = {}


def _params_tables(params: BinnParams) -> tuple[np.ndarray, ...]:
    """:func:`_kernel_tables` by the identity of ``params`` (a step's parameters are the same
    object step after step; hashing the dataclass costs more than the compiled step's call)."""
    entry = _TABLES.get(id(params))
    if entry is None or entry[0] is not params:
        if len(_TABLES) > 64:
            _TABLES.clear()
        entry = _TABLES[id(params)] = (params, _kernel_tables(params))
    return entry[1]


def step_kernels(kernel: str | None = None):
    """The compiled BINN step's module (:mod:`mission._numba_flight`) when ``kernel`` (or
    ``$MISSION_KERNEL``, see :mod:`mission.kernels`) selects numba and it is usable, else
    None (numpy); pass it to :func:`binn_next_position` as ``nb``."""
    from mission import kernels

    return kernels.numba_flight_kernels(kernel)


@lru_cache(maxsize=8)
def _later_factors(params: BinnParams) -> np.ndarray:
    """:func:`_time_factor` of the continuation's check times after the step (2T on)."""
    factors = _time_factor(_static_times(params.period_s, params.static_horizon_s)[1:], params)
    factors.setflags(write=False)
    return factors


def binn_step(
    state: UavState,
    obstacles: Obstacles,
    params: BinnParams,
    *,
    target: np.ndarray,
    path_points: np.ndarray | None = None,
    world: StaticWorld | None = None,
    terrain: Terrain | None = None,
    min_clearance: float = 0.0,
    threats: Sequence[Threat] = (),
    space: Space | None = None,
    kernel: str | None = "numpy",
    onward: np.ndarray | None = None,
    onward_speed: float | None = None,
) -> BinnStep:
    """One BINN update: choose the next step of the UAV among the 17 candidates.

    ``target`` (3,) is where local planning heads (the rejoin point on the global path);
    ``path_points`` (P, 3) the global path near it, whose cells are enhanced. The static world is
    given either as ``world`` (a prebuilt :class:`StaticWorld`, cheapest) or as ``terrain`` with
    ``min_clearance``, ``threats`` and ``space``; cells that break it count as obstacles, for the
    step (its end point) and for the reference neuron (its continuation, checked every period).
    Obstacles are all treated as seen (filter by range with :func:`visible` first).
    ``kernel``: ``"numpy"`` (the default), ``"auto"``, ``"numba"`` or None for
    ``$MISSION_KERNEL`` (see :mod:`mission.kernels`); both give the same bits. numpy by
    default because the companion calls this in its control loop, where the first use of the
    compiled kernels (loading numba and them, about 1 s, or compiling them) would delay a
    step; the offline flights ask for them once per flight (:func:`step_kernels`).
    ``onward`` (W, 3), with ``target_way``: the global path beyond the target, which the UAV
    follows once there at ``onward_speed`` units/s (default ``state.speed``; the companion
    gives the cruise speed of the mission it rejoins); the target candidate's way is judged
    to the target and on along it instead of straight on past the target.
    """
    static = _world_arrays(world, terrain, min_clearance, threats, space)
    if path_points is not None:
        path_points = np.ascontiguousarray(path_points, dtype=float).reshape(-1, 3)
    if onward is not None:
        onward = np.ascontiguousarray(onward, dtype=float)
        if onward.ndim != 2 or onward.shape[1] != 3 or not np.all(np.isfinite(onward)):
            raise ValueError(f"onward must be (W, 3) finite points, got shape {onward.shape}")
    if onward_speed is not None and not (math.isfinite(onward_speed) and onward_speed > 0):
        raise ValueError(f"onward_speed must be positive, got {onward_speed!r}")
    chosen, cand, dirs, activities, inputs, reference, occupied, blocked, gap = _step(
        state,
        obstacles,
        params,
        np.ascontiguousarray(target, dtype=float),
        path_points,
        static,
        step_kernels(kernel),
        onward=onward,
        onward_speed=onward_speed,
    )
    return BinnStep(
        next_position=cand[chosen],
        velocity=dirs[chosen] * state.speed,
        chosen=chosen,
        candidates=cand,
        directions=dirs,
        activities=activities,
        inputs=inputs,
        reference_inputs=reference,
        occupied=occupied,
        blocked=blocked,
        gaps=gap,
    )


def binn_next_position(
    state: UavState,
    obstacles: Obstacles,
    params: BinnParams,
    *,
    target: np.ndarray,
    path_points: np.ndarray | None,
    world: StaticWorld | None,
    nb=None,
) -> np.ndarray:
    """``binn_step(...).next_position`` without the diagnostics, for callers that only need
    the step (the flight simulation). Duck-typed and not validated: ``state`` needs
    ``position`` and ``velocity`` (3,) float arrays and ``speed``, ``obstacles`` the
    ``positions``, ``velocities`` and ``radii`` float arrays of :class:`Obstacles`, ``target`` is
    a (3,) float array, all contiguous; ``nb`` the compiled step of :func:`step_kernels` (None:
    numpy). Same result as :func:`binn_step`, bit for bit."""
    if nb is not None and not params.extended:
        tables = world._kernel_tables if world is not None else _NO_WORLD
        if tables is not None:
            return nb.binn_next(
                state.position,
                grid_frame(state.velocity, target - state.position),
                float(state.speed),
                target,
                obstacles.positions,
                obstacles.velocities,
                obstacles.radii,
                _NO_PATH if path_points is None else path_points,
                *_params_tables(params),
                *tables,
            )
    chosen, cand, *_ = _step(state, obstacles, params, target, path_points, world)
    return cand[chosen]


def _step(
    state: UavState,
    obstacles: Obstacles,
    params: BinnParams,
    tgt: np.ndarray,
    path_points: np.ndarray | None,
    static: StaticWorld | None,
    nb=None,
    *,
    onward: np.ndarray | None = None,
    onward_speed: float | None = None,
) -> tuple[
    int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool, np.ndarray
]:
    """The update of :func:`binn_step`: ``(chosen, candidates, directions, activities, inputs,
    reference_inputs, occupied, blocked, gaps)``; by the compiled step ``nb``
    (:mod:`mission._numba_flight`) when given and it covers the case (no ``target_way``, no
    heightmap terrain), which gives the same bits."""
    p = state.position
    speed = state.speed
    step = speed * params.period_s
    frame = grid_frame(state.velocity, tgt - p)
    if nb is not None and not params.extended:
        tables = _NO_WORLD if static is None else static._kernel_tables
        if tables is not None:
            return nb.binn_step(
                p,
                frame,
                float(speed),
                tgt,
                obstacles.positions,
                obstacles.velocities,
                obstacles.radii,
                _NO_PATH if path_points is None else path_points,
                *_params_tables(params),
                *tables,
            )
    dirs = _UNIT_DIRECTIONS @ frame
    if static is not None:
        # Row 0: the candidates (one step, at T); then the straight continuation from 2T on.
        times = _static_times(params.period_s, params.static_horizon_s)
        along = p + (speed * times)[:, None, None] * dirs  # (1 + S, 17, 3)
        cand = along[0]
    else:
        cand = p + step * dirs
    e = params.E

    if len(obstacles.radii):
        gap, severity, escape = _obstacle_conflicts(
            p, dirs * speed, obstacles.positions, obstacles.velocities, obstacles.radii, params
        )
    else:
        gap = np.full(CANDIDATE_COUNT, np.inf)
        severity = np.zeros(CANDIDATE_COUNT)
        escape = gap
    if params.level_continuations and static is not None and len(obstacles.radii):
        severity = _levelled_severity(
            p, dirs * speed, along[1], severity, obstacles, static, params
        )
    to_target = tgt - p
    target_index = int((dirs @ to_target).argmax()) if to_target @ to_target > 1e-18 else 0
    if params.target_way and len(obstacles.radii):
        severity[target_index] = _way_severity(
            cand[target_index], tgt, speed, obstacles, params, onward, onward_speed
        )
    if static is not None:
        # The target candidate's continuation is the way to the target (on the feasible global
        # path), not the straight line beyond it: checked at its middle and its end instead.
        back = tgt - cand[target_index]
        k = len(_BACK_FRACTIONS)
        along[1 : 1 + k, target_index] = cand[target_index] + _BACK_FRACTIONS[:, None] * back
        margin = static.margins(along.reshape(-1, 3), params.threat_margin).reshape(along.shape[:2])
        gap = np.minimum(gap, margin[0])
        broken = margin[1:] < 0
        if broken.any():  # else no continuation is hit and the severities stay
            # The time factor of the first broken continuation point of each candidate.
            factor = _later_factors(params)[np.argmax(broken, axis=0)]
            hit = broken.any(axis=0)
            back_broken = broken[:k, target_index]
            hit[target_index] = back_broken.any()
            if hit[target_index]:
                back_len = math.sqrt(float(back @ back))
                first = params.period_s + (
                    _BACK_FRACTIONS[int(np.argmax(back_broken))] * back_len / speed
                )
                factor[target_index] = _time_factor(np.array([first]), params)[0]
            severity = np.where(hit, np.maximum(severity, factor), severity)
    occupied = gap < 0

    if path_points is not None and len(path_points):
        pts = np.asarray(path_points, dtype=float).reshape(-1, 3)
        off = cand[:, None, :] - pts
        near2 = (off * off).sum(-1).min(axis=1)
        inputs = e + (params.path_gain * e) * np.exp(-near2 / (step * step))
    else:
        inputs = np.full(CANDIDATE_COUNT, e)
    inputs[target_index] = 2.0 * e
    inputs[occupied] = -2.0 * e
    reference = -2.0 * e * severity
    if severity[target_index] == 0:
        reference[target_index] = 2.0 * e

    activities = _settle(inputs, reference, params)
    blocked = bool(occupied.all())
    if blocked:
        # Eq. 27 has no answer: take the direction that keeps farthest from a real contact over
        # this step and the next, with the margins dropped (obstacle radius only, emergency
        # clearance above the ground, threat radius).
        if params.escape_accel > 0:
            flights = _turning_flights(p, state.velocity, dirs * speed, params)
            hard = _flight_clearance(flights, obstacles, params)
            ends = flights[-1]
            two = flights[[ESCAPE_SAMPLES // 2, -1]].reshape(-1, 3)
        else:
            hard = escape
            ends = p + (dirs * speed) * (2.0 * params.period_s)
            two = along[:2].reshape(-1, 3) if static is not None else None
        if static is not None:
            floor = static.margins(two, 0.0, clearance=params.emergency_clearance)
            hard = np.minimum(hard, floor.reshape(2, -1).min(axis=0))
        chosen = int(np.argmax(hard))
        if params.escape_ties and len(obstacles.radii):
            tied = hard >= hard[chosen] - ESCAPE_TIE
            if np.count_nonzero(tied) > 1:
                chosen = int(
                    np.argmax(np.where(tied, _escape_end(ends, obstacles, params), -np.inf))
                )
    else:
        chosen = int(activities.argmax())
    return chosen, cand, dirs, activities, inputs, reference, occupied, blocked, gap


ESCAPE_TIE = 1e-9
"""Escapes (units) this close to the best count as tied (:attr:`BinnParams.escape_ties`)."""


def _escape_end(ends: np.ndarray, obstacles: Obstacles, params: BinnParams) -> np.ndarray:
    """(n,) smallest distance (units) from ``ends`` (n, 3), where the escape's flights are at
    the end of its window (2T), to any obstacle's surface then, obstacles at constant
    velocity."""
    t = 2.0 * params.period_s
    spheres = obstacles.positions + obstacles.velocities * t  # (K, 3)
    off = ends[:, None, :] - spheres[None]
    return np.minimum.reduce(np.sqrt((off * off).sum(-1)) - obstacles.radii, axis=1)


ESCAPE_SAMPLES = 33
"""Times (evenly over the escape window [0, 2T], both ends included; odd, so that T is one)
at which turning escape flights are checked (:attr:`BinnParams.escape_accel`)."""


def _turning_flights(
    p: np.ndarray, velocity: np.ndarray, velocities: np.ndarray, params: BinnParams
) -> np.ndarray:
    """(ESCAPE_SAMPLES, n, 3) positions (units) over the escape window of a UAV at ``p`` flying
    ``velocity`` (3,) that turns to each of ``velocities`` (n, 3) at ``params.escape_accel``
    (units/s^2) and flies on straight: the velocity change ``dv`` takes ``tau = |dv| / a``, so the
    position is ``p + velocity t + dv h(t)`` with ``h = t^2 / (2 tau)`` before ``tau`` and
    ``t - tau / 2`` after."""
    t = np.linspace(0.0, 2.0 * params.period_s, ESCAPE_SAMPLES)[:, None]  # (J, 1)
    dv = velocities - velocity  # (n, 3)
    tau = np.sqrt((dv * dv).sum(-1)) / params.escape_accel  # (n,)
    turning = t < tau
    h = np.where(turning, t * t / (2.0 * np.maximum(tau, 1e-12)), t - 0.5 * tau)  # (J, n)
    return p + (velocity * t)[:, None, :] + h[:, :, None] * dv


def _flight_clearance(flights: np.ndarray, obstacles: Obstacles, params: BinnParams) -> np.ndarray:
    """(n,) smallest distance (units) of the sampled ``flights`` (J, n, 3) over the escape window
    to any obstacle's surface (radius only), obstacles at constant velocity (inf without any)."""
    if not len(obstacles.radii):
        return np.full(flights.shape[1], np.inf)
    t = np.linspace(0.0, 2.0 * params.period_s, flights.shape[0])[:, None, None]  # (J, 1, 1)
    spheres = obstacles.positions + obstacles.velocities * t  # (J, K, 3)
    off = flights[:, :, None, :] - spheres[:, None, :, :]  # (J, n, K, 3)
    surface = np.sqrt((off * off).sum(-1)) - obstacles.radii  # (J, n, K)
    return surface.min(axis=(0, 2))


# ---------------------------------------------------------------------------------------------
# When to plan locally


def visible(position: np.ndarray, obstacles: Obstacles, params: BinnParams) -> np.ndarray:
    """(K,) mask of the obstacles whose surface is within ``sensor_range`` of ``position``."""
    if not len(obstacles):
        return np.zeros(0, dtype=bool)
    d = np.linalg.norm(obstacles.positions - np.asarray(position, dtype=float), axis=1)
    return d - obstacles.radii <= params.sensor_range


def threat_mask(
    position: np.ndarray,
    velocity: np.ndarray,
    obstacles: Obstacles,
    params: BinnParams,
    *,
    future: np.ndarray | None = None,
) -> np.ndarray:
    """(K,) mask of the obstacles that threaten the UAV now.

    An obstacle threatens when it is :func:`visible` and its predicted closest approach to the UAV
    within ``threat_horizon_s`` is inside its radius plus ``safety_margin``. The UAV's own motion
    is the straight line along ``velocity`` or, when given, its planned ``future`` track
    ``(M, 4)`` rows ``[t, x, y, z]`` with t in seconds from now (piecewise linear, starting at 0).
    """
    k = len(obstacles)
    if k == 0:
        return np.zeros(0, dtype=bool)
    seen = visible(position, obstacles, params)
    if not seen.any():
        return seen
    reach = obstacles.radii + params.safety_margin
    horizon = params.threat_horizon_s
    if future is None:
        d, _ = closest_approach(
            np.asarray(position, dtype=float)[None],
            np.asarray(velocity, dtype=float)[None],
            0.0,
            horizon,
            obstacles,
        )
        near = d[0] < reach
    else:
        fut = np.asarray(future, dtype=float)
        fut = fut[fut[:, 0] <= horizon + 1e-9] if len(fut) > 1 else fut
        if len(fut) < 2:
            d, _ = closest_approach(fut[:, 1:4], np.zeros((1, 3)), 0.0, horizon, obstacles)
            near = d[0] < reach
        else:
            t0 = fut[:-1, 0]
            dt = np.maximum(np.diff(fut[:, 0]), 1e-12)
            seg_v = np.diff(fut[:, 1:4], axis=0) / dt[:, None]
            n = len(t0)
            rel0 = fut[:-1, None, 1:4] - (
                obstacles.positions[None] + obstacles.velocities[None] * t0[:, None, None]
            )
            rel_v = seg_v[:, None, :] - obstacles.velocities[None]
            vv = np.einsum("nkc,nkc->nk", rel_v, rel_v)
            rv = np.einsum("nkc,nkc->nk", rel0, rel_v)
            tau = np.clip(-rv / np.maximum(vv, 1e-12), 0.0, dt[:, None])
            closest = rel0 + rel_v * tau[..., None]
            d = np.sqrt(np.einsum("nkc,nkc->nk", closest, closest)).reshape(n, k)
            near = np.min(d, axis=0) < reach
    return seen & near


def threatening(
    position: np.ndarray,
    velocity: np.ndarray,
    obstacles: Obstacles,
    params: BinnParams,
    *,
    future: np.ndarray | None = None,
) -> bool:
    """Is any obstacle a threat now (see :func:`threat_mask`)?"""
    return bool(threat_mask(position, velocity, obstacles, params, future=future).any())
