"""Behaviour of the batched flock simulator (docs/method.md, the sheep)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_scenario
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from herdflow.errors import ScenarioError
from herdflow.geometry import points_in_polygons, rotated_rectangle
from herdflow.scenario import scenario_from_dict
from herdflow.sim import SUCCESS, TIMEOUT, Coefficients, FlockSimulator, SimParams


def open_field(**kw):
    base = dict(
        name="open",
        obstacles=[],
        start={"center": [25.0, 25.0], "radius": 3.0},
        shepherd=[2.0, 2.0],
        goal={"center": [44.0, 44.0], "radius": 5.0},
    )
    base.update(kw)
    return make_scenario(**base)


# ---------------------------------------------------------------------------------------
# random maps for the property tests: rectangles scattered around the start disc


@st.composite
def cluttered_maps(draw):
    start = (draw(st.floats(10, 40)), draw(st.floats(10, 40)))
    obstacles = []
    for _ in range(draw(st.integers(1, 6))):
        angle = draw(st.floats(0, np.pi))
        offset = (draw(st.floats(-9, 9)), draw(st.floats(-9, 9)))
        length = draw(st.floats(2, 14))
        thickness = draw(st.floats(0.3, 3))
        center = (start[0] + offset[0], start[1] + offset[1])
        poly = rotated_rectangle(center, length, thickness, angle)
        poly = np.clip(poly, 0.0, 50.0)
        obstacles.append({"polygon": poly.round(3).tolist()})
    data = dict(
        version=1,
        name="random",
        world=[50.0, 50.0],
        obstacles=obstacles,
        start={"center": list(start), "radius": 2.0},
        goal={"center": [44.0 if start[0] < 25 else 6.0, 44.0 if start[1] < 25 else 6.0], "radius": 5.0},
    )
    try:
        return scenario_from_dict(data)
    except ScenarioError:
        assume(False)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(
    scenario=cluttered_maps(),
    seed=st.integers(0, 2**31 - 1),
    n_sheep=st.integers(1, 12),
    forces=st.lists(st.tuples(st.floats(-40, 40), st.floats(-40, 40)), min_size=3, max_size=8),
)
def test_sheep_never_enter_obstacles_nor_leave_the_world(scenario, seed, n_sheep, forces):
    sim = FlockSimulator(SimParams(shepherd_max_speed=8.0))
    state = sim.reset(
        scenario, seeds=[seed, seed + 1], n_sheep=n_sheep, coefficients=Coefficients(fear=30.0), max_steps=100_000
    )
    # Start the shepherd on a sheep (free space) so fear throws the flock at the obstacles.
    state.shepherd_position[:] = state.positions[:, 0]
    polygons = scenario.polygons
    for fx, fy in forces:
        sim.step(state, np.array([[fx, fy], [-fy, fx]]), n_steps=40)
        sheep = state.positions[state.alive]
        assert np.all((sheep >= 0.0) & (sheep <= 50.0))
        assert not points_in_polygons(sheep, polygons).any()
        assert not points_in_polygons(state.shepherd_position, polygons).any()


def test_the_same_seed_gives_identical_trajectories(fence_scenario):
    sim = FlockSimulator()
    runs = []
    for _ in range(2):
        state = sim.reset(fence_scenario, seeds=[7, 8, 9], n_sheep=7)
        trace = []
        for k in range(20):
            sim.step(state, np.full((3, 2), 5.0 * np.sin(k)), n_steps=10)
            trace.append(state.positions.copy())
        runs.append(np.stack(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = sim.reset(fence_scenario, seeds=[10], n_sheep=7)
    assert not np.array_equal(other.positions[0], sim.reset(fence_scenario, seeds=[7], n_sheep=7).positions[0])


def test_a_batch_of_episodes_equals_single_episode_runs():
    scenarios = [make_scenario(), open_field()] * 6
    seeds = list(range(100, 112))
    counts = [3, 7, 5, 10, 1, 8, 6, 2, 9, 4, 7, 7]
    coeffs = [
        Coefficients(separation=0.5 + 0.1 * k, alignment=8 + k % 5, cohesion=3 + k % 4, fear=8 + k % 5)
        for k in range(12)
    ]
    forces = np.random.default_rng(0).normal(0, 10, size=(30, 12, 2))
    sim = FlockSimulator()  # 12 episodes run on the threaded path, singles on the serial one
    batch = sim.reset(scenarios, seeds, counts, coeffs)
    for f in forces:
        sim.step(batch, f, n_steps=7)
    for e in range(12):
        single = sim.reset(scenarios[e], [seeds[e]], counts[e], [coeffs[e]])
        for f in forces:
            sim.step(single, f[e : e + 1], n_steps=7)
        np.testing.assert_array_equal(single.positions[0], batch.positions[e, : counts[e]])
        np.testing.assert_array_equal(single.shepherd_position[0], batch.shepherd_position[e])
        assert single.status[0] == batch.status[e] and single.step[0] == batch.step[e]


def test_a_flock_with_no_shepherd_gathers_and_drifts_little():
    sim = FlockSimulator()
    state = sim.reset(open_field(), seeds=range(32), n_sheep=7, max_steps=100_000)
    start_center = state.flock_center().copy()
    start_radius = state.flock_radius().copy()
    for _ in range(20):
        sim.step(state, n_steps=50)  # 50 s in all
    drift = np.linalg.norm(state.flock_center() - start_center, axis=1)
    # Cohesion pulls the sheep that see each other together (groups that started out of
    # each other's view may drift apart: the authors' sheep have no memory of the flock).
    assert np.median(state.flock_radius()) < 0.5 * np.median(start_radius)
    assert np.median(drift) < 10.0  # metres in 50 s, vs 125 m at full speed


def test_a_shepherd_approaching_from_one_side_moves_the_flock_away():
    sim = FlockSimulator()
    scenario = open_field(shepherd=[15.0, 25.0])
    state = sim.reset(scenario, seeds=range(8), n_sheep=7)
    before = state.flock_center().copy()
    for _ in range(300):
        # Hold station 4 m on the flock's -x side, as a driving shepherd does.
        target = state.flock_center() - np.array([4.0, 0.0])
        toward = target - state.shepherd_position
        distance = np.linalg.norm(toward, axis=1, keepdims=True)
        sim.step(state, np.where(distance > 0.5, 15.0 * toward / np.maximum(distance, 1e-9), 0.0))
    moved = state.flock_center() - before
    assert np.all(moved[:, 0] > 0.5)  # pushed along +x, away from the shepherd
    assert np.median(moved[:, 0]) > 5.0
    assert np.median(np.abs(moved[:, 1])) < np.median(moved[:, 0])


def test_success_is_every_sheep_in_the_goal_and_time_out_ends_the_episode():
    sim = FlockSimulator()
    inside = open_field(start={"center": [44.0, 44.0], "radius": 1.0})
    state = sim.reset(inside, seeds=[1], n_sheep=5)
    sim.step(state)
    assert state.status[0] == SUCCESS and state.completion_step[0] == 1
    away = open_field()
    state = sim.reset(away, seeds=[1], n_sheep=5, max_steps=25)
    sim.step(state, n_steps=100)
    assert state.status[0] == TIMEOUT and state.step[0] == 25
    frozen = state.positions.copy()
    sim.step(state, n_steps=10)  # finished episodes no longer move
    np.testing.assert_array_equal(frozen, state.positions)


def test_padding_slots_never_move_and_never_influence_the_flock():
    sim = FlockSimulator()
    state = sim.reset(open_field(), seeds=[3, 4], n_sheep=[2, 9])
    pad = state.positions[0, 2:].copy()
    sim.step(state, n_steps=100)
    np.testing.assert_array_equal(state.positions[0, 2:], pad)
    alone = sim.reset(open_field(), seeds=[3], n_sheep=2)
    sim.step(alone, n_steps=100)
    np.testing.assert_array_equal(alone.positions[0], state.positions[0, :2])


def test_sheep_never_move_faster_than_the_speed_cap():
    sim = FlockSimulator()
    state = sim.reset(open_field(shepherd=[24.0, 24.0]), seeds=range(4), n_sheep=8)
    dt = sim.params.dt
    for _ in range(50):
        before = state.positions.copy()
        sim.step(state, np.full((4, 2), 1000.0))
        # The stored velocity may exceed the cap (the authors' explicit Euler integrates the
        # uncapped one); the motion never does.
        assert np.linalg.norm(state.positions - before, axis=-1).max() <= sim.params.max_speed * dt + 1e-9
        assert np.linalg.norm(state.shepherd_velocity, axis=-1).max() <= sim.params.shepherd_max_speed + 1e-9


def test_bad_force_shapes_are_rejected(fence_scenario):
    from herdflow.errors import HerdflowError

    sim = FlockSimulator()
    state = sim.reset(fence_scenario, seeds=[1, 2], n_sheep=4)
    with pytest.raises(HerdflowError):
        sim.step(state, np.zeros((3, 2)))
    with pytest.raises(HerdflowError):
        sim.step(state, None, np.zeros((2, 5, 2)))


def test_kernel_forces_match_an_independent_numpy_implementation(fence_scenario):
    from herdflow.sim.reference import reference_forces

    params = SimParams(noise_std=0.0)
    sim = FlockSimulator(params)
    rng = np.random.default_rng(5)
    coeffs = [
        Coefficients(
            separation=rng.uniform(0.5, 1.5),
            alignment=rng.uniform(8, 12),
            cohesion=rng.uniform(3, 7),
            fear=rng.uniform(8, 12),
        )
        for _ in range(10)
    ]
    state = sim.reset([fence_scenario, make_scenario(obstacles=[])] * 5, range(10), [7, 3] * 5, coeffs)
    # Put the flocks near the fence, moving, with the shepherd close: every term is active.
    state.positions[:] = [24.0, 18.6] + rng.normal(0, 1.5, state.positions.shape)
    state.velocities[:] = rng.normal(0, 1.0, state.velocities.shape)
    state.shepherd_position[:] = [22.0, 17.0]
    expected = reference_forces(state, params)
    sim.step(state)
    kernel_forces = sim._scratch_bufs[0]
    np.testing.assert_allclose(kernel_forces, expected, rtol=1e-9, atol=1e-9)


# ---------------------------------------------------------------------------------------
# the authors' force terms, one at a time, against the numpy reference and by hand


def _two_sheep_state(sim, scenario, positions, velocities, shepherd, coefficients=None):
    state = sim.reset(scenario, seeds=[0], n_sheep=len(positions), coefficients=coefficients)
    state.positions[0] = positions
    state.velocities[0] = velocities
    state.shepherd_position[0] = shepherd
    return state


def _kernel_forces(sim, state):
    sim.step(state)
    return sim._scratch_bufs[0].copy()


def test_touching_sheep_feel_only_damping_and_a_firm_push_apart():
    from herdflow.sim.reference import reference_forces

    sim = FlockSimulator()
    p = sim.params
    gap = 1.5 * p.body_radius  # closer than two radii: in contact
    positions = np.array([[25.0, 25.0], [25.0 + gap, 25.0]])
    velocities = np.array([[0.3, 0.4], [-0.2, 0.1]])
    state = _two_sheep_state(sim, open_field(), positions, velocities, shepherd=[2.0, 2.0])
    expected_by_hand = -p.damping * velocities + max(p.contact_separation, 1.0) * np.array([[-1.0, 0.0], [1.0, 0.0]])
    reference = reference_forces(state, p)[0]
    np.testing.assert_allclose(reference, expected_by_hand, atol=1e-12)
    np.testing.assert_allclose(_kernel_forces(sim, state)[0], expected_by_hand, atol=1e-12)


def test_sheep_apart_feel_separation_alignment_and_cohesion():
    from herdflow.sim.reference import reference_forces

    sim = FlockSimulator()
    p = sim.params
    positions = np.array([[25.0, 25.0], [28.0, 25.0]])  # 3 m apart: neighbours, not touching
    velocities = np.array([[0.0, 0.5], [0.5, 0.0]])  # heading +y: no wall within the ray
    state = _two_sheep_state(sim, open_field(), positions, velocities, shepherd=[2.0, 2.0])
    c = Coefficients()
    w = 1.0 - 9.0 / p.view_range**2
    separation = -c.separation * w * np.array([1.0, 0.0])
    alignment = c.alignment * w * np.array([1.0, -1.0]) / np.sqrt(2.0)
    cohesion = c.cohesion * (9.0 / p.view_range**2) * np.array([1.0, 0.0])
    expected = -p.damping * velocities[0] + separation + alignment + cohesion  # all fit in 30 N
    np.testing.assert_allclose(reference_forces(state, p)[0, 0], expected, atol=1e-12)
    np.testing.assert_allclose(_kernel_forces(sim, state)[0, 0], expected, atol=1e-12)


def test_the_forward_ray_sees_a_wall_ahead_with_an_almost_constant_force():
    from herdflow.sim.kernel import ray_obstacle
    from herdflow.sim.reference import reference_forces

    sim = FlockSimulator()
    p = sim.params
    none = np.zeros((1, 4))
    poly = np.zeros(1, dtype=np.int64)
    for distance in (1.0, 3.0, 5.0):  # from the wall x = 0, heading straight at it
        seen, nx, ny, d = ray_obstacle(
            distance, 25.0, -1.0, 0.0, none, poly, 0, 50.0, 50.0, p.body_radius, p.view_range
        )
        assert seen and (nx, ny) == (1.0, 0.0)
        assert d == pytest.approx(distance - p.body_radius)
    # Beyond the ray's reach, or heading along the wall, nothing is seen.
    assert not ray_obstacle(7.0, 25.0, -1.0, 0.0, none, poly, 0, 50.0, 50.0, p.body_radius, p.view_range)[0]
    assert not ray_obstacle(1.0, 25.0, 0.0, 1.0, none, poly, 0, 50.0, 50.0, p.body_radius, p.view_range)[0]
    # The force: O (1 - d / r_v^2) along the wall's normal, 8-10 N for O = 10, whole
    # when nothing else competes for the budget (a lone sheep, no shepherd near).
    state = _two_sheep_state(sim, open_field(), np.array([[3.0, 25.0]]), np.array([[-1.0, 0.0]]), [45.0, 45.0])
    d = 3.0 - p.body_radius
    expected = -p.damping * np.array([-1.0, 0.0]) + 10.0 * (1.0 - d / p.view_range**2) * np.array([1.0, 0.0])
    np.testing.assert_allclose(reference_forces(state, p)[0, 0], expected, atol=1e-12)
    np.testing.assert_allclose(_kernel_forces(sim, state)[0, 0], expected, atol=1e-12)


def test_the_forward_ray_takes_the_face_of_an_obstacle_it_meets(fence_scenario):
    from herdflow.sim.reference import ray_obstacle_force

    sim = FlockSimulator()
    p = sim.params
    # The fence spans y 20-21.5: a sheep 4 m below it heading up sees its lower face.
    state = _two_sheep_state(sim, fence_scenario, np.array([[10.0, 16.0]]), np.array([[0.0, 1.0]]), [45.0, 2.0])
    heading = np.array([[[0.0, 1.0]]])
    ray = ray_obstacle_force(state, p, heading)[0, 0]
    np.testing.assert_allclose(ray, (1.0 - 4.0 / p.view_range**2) * np.array([0.0, -1.0]), atol=1e-12)
    # Heading away from it, the sheep sees nothing.
    assert not ray_obstacle_force(state, p, -heading).any()


def test_forces_fill_the_budget_in_priority_order():
    from herdflow.sim.reference import reference_forces

    sim = FlockSimulator()
    p = sim.params
    # Fear of 5 N leaves 25 N; damping takes 1 N, a 20 N obstacle force fits whole, the
    # 7.5 N of separation gets the 4 N left, and alignment and cohesion get nothing.
    coefficients = Coefficients(obstacle=20.0 / (1.0 - 2.57 / p.view_range**2), separation=10.0)
    positions = np.array([[3.0, 25.0], [3.0, 28.0]])
    velocities = np.array([[-1.0, 0.0], [0.0, 0.0]])
    shepherd = [6.0, 25.0]  # 3 m away: fear 10 (1 - 3/6) = 5 N
    state = _two_sheep_state(sim, open_field(), positions, velocities, shepherd, coefficients)
    force = reference_forces(state, p)[0, 0]
    np.testing.assert_allclose(_kernel_forces(sim, state)[0, 0], force, atol=1e-9)
    fear = np.array([-5.0, 0.0])
    damping, obstacle = np.array([1.0, 0.0]), np.array([20.0, 0.0])
    separation = np.array([0.0, -4.0])  # away from the neighbour at +y, cut to what is left
    np.testing.assert_allclose(force, fear + damping + obstacle + separation, atol=1e-9)


def test_the_start_is_a_gaussian_around_the_start_with_random_headings_at_one_metre_per_second(fence_scenario):
    sim = FlockSimulator()
    start = np.array(fence_scenario.start.center)
    state = sim.reset(fence_scenario, seeds=range(400), n_sheep=5)
    offsets = state.positions.reshape(-1, 2) - start
    std = fence_scenario.start.radius
    assert np.abs(offsets.mean(axis=0)).max() < 0.3
    # The fence 12 m above cuts nothing of a 3 m Gaussian: the spread is the start radius.
    assert offsets.std(axis=0) == pytest.approx([std, std], rel=0.1)
    speeds = np.linalg.norm(state.velocities.reshape(-1, 2), axis=1)
    np.testing.assert_allclose(speeds, sim.params.spawn_speed)
    headings = state.velocities.reshape(-1, 2) / speeds[:, None]
    assert np.linalg.norm(headings.mean(axis=0)) < 0.1  # no preferred direction
    # Every body fits where it starts.
    from herdflow.sim.kernel import free_points

    for e in range(0, 400, 37):
        seg = state.obstacles.segments[e, : state.obstacles.count[e]]
        ok = free_points(
            state.positions[e], seg, state.obstacles.polygon_of[e], len(seg), 50.0, 50.0, sim.params.body_radius
        )
        assert ok.all()


def test_a_start_next_to_a_fence_never_puts_a_sheep_behind_it():
    sim = FlockSimulator()
    # The start disc touches the fence (y 20-21.5) from below; Gaussian tails reach past it.
    scenario = make_scenario(start={"center": [15.0, 17.0], "radius": 3.0})
    state = sim.reset(scenario, seeds=range(200), n_sheep=6)
    assert np.all(state.positions[..., 1] < 20.0)
