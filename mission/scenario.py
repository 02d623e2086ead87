"""Scenario files: the world a mission is planned in.

A scenario is a TOML file (format in ``docs/scenarios.md``) or one of the paper's built-in cases,
addressed as ``paper:static-1``, ``paper:static-2``, ``paper:dynamic-1`` and ``paper:dynamic-2``.

Frame: local ENU in scenario units (``unit_m`` metres per unit; the paper's cases are in km),
x east, y north, z up, origin at the space's south-west ground corner. ``home`` is the WGS84
position of that origin.

Every field is validated on load; any problem raises :class:`ScenarioError` whose message names
the file and the field, e.g. ``static.toml: [uavs].start: lies inside threat 0 ...``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from mission.terrain import Peak, Terrain

Vec3 = tuple[float, float, float]

BUILTIN_PREFIX = "paper:"
BUILTIN_NAMES = ("static-1", "static-2", "dynamic-1", "dynamic-2")
OBSTACLE_MOTIONS = ("linear", "sweep")
TERRAIN_KINDS = ("peaks", "heightmap")


class ScenarioError(ValueError):
    """A scenario file or value is malformed; the message names the field."""


@dataclass(frozen=True)
class Home:
    """WGS84 position of the ENU origin: degrees, degrees, metres above mean sea level."""

    lat: float
    lon: float
    alt_m: float


@dataclass(frozen=True)
class Space:
    """The flyable box [0, X] x [0, Y] x [0, Z] in scenario units."""

    size: Vec3

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the ``(..., 3)`` points lying inside the box (bounds included)."""
        p = np.asarray(points, dtype=float)
        upper = np.asarray(self.size)
        return np.all((p >= 0.0) & (p <= upper), axis=-1)


@dataclass(frozen=True)
class TerrainSpec:
    """How the ground is described: analytic peaks or a heightmap file.

    ``peaks``: z(x, y) = base + sum(height * exp(-((x - x0)/sx)^2 - ((y - y0)/sy)^2)).
    ``heightmap``: a ``.npy`` array of heights (scenario units), rows along y (north), columns
    along x (east), sample (j, i) at (x, y) = (i * cell, j * cell); ``file`` is relative to the
    scenario file.
    """

    kind: str
    base: float = 0.0
    peaks: tuple[Peak, ...] = ()
    file: str | None = None
    cell: float | None = None


@dataclass(frozen=True)
class Threat:
    """A radar threat: the hemisphere of ``radius`` (units) on the ground around ``center``.

    A point is safe when its 3D distance to ``center`` exceeds ``radius`` (Eq. 1 and 4).
    """

    center: Vec3
    radius: float


@dataclass(frozen=True)
class ObstacleSpec:
    """A moving obstacle: a sphere of ``radius`` units starting at ``start`` at t = 0.

    ``velocity`` is in units/s. ``motion = "linear"`` keeps it constant forever; ``"sweep"``
    reflects each axis at the space bounds (the centre stays within ``radius`` of the walls), so
    the obstacle sweeps back and forth across the space.
    """

    start: Vec3
    velocity: Vec3
    radius: float
    motion: str = "sweep"


@dataclass(frozen=True)
class UavSpec:
    """The fleet: ``count`` UAVs flying from ``start`` to ``goal``.

    ``start`` and ``goal`` are one point shared by all UAVs (the paper's setting; the planner
    spreads spawn and landing points around it) or a list of ``count`` points. ``separation``
    (units) is the minimum distance R2 between any two UAVs (Eq. 5); ``speed`` is the cruise
    speed in units/s.
    """

    count: int
    start: tuple[Vec3, ...]
    goal: tuple[Vec3, ...]
    separation: float
    speed: float

    def starts(self) -> np.ndarray:
        """``(count, 3)`` start points (a shared start repeated)."""
        return _per_uav(self.start, self.count)

    def goals(self) -> np.ndarray:
        """``(count, 3)`` goal points (a shared goal repeated)."""
        return _per_uav(self.goal, self.count)

    @property
    def shared_endpoints(self) -> bool:
        """True when all UAVs share one start and one goal."""
        return len(self.start) == 1 and len(self.goal) == 1


@dataclass(frozen=True)
class Constraints:
    """Path constraints: maximum length L_max (units, Eq. 8), minimum ground clearance h_min
    (units, Eq. 9) and maximum climb/descent angle theta_max (degrees, Eq. 10; 90 means any)."""

    max_length: float
    min_clearance: float
    max_climb_deg: float


