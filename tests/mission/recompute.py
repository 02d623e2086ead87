"""Recompute a flight report's distances from the file alone, independently of the writer.

The writer computes exact minima per linear stretch; here every track is resampled densely in
time (every ``DT`` seconds) and the distances are brute-forced, so the two agree to within
what the sampling can miss (relative speed x DT / 2).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mission.scenario import Scenario

DT = 0.01
TOLERANCE = 0.06


def _at(track: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(t, track[:, 0], track[:, c]) for c in (1, 2, 3)], axis=-1)


def _common(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    t0, t1 = max(a[0, 0], b[0, 0]), min(a[-1, 0], b[-1, 0])
    if t1 < t0:
        return np.zeros(0)
    return np.append(np.arange(t0, t1, DT), t1)


def _close(reported: float | None, brute: float) -> None:
    if reported is None:
        assert not np.isfinite(brute)
        return
    assert reported <= brute + 1e-9, (reported, brute)
    assert brute - reported <= TOLERANCE, (reported, brute)


def assert_report_consistent(report: dict[str, Any], scenario: Scenario) -> None:
    """Every distance, length and contact in ``report`` agrees with a brute-force recomputation
    from its tracks (and the scenario's terrain and threats)."""
    obstacles = [(o["id"], o["radius"], np.asarray(o["track"])) for o in report["obstacles"]]
    uavs = {u["id"]: np.asarray(u["track"]) for u in report["uavs"]}
    centres = np.array([t.center for t in scenario.threats]).reshape(-1, 3)
    radii = np.array([t.radius for t in scenario.threats])
    separation = report["separation"]
    for u in report["uavs"]:
        track = uavs[u["id"]]
        length = np.sum(np.linalg.norm(np.diff(track[:, 1:], axis=0), axis=1))
        assert abs(length - u["length"]) < 1e-6
        per_obstacle = {}
        for ident, radius, otrack in obstacles:
            t = _common(track, otrack)
            d = np.linalg.norm(_at(track, t) - _at(otrack, t), axis=1) - radius
            per_obstacle[str(ident)] = d.min() if len(d) else np.inf
            _close(u["min_distance_to_obstacle"][str(ident)], per_obstacle[str(ident)])
            assert (d.min() < 0) == any(
                c["kind"] == "obstacle" and c["id"] == ident for c in u["collisions"]
            ) or abs(d.min()) < TOLERANCE
        _close(u["min_obstacle_distance"], min(per_obstacle.values(), default=np.inf))
        per_uav = {}
        for other, otrack in uavs.items():
            if other == u["id"]:
                continue
            t = _common(track, otrack)
            d = np.linalg.norm(_at(track, t) - _at(otrack, t), axis=1)
            per_uav[str(other)] = d.min() if len(d) else np.inf
            _close(u["min_distance_to_uav"][str(other)], per_uav[str(other)])
            if len(d) and d.min() >= separation + TOLERANCE:
                assert not any(c["kind"] == "uav" and c["id"] == other for c in u["collisions"])
        _close(u["min_separation"], min(per_uav.values(), default=np.inf))
        # Terrain and threats: sample the track's polyline densely in space.
        seg = np.linalg.norm(np.diff(track[:, 1:], axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        fine_s = np.append(np.arange(0.0, s[-1], 0.02), s[-1])
        pts = np.stack([np.interp(fine_s, s, track[:, c]) for c in (1, 2, 3)], axis=-1)
        clearance = pts[:, 2] - scenario.terrain_model().height(pts[:, 0], pts[:, 1])
        assert abs(clearance.min() - u["min_terrain_clearance"]) < TOLERANCE
        if len(radii):
            margin = (np.linalg.norm(pts[:, None, :] - centres, axis=-1) - radii).min()
            _close(u["min_threat_margin"], margin)
