"""The avoidance supervisor's decisions, driven by a fake clock and a simple vehicle model.

The model flies like an autopilot while the supervisor follows (straight to the next route
vertex at the cruise speed) and like a position controller (gain 1/s plus the velocity
feed-forward) towards the streamed setpoint while it avoids, so the episode's effect on the flight can be measured:
with avoidance the vehicle keeps clear of the obstacle and rejoins its route; without, the same
flight runs into it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.avoidance import AvoidanceParams, AvoidanceSupervisor, Decision, Phase
from mission.binn import Obstacles, StaticWorld, UavState, binn_step
from mission.scenario import Space, Threat
from mission.terrain import Terrain

ROUTE = np.array([[0.0, 50.0, 10.0], [40.0, 50.0, 10.0], [80.0, 50.0, 10.0], [120.0, 50.0, 10.0]])
SPEED = 1.7
RADIUS = 4.0
CROSS_X = 60.0
OBSTACLE_SPEED = 3.0
DT = 0.05
WORLD = StaticWorld(space=Space((150.0, 100.0, 30.0)))


def obstacle_at(t: float) -> Obstacles:
    """A sphere crossing the route southwards at x = 60 just when the vehicle gets there."""
    meet = CROSS_X / SPEED
    y = 50.0 + OBSTACLE_SPEED * (meet - t)
    return Obstacles(
        np.array([[CROSS_X, y, 10.0]]), np.array([[0.0, -OBSTACLE_SPEED, 0.0]]), np.array([RADIUS])
    )


def fly(
    params: AvoidanceParams,
    seconds: float = 90.0,
    *,
    obstacle_at=obstacle_at,
    route: np.ndarray = ROUTE,
    world: StaticWorld = WORLD,
):
    sup = AvoidanceSupervisor(route, params, world)
    pos = route[0].copy()
    vel = np.zeros(3)
    decisions = []
    handback_at = math.inf
    closest = math.inf
    for k in range(round(seconds / DT)):
        t = k * DT
        obstacles = obstacle_at(t)
        sup.observe(t, pos, vel)
        decision = sup.check(t, obstacles, ["obstacle 1"])
        if decision is not Decision.NONE:
            decisions.append((t, decision))
        if decision is Decision.END:
            handback_at = t + 0.3  # the mode switch takes a moment
        if sup.phase is Phase.RESUMING and t >= handback_at:
            sup.handed_back(t)
        if sup.phase in (Phase.AVOIDING, Phase.RESUMING):
            target = sup.setpoint(t)
            sup.record_setpoint(t, target)
            vel = sup.setpoint_velocity(t) + (target - pos) * 1.0
            cap = 2.5 * SPEED
            if np.linalg.norm(vel) > cap:
                vel *= cap / np.linalg.norm(vel)
        elif sup.phase is not Phase.DONE:
            to = route[sup.resume_vertex()] - pos
            vel = to / max(np.linalg.norm(to), 1e-9) * SPEED
        else:
            vel = np.zeros(3)
        pos = pos + vel * DT
        ahead = obstacle_at(t + DT)
        closest = min(closest, float(np.linalg.norm(pos - ahead.positions[0]) - ahead.radii[0]))
    return sup, decisions, closest, pos


def test_a_crossing_obstacle_is_avoided_and_the_route_rejoined() -> None:
    sup, decisions, closest, end = fly(AvoidanceParams(speed=SPEED, separation=2.0))
    assert [d for _, d in decisions][:2] == [Decision.START, Decision.END]
    start_t = decisions[0][0]
    meet = CROSS_X / SPEED
    assert start_t < meet - 3.0  # warned well before the vehicle would reach the crossing
    assert closest > 0.5  # never touched the obstacle
    episode = sup.episodes[0]
    assert episode.reason == "obstacle 1" and episode.rejoined
    assert episode.end_s is not None and episode.handback_s is not None
    assert episode.resume_vertex in (2, 3)  # resumes beyond the crossing, never backwards
    assert len(episode.steps) >= 2  # BINN ran once per period
    t = np.array([row[0] for row in episode.setpoints])
    assert np.all(np.diff(t) <= 0.05 + 1e-9)  # the stream ran at 20 Hz throughout
    assert sup.phase is Phase.DONE and np.linalg.norm(end[:2] - ROUTE[-1, :2]) < 1.5


def test_without_avoidance_the_same_flight_hits_the_obstacle() -> None:
    sup, decisions, closest, _ = fly(AvoidanceParams(speed=SPEED, separation=2.0, enabled=False))
    assert decisions == [] and sup.episodes == []
    assert sup.threats_seen >= 1 and sup.first_threat[1] == "obstacle 1"
    assert closest < 0.0


CORRIDOR_ROUTE = np.array([[0.0, 4.0, 10.0], [100.0, 4.0, 10.0], [200.0, 4.0, 10.0]])
CORRIDOR = StaticWorld(
    terrain=Terrain.peaks(0.0, []), min_clearance=5.0, space=Space((250.0, 8.0, 14.0))
)
"""A corridor 8 units wide and 14 high over flat ground with a 5-unit clearance: an obstacle of
radius 4 flying down it at 10 units up (reach 5.5 with the safety margin) leaves no way
past it -- beside, over or under."""


def overtaking_obstacle(t: float) -> Obstacles:
    """A sphere 14 units behind the start, flying down the corridor at 3 units/s."""
    x = -14.0 + OBSTACLE_SPEED * t
    return Obstacles(
        np.array([[x, 4.0, 10.0]]), np.array([[OBSTACLE_SPEED, 0.0, 0.0]]), np.array([RADIUS])
    )


@pytest.mark.parametrize(("factor", "outruns"), [(None, True), (1.5, False)])
def test_an_obstacle_overtaking_along_the_route_is_outrun(factor, outruns: bool) -> None:
    # The default outrun speed (2 x 1.7 = 3.4 units/s) outruns the paper's obstacles
    # (3 units/s) where nothing else is free; the 1.5x steps (2.55 units/s) are caught.
    extra = {} if factor is None else {"outrun_speed_factor": factor}
    params = AvoidanceParams(speed=SPEED, separation=2.0, **extra)
    _, decisions, closest, end = fly(
        params, 40.0, obstacle_at=overtaking_obstacle, route=CORRIDOR_ROUTE, world=CORRIDOR
    )
    assert decisions and decisions[0][1] is Decision.START  # it saw the obstacle coming
    if outruns:
        assert closest > 0.5 and end[0] > 100.0  # kept ahead all the way, well past x = 100
    else:
        assert closest < 0.0


def test_the_local_steps_speed_up_only_to_outrun_a_faster_threat_and_slow_at_the_goal() -> None:
    sup = AvoidanceSupervisor(ROUTE, AvoidanceParams(speed=SPEED, separation=2.0), WORLD)
    positions = np.array([[60.0, 50.0, 10.0], [70.0, 50.0, 10.0]])
    radii = np.array([RADIUS, 2.0])
    fast = Obstacles(positions, np.array([[-3.0, 0, 0], [0.0, 0, 0]]), radii)
    fleet = Obstacles(positions, np.array([[-1.7, 0, 0], [-2.5, 0, 0]]), radii)
    both, first, none = np.array([True, True]), np.array([False, True]), np.zeros(2, bool)
    assert sup.local_speed(fast, both) == pytest.approx(2.0 * SPEED)  # 3 units/s > 2.55
    assert sup.local_speed(fast, first) == pytest.approx(1.5 * SPEED)  # the fast one is past
    assert sup.local_speed(fleet, both) == pytest.approx(1.5 * SPEED)  # vehicles of the fleet
    assert sup.local_speed(fast, none) == pytest.approx(1.5 * SPEED)
    slow = AvoidanceSupervisor(
        ROUTE, AvoidanceParams(speed=SPEED, separation=2.0, avoid_speed_factor=2.5), WORLD
    )
    assert slow.local_speed(fast, both) == pytest.approx(2.5 * SPEED)  # never below the base
    # Within three cruise steps (5.1 units) of the goal (120, 50, 10): the cruise speed, unless
    # outrunning.
    sup.observe(0.0, ROUTE[0], np.zeros(3))
    for x, expected in ((114.8, 1.5), (115.0, 1.0), (119.0, 1.0)):
        sup.observe(1.0, np.array([x, 50.0, 10.0]), np.zeros(3))
        assert sup.local_speed(fleet, both) == pytest.approx(expected * SPEED)
    assert sup.local_speed(fast, both) == pytest.approx(2.0 * SPEED)
    never = AvoidanceSupervisor(
        ROUTE, AvoidanceParams(speed=SPEED, separation=2.0, goal_approach_cells=0.0), WORLD
    )
    never.observe(1.0, np.array([119.0, 50.0, 10.0]), np.zeros(3))
    assert never.local_speed(fleet, both) == pytest.approx(1.5 * SPEED)


@pytest.mark.parametrize("lead", [0.0, 1.0])
def test_the_setpoint_moves_along_the_binn_step(lead: float) -> None:
    params = AvoidanceParams(speed=SPEED, separation=2.0, setpoint_lead_s=lead)
    sup = AvoidanceSupervisor(ROUTE, params, WORLD)
    pos = np.array([50.0, 50.0, 10.0])
    sup.observe(0.0, ROUTE[0], np.zeros(3))  # at the start: following
    sup.observe(10.0, pos, np.array([SPEED, 0.0, 0.0]))
    near = Obstacles(
        np.array([[56.0, 54.0, 10.0]]), np.array([[0.0, -3.0, 0.0]]), np.array([RADIUS])
    )
    assert sup.check(10.0, near, ["o"]) is Decision.START
    first = sup.setpoint(10.0)
    # Local steps fly faster than the cruise: here at the outrun speed, the obstacle (3 units/s)
    # being faster than the 1.5x steps.
    dash = SPEED * params.outrun_speed_factor
    assert np.linalg.norm(first - pos) == pytest.approx(dash * lead)  # a lead ahead, if any
    velocity = sup.setpoint_velocity(10.0)
    assert np.linalg.norm(velocity) == pytest.approx(dash)  # the step's feed-forward
    later = sup.setpoint(10.5)
    assert np.allclose(later - first, velocity * 0.5)
    assert sup.next_update_s == pytest.approx(11.0)
    assert sup.check(10.5, near, ["o"]) is Decision.NONE  # the next BINN update is not due


def test_planned_track_goes_straight_to_the_next_vertex_from_off_the_route() -> None:
    sup = AvoidanceSupervisor(ROUTE, AvoidanceParams(speed=2.0, separation=2.0))
    sup.observe(0.0, ROUTE[0], np.zeros(3))
    sup.observe(1.0, np.array([30.0, 52.0, 10.0]), np.zeros(3))
    sup.check(1.0, Obstacles.none(), [])
    track = sup.planned_track(12.0)
    assert np.allclose(track[0], [0.0, 30.0, 52.0, 10.0])
    assert np.allclose(track[1, 1:], ROUTE[1])
    assert track[1, 0] == pytest.approx(np.hypot(10.0, 2.0) / 2.0)
    assert track[-1, 0] == pytest.approx(12.0)  # cut at the horizon


def test_the_step_judges_the_way_on_along_the_route_beyond_the_rejoin_point() -> None:
    # The route turns south at x = 45, just past the rejoin point; a sphere sits on the leg
    # after the turn. Straight on past the rejoin point is clear, so judged that way the
    # target candidate (straight ahead to the corner) wins; the route on from the rejoin point
    # (what the autopilot will fly) runs into the sphere, and the step keeps away instead.
    route = np.array([[0.0, 50.0, 10.0], [45.0, 50.0, 10.0], [45.0, 0.0, 10.0]])
    world = StaticWorld(space=Space((150.0, 100.0, 30.0)))
    params = AvoidanceParams(speed=1.7, separation=2.0)
    sup = AvoidanceSupervisor(route, params, world)
    velocity = np.array([1.7, 0.0, 0.0])
    for k in range(23):
        sup.observe(float(k), np.array([1.7 * k, 50.0, 10.0]), velocity)
        assert sup.check(float(k), Obstacles.none(), []) is Decision.NONE
    position = np.array([38.0, 50.0, 10.0])
    sup.observe(22.4, position, velocity)
    sphere = Obstacles(np.array([[45.0, 38.0, 10.0]]), np.zeros((1, 3)), np.array([3.0]))
    assert sup.check(22.4, sphere, ["o"]) is Decision.START
    taken = np.array(sup.episodes[0].steps[0][4:7])
    s_target = sup.progress + params.rejoin_lookahead_cells * params.step
    _, path_points = sup.route.between(sup.progress, s_target)
    state = UavState(position, velocity, params.speed * params.avoid_speed_factor)
    target = sup.route.at(s_target)
    assert np.allclose(target, [43.1, 50.0, 10.0])
    common = dict(target=target, path_points=path_points, world=world)
    straight = binn_step(state, sphere, params.binn, **common)
    routed = binn_step(
        state, sphere, params.binn, **common, onward=route[1:], onward_speed=params.speed
    )
    assert straight.chosen == 0 and np.allclose(straight.next_position, [40.55, 50.0, 10.0])
    assert routed.reference_inputs[0] < -params.binn.E
    assert np.allclose(taken, routed.next_position)
    assert taken[1] > 50.0  # away from the sphere's side


def test_rejoining_waits_until_the_leg_to_the_vertex_misses_the_threat_zones() -> None:
    world = StaticWorld(threats=(Threat((35.0, 47.0, 0.0), 9.0),))
    sup = AvoidanceSupervisor(ROUTE, AvoidanceParams(speed=2.0, separation=2.0), world)
    sup.observe(0.0, ROUTE[0], np.zeros(3))
    sup.observe(1.0, np.array([25.0, 46.0, 4.0]), np.zeros(3))
    sup.check(1.0, Obstacles.none(), [])
    assert not sup.rejoin_leg_clear()  # straight to (40, 50, 10) cuts the hemisphere
    sup.observe(2.0, np.array([25.0, 52.0, 10.0]), np.zeros(3))
    assert sup.rejoin_leg_clear()


def test_the_supervisor_waits_for_the_take_off_and_stops_at_the_goal() -> None:
    sup = AvoidanceSupervisor(ROUTE, AvoidanceParams(speed=SPEED, separation=2.0))
    sup.observe(0.0, ROUTE[0] - [0, 0, 5.0], np.zeros(3))  # still climbing
    assert sup.phase is Phase.WAITING
    assert sup.check(0.0, obstacle_at(CROSS_X / SPEED), ["o"]) is Decision.NONE
    sup.observe(1.0, ROUTE[0], np.zeros(3))
    assert sup.phase is Phase.FOLLOW
    for x in np.linspace(0.0, 119.5, 400):
        sup.observe(2.0, np.array([x, 50.0, 10.0]), np.zeros(3))
        sup.check(2.0, Obstacles.none(), [])
    assert sup.phase is Phase.DONE


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("speed", 0.0),
        ("setpoint_rate_hz", 10.0),
        ("setpoint_lead_s", -1.0),
        ("max_episode_s", math.inf),
    ],
)
def test_bad_params_name_the_field(field: str, value: float) -> None:
    kwargs = {"speed": 1.0, "separation": 2.0, field: value}
    with pytest.raises(ValueError, match=field):
        AvoidanceParams(**kwargs)


BENT_ROUTE = np.array(
    [[10.0, 50.0, 10.0], [40.0, 50.0, 10.0], [80.0, 90.0, 10.0], [120.0, 90.0, 10.0]]
)
"""East to vertex 1 at (40, 50, 10), then north-east."""


def _avoiding_near_vertex_1(world: StaticWorld) -> AvoidanceSupervisor:
    """A supervisor that started an episode on BENT_ROUTE at x = 30.6 (a sphere ahead)."""
    sup = AvoidanceSupervisor(BENT_ROUTE, AvoidanceParams(speed=SPEED, separation=2.0), world)
    velocity = np.array([SPEED, 0.0, 0.0])
    for t in range(13):
        sup.observe(float(t), np.array([10.0 + SPEED * t, 50.0, 10.0]), velocity)
        sup.check(float(t), Obstacles.none(), [])
    sup.observe(13.0, np.array([30.6, 50.0, 10.0]), velocity)
    sphere = Obstacles(np.array([[36.0, 50.0, 10.0]]), np.zeros((1, 3)), np.array([2.0]))
    assert sup.check(13.0, sphere, ["o"]) is Decision.START
    return sup


@pytest.mark.parametrize(
    ("threats", "vertex"),
    [((), 2), ((Threat((45.0, 66.0, 0.0), 11.5),), 1)],
    ids=["skips the vertex it is abreast of", "not across a threat zone"],
)
def test_the_hand_back_skips_a_vertex_the_vehicle_is_abreast_of(threats, vertex: int) -> None:
    # The episode ends beside vertex 1, 1.8 units to the north and 1 below: sent there, an
    # autopilot would turn back to it (or stop over it to make up the height) in the way of
    # whoever follows. It is handed back at the next vertex unless the straight leg there cuts
    # a threat zone that the route itself misses (the zone at (45, 66): -0.56 and +0.92 units).
    world = StaticWorld(threats=threats, space=Space((150.0, 100.0, 30.0)))
    sup = _avoiding_near_vertex_1(world)
    sup.observe(16.0, np.array([39.0, 51.8, 9.0]), np.array([SPEED, 0.0, 0.0]))
    assert sup.handback_vertex() == vertex
    assert np.allclose(sup.planned_track(60.0)[1, 1:], BENT_ROUTE[vertex])
    assert sup.check(16.0, Obstacles.none(), []) is Decision.END
    assert sup.episodes[0].resume_vertex == vertex and sup.resume_vertex() == vertex
    # Far from any vertex nothing is skipped.
    sup = _avoiding_near_vertex_1(world)
    sup.observe(15.0, np.array([34.0, 51.0, 10.0]), np.array([SPEED, 0.0, 0.0]))
    assert sup.handback_vertex() == 1