@dataclass(frozen=True)
class CostSpec:
    """Weights (w1, w2, w3) of length, mean flight height and threat index (Eq. 6)."""

    weights: Vec3


@dataclass(frozen=True)
class PlannerSpec:
    """Optimizer defaults: population N, iterations T, decision-vector dimension D."""

    population: int
    iterations: int
    dimension: int


@dataclass(frozen=True)
class Scenario:
    """A complete planning problem. Immutable; equality ignores where it was loaded from."""

    name: str
    description: str
    unit_m: float
    home: Home
    space: Space
    terrain: TerrainSpec
    threats: tuple[Threat, ...]
    obstacles: tuple[ObstacleSpec, ...]
    uavs: UavSpec
    constraints: Constraints
    cost: CostSpec
    planner: PlannerSpec
    source_dir: Path | None = field(default=None, compare=False, repr=False)

    def terrain_model(self) -> Terrain:
        """The ground model described by ``terrain`` (cached per scenario object)."""
        cached = self.__dict__.get("_terrain_model")
        if cached is None:
            cached = _build_terrain(self.terrain, self.source_dir, "scenario")
            object.__setattr__(self, "_terrain_model", cached)
        return cached

    def to_dict(self) -> dict[str, Any]:
        """The scenario as plain TOML-ready data (inverse of :func:`scenario_from_dict`)."""
        t = self.terrain
        terrain: dict[str, Any] = {"kind": t.kind}
        if t.kind == "peaks":
            terrain["base"] = t.base
            terrain["peaks"] = [
                {"x": p.x, "y": p.y, "height": p.height, "sx": p.sx, "sy": p.sy} for p in t.peaks
            ]
        else:
            terrain["file"] = t.file
            terrain["cell"] = t.cell
            terrain["base"] = t.base
        u = self.uavs
        return {
            "name": self.name,
            "description": self.description,
            "unit_m": self.unit_m,
            "home": {"lat": self.home.lat, "lon": self.home.lon, "alt_m": self.home.alt_m},
            "space": {"size": list(self.space.size)},
            "terrain": terrain,
            "threats": [{"center": list(th.center), "radius": th.radius} for th in self.threats],
            "obstacles": [
                {
                    "start": list(o.start),
                    "velocity": list(o.velocity),
                    "radius": o.radius,
                    "motion": o.motion,
                }
                for o in self.obstacles
            ],
            "uavs": {
                "count": u.count,
                "start": _points_out(u.start),
                "goal": _points_out(u.goal),
                "separation": u.separation,
                "speed": u.speed,
            },
            "constraints": {
                "max_length": self.constraints.max_length,
                "min_clearance": self.constraints.min_clearance,
                "max_climb_deg": self.constraints.max_climb_deg,
            },
            "cost": {"weights": list(self.cost.weights)},
            "planner": {
                "population": self.planner.population,
                "iterations": self.planner.iterations,
                "dimension": self.planner.dimension,
            },
        }

    def to_toml(self) -> str:
        """The scenario as TOML text that :func:`loads_scenario` reads back identically."""
        data = self.to_dict()
        if not data["obstacles"]:
            del data["obstacles"]
        if not data["threats"]:
            del data["threats"]
        return tomli_w.dumps(data)

    def with_uav_count(self, count: int) -> Scenario:
        """The same scenario flown by ``count`` UAVs (only for shared start and goal)."""
        if count < 1:
            raise ScenarioError(f"uav count must be at least 1, got {count}")
        if not self.uavs.shared_endpoints and count != self.uavs.count:
            raise ScenarioError(
                "uav count can only be changed when all UAVs share one start and one goal"
            )
        uavs = UavSpec(
            count, self.uavs.start, self.uavs.goal, self.uavs.separation, self.uavs.speed
        )
        return _replace(self, uavs=uavs)


def _replace(scenario: Scenario, **changes: Any) -> Scenario:
    from dataclasses import replace

    return replace(scenario, **changes)


def _per_uav(points: tuple[Vec3, ...], count: int) -> np.ndarray:
    arr = np.asarray(points, dtype=float)
    return np.repeat(arr, count, axis=0) if len(arr) == 1 else arr


def _points_out(points: tuple[Vec3, ...]) -> list[float] | list[list[float]]:
    return list(points[0]) if len(points) == 1 else [list(p) for p in points]


