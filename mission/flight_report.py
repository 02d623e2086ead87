"""The flight report (``flight.json``): what each UAV flew and how close it came to everything.

Every distance in the report is computed from the tracks it contains, treated as piecewise-linear
in time (rows ``[t, x, y, z]``, scenario units and seconds), so that anyone can recompute them
from the file and the scenario alone:

- ``min_obstacle_distance``: the smallest distance from the UAV to an obstacle's *surface*
  (centre distance minus radius) while both exist; negative means inside the obstacle. Between
  two consecutive times of either track both move linearly, so the minimum is exact.
- ``min_separation``: the smallest centre distance to another UAV while both are airborne (a UAV
  is airborne from the first to the last row of its track).
- ``min_terrain_clearance``: the smallest height above the ground, sampled along the track every
  ``TERRAIN_SAMPLE`` units (and at every row).
- ``min_threat_margin``: the smallest distance to a threat centre minus its radius (exact per
  segment); negative means inside the radar hemisphere.
- ``collisions``: every spell of contact: inside an obstacle, closer than the separation to
  another UAV, below the ground, or inside a threat zone.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mission.binn import step_kernels
from mission.flight import Flight, UavFlight
from mission.scenario import Scenario

TERRAIN_SAMPLE = 0.1
"""Spacing (units) of the terrain clearance samples along a track."""

REPORT_VERSION = 1


def track_length(track: np.ndarray) -> float:
    """Length of the track's polyline (units)."""
    return float(np.sum(np.linalg.norm(np.diff(track[:, 1:4], axis=0), axis=1)))


def _interp(track: np.ndarray, times: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(times, track[:, 0], track[:, c]) for c in (1, 2, 3)], axis=-1)


def pair_distances(a: np.ndarray, b: np.ndarray, nb: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Closest centre distance of two tracks per stretch of their common time.

    Returns ``(times, minima)``: ``times`` (S + 1,) the merged row times within the overlap and
    ``minima`` (S,) the exact smallest distance over each stretch between them (both move
    linearly there). Empty arrays when the tracks do not overlap in time. ``nb``: the compiled
    kernels of :func:`mission.binn.step_kernels` (the same bits), None for numpy.
    """
    if nb is not None:
        return nb.pair_distances(np.ascontiguousarray(a), np.ascontiguousarray(b))
    t0 = max(a[0, 0], b[0, 0])
    t1 = min(a[-1, 0], b[-1, 0])
    if t1 < t0:
        return np.zeros(0), np.zeros(0)
    times = np.union1d(a[:, 0], b[:, 0])
    times = np.union1d(times[(times > t0) & (times < t1)], [t0, t1])
    rel = _interp(a, times) - _interp(b, times)
    if len(times) == 1:
        return times, np.linalg.norm(rel, axis=1)
    d0, d1 = rel[:-1], rel[1:]
    dv = d1 - d0
    vv = np.maximum(np.einsum("ij,ij->i", dv, dv), 1e-18)
    u = np.clip(-np.einsum("ij,ij->i", d0, dv) / vv, 0.0, 1.0)
    closest = d0 + dv * u[:, None]
    return times, np.linalg.norm(closest, axis=1)


def terrain_clearance(
    track: np.ndarray, scenario: Scenario, nb: Any = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(times, clearance)`` sampled along the track every :data:`TERRAIN_SAMPLE` units
    (``nb``: see :func:`pair_distances`; a heightmap terrain takes numpy)."""
    table = scenario.terrain_model().peak_table() if nb is not None else None
    if table is not None:
        return nb.terrain_clearance(np.ascontiguousarray(track), TERRAIN_SAMPLE, *table)
    pts = track[:, 1:4]
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    counts = np.maximum(np.ceil(seg / TERRAIN_SAMPLE).astype(int), 1)
    # Sample k of segment i (k = 0 .. counts[i] - 1) sits at k / counts[i] along it; the last
    # row closes the track.
    seg_index = np.append(np.repeat(np.arange(len(seg)), counts), len(seg) - 1)
    starts = np.cumsum(counts) - counts
    k = np.arange(len(seg_index) - 1) - np.repeat(starts, counts)
    frac = np.append(k / np.repeat(counts, counts), 0.0)
    frac[-1] = 1.0
    if len(seg) == 0:
        samples = pts[:1]
        times = track[:1, 0]
    else:
        samples = pts[seg_index] + (pts[seg_index + 1] - pts[seg_index]) * frac[:, None]
        times = track[seg_index, 0] + (track[seg_index + 1, 0] - track[seg_index, 0]) * frac
    ground = scenario.terrain_model().height(samples[:, 0], samples[:, 1])
    return times, samples[:, 2] - ground


def threat_margins(track: np.ndarray, scenario: Scenario) -> np.ndarray:
    """(S, T) exact smallest ``distance to centre - radius`` per track segment and threat."""
    if not scenario.threats:
        return np.zeros((max(len(track) - 1, 1), 0))
    centres = np.array([t.center for t in scenario.threats], dtype=float)
    radii = np.array([t.radius for t in scenario.threats], dtype=float)
    pts = track[:, 1:4]
    if len(pts) == 1:
        return np.linalg.norm(pts[:, None] - centres, axis=-1) - radii
    a, b = pts[:-1, None, :], pts[1:, None, :]
    ab = b - a
    ab2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-18)
    u = np.clip(np.sum((centres - a) * ab, axis=-1) / ab2, 0.0, 1.0)
    closest = a + ab * u[..., None]
    return np.linalg.norm(closest - centres, axis=-1) - radii


