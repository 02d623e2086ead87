"""The BINN local planner: neuron dynamics, the oriented grid, occupancy and the threat test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mission.binn import (
    CANDIDATE_CELLS,
    CANDIDATE_COUNT,
    BinnParams,
    Obstacles,
    StaticWorld,
    UavState,
    binn_step,
    grid_frame,
    integrate_activities,
    lateral_weights,
    steady_state,
    threat_mask,
    threatening,
)
from mission.scenario import Space, Threat
from mission.terrain import Peak, Terrain

PARAMS = BinnParams()
EAST = np.array([2.0, 0.0, 0.0])


def _state(position=(50.0, 50.0, 50.0), velocity=EAST) -> UavState:
    return UavState(np.asarray(position, dtype=float), np.asarray(velocity, dtype=float), 2.0)


def _east(state: UavState, dx: float) -> np.ndarray:
    return state.position + np.array([dx, 0.0, 0.0])


def _one(position, velocity=(0.0, 0.0, 0.0), radius=3.0) -> Obstacles:
    return Obstacles(np.array([position], float), np.array([velocity], float), np.array([radius]))


# --- neuron dynamics --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("i_ext", "r_ext"), [(10.0, 0.0), (20.0, 20.0), (-20.0, 0.0), (10.0, -15.0)]
)
def test_single_neuron_reaches_closed_form_steady_state(i_ext: float, r_ext: float) -> None:
    zero = np.zeros((1, 1))
    x = integrate_activities(
        np.array([i_ext]), np.array([r_ext]), PARAMS, weights=zero, duration=5.0
    )
    se = max(i_ext, 0.0) + max(r_ext, 0.0)
    si = max(-i_ext, 0.0) + max(-r_ext, 0.0)
    closed = (PARAMS.B * se - PARAMS.D * si) / (PARAMS.A + se + si)
    assert x[0] == pytest.approx(closed, abs=1e-9)
    assert steady_state(se, si, PARAMS) == pytest.approx(closed)
    assert -PARAMS.D < x[0] < PARAMS.B


def test_single_neuron_transient_is_exact_for_any_substep_count() -> None:
    # With held inputs the exponential step is the exact solution of the linear ODE, so the
    # activity after 0.05 s is the same with 1 or 50 sub-steps and equals the closed form.
    zero = np.zeros((1, 1))
    se, duration = 20.0, 0.05
    rate = PARAMS.A + se
    exact = PARAMS.B * se / rate * (1.0 - math.exp(-rate * duration))
    for substeps in (1, 50):
        x = integrate_activities(
            np.array([se]), np.zeros(1), PARAMS, weights=zero, duration=duration, substeps=substeps
        )
        assert x[0] == pytest.approx(exact, rel=1e-12)


def test_lateral_weights_grow_as_the_angle_shrinks() -> None:
    w = lateral_weights(PARAMS)
    dirs = CANDIDATE_CELLS / np.linalg.norm(CANDIDATE_CELLS, axis=1, keepdims=True)
    cos = dirs @ dirs.T
    assert np.allclose(w, w.T) and np.all(np.diag(w) == 0)
    off = ~np.eye(CANDIDATE_COUNT, dtype=bool)
    order = np.argsort(-cos[off])
    assert np.all(np.diff(w[off][order]) <= 1e-12)  # non-increasing with the angle
    assert np.all(w[off][cos[off] <= 0] == 0)
    assert w[off].max() > 0


def test_target_direction_wins_in_free_space() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        heading = rng.normal(size=3)
        to_target = rng.normal(size=3) * 10
        st = _state(velocity=heading)
        step = binn_step(st, Obstacles.none(), PARAMS, target=st.position + to_target)
        aim = step.directions @ (to_target / np.linalg.norm(to_target))
        assert step.chosen == int(np.argmax(aim))
        assert step.inputs[step.chosen] == 2 * PARAMS.E
        others = np.delete(step.inputs, step.chosen)
        assert np.all(others == PARAMS.E)
        assert np.all(step.activities > 0)


def test_obstacle_cells_end_below_zero_and_free_cells_above() -> None:
    st = _state()
    # A sphere just ahead covers the forward candidates but not the ones behind the UAV's layer.
    ob = _one((53.0, 50.0, 50.0), radius=1.5)
    step = binn_step(st, ob, PARAMS, target=_east(st, 30.0))
    assert step.occupied[0] and not step.occupied.all()
    assert np.all(step.activities[step.occupied] < 0)
    assert np.all(step.inputs[step.occupied] == -2 * PARAMS.E)
    assert np.all(step.activities[~step.occupied & (step.reference_inputs == 0)] > 0)
    assert not step.occupied[step.chosen]
    assert step.activities[step.chosen] == step.activities.max()


def test_path_cells_are_enhanced_but_never_beat_the_target() -> None:
    st = _state()
    path = st.position + np.outer(np.linspace(0, 8, 9), [0.0, 1.0, 0.0])  # along north
    step = binn_step(st, Obstacles.none(), PARAMS, target=_east(st, 20.0), path_points=path)
    north = int(np.argmax(step.directions @ [0.0, 1.0, 0.0]))
    assert step.inputs[north] > PARAMS.E * 1.4
    assert step.chosen == 0  # straight ahead to the target still wins


# --- the grid ---------------------------------------------------------------------------------


def test_grid_is_oriented_along_the_flight_direction() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        heading = rng.normal(size=3)
        frame = grid_frame(heading)
        assert np.allclose(frame @ frame.T, np.eye(3), atol=1e-12)
        assert np.allclose(frame[0], heading / np.linalg.norm(heading))
        assert abs(frame[1, 2]) < 1e-12  # u is horizontal
        step = binn_step(_state(velocity=heading), Obstacles.none(), PARAMS, target=[0.0, 0, 0])
        along = step.directions @ frame[0]
        layer = CANDIDATE_CELLS[:, 0]
        assert np.all(along[layer == 1] > 0.5) and np.allclose(along[layer == 0], 0)
        assert np.allclose(np.linalg.norm(step.candidates - _state().position, axis=1), 2.0)
    vertical = grid_frame(np.array([0.0, 0.0, 1.0]), fallback=np.array([1.0, 0.0, 0.0]))
    assert np.allclose(vertical @ vertical.T, np.eye(3))


def test_seventeen_candidates_no_backward_step() -> None:
    assert CANDIDATE_COUNT == 17
    assert len({tuple(c) for c in CANDIDATE_CELLS}) == 17
    assert np.all(CANDIDATE_CELLS[:, 0] >= 0) and (0, 0, 0) not in {
        tuple(c) for c in CANDIDATE_CELLS
    }


# --- occupancy --------------------------------------------------------------------------------


def test_occupancy_uses_the_predicted_position_not_the_current_one() -> None:
    st = _state()
    # Now 10 units north of the step's end, but at 10 units/s it crosses it at t = 1.
    incoming = _one((52.0, 60.0, 50.0), velocity=(0.0, -10.0, 0.0), radius=1.0)
    step = binn_step(st, incoming, PARAMS, target=_east(st, 30.0))
    assert step.occupied[0]
    # Now on the step's end, but gone before the UAV gets there.
    leaving = _one((52.0, 50.0, 50.0), velocity=(0.0, 20.0, 0.0), radius=0.2)
    step = binn_step(st, leaving, PARAMS, target=_east(st, 30.0))
    assert not step.occupied[0]


def test_reference_neurons_inhibit_candidates_heading_into_later_conflict() -> None:
    st = _state()
    # Far ahead and approaching head-on: no step is occupied, but the forward continuation is.
    ahead = _one((75.0, 50.0, 50.0), velocity=(-2.0, 0.0, 0.0), radius=3.0)
    step = binn_step(st, ahead, PARAMS, target=_east(st, 40.0))
    assert not step.occupied.any()
    assert step.reference_inputs[0] < -PARAMS.E
    assert step.chosen != 0
    assert step.activities[0] < step.activities[step.chosen]


def test_terrain_threats_and_walls_block_cells() -> None:
    terrain = Terrain.peaks(0.0, [Peak(60.0, 50.0, 0.0, 5.0, 5.0)])
    world = StaticWorld(
        terrain, 5.0, (Threat((53.0, 50.0, 0.0), 6.5),), Space((100.0, 100.0, 100.0))
    )
    low = _state(position=(48.0, 50.0, 5.5))
    step = low_step = binn_step(low, Obstacles.none(), PARAMS, target=_east(low, 20.0), world=world)
    down = step.candidates[:, 2] < 5.0
    assert down.any() and np.all(step.occupied[down])
    inside_threat = (
        np.linalg.norm(step.candidates - [53.0, 50.0, 0.0], axis=1) <= 6.5 + PARAMS.threat_margin
    )
    assert inside_threat.any() and np.all(step.occupied[inside_threat])
    assert not step.occupied[step.chosen]
    corner = _state(position=(99.0, 99.0, 99.0), velocity=(1.0, 1.0, 1.0))
    step = binn_step(corner, Obstacles.none(), PARAMS, target=[50.0, 50.0, 50.0], world=world)
    outside = np.any((step.candidates < 0) | (step.candidates > 100), axis=1)
    assert outside.any() and np.all(step.occupied[outside])
    # The same world given piecewise gives the same step.
    again = binn_step(
        low,
        Obstacles.none(),
        PARAMS,
        target=_east(low, 20.0),
        terrain=terrain,
        min_clearance=5.0,
        threats=world.threats,
        space=world.space,
    )
    assert again.chosen == low_step.chosen
    assert np.array_equal(again.occupied, low_step.occupied)


def test_the_way_back_to_the_path_is_not_judged_by_its_straight_continuation() -> None:
    # Above the path, the target ahead and below: heading for it descends at 45 degrees, and
    # carried straight on that would soon break the 5-unit clearance; the way to the target
    # does not, so the step still heads for it (else the UAV would fly parallel to its path).
    world = StaticWorld(Terrain.peaks(0.0, []), 5.0, (), Space((100.0, 100.0, 100.0)))
    st = _state(position=(50.0, 50.0, 7.5))
    target = st.position + np.array([4.0, 0.0, -2.0])
    step = binn_step(st, Obstacles.none(), PARAMS, target=target, world=world)
    aim = step.directions @ ((target - st.position) / np.linalg.norm(target - st.position))
    assert step.chosen == int(np.argmax(aim))
    assert step.directions[step.chosen][2] < 0
    assert step.reference_inputs[step.chosen] == 2 * PARAMS.E


def test_target_way_judges_the_target_candidate_on_the_way_to_the_target() -> None:
    # The target lies 17 degrees left of straight ahead, so the target candidate is straight
    # ahead; an obstacle sits beyond the target on the way there and on (its reach 2 + 1.5 =
    # 3.5 units), 4.5 units off the straight continuation: clear of the straight line by 1
    # unit, right in the way of the flight to the target.
    st = _state()
    target = st.position + np.array([5.0, 1.5, 0.0])
    ob = _one(st.position + np.array([11.0, 4.5, 0.0]), radius=2.0)
    straight = binn_step(st, ob, PARAMS, target=target)
    way = binn_step(st, ob, BinnParams(target_way=True), target=target)
    assert straight.reference_inputs[0] == 2 * PARAMS.E  # candidate 0 is the target one
    assert way.reference_inputs[0] < -PARAMS.E  # the way in, held well inside the reach
    assert np.array_equal(
        np.delete(way.reference_inputs, 0), np.delete(straight.reference_inputs, 0)
    )
    assert way.activities[0] < straight.activities[0]
    # Nothing in the way: both judge the target candidate alike.
    free = binn_step(st, Obstacles.none(), BinnParams(target_way=True), target=target)
    assert free.chosen == 0 and free.reference_inputs[0] == 2 * PARAMS.E


def _diving_case(y0: float):
    """A UAV 3.5 units above its rejoin point 5 units ahead; the route goes on level from
    there; a sphere (radius 8, centre 13 units up, reach down to 3.5) crosses northwards
    7 units beyond the target. Flat ground at 0.5 with a 5-unit clearance, a 20-unit ceiling:
    neither under nor over it is a way, and the straight continuation past the lower target
    dives into the ground, under the sphere."""
    st = UavState(np.array([40.0, 50.0, 9.5]), np.array([2.55, 0.0, 0.0]), 2.55)
    target = np.array([45.0, 50.0, 6.0])
    onward = np.array([[80.0, 50.0, 6.0]])
    world = StaticWorld(
        terrain=Terrain.peaks(0.5, []), min_clearance=5.0, space=Space((150.0, 100.0, 20.0))
    )
    ob = _one((52.0, y0, 13.0), velocity=(0.0, 3.0, 0.0), radius=8.0)
    return st, target, onward, world, ob


@pytest.mark.parametrize("y0", [20.0, 30.0])
def test_target_way_follows_the_route_beyond_the_target(y0: float) -> None:
    st, target, onward, world, ob = _diving_case(y0)
    params = BinnParams(target_way=True)
    straight = binn_step(st, ob, params, target=target, world=world)
    routed = binn_step(st, ob, params, target=target, world=world, onward=onward, onward_speed=1.7)
    t = int((straight.directions @ (target - st.position)).argmax())
    assert straight.gaps[t] > 0  # the step itself is free
    assert straight.reference_inputs[t] == 2 * params.E  # straight on dives under the sphere
    assert straight.chosen == t
    assert routed.reference_inputs[t] < -0.4 * params.E  # level along the route runs into it
    assert routed.chosen != t
    # Only the target candidate's reference neuron is judged differently.
    assert np.array_equal(
        np.delete(routed.reference_inputs, t), np.delete(straight.reference_inputs, t)
    )


def _levelled_reference(
    st: UavState, direction: np.ndarray, ob: Obstacles, low: float, high: float, params: BinnParams
) -> float:
    """The reference input of a candidate by brute force: its flight sampled every 5 ms over
    the reference window with the height clipped into [low, high], against the sphere."""
    period = params.period_s
    end = 2 * period + params.reference_horizon_s
    t = np.arange(period, end + 1e-9, 0.005)
    way = st.position + np.outer(t, direction * st.speed)
    way[:, 2] = np.clip(way[:, 2], low, high)
    centre = ob.positions[0] + np.outer(t, ob.velocities[0])
    dist = np.linalg.norm(way - centre, axis=1)
    reach = ob.radii[0] + params.safety_margin
    if dist.min() >= reach:
        return 0.0
    depth = min((reach - dist.min()) / params.depth_scale, 1.0)
    entry = t[np.argmax(dist < reach)]
    factor = params.reference_floor + (1 - params.reference_floor) * (end - entry) / (end - period)
    return -2 * params.E * depth * factor


@pytest.mark.parametrize("y0", [20.0, 30.0])
def test_a_continuation_levels_off_above_the_ground_instead_of_passing_under(y0: float) -> None:
    # The sphere reaches down to 3.5, the floor (ground 0.5 + clearance 5) is at 5.5 and the
    # ceiling at 20 under its top (22.5): there is no way under or over it. Straight
    # continuations that dive through the ground (or climb through the ceiling) can pass it
    # and look free; levelled at the band they are judged as flown.
    st, target, _, world, ob = _diving_case(y0)
    straight = binn_step(st, ob, PARAMS, target=target, world=world)
    params = BinnParams(level_continuations=True)
    level = binn_step(st, ob, params, target=target, world=world)
    t = int((straight.directions @ (target - st.position)).argmax())
    expected = np.array(
        [_levelled_reference(st, d, ob, 5.5, 20.0, params) for d in straight.directions]
    )
    # As before, a continuation that breaks the band at 2 T or 3 T is occupied by the ground
    # (or the ceiling) from then on.
    for n, d in enumerate(straight.directions):
        z = st.position[2] + d[2] * st.speed * np.array([2.0, 3.0])
        broken = (z < 5.5) | (z > 20.0)
        if broken.any() and n != t:
            first = 2.0 + float(np.argmax(broken))
            factor = params.reference_floor + (1 - params.reference_floor) * (12 - first) / 11
            expected[n] = min(expected[n], -2 * params.E * factor)
    expected[t] = 2 * params.E if expected[t] == 0 else expected[t]  # the target candidate
    assert level.reference_inputs == pytest.approx(expected, abs=0.02 * params.E)
    fooled = (straight.reference_inputs > -0.1 * params.E) & (expected < -0.4 * params.E)
    assert fooled.any()  # straight on, these passed under (or over) the sphere as if free
    assert np.array_equal(level.gaps, straight.gaps)  # the step itself is not changed


def test_continuations_inside_the_band_are_the_straight_ones() -> None:
    # Far from the ground and the ceiling nothing levels off: the same bits, whatever the
    # obstacle.
    st = _state(position=(50.0, 50.0, 100.0))
    world = StaticWorld(terrain=Terrain.peaks(0.0, []), min_clearance=1.0,
                        space=Space((200.0, 200.0, 200.0)))  # fmt: skip
    level_params = BinnParams(level_continuations=True)
    judged = []
    for offset in ([11.0, 4.5, 0.0], [9.0, 2.0, 1.0], [14.0, 3.0, -2.0]):
        ob = _one(st.position + np.array(offset), velocity=(0.0, -0.5, 0.0), radius=2.0)
        target = _east(st, 5.0)
        straight = binn_step(st, ob, PARAMS, target=target, world=world)
        level = binn_step(st, ob, level_params, target=target, world=world)
        assert np.array_equal(level.reference_inputs, straight.reference_inputs)
        assert level.chosen == straight.chosen
        judged.append(straight.reference_inputs.min())
    assert min(judged) < -0.5 * PARAMS.E  # conflicts were judged, not only free ways


def test_level_continuations_must_be_a_bool() -> None:
    with pytest.raises(ValueError, match="level_continuations"):
        BinnParams(level_continuations=1)


def test_an_onward_path_straight_on_is_the_straight_way() -> None:
    # The route beyond the target continuing the way at the same speed is the straight
    # continuation: the same severity, whatever the obstacle.
    st = _state()
    target = st.position + np.array([5.0, 1.5, 0.0])
    params = BinnParams(target_way=True)
    judged = []
    for offset in ([11.0, 4.5, 0.0], [9.0, 2.0, 1.0], [14.0, 3.0, -2.0]):
        ob = _one(st.position + np.array(offset), velocity=(0.0, -0.5, 0.0), radius=2.0)
        straight = binn_step(st, ob, params, target=target)
        # The UAV flies from the target candidate's cell towards the target, not from its
        # position: continue that leg's own direction.
        cell = straight.candidates[0]
        leg = (target - cell) / np.linalg.norm(target - cell)
        routed = binn_step(st, ob, params, target=target, onward=[target + 40.0 * leg])
        assert routed.reference_inputs == pytest.approx(straight.reference_inputs, abs=1e-9)
        judged.append(straight.reference_inputs[0])
    assert min(judged) < -0.5 * params.E  # conflicts were judged, not only free ways


@pytest.mark.parametrize(
    ("onward", "speed", "match"),
    [
        (np.zeros((2, 2)), None, "onward must be"),
        (np.array([[1.0, np.nan, 0.0]]), None, "onward must be"),
        (np.zeros((1, 3)), 0.0, "onward_speed"),
        (np.zeros((1, 3)), -1.0, "onward_speed"),
    ],
)
def test_a_bad_onward_path_is_refused(onward, speed, match) -> None:
    st = _state()
    with pytest.raises(ValueError, match=match):
        binn_step(
            st,
            Obstacles.none(),
            BinnParams(target_way=True),
            target=_east(st, 5.0),
            onward=onward,
            onward_speed=speed,
        )


def test_all_blocked_takes_the_least_bad_step() -> None:
    st = _state()
    # The UAV is inside a sphere centred 1 unit behind it, which drifts north.
    ob = _one((49.0, 50.0, 50.0), velocity=(0.0, 1.0, 0.0), radius=5.0)
    step = binn_step(st, ob, PARAMS, target=_east(st, 10.0))
    assert step.blocked and step.occupied.all()
    # Independently: fly each candidate straight for two periods and keep the one that stays
    # farthest from the sphere's surface at its worst moment.
    t = np.linspace(0.0, 2.0 * PARAMS.period_s, 2001)[:, None, None]
    uav = st.position + step.directions[None] * st.speed * t
    sphere = ob.positions[0] + ob.velocities[0] * t
    worst = (np.linalg.norm(uav - sphere, axis=-1) - 5.0).min(axis=0)
    assert step.chosen == int(np.argmax(worst))
    assert step.directions[step.chosen] @ [1.0, 0.0, 0.0] > 0.5  # away from the centre


def test_all_blocked_ties_go_to_the_step_that_moves_apart_with_escape_ties() -> None:
    # Two vehicles of a fleet side by side, 3 units apart, both climbing at the UAV's speed:
    # the other one (radius 2, reach 3.5) is inside the reach from the start, so every step is
    # blocked, and every step that does not approach it keeps the start's 1-unit distance to
    # its surface as its worst moment: a tie.
    climb = np.array([0.0, 0.0, 2.0])
    st = _state(position=(50.0, 50.0, 50.0), velocity=climb)
    other = _one((53.0, 50.0, 50.0), velocity=climb, radius=2.0)
    north = _east(st, 0.0) + np.array([0.0, 20.0, 0.0])
    t = np.linspace(0.0, 2.0 * PARAMS.period_s, 2001)[:, None, None]

    def flown(step):
        uav = st.position + step.directions[None] * st.speed * t
        sphere = other.positions[0] + other.velocities[0] * t
        return np.linalg.norm(uav - sphere, axis=-1) - 2.0  # (time, candidate)

    plain = binn_step(st, other, PARAMS, target=north)
    assert plain.blocked
    # Without the tie-break: straight ahead, up beside the other one, 1 unit from it at the end.
    assert plain.directions[plain.chosen] @ [0.0, 0.0, 1.0] > 0.99
    assert flown(plain)[-1, plain.chosen] == pytest.approx(1.0, abs=1e-6)

    params = BinnParams(escape_ties=True)
    ties = binn_step(st, other, params, target=north)
    assert ties.blocked
    worst, end = flown(ties).min(axis=0), flown(ties)[-1]
    tied = worst >= worst.max() - 1e-6
    assert tied.sum() > 1 and tied[ties.chosen]  # still among the least bad ones
    assert ties.chosen == int(np.argmax(np.where(tied, end, -np.inf)))  # and the farthest at 2T
    assert end[ties.chosen] > 1.0 + st.speed  # more than one step farther apart
    assert ties.directions[ties.chosen] @ [-1.0, 0.0, 0.0] > 0.5  # away from the other one


def test_all_blocked_drops_the_margins_but_never_the_ground() -> None:
    # Flat ground at 0, minimum clearance 5, the UAV at 5.5 under a sphere reaching down to 6:
    # every step is inside the obstacle's reach (radius + margin) or below the clearance, so
    # all are blocked; the least bad one ducks under the sphere, above the emergency clearance.
    world = StaticWorld(Terrain.peaks(0.0, []), 5.0, (), Space((100.0, 100.0, 100.0)))
    st = _state(position=(50.0, 50.0, 5.5))
    ob = _one((51.0, 50.0, 12.5), radius=6.5)
    step = binn_step(st, ob, PARAMS, target=_east(st, 20.0), world=world)
    assert step.blocked
    chosen = step.candidates[step.chosen]
    assert chosen[2] < st.position[2]
    assert chosen[2] >= PARAMS.emergency_clearance
    distance = np.linalg.norm(step.candidates - ob.positions[0], axis=1) - 6.5
    assert distance[step.chosen] > 0


# --- when to plan locally ---------------------------------------------------------------------


def test_threat_needs_sight_and_a_close_predicted_approach() -> None:
    pos, vel = np.array([0.0, 0.0, 0.0]), EAST
    head_on = _one((30.0, 1.0, 0.0), velocity=(-3.0, 0.0, 0.0))
    assert threatening(pos, vel, head_on, PARAMS)
    far = _one((PARAMS.sensor_range + 10.0, 0.0, 0.0), velocity=(-3.0, 0.0, 0.0))
    assert not threatening(pos, vel, far, PARAMS)
    wide = _one((30.0, 15.0, 0.0), velocity=(-3.0, 0.0, 0.0))
    assert not threatening(pos, vel, wide, PARAMS)
    behind_leaving = _one((-6.0, 0.0, 0.0), velocity=(-3.0, 0.0, 0.0))
    assert not threatening(pos, vel, behind_leaving, PARAMS)
    mask = threat_mask(
        pos,
        vel,
        Obstacles(
            np.vstack([head_on.positions, wide.positions]),
            np.vstack([head_on.velocities, wide.velocities]),
            np.array([3.0, 3.0]),
        ),
        PARAMS,
    )
    assert mask.tolist() == [True, False]


def test_threat_follows_the_planned_future_track() -> None:
    pos = np.array([0.0, 0.0, 0.0])
    # Straight ahead is clear, but the plan turns north into a parked obstacle.
    parked = _one((10.0, 12.0, 0.0), radius=3.0)
    assert not threatening(pos, EAST, parked, PARAMS)
    future = np.array([[0.0, 0, 0, 0], [5.0, 10, 0, 0], [10.0, 10, 10, 0]])
    assert threatening(pos, EAST, parked, PARAMS, future=future)


def test_params_validate_and_name_the_field() -> None:
    for field, value in [("A", 0.0), ("period_s", -1.0), ("safety_margin", -0.1), ("E", math.nan)]:
        with pytest.raises(ValueError, match=rf"BinnParams\.{field}"):
            BinnParams(**{field: value})
    with pytest.raises(ValueError, match="path_gain"):
        BinnParams(path_gain=1.0)
    with pytest.raises(ValueError, match="substeps"):
        BinnParams(substeps=0)
    with pytest.raises(ValueError, match=r"BinnParams\.target_way"):
        BinnParams(target_way=1)
    with pytest.raises(ValueError, match=r"BinnParams\.escape_ties"):
        BinnParams(escape_ties="yes")
    with pytest.raises(ValueError, match=r"UavState\.speed"):
        UavState(np.zeros(3), np.zeros(3), 0.0)
    with pytest.raises(ValueError, match="disagree in count"):
        Obstacles(np.zeros((2, 3)), np.zeros((1, 3)), np.ones(2))