# ---------------------------------------------------------------------------------------------
# Loading and validation


def builtin_names() -> list[str]:
    """Addresses of the built-in scenarios, e.g. ``["paper:static-1", ...]``."""
    return [BUILTIN_PREFIX + n for n in BUILTIN_NAMES]


def load_scenario(ref: str | Path) -> Scenario:
    """Load a built-in scenario (``paper:NAME``) or a TOML file path.

    Raises :class:`ScenarioError` naming the file and field for any malformed content, and for
    a file that does not exist or is not valid TOML.
    """
    ref_str = str(ref)
    if ref_str.startswith(BUILTIN_PREFIX):
        name = ref_str[len(BUILTIN_PREFIX) :]
        if name not in BUILTIN_NAMES:
            raise ScenarioError(
                f"unknown built-in scenario {ref_str!r}; choose one of {', '.join(builtin_names())}"
            )
        text = resources.files("mission.scenarios").joinpath(f"{name}.toml").read_text("utf-8")
        return loads_scenario(text, origin=ref_str)
    path = Path(ref_str)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc}") from None
    return loads_scenario(text, origin=str(path), source_dir=path.resolve().parent)


def loads_scenario(
    text: str, *, origin: str = "<string>", source_dir: Path | None = None
) -> Scenario:
    """Parse and validate scenario TOML ``text``; ``origin`` prefixes every error message."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: not valid TOML: {exc}") from None
    return scenario_from_dict(data, origin=origin, source_dir=source_dir)


def scenario_from_dict(
    data: Mapping[str, Any], *, origin: str = "<dict>", source_dir: Path | None = None
) -> Scenario:
    """Build and validate a :class:`Scenario` from parsed TOML data."""
    r = _Reader(origin)
    name = r.string(data, "name")
    description = r.string(data, "description")
    unit_m = r.number(data, "unit_m", positive=True)

    home_t = r.table(data, "home")
    home = Home(
        lat=r.number(home_t, "lat", where="[home]", lo=-90.0, hi=90.0),
        lon=r.number(home_t, "lon", where="[home]", lo=-180.0, hi=180.0),
        alt_m=r.number(home_t, "alt_m", where="[home]"),
    )

    space_t = r.table(data, "space")
    size = r.vec3(space_t, "size", where="[space]")
    if min(size) <= 0:
        r.fail("[space].size", f"every extent must be positive, got {list(size)}")
    space = Space(size)

    terrain = _read_terrain(r, r.table(data, "terrain"))

    threats = tuple(
        Threat(
            center=r.vec3(t, "center", where=f"[[threats]][{i}]"),
            radius=r.number(t, "radius", where=f"[[threats]][{i}]", positive=True),
        )
        for i, t in enumerate(r.table_list(data, "threats"))
    )

    obstacles = []
    for i, o in enumerate(r.table_list(data, "obstacles")):
        where = f"[[obstacles]][{i}]"
        motion = r.string(o, "motion", where=where)
        if motion not in OBSTACLE_MOTIONS:
            r.fail(f"{where}.motion", f"must be one of {list(OBSTACLE_MOTIONS)}, got {motion!r}")
        obstacles.append(
            ObstacleSpec(
                start=r.vec3(o, "start", where=where),
                velocity=r.vec3(o, "velocity", where=where),
                radius=r.number(o, "radius", where=where, positive=True),
                motion=motion,
            )
        )

    u = r.table(data, "uavs")
    count = r.integer(u, "count", where="[uavs]", lo=1)
    uavs = UavSpec(
        count=count,
        start=r.points(u, "start", where="[uavs]", count=count),
        goal=r.points(u, "goal", where="[uavs]", count=count),
        separation=r.number(u, "separation", where="[uavs]", positive=True),
        speed=r.number(u, "speed", where="[uavs]", positive=True),
    )

    c = r.table(data, "constraints")
    constraints = Constraints(
        max_length=r.number(c, "max_length", where="[constraints]", positive=True),
        min_clearance=r.number(c, "min_clearance", where="[constraints]", lo=0.0),
        max_climb_deg=r.number(c, "max_climb_deg", where="[constraints]", lo=0.0, hi=90.0),
    )
    if constraints.max_climb_deg == 0.0:
        r.fail("[constraints].max_climb_deg", "must be greater than 0")

    cost_t = r.table(data, "cost")
    weights = r.vec3(cost_t, "weights", where="[cost]")
    if min(weights) < 0 or sum(weights) <= 0:
        r.fail("[cost].weights", f"must be non-negative and not all zero, got {list(weights)}")
    cost = CostSpec(weights)

    p = r.table(data, "planner")
    planner = PlannerSpec(
        population=r.integer(p, "population", where="[planner]", lo=2),
        iterations=r.integer(p, "iterations", where="[planner]", lo=1),
        dimension=r.integer(p, "dimension", where="[planner]", lo=3),
    )
    if planner.dimension % 3:
        r.fail(
            "[planner].dimension",
            f"must be a multiple of 3 (x, y, z per waypoint), got {planner.dimension}",
        )

    scenario = Scenario(
        name=name,
        description=description,
        unit_m=unit_m,
        home=home,
        space=space,
        terrain=terrain,
        threats=threats,
        obstacles=tuple(obstacles),
        uavs=uavs,
        constraints=constraints,
        cost=cost,
        planner=planner,
        source_dir=source_dir,
    )
    try:
        terrain_model = scenario.terrain_model()
    except ScenarioError as exc:
        raise ScenarioError(f"{origin}: {exc}") from None
    _check_geometry(r, scenario, terrain_model)
    return scenario


def _read_terrain(r: _Reader, t: Mapping[str, Any]) -> TerrainSpec:
    kind = r.string(t, "kind", where="[terrain]")
    if kind not in TERRAIN_KINDS:
        r.fail("[terrain].kind", f"must be one of {list(TERRAIN_KINDS)}, got {kind!r}")
    if kind == "peaks":
        base = r.number(t, "base", where="[terrain]")
        peaks = []
        for i, pk in enumerate(r.table_list(t, "peaks", where="[terrain]", required=True)):
            where = f"[terrain].peaks[{i}]"
            peaks.append(
                Peak(
                    x=r.number(pk, "x", where=where),
                    y=r.number(pk, "y", where=where),
                    height=r.number(pk, "height", where=where),
                    sx=r.number(pk, "sx", where=where, positive=True),
                    sy=r.number(pk, "sy", where=where, positive=True),
                )
            )
        return TerrainSpec(kind="peaks", base=base, peaks=tuple(peaks))
    file = r.string(t, "file", where="[terrain]")
    if not file.endswith(".npy"):
        r.fail("[terrain].file", f"must be a .npy heightmap, got {file!r}")
    cell = r.number(t, "cell", where="[terrain]", positive=True)
    base = r.number(t, "base", where="[terrain]", required=False, default=0.0)
    return TerrainSpec(kind="heightmap", base=base, file=file, cell=cell)


def _build_terrain(spec: TerrainSpec, source_dir: Path | None, origin: str) -> Terrain:
    if spec.kind == "peaks":
        return Terrain.peaks(spec.base, spec.peaks)
    assert spec.file is not None and spec.cell is not None
    path = Path(spec.file)
    if not path.is_absolute() and source_dir is not None:
        path = source_dir / path
    try:
        return Terrain.from_file(path, cell=spec.cell, base=spec.base)
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"[terrain].file: {exc}") from None


def _check_geometry(r: _Reader, s: Scenario, terrain: Terrain) -> None:
    size = np.asarray(s.space.size)
    for label, points in (("start", s.uavs.start), ("goal", s.uavs.goal)):
        field_name = f"[uavs].{label}"
        for k, p in enumerate(points):
            which = f" (UAV {k})" if len(points) > 1 else ""
            pa = np.asarray(p)
            if not s.space.contains(pa):
                r.fail(field_name, f"{list(p)}{which} lies outside the space [0, {list(size)}]")
            ground = float(terrain.height(pa[0], pa[1]))
            if pa[2] < ground:
                r.fail(
                    field_name,
                    f"{list(p)}{which} lies below the terrain (ground at z = {ground:.3f})",
                )
            for i, th in enumerate(s.threats):
                d = float(np.linalg.norm(pa - np.asarray(th.center)))
                if d <= th.radius:
                    r.fail(
                        field_name,
                        f"{list(p)}{which} lies inside threat {i} (centre {list(th.center)}, "
                        f"radius {th.radius}, distance {d:.3f})",
                    )
    for i, o in enumerate(s.obstacles):
        if not s.space.contains(np.asarray(o.start)):
            r.fail(f"[[obstacles]][{i}].start", f"{list(o.start)} lies outside the space")


class _Reader:
    """Typed field access that raises :class:`ScenarioError` naming ``origin`` and the field."""

    _MISSING = object()

    def __init__(self, origin: str) -> None:
        self.origin = origin

    def fail(self, field_name: str, problem: str) -> None:
        raise ScenarioError(f"{self.origin}: {field_name}: {problem}")

    def _get(
        self,
        t: Mapping[str, Any],
        key: str,
        where: str,
        required: bool = True,
        default: Any = _MISSING,
    ) -> Any:
        if key not in t:
            if not required:
                return default
            self.fail(_name(where, key), "missing required field")
        return t[key]

    def table(self, t: Mapping[str, Any], key: str, where: str = "") -> Mapping[str, Any]:
        v = self._get(t, key, where)
        if not isinstance(v, Mapping):
            self.fail(_name(where, key), f"must be a table, got {_type(v)}")
        return v

    def table_list(
        self, t: Mapping[str, Any], key: str, where: str = "", required: bool = False
    ) -> list[Mapping[str, Any]]:
        v = self._get(t, key, where, required=required, default=[])
        if not isinstance(v, list) or not all(isinstance(x, Mapping) for x in v):
            self.fail(_name(where, key), f"must be an array of tables, got {_type(v)}")
        return v

    def string(self, t: Mapping[str, Any], key: str, where: str = "") -> str:
        v = self._get(t, key, where)
        if not isinstance(v, str):
            self.fail(_name(where, key), f"must be a string, got {_type(v)}")
        return v

    def number(
        self,
        t: Mapping[str, Any],
        key: str,
        where: str = "",
        *,
        positive: bool = False,
        lo: float | None = None,
        hi: float | None = None,
        required: bool = True,
        default: float = 0.0,
    ) -> float:
        v = self._get(t, key, where, required=required, default=default)
        return self._check_number(v, _name(where, key), positive=positive, lo=lo, hi=hi)

    def _check_number(
        self,
        v: Any,
        name: str,
        *,
        positive: bool = False,
        lo: float | None = None,
        hi: float | None = None,
    ) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.fail(name, f"must be a number, got {_type(v)}")
        f = float(v)
        if not math.isfinite(f):
            self.fail(name, f"must be finite, got {v}")
        if positive and f <= 0:
            self.fail(name, f"must be positive, got {v}")
        if lo is not None and f < lo:
            self.fail(name, f"must be at least {lo}, got {v}")
        if hi is not None and f > hi:
            self.fail(name, f"must be at most {hi}, got {v}")
        return f

    def integer(
        self, t: Mapping[str, Any], key: str, where: str = "", *, lo: int | None = None
    ) -> int:
        v = self._get(t, key, where)
        if isinstance(v, bool) or not isinstance(v, int):
            self.fail(_name(where, key), f"must be an integer, got {_type(v)}")
        if lo is not None and v < lo:
            self.fail(_name(where, key), f"must be at least {lo}, got {v}")
        return int(v)

    def vec3(self, t: Mapping[str, Any], key: str, where: str = "") -> Vec3:
        v = self._get(t, key, where)
        return self._as_vec3(v, _name(where, key))

    def _as_vec3(self, v: Any, name: str) -> Vec3:
        if not isinstance(v, Sequence) or isinstance(v, str) or len(v) != 3:
            self.fail(name, f"must be an array of 3 numbers, got {v!r}")
        x, y, z = (self._check_number(c, name) for c in v)
        return (x, y, z)

    def points(self, t: Mapping[str, Any], key: str, where: str, count: int) -> tuple[Vec3, ...]:
        """One shared point ``[x, y, z]`` or a list of ``count`` points."""
        v = self._get(t, key, where)
        name = _name(where, key)
        if isinstance(v, list) and v and all(isinstance(p, list) for p in v):
            if len(v) != count:
                self.fail(name, f"has {len(v)} points but [uavs].count is {count}")
            return tuple(self._as_vec3(p, f"{name}[{i}]") for i, p in enumerate(v))
        return (self._as_vec3(v, name),)


def _name(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def _type(v: Any) -> str:
    return {
        bool: "a boolean",
        str: "a string",
        int: "an integer",
        float: "a number",
        list: "an array",
        dict: "a table",
    }.get(type(v), type(v).__name__)