def _spells(
    times: np.ndarray, values: np.ndarray, inside: np.ndarray
) -> list[tuple[float, float, float]]:
    """Maximal runs of consecutive ``inside`` stretches: ``(start_t, end_t, worst value)``."""
    out = []
    idx = np.flatnonzero(inside)
    if not len(idx):
        return out
    breaks = np.flatnonzero(np.diff(idx) > 1)
    for run in np.split(idx, breaks + 1):
        end = min(run[-1] + 1, len(times) - 1)
        out.append((float(times[run[0]]), float(times[end]), float(values[run].min())))
    return out


def _min_or_inf(values: np.ndarray) -> float:
    return float(values.min()) if len(values) else math.inf


def uav_report(
    uav: UavFlight,
    flight: Flight,
    scenario: Scenario,
    separation: float,
    pairs: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] | None = None,
    nb: Any = None,
) -> dict[str, Any]:
    """The report entry of one UAV (see the module doc for every field). ``pairs``: the
    :func:`pair_distances` of UAV pairs already computed, by ``(id, other id)``, shared by the
    entries of one flight (the distances of a pair are the same, to the bit, both ways round);
    this entry adds its own. ``nb``: see :func:`pair_distances`."""
    track = uav.track
    collisions: list[dict[str, Any]] = []
    per_obstacle: dict[str, float] = {}
    for ob in flight.obstacles:
        times, dist = pair_distances(track, ob.track, nb)
        surface = dist - ob.radius
        per_obstacle[str(ob.obstacle_id)] = _min_or_inf(surface)
        for start_t, end_t, worst in _spells(times, surface, surface < 0):
            collisions.append(_event("obstacle", ob.obstacle_id, start_t, end_t, worst))
    per_uav: dict[str, float] = {}
    for other in flight.uavs:
        if other.uav_id == uav.uav_id:
            continue
        key = (uav.uav_id, other.uav_id)
        if pairs is not None and key[::-1] in pairs:
            times, dist = pairs[key[::-1]]
        else:
            times, dist = pair_distances(track, other.track, nb)
            if pairs is not None:
                pairs[key] = times, dist
        per_uav[str(other.uav_id)] = _min_or_inf(dist)
        for start_t, end_t, worst in _spells(times, dist, dist < separation):
            collisions.append(_event("uav", other.uav_id, start_t, end_t, worst))
    t_ground, clearance = terrain_clearance(track, scenario, nb)
    for start_t, end_t, worst in _spells(t_ground, clearance, clearance < 0):
        collisions.append(_event("terrain", None, start_t, end_t, worst))
    margins = threat_margins(track, scenario)
    for k in range(margins.shape[1]):
        for start_t, end_t, worst in _spells(track[:, 0], margins[:, k], margins[:, k] < 0):
            collisions.append(_event("threat", k, start_t, end_t, worst))
    collisions.sort(key=lambda c: c["start_t"])
    return {
        "id": uav.uav_id,
        "track": track.tolist(),
        "global_path": uav.path.tolist(),
        "reached_goal": uav.reached_goal,
        "length": track_length(track),
        "planned_length": track_length(np.column_stack([np.zeros(len(uav.path)), uav.path])),
        "flight_time_s": float(track[-1, 0] - track[0, 0]),
        "min_obstacle_distance": _finite(min(per_obstacle.values(), default=math.inf)),
        "min_terrain_clearance": float(clearance.min()),
        "min_threat_margin": _finite(float(margins.min()) if margins.size else math.inf),
        "min_separation": _finite(min(per_uav.values(), default=math.inf)),
        "min_distance_to_obstacle": {k: _finite(v) for k, v in per_obstacle.items()},
        "min_distance_to_uav": {k: _finite(v) for k, v in per_uav.items()},
        "collisions": collisions,
        "avoidance_episodes": [
            {
                "start_t": e.start_t,
                "end_t": e.end_t,
                "steps": e.steps,
                "reason": e.reason,
                "rejoined": e.rejoined,
            }
            for e in uav.episodes
        ],
    }


