"""Path cost and constraints: equation-level terms, margins, the penalty ordering, the
take-off/landing exemption, the certified floor and the batch/report agreement."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.integrate import quad

from mission.cost import PathCost, inverse_fourth_integral
from mission.floor import AltitudeFloor, curvature_bound
from mission.paths import PathEncoding, densify
from mission.scenario import load_scenario, scenario_from_dict
from mission.tracks import TimedTrack, min_separation

STATIC_1 = load_scenario("paper:static-1")


def flat_scenario(**changes):
    """A 100 x 60 x 20 space over flat ground at z = ``base`` (default 0.5), one threat at
    (50, 30, 0) radius 8, h_min 5, L_max 150, weights (0.5, 0.3, 0.2)."""
    data = copy.deepcopy(STATIC_1.to_dict())
    data["space"]["size"] = [100.0, 60.0, 20.0]
    data["terrain"] = {
        "kind": "peaks",
        "base": changes.pop("base", 0.5),
        "peaks": [{"x": 0.0, "y": 0.0, "height": 0.0, "sx": 1.0, "sy": 1.0}],
    }
    data["threats"] = changes.pop("threats", [{"center": [50.0, 30.0, 0.0], "radius": 8.0}])
    data["uavs"]["start"] = changes.pop("start", [10.0, 30.0, 6.0])
    data["uavs"]["goal"] = changes.pop("goal", [90.0, 30.0, 6.0])
    data["constraints"] = {
        "max_length": changes.pop("max_length", 150.0),
        "min_clearance": 5.0,
        "max_climb_deg": changes.pop("max_climb_deg", 90.0),
    }
    assert not changes
    return scenario_from_dict(data)


def cost_for(s, **kw):
    return PathCost(s, s.uavs.starts()[0], s.uavs.goals()[0], **kw)


def test_cost_terms_match_the_equations_on_a_hand_computed_path():
    s = flat_scenario()
    c = cost_for(s)
    # Start (10, 30, 6) -> (50, 45, 10) -> goal (90, 30, 6): two legs of sqrt(40^2 + 15^2 + 4^2).
    verts = np.array([[10.0, 30.0, 6.0], [50.0, 45.0, 10.0], [90.0, 30.0, 6.0]])
    leg = math.sqrt(40**2 + 15**2 + 4**2)
    r = c.report(verts)
    assert r.length == pytest.approx(2 * leg, rel=1e-12)
    assert r.cost_terms["length"] == pytest.approx(2 * leg / 80.0, rel=1e-12)
    # Mean altitude along the path: 8 (linear from 6 to 10 and back), over Z = 20.
    assert r.cost_terms["height"] == pytest.approx(8.0 / 20.0, rel=1e-12)

    # Threat index (Eq. 7 with Q = R^4): integral of R^4 / D^4 over the path, per unit length.
    centre = np.array([50.0, 30.0, 0.0])

    def index(t, a, b):
        p = a + t * (b - a)
        return 8.0**4 / np.sum((p - centre) ** 2) ** 2

    integral = sum(
        quad(index, 0.0, 1.0, args=(verts[i], verts[i + 1]), epsabs=0, epsrel=1e-12)[0] * leg
        for i in range(2)
    )
    assert r.cost_terms["threat"] == pytest.approx(integral / (2 * leg), rel=1e-10)
    assert r.feasible
    f = 0.5 * r.cost_terms["length"] + 0.3 * r.cost_terms["height"] + 0.2 * r.cost_terms["threat"]
    assert r.cost == pytest.approx(f, rel=1e-12)


def test_threat_integral_closed_form_over_a_centre():
    # A leg flying straight over a threat centre at height h: integral of R^4/(s^2+h^2)^2 over
    # s in [-a, a] is R^4 (a / (h^2 (a^2 + h^2)) + atan(a / h) / h^3).
    s = flat_scenario(threats=[{"center": [50.0, 30.0, 0.0], "radius": 4.0}])
    c = cost_for(s)
    h, a, radius = 9.0, 40.0, 4.0
    verts = np.array([[10.0, 30.0, h], [90.0, 30.0, h]])
    expected = radius**4 * (a / (h * h * (a * a + h * h)) + math.atan(a / h) / h**3)
    r = c.report(np.vstack([[10.0, 30.0, 6.0], verts, [90.0, 30.0, 6.0]]))
    total_length = r.length
    vertical = 2 * 3.0  # the two climbs from 6 to 9 at the ends (far from the threat)
    assert total_length == pytest.approx(80.0 + vertical)
    climbs = sum(
        quad(lambda z, x=x: radius**4 / ((x - 50.0) ** 2 + z * z) ** 2, 6.0, 9.0)[0]
        for x in (10.0, 90.0)
    )
    assert r.cost_terms["threat"] * total_length == pytest.approx(expected + climbs, rel=1e-10)
    assert r.margins["threat"] == pytest.approx(h - radius)


@pytest.mark.parametrize(
    ("s1", "s2", "h"),
    [
        (-3.0, 5.0, 2.0),
        (1.0, 4.0, 0.5),
        (10.0, 30.0, 1e-3),
        (10.0, 30.0, 0.0),
        (-30.0, -10.0, 1e-5),
        (-30.0, -10.0, 0.3),
        (5.0, 6.0, 1e-7),
        (-40.0, 40.0, 12.0),
    ],
)
def test_inverse_fourth_integral_against_quadrature(s1, s2, h):
    a = lambda v: np.array([float(v)])  # noqa: E731
    got = inverse_fourth_integral(
        a(-s1), a(s2 - s1), a(h * h), a(s1 * s1 + h * h), a(s2 * s2 + h * h)
    )
    ref = quad(lambda s: 1.0 / (s * s + h * h) ** 2, s1, s2, epsabs=0, epsrel=1e-13, limit=200)[0]
    assert got[0] == pytest.approx(ref, rel=1e-11)


def test_inverse_fourth_integral_through_the_centre_is_infinite():
    a = lambda v: np.array([float(v)])  # noqa: E731
    assert inverse_fourth_integral(a(1.0), a(2.0), a(0.0), a(1.0), a(1.0))[0] == math.inf


def test_margins_of_each_constraint():
    s = flat_scenario(max_climb_deg=30.0, max_length=100.0)
    c = cost_for(s)
    # Climb 6 -> 16 over 10 horizontal units (45 degrees); threat centre 8 below and 7 beside.
    verts = np.array([[10.0, 30.0, 6.0], [40.0, 37.0, 6.0], [50.0, 37.0, 16.0], [90.0, 30.0, 6.0]])
    r = c.report(verts)
    legs = np.linalg.norm(np.diff(verts, axis=0), axis=1)
    assert r.margins["length"] == pytest.approx(100.0 - legs.sum())
    assert r.margins["climb_deg"] == pytest.approx(30.0 - 45.0)
    # Nearest point of the path to (50, 30, 0): on the second leg at (x, 37, z) with z from 6.
    d = min(np.linalg.norm(p - np.array([50.0, 30.0, 0.0])) for p in densify(verts, 1e-3))
    assert r.margins["threat"] == pytest.approx(d - 8.0, abs=1e-6)
    # Flat ground at 0.5: the lowest point (z = 6) clears it by 5.5, the required 5 by 0.5.
    assert r.margins["terrain"] == pytest.approx(0.5, abs=1e-9)
    assert r.margins["space"] == pytest.approx(4.0)  # z = 16 is 4 below the ceiling
    assert r.margins["separation"] == math.inf
    assert not r.feasible
    assert r.violation > 0
    # The same path without the climb limit is feasible.
    loose = cost_for(flat_scenario(max_climb_deg=90.0, max_length=100.0)).report(verts)
    assert loose.feasible and loose.violation == 0.0
    assert loose.margins["climb_deg"] == pytest.approx(90.0 - 45.0)


def test_each_violated_constraint_makes_the_path_infeasible():
    s = flat_scenario(max_length=100.0)
    c = cost_for(s)
    ok = np.array([[10.0, 30.0, 6.0], [50.0, 50.0, 8.0], [90.0, 30.0, 6.0]])
    assert c.report(ok).feasible
    cases = {
        "threat": [[10.0, 30.0, 6.0], [50.0, 33.0, 6.0], [90.0, 30.0, 6.0]],
        "terrain": [[10.0, 30.0, 6.0], [50.0, 50.0, 4.0], [90.0, 30.0, 6.0]],
        "length": [[10.0, 30.0, 6.0], [50.0, 59.0, 8.0], [10.0, 59.0, 8.0], [90.0, 30.0, 6.0]],
        "space": [[10.0, 30.0, 6.0], [50.0, 50.0, 21.0], [90.0, 30.0, 6.0]],
    }
    for name, verts in cases.items():
        r = c.report(np.array(verts))
        assert not r.feasible, name
        assert r.margins[name] < 0, name
        others = {k: v for k, v in r.margins.items() if k != name}
        assert all(v > 0 for v in others.values()), (name, others)


def test_every_feasible_path_beats_every_infeasible_one():
    c = cost_for(STATIC_1)
    rng = np.random.default_rng(7)
    # Random paths of all kinds: wide random ones (mostly infeasible) and small perturbations
    # of a high straight line (mostly feasible).
    wide = rng.uniform(c.lower, c.upper, (3000, c.lower.size))
    high = np.tile([0.0, 0.0, 0.9], 10) + rng.normal(0.0, 0.05, (3000, 30))
    x = np.clip(np.vstack([wide, high]), c.lower, c.upper)
    e = c.evaluate(x)
    assert 100 < e.feasible.sum() < len(x) - 100
    assert e.cost[e.feasible].max() < e.cost[~e.feasible].min()
    # The proof's two bounds: 0 <= F <= F_max for feasible paths, > F_max + 1 otherwise.
    assert np.all(e.cost[e.feasible] >= 0)
    assert np.all(e.cost[e.feasible] <= c.feasible_cost_bound)
    assert np.all(e.cost[~e.feasible] > c.feasible_cost_bound + 1.0)
    # The bound is tight in its terms: a path at L_max along the ceiling, all threat index 1 is
    # the supremum; a feasible path near that corner of the box still stays below it.
    assert c.feasible_cost_bound == pytest.approx(0.5 * 200.0 / c.straight + 0.3 + 0.2 * 3)


def test_feasible_beats_infeasible_even_when_the_infeasible_one_is_nearly_perfect():
    # The straight line grazes the threat 1e-9 inside; a long, high detour stays out.
    d = math.sqrt(8.0**2 - 6.0**2) - 1e-9
    s = flat_scenario(start=[10.0, 30.0 + d, 6.0], goal=[90.0, 30.0 + d, 6.0])
    c = cost_for(s)
    grazing = np.array([[10.0, 30.0 + d, 6.0], [90.0, 30.0 + d, 6.0]])
    detour = np.array([[10.0, 30.0 + d, 6.0], [50.0, 59.0, 19.0], [90.0, 30.0 + d, 6.0]])
    rg, rd = c.report(grazing), c.report(detour)
    assert not rg.feasible and rd.feasible
    assert 0 < rg.violation < 1e-8
    assert rd.cost < rg.cost
    assert rd.cost_terms["length"] > 1.15 * rg.cost_terms["length"]


def test_take_off_and_landing_legs_may_fly_low_but_not_below_ground():
    # Ground at 0.5; start and goal 0.5 above it (allowed by the scenario loader).
    s = flat_scenario(start=[10.0, 30.0, 1.0], goal=[90.0, 30.0, 1.0], threats=[])
    c = cost_for(s)
    steep = np.array([[10, 30, 1], [12, 30, 7], [88, 30, 7], [90, 30, 1]], dtype=float)
    assert c.report(steep).feasible
    # A shallow climb is still below 5.5 five units out: infeasible, as the rule says.
    shallow = np.array([[10, 30, 1], [19, 30, 7], [88, 30, 7], [90, 30, 1]], dtype=float)
    r = c.report(shallow)
    z_at_5 = 1.0 + 6.0 * 5.0 / 9.0
    assert z_at_5 - 0.5 < 5.0
    assert not r.feasible and r.margins["terrain"] < 0
    # Within the take-off disk the path must still stay above the ground.
    dip = np.array([[10, 30, 1], [11, 30, 0.2], [12, 30, 7], [88, 30, 7], [90, 30, 1]], dtype=float)
    r = c.report(dip)
    assert not r.feasible
    assert r.margins["terrain"] == pytest.approx(0.2 - 0.5, abs=1e-9)
    # Away from the disks the same low flight is not exempt.
    low_cruise = np.array([[10, 30, 1], [12, 30, 7], [50, 30, 3], [88, 30, 7], [90, 30, 1]], float)
    assert not c.report(low_cruise).feasible


def test_batch_evaluation_equals_the_per_path_report():
    rng = np.random.default_rng(3)
    for kind in ("axis", "free", "sorted"):
        c = cost_for(STATIC_1, encoding=PathEncoding(kind))
        x = rng.uniform(c.lower, c.upper, (40, c.lower.size))
        x[:10] = x[:10] * 0.2 + np.tile([0.0, 0.0, 0.9], 10) * (kind == "axis")
        costs = c(x)
        e = c.evaluate(x)
        np.testing.assert_array_equal(costs, e.cost)
        for i, v in enumerate(c.codec.decode(x)):
            r = c.report(v)
            assert r.cost == pytest.approx(costs[i], rel=1e-12, abs=1e-12)
            assert r.feasible == e.feasible[i]
            for k, m in r.margins.items():
                assert m == pytest.approx(e.margins[k][i], rel=1e-12, abs=1e-12)


def test_separation_margin_is_the_exact_distance_to_earlier_flights():
    rng = np.random.default_rng(11)
    start, goal = np.array([13.0, 50.0, 5.57]), np.array([133.0, 10.0, 6.38])
    others = [
        TimedTrack(
            np.vstack(
                [[10, 50, 5.57], rng.uniform([0, 0, 0], [150, 100, 20], (6, 3)), [130, 10, 6.38]]
            ),
            2.0,
            dep,
        )
        for dep in (0.0, 4.0)
    ]
    c = PathCost(STATIC_1, start, goal, others=others, departure_s=2.0)
    x = rng.uniform(c.lower, c.upper, (25, 30))
    e = c.evaluate(x)
    for i, v in enumerate(c.codec.decode(x)):
        mine = TimedTrack(v, 2.0, 2.0)
        exact = min(min_separation(mine, o)[0] for o in others)
        # Brute force on a fine time grid never finds less than the exact minimum.
        t = np.arange(0.0, max(mine.arrival_s, *(o.arrival_s for o in others)) + 1.0, 0.005)
        brute = min(
            np.linalg.norm(mine.positions(t) - o.positions(t), axis=1).min() for o in others
        )
        assert e.margins["separation"][i] == pytest.approx(exact - 2.0, abs=1e-9)
        assert exact <= brute + 1e-12 and brute - exact < 0.02


def test_floor_certifies_every_point_between_two_checked_samples():
    c = cost_for(STATIC_1)
    floor, ground = c.floor, STATIC_1.terrain_model()
    rng = np.random.default_rng(5)
    n = 20000
    a = rng.uniform([0, 0, 0], [150, 100, 20], (n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    b = a + direction * rng.uniform(0, 1.0, (n, 1))  # segments no longer than the spacing
    b = np.clip(b, 0, [150, 100, 20])
    # Put the ends exactly on (or just above) the floor: the tightest segments that pass.
    a[:, 2] = floor.lookup(a[:, 0], a[:, 1]) + rng.uniform(0, 0.05, n)
    b[:, 2] = floor.lookup(b[:, 0], b[:, 1]) + rng.uniform(0, 0.05, n)
    t = np.linspace(0.0, 1.0, 41)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    clearance = pts[..., 2] - ground.height(pts[..., 0], pts[..., 1])
    exempt = np.zeros(pts.shape[:2], dtype=bool)
    for centre in (c.start, c.goal):
        exempt |= np.hypot(pts[..., 0] - centre[0], pts[..., 1] - centre[1]) < 5.0
    assert np.all(clearance >= -1e-12)
    assert np.all(clearance[~exempt] >= 5.0 - 1e-12)
    # And the margin is small: the floor asks for at most ~0.1 more than needed.
    assert np.max(floor.lookup(a[:, 0], a[:, 1]) - ground.height(a[:, 0], a[:, 1]) - 5.0) < 0.12


def test_curvature_bound_holds_on_the_peaks():
    peaks = STATIC_1.terrain.peaks
    terrain = STATIC_1.terrain_model()
    rng = np.random.default_rng(2)
    p = rng.uniform([0, 0], [150, 100], (5000, 2))
    angle = rng.uniform(0, 2 * np.pi, 5000)
    e = np.stack([np.cos(angle), np.sin(angle)], 1)
    h = 1e-3
    second = (
        terrain.height(*(p + h * e).T) - 2 * terrain.height(*p.T) + terrain.height(*(p - h * e).T)
    ) / h**2
    assert np.all(np.abs(second) <= curvature_bound(peaks, p[:, 0], p[:, 1], 0.0) + 1e-5)


def test_floor_respects_the_exemption_disks():
    s = flat_scenario(start=[10.0, 30.0, 1.0], goal=[90.0, 30.0, 1.0])
    f = AltitudeFloor.for_scenario(
        s, np.array([[10, 30, 1], [90, 30, 1]]), spacing=1.0, exempt_radius=5.0
    )
    x = np.array([10.0, 12.0, 14.99, 15.0, 30.0, 84.0])
    y = np.full_like(x, 30.0)
    got = f.lookup(x, y)
    assert got[0] == pytest.approx(0.5) and got[1] == pytest.approx(0.5)  # exempt: the ground
    assert np.all(got[3:] == pytest.approx(5.5))  # five units out and beyond: full clearance


def heightmap_scenario(tmp_path, cell=2.0):
    """static-1 with its ground sampled every ``cell`` units into a .npy heightmap."""
    xs = np.arange(0.0, 150.0 + cell, cell)
    ys = np.arange(0.0, 100.0 + cell, cell)
    heights = STATIC_1.terrain_model().height(xs[None, :], ys[:, None])
    np.save(tmp_path / "ground.npy", heights)
    data = copy.deepcopy(STATIC_1.to_dict())
    data["terrain"] = {"kind": "heightmap", "file": "ground.npy", "cell": cell}
    return scenario_from_dict(data, source_dir=tmp_path)


def test_floor_certifies_heightmap_terrain(tmp_path):
    s = heightmap_scenario(tmp_path)
    c = cost_for(s)
    floor, ground = c.floor, s.terrain_model()
    assert floor.cell == 2.0
    rng = np.random.default_rng(8)
    n = 20000
    a = rng.uniform([0, 0, 0], [150, 100, 20], (n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    b = np.clip(a + direction * rng.uniform(0, 1.0, (n, 1)), 0, [150, 100, 20])
    a[:, 2] = floor.lookup(a[:, 0], a[:, 1])
    b[:, 2] = floor.lookup(b[:, 0], b[:, 1])
    t = np.linspace(0.0, 1.0, 41)
    pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
    clearance = pts[..., 2] - ground.height(pts[..., 0], pts[..., 1])
    far = np.ones(pts.shape[:2], dtype=bool)
    for centre in (c.start, c.goal):
        far &= np.hypot(pts[..., 0] - centre[0], pts[..., 1] - centre[1]) >= 5.0
    assert np.all(clearance >= -1e-12)
    assert np.all(clearance[far] >= 5.0 - 1e-12)
