"""Rule-based shepherds (docs/method.md): Strömbom, the roadmap, the simple and complex rules."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import make_scenario

from herdflow.evaluate import run_rollout
from herdflow.geometry import points_in_polygons, polygon_edges, segments_intersect
from herdflow.loader import dataclass_from_section, load_params
from herdflow.scenario.layouts import lattice, pachinko, perturbed_three_layer, three_layer
from herdflow.shepherds import ComplexRule, Roadmap, ShepherdsParams, SimpleRule, Strombom, make_shepherd
from herdflow.shepherds.base import Shepherd, pull_towards
from herdflow.shepherds.roadmap import RoadmapBatch
from herdflow.sim import Coefficients, FlockSimulator, SimParams

PARAMS_FILE = Path(__file__).resolve().parents[1] / "params.yaml"
# The shipped (calibrated) physics: the rules are tested as `herdflow rollout` runs them.
SIM = dataclass_from_section(SimParams, load_params(PARAMS_FILE)["sim"], "params.yaml", "sim")


def _open_field():
    return make_scenario(
        name="open-field",
        obstacles=[],
        start={"center": [15.0, 15.0], "radius": 4.0},
        goal={"center": [38.0, 38.0], "radius": 5.0},
    )


def _own_maps():
    """Maps nobody tuned the rules on: a zig-zag of fences, a box with a door, scattered posts."""
    zigzag = make_scenario(
        name="zigzag",
        obstacles=[
            {"polygon": [[0.0, 14.0], [38.0, 14.0], [38.0, 15.5], [0.0, 15.5]]},
            {"polygon": [[12.0, 30.0], [50.0, 30.0], [50.0, 31.5], [12.0, 31.5]]},
        ],
        start={"center": [10.0, 6.0], "radius": 3.0},
        goal={"center": [8.0, 42.0], "radius": 5.0},
    )
    door = make_scenario(
        name="door",
        obstacles=[
            {"polygon": [[15.0, 30.0], [22.0, 30.0], [22.0, 31.5], [15.0, 31.5]]},
            {"polygon": [[30.0, 30.0], [37.0, 30.0], [37.0, 31.5], [30.0, 31.5]]},
            {"polygon": [[15.0, 31.5], [16.5, 31.5], [16.5, 45.0], [15.0, 45.0]]},
            {"polygon": [[35.5, 31.5], [37.0, 31.5], [37.0, 45.0], [35.5, 45.0]]},
        ],
        start={"center": [26.0, 8.0], "radius": 3.0},
        goal={"center": [26.0, 39.0], "radius": 4.0},
    )
    posts = make_scenario(
        name="posts",
        obstacles=[
            {"polygon": [[x, y], [x + 3.0, y], [x + 3.0, y + 3.0], [x, y + 3.0]]}
            for x, y in ((12.0, 15.0), (25.0, 20.0), (36.0, 14.0), (18.0, 30.0), (31.0, 33.0))
        ],
        start={"center": [8.0, 6.0], "radius": 3.0},
        goal={"center": [42.0, 43.0], "radius": 5.0},
    )
    return [zigzag, door, posts]


def _generated_maps():
    maps = [lattice(goal) for goal in range(1, 6)] + [pachinko(goal) for goal in range(1, 6)]
    maps += [three_layer(gaps) for gaps in range(4)]
    rng = np.random.default_rng(7)
    maps += [perturbed_three_layer(gaps, rng) for gaps in range(4)]
    return maps + _own_maps() + [make_scenario()]


def test_every_controller_follows_the_protocol():
    for method in ("strombom", "simple-rule", "complex-rule", "field-flow"):
        assert isinstance(make_shepherd(method), Shepherd)


def test_pull_is_fixed_magnitude_with_a_dead_zone():
    force = pull_towards(np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[3.0, 4.0], [0.3, 0.0]]), 15.0, 0.5)
    assert np.allclose(force[0], [9.0, 12.0])
    assert np.allclose(force[1], 0.0)


def test_strombom_herds_ten_sheep_in_an_open_field():
    # (Twenty of the authors' sheep, started from a 4 m Gaussian, do not pack into a 5 m goal.)
    result = run_rollout(_open_field(), Strombom(), episodes=20, seed=100, n_sheep=10, max_steps=4000, sim_params=SIM)
    assert result.summary.success_rate >= 0.9


@pytest.mark.parametrize("scenario", _generated_maps(), ids=lambda sc: sc.name)
def test_roadmap_edges_never_cross_obstacles_and_the_path_reaches_the_goal(scenario):
    roadmap = Roadmap.build(scenario, seed=3)
    polygons = scenario.polygons
    width, height = scenario.world
    nodes = roadmap.nodes
    assert np.all((nodes >= 0) & (nodes <= [width, height]))
    if polygons:
        assert not points_in_polygons(nodes, polygons).any()
        obstacle_edges = np.concatenate([polygon_edges(p) for p in polygons])
        edges = np.concatenate([nodes[roadmap.edges[:, 0]], nodes[roadmap.edges[:, 1]]], axis=1)
        assert not segments_intersect(edges[:, None, :], obstacle_edges[None, :, :]).any()
        # And no edge runs through an obstacle between crossings (dense samples along it).
        t = np.linspace(0.0, 1.0, 50)[None, :, None]
        samples = edges[:, None, 0:2] + t * (edges[:, None, 2:4] - edges[:, None, 0:2])
        assert not points_in_polygons(samples, polygons).any()
    path = roadmap.path_to_goal(np.asarray(scenario.start.center))
    assert len(path) >= 1
    assert np.allclose(path[-1], scenario.goal.center)
    # Consecutive path nodes are joined by roadmap edges.
    index = {tuple(p): k for k, p in enumerate(nodes)}
    pairs = {tuple(e) for e in np.sort(roadmap.edges, axis=1)}
    for a, b in zip(path[:-1], path[1:]):
        assert tuple(sorted((index[tuple(a)], index[tuple(b)]))) in pairs


def test_roadmap_is_reproducible_and_batched_queries_match():
    scenario = make_scenario()
    first, second = Roadmap.build(scenario, seed=5), Roadmap.build(scenario, seed=5)
    assert np.array_equal(first.nodes, second.nodes)
    batch = RoadmapBatch([first], np.zeros(2, dtype=np.int64))
    points = np.array([scenario.start.center, scenario.start.center], dtype=float)
    milestones = batch.goal_milestone(points, 5.0)
    assert np.allclose(milestones[0], milestones[1])
    assert np.linalg.norm(milestones[0] - points[0]) > 5.0


def _static_flock_state(scenario, shepherd_at, seed=0, n_sheep=7):
    """A batch whose flock ignores the shepherd (fear 0), so an approach can be watched."""
    sim = FlockSimulator(SIM)
    state = sim.reset(scenario, seeds=[seed], n_sheep=n_sheep, coefficients=Coefficients(fear=0.0))
    state.shepherd_position[:] = shepherd_at
    return sim, state


def _watch_approach(controller, scenario, shepherd_at, steps=400):
    """Drive ``controller`` until it reaches its steering point; per-step (distance to C,
    safe radius, distance to P)."""
    sim, state = _static_flock_state(scenario, shepherd_at)
    controller.reset(state)
    trace = []
    for _ in range(steps):
        command = controller.act(state)
        plan = controller.last_plan
        sim.step(state, command.shepherd_force)
        shepherd = state.shepherd_position[0]
        trace.append(
            (
                np.linalg.norm(shepherd - plan.centre[0]),
                plan.radius[0] + controller.params.complex_rule.safe_margin,
                np.linalg.norm(shepherd - plan.steer_point[0]),
            )
        )
        if trace[-1][2] < 0.6:
            break
    return np.array(trace)


def test_complex_rule_approach_never_crosses_the_safe_zone():
    # The shepherd starts between the flock and the goal: the steering point is on the far side.
    scenario = _open_field()
    start = np.asarray(scenario.start.center)
    in_front = start + 8.0 * (np.asarray(scenario.goal.center) - start) / np.linalg.norm(
        np.asarray(scenario.goal.center) - start
    )
    tolerance = 0.3
    trace = _watch_approach(ComplexRule(), scenario, in_front)
    assert trace[-1, 2] < 0.6, "the shepherd never reached its steering point"
    to_centre, safe_radius, to_steer = trace.T
    inside = to_centre < safe_radius - tolerance
    # Inside the safe circle only on the final approach (nearer to P than to the flock).
    assert np.all(to_steer[inside] <= to_centre[inside] + tolerance)
    # The simple rule, from the same start, drives straight through the flock.
    simple = _watch_approach(SimpleRule(), scenario, in_front)
    to_centre, safe_radius, to_steer = simple.T
    assert np.any((to_centre < safe_radius - tolerance) & (to_steer > to_centre + tolerance))


def _state_with_heading(offset_deg: float):
    scenario = _open_field()
    sim, state = _static_flock_state(scenario, shepherd_at=np.array([5.0, 5.0]))
    centre = state.flock_center()[0]
    desired = np.asarray(scenario.goal.center) - centre
    angle = np.arctan2(desired[1], desired[0]) + np.deg2rad(offset_deg)
    state.velocities[0, :] = 1.0 * np.array([np.cos(angle), np.sin(angle)])
    return state


def test_stop_turn_fires_when_the_flock_heads_more_than_45_degrees_off():
    controller = ComplexRule()
    state = _state_with_heading(70.0)
    controller.reset(state)
    plan = controller.plan(state)
    assert plan.stop_turn[0]
    velocity = state.velocities[0, 0]
    expected = plan.centre[0] + velocity / np.linalg.norm(velocity) * (plan.radius[0] + 2.5)
    assert np.allclose(plan.steer_point[0], expected)
    assert plan.strength[0] == pytest.approx(10.0)


def test_stop_turn_stays_off_within_45_degrees():
    controller = ComplexRule()
    state = _state_with_heading(30.0)
    controller.reset(state)
    plan = controller.plan(state)
    assert not plan.stop_turn[0]
    assert plan.strength[0] == pytest.approx(15.0)


def test_simple_rule_steering_point_is_behind_the_flock():
    scenario = _open_field()
    _sim, state = _static_flock_state(scenario, shepherd_at=np.array([5.0, 5.0]))
    controller = SimpleRule()
    controller.reset(state)
    plan = controller.plan(state)
    behind = plan.steer_point[0] - plan.centre[0]
    ahead = np.asarray(scenario.goal.center) - plan.centre[0]
    assert np.dot(behind, ahead) < 0
    assert np.linalg.norm(behind) >= 2.0 - 1e-9


@pytest.mark.parametrize("method", ["simple-rule", "complex-rule"])
def test_rules_herd_on_maps_nobody_tuned_them_on(method):
    # One mixed batch: two episodes on each of our own maps (a roadmap per distinct map).
    maps = [sc for sc in _own_maps() for _ in range(2)]
    result = run_rollout(
        maps, make_shepherd(method), episodes=len(maps), seed=0, n_sheep=7, max_steps=4000, sim_params=SIM
    )
    wins = [ep.success for ep in result.episodes]
    assert sum(wins) >= 4
    assert all(wins[k] or wins[k + 1] for k in range(0, len(wins), 2)), "a map where the rule never succeeded"


def test_batched_rollout_equals_single_episodes():
    scenario = make_scenario()
    batch = run_rollout(scenario, ComplexRule(), episodes=3, seed=10, n_sheep=5, max_steps=300)
    single = run_rollout(scenario, ComplexRule(), episodes=1, seed=11, n_sheep=5, max_steps=300)
    assert batch.episodes[1] == single.episodes[0]


@pytest.mark.parametrize("method", ["simple-rule", "complex-rule", "field-flow"])
def test_planning_only_for_running_episodes_changes_no_number(method):
    """The runner re-plans a memoryless controller on the episodes still running once few
    enough of them run (here: each time one more has ended, fraction 0.9): the numbers
    and the recorded trajectories stay the same as planning for the whole batch."""
    from herdflow.scenario.layouts import lattice

    maps = lattice(1)  # episodes end anywhere between a few hundred steps and the limit
    shepherd = make_shepherd(method)
    resets = []
    original = shepherd.reset
    shepherd.reset = lambda state, seed=0: (resets.append(state.n_episodes), original(state, seed))[1]
    options = dict(episodes=8, seed=4, n_sheep=7, max_steps=2500, record_every=10)
    compact = run_rollout(maps, shepherd, compact_fraction=0.9, **options)
    whole = run_rollout(maps, make_shepherd(method), compact_fraction=0.0, **options)
    assert resets[0] == 8 and len(resets) > 1 and resets[-1] < 8  # it really planned for fewer
    assert len({ep.steps for ep in whole.episodes}) > 1
    assert compact.episodes == whole.episodes
    for a, b in zip(compact.traces, whole.traces):
        assert np.array_equal(a.steps, b.steps) and np.array_equal(a.sheep, b.sheep)
        assert np.array_equal(a.shepherd, b.shepherd)


def test_params_section_matches_the_defaults():
    params = load_params(PARAMS_FILE)
    assert dataclass_from_section(ShepherdsParams, params["shepherds"], "params.yaml", "shepherds") == ShepherdsParams()


def test_params_section_rejects_unknown_keys():
    from herdflow.errors import ParamsError

    with pytest.raises(ParamsError, match="shepherds.complex_rule.bogus"):
        dataclass_from_section(ShepherdsParams, {"complex_rule": {"bogus": 1.0}}, "params.yaml", "shepherds")


@pytest.mark.parametrize("name", ["pachinko-goal1", "lattice-goal3"])
def test_lazily_filled_lookup_grid_equals_the_whole_grid(name):
    from herdflow.scenario.grid import cell_centres
    from herdflow.shepherds.visibility import clearance_matrix

    family, goal = name.rsplit("-goal", 1)
    scenario = (pachinko if family == "pachinko" else lattice)(int(goal))
    roadmap = Roadmap.build(scenario, seed=3)
    # Ask a batch about scattered points first, so the grid is partly filled lazily...
    batch = RoadmapBatch([roadmap], np.zeros(64, dtype=np.int64))
    points = np.random.default_rng(0).random((64, 2)) * np.asarray(scenario.world)
    batch.goal_milestone(points, 5.0)
    assert 0 < (roadmap.lookup_state > 0).sum() < roadmap.lookup_state.size
    # ...then the whole grid, against the eager definition.
    segs = roadmap.obstacle_segments
    centres = cell_centres(scenario.world, roadmap.cell).reshape(-1, 2)
    clearance = clearance_matrix(centres, roadmap.nodes, segs, len(segs), roadmap.lookup_margin)
    strict, plain = clearance >= roadmap.lookup_margin, clearance > 0.0
    expected = np.where(strict.any(axis=1, keepdims=True), strict, plain)
    blind = ~expected.any(axis=1)
    seeing = np.flatnonzero(~blind)
    gap = np.linalg.norm(centres[blind][:, None, :] - centres[seeing][None, :, :], axis=-1)
    expected[blind] = expected[seeing[np.argmin(gap, axis=1)]]
    assert blind.any(), "the map should have cells inside obstacles"
    assert np.array_equal(roadmap.sees, expected)


@pytest.mark.parametrize("rule_class", [SimpleRule, ComplexRule])
def test_finished_episodes_get_no_plan_and_the_others_the_same(rule_class):
    from herdflow.sim import SUCCESS

    state = FlockSimulator(SIM).reset(lattice(3), seeds=range(4), n_sheep=7)
    rule = rule_class()
    rule.reset(state)
    everyone = rule.plan(state)
    state.status[1] = SUCCESS
    some = rule.plan(state)
    assert np.all(some.force[1] == 0.0) and np.all(some.groups.labels[1] == -1)
    running = [0, 2, 3]
    assert np.array_equal(some.target[running], everyone.target[running])
    assert np.array_equal(some.force[running], everyone.force[running])