def _event(kind: str, ident: int | None, start_t: float, end_t: float, worst: float) -> dict:
    return {"kind": kind, "id": ident, "start_t": start_t, "end_t": end_t, "worst": worst}


def _finite(v: float) -> float | None:
    """JSON has no infinity: a distance to nothing is null."""
    return None if math.isinf(v) else float(v)


def flight_report(
    flight: Flight,
    scenario: Scenario,
    *,
    separation: float,
    meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The whole report: ``meta`` (how it was flown), ``uavs`` and ``obstacles``."""
    pairs: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    nb = step_kernels()
    return {
        "version": REPORT_VERSION,
        **(meta or {}),
        "scenario": scenario.name,
        "separation": separation,
        "end_t": flight.end_t,
        "uavs": [uav_report(u, flight, scenario, separation, pairs, nb) for u in flight.uavs],
        "obstacles": [
            {"id": o.obstacle_id, "radius": o.radius, "track": o.track.tolist()}
            for o in flight.obstacles
        ],
    }


def save_report(report: dict[str, Any], path: str | Path) -> None:
    """Write the report as JSON; the file is replaced only once it is completely written."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(report, indent=1), encoding="utf-8")
    tmp.replace(p)


def load_report(path: str | Path) -> dict[str, Any]:
    """Read a report written by :func:`save_report` (``ValueError`` for a malformed file)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{p}: cannot read flight report: {exc}") from None
    if not isinstance(data, dict) or "uavs" not in data or "obstacles" not in data:
        raise ValueError(f"{p}: not a flight report (needs 'uavs' and 'obstacles')")
    return data


def summarize(reports: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Fleet totals of a report's ``uavs`` entries: collisions, goals, episodes, worst distances."""

    def worst(key: str) -> float | None:
        vals = [r[key] for r in reports if r[key] is not None]
        return min(vals) if vals else None

    return {
        "uavs": len(reports),
        "reached_goal": sum(bool(r["reached_goal"]) for r in reports),
        "collisions": sum(len(r["collisions"]) for r in reports),
        "avoidance_episodes": sum(len(r["avoidance_episodes"]) for r in reports),
        "min_obstacle_distance": worst("min_obstacle_distance"),
        "min_separation": worst("min_separation"),
        "min_terrain_clearance": worst("min_terrain_clearance"),
        "min_threat_margin": worst("min_threat_margin"),
    }
