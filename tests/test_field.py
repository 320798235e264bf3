"""Potential field (docs/method.md): distances, potentials, gradient, field-flow, optimiser, CLI."""

from __future__ import annotations

import csv
import json
from collections import deque

import numpy as np
import pytest
from conftest import make_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from herdflow.field import FieldGeometry, FieldParams, PotentialField
from herdflow.field.flow import (
    FieldFlowController,
    field_flow_coefficients,
    field_flow_force,
    run_field_flow,
)
from herdflow.field.optimize import OptimizerParams, grid_values, optimize_field
from herdflow.field.potential import attractive_potential, goal_path_distance_m, load_field_params, repulsive_potential
from herdflow.scenario import save_scenario, scenario_from_dict
from herdflow.scenario.grid import wavefront
from herdflow.sim import FlockSimulator
from stages.cli import app


def reference_bfs(blocked: np.ndarray, sources: list[tuple[int, int]]) -> np.ndarray:
    """Textbook 4-connected BFS, written independently of the library."""
    rows, cols = blocked.shape
    dist = np.full(blocked.shape, np.inf)
    queue = deque()
    for s in sources:
        dist[s] = 0
        queue.append(s)
    while queue:
        r, c = queue.popleft()
        for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= nr < rows and 0 <= nc < cols and not blocked[nr, nc] and dist[nr, nc] == np.inf:
                dist[nr, nc] = dist[r, c] + 1
                queue.append((nr, nc))
    return dist


def grid_from_text(text: str) -> np.ndarray:
    """'#' blocked, '.' free; the first text line is the top row (largest y)."""
    lines = [line.strip() for line in text.strip().splitlines()]
    return np.array([[ch == "#" for ch in line] for line in reversed(lines)])


U_TURN = grid_from_text("""
.......
.#####.
.#...#.
.#.#.#.
...#...
""")


# --------------------------------------------------------------------------- distances


def test_goal_wavefront_matches_hand_computed_distances():
    # Goal at the bottom-left corner cell (row 0, col 0).
    geometry = FieldGeometry.from_blocked(U_TURN, (0, 0))
    expected = np.array(
        [
            # bottom row first (row 0 = y smallest)
            [0, 1, 2, np.inf, 8, 9, 10],
            [1, np.inf, 3, np.inf, 7, np.inf, 11],
            [2, np.inf, 4, 5, 6, np.inf, 12],
            [3, np.inf, np.inf, np.inf, np.inf, np.inf, 11],
            [4, 5, 6, 7, 8, 9, 10],
        ]
    )
    # The right column is reached over the top and through the inner U; the fronts meet at 12.
    assert np.array_equal(geometry.goal_distance, expected)


@pytest.mark.parametrize(
    "text, goal",
    [
        (U_TURN, (0, 0)),
        (
            grid_from_text("""
        ..........
        .########.
        .#......#.
        .#.####.#.
        .#.#..#.#.
        .#.#..#...
        ...#......
    """),
            (4, 4),
        ),
        (
            grid_from_text("""
        ....#....
        ....#....
        ....#....
        .........
    """),
            (3, 8),
        ),
    ],
)
def test_wavefront_equals_reference_bfs_on_hand_made_grids(text, goal):
    geometry = FieldGeometry.from_blocked(text, goal)
    assert np.array_equal(geometry.goal_distance, reference_bfs(text, [goal]))
    sources = np.zeros_like(text)
    sources[goal] = True
    assert np.array_equal(geometry.goal_distance, wavefront(text, sources))


@settings(max_examples=40, deadline=None)
@given(
    rows=st.integers(1, 12),
    cols=st.integers(1, 12),
    data=st.data(),
    cell=st.sampled_from([0.25, 0.5, 1.0]),
)
def test_goal_path_distance_on_an_open_grid_is_the_octile_distance(rows, cols, data, cell):
    goal = (data.draw(st.integers(0, rows - 1)), data.draw(st.integers(0, cols - 1)))
    geometry = FieldGeometry.from_blocked(np.zeros((rows, cols), bool), goal, cell)
    r, c = np.indices((rows, cols))
    dr, dc = np.abs(r - goal[0]), np.abs(c - goal[1])
    octile = np.maximum(dr, dc) + (np.sqrt(2) - 1) * np.minimum(dr, dc)
    assert np.allclose(goal_path_distance_m(geometry), octile * cell)


def test_goal_path_distance_walks_around_walls_without_cutting_corners():
    geometry = FieldGeometry.from_blocked(U_TURN, (0, 0), cell=1.0)
    distance = goal_path_distance_m(geometry)
    # Row 0, col 2 is two cells right of the goal; row 1, col 2 needs the corner at (0, 1)
    # and (1, 2): a diagonal from (0, 1) would cut the blocked corner (1, 1), so 1 + 1 + 1.
    assert distance[0, 2] == pytest.approx(2.0)
    assert distance[1, 2] == pytest.approx(3.0)
    # Every free reachable cell is at least its straight-line distance from the goal and no
    # farther than its 4-connected wavefront distance.
    free = np.isfinite(geometry.goal_distance)
    r, c = np.indices(U_TURN.shape)
    assert np.all(distance[free] >= np.hypot(r, c)[free] - 1e-9)
    assert np.all(distance[free] <= geometry.goal_distance[free] + 1e-9)


def test_a_blocked_cell_takes_a_neighbours_goal_path_distance():
    blocked = grid_from_text("""
        .....
        ..#..
        .....
    """)
    geometry = FieldGeometry.from_blocked(blocked, (0, 0), cell=1.0)
    distance = goal_path_distance_m(geometry)
    neighbours = [distance[0, 2], distance[2, 2], distance[1, 1], distance[1, 3]]
    assert any(distance[1, 2] == pytest.approx(value) for value in neighbours)


def test_obstacle_distance_counts_walls_and_obstacles():
    blocked = grid_from_text("""
        .......
        .......
        ...#...
        .......
        .......
    """)
    geometry = FieldGeometry.from_blocked(blocked, (0, 0))
    assert geometry.obstacle_distance[2, 3] == 0
    assert geometry.obstacle_distance[0, 0] == 1  # next to the wall
    assert geometry.obstacle_distance[2, 2] == 1  # next to the obstacle
    assert geometry.obstacle_distance[1, 1] == 2
    assert np.array_equal(geometry.obstacle_distance, _obstacle_reference(blocked))


def _obstacle_reference(blocked: np.ndarray) -> np.ndarray:
    """min(BFS from obstacle cells, BFS from virtual wall cells) on a padded grid."""
    rows, cols = blocked.shape
    padded = np.ones((rows + 2, cols + 2), dtype=bool)
    padded[1:-1, 1:-1] = blocked
    sources = [tuple(p) for p in np.argwhere(padded)]
    return reference_bfs(np.zeros_like(padded), sources)[1:-1, 1:-1]


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.integers(4, 25), st.integers(4, 25), st.floats(0.0, 0.45))
def test_wavefront_equals_reference_bfs_on_random_grids(seed, rows, cols, density):
    rng = np.random.default_rng(seed)
    blocked = rng.random((rows, cols)) < density
    goal = (int(rng.integers(rows)), int(rng.integers(cols)))
    blocked[goal] = False
    geometry = FieldGeometry.from_blocked(blocked, goal)
    assert np.array_equal(geometry.goal_distance, reference_bfs(blocked, [goal]))
    assert np.array_equal(geometry.obstacle_distance, _obstacle_reference(blocked))


def test_scenario_goal_distance_is_the_grid_wavefront(fence_scenario):
    field = PotentialField.build(fence_scenario)
    assert field.shape == (100, 100)
    sources = np.zeros(field.shape, dtype=bool)
    sources[field.geometry.goal_cell] = True
    assert np.array_equal(field.goal_distance, wavefront(field.blocked, sources))
    assert field.geometry.d_goal_max == field.goal_distance[np.isfinite(field.goal_distance)].max()


# --------------------------------------------------------------------------- potentials


@pytest.mark.parametrize("alpha, d_star", [(1.0, 10.0), (2.5, 37.0), (1.0, 0.5)])
def test_attractive_potential_is_continuous_at_d_star(alpha, d_star):
    eps = 1e-7
    below, at, above = attractive_potential(np.array([d_star - eps, d_star, d_star + eps]), alpha, d_star)
    assert at == pytest.approx(0.5 * alpha * d_star**2)
    assert below == pytest.approx(at, abs=1e-5) and above == pytest.approx(at, abs=1e-5)
    # Slopes agree too (C1): α·d on the quadratic side, α·d* on the conic side.
    h = 1e-4
    left = (attractive_potential(d_star, alpha, d_star) - attractive_potential(d_star - h, alpha, d_star)) / h
    right = (attractive_potential(d_star + h, alpha, d_star) - attractive_potential(d_star, alpha, d_star)) / h
    assert left == pytest.approx(alpha * d_star, rel=1e-3) and right == pytest.approx(alpha * d_star, rel=1e-3)


def test_attractive_potential_increases_with_distance():
    d = np.arange(0, 200, dtype=float)
    for d_star in (0.0, 20.0, 199.0):
        u = attractive_potential(d, 1.0, d_star)
        assert np.all(np.diff(u) >= 0)
        if d_star > 0:
            assert np.all(np.diff(u) > 0)


def test_repulsive_potential_zero_beyond_threshold_and_growing_toward_obstacles():
    D = np.arange(0, 30, dtype=float)
    u = repulsive_potential(D, gamma=40.0, d_star_obst=12.0)
    assert np.all(u[D > 12.0] == 0)
    assert u[0] == np.inf
    inside = (D >= 1) & (D <= 12)
    # Strictly larger the closer to an obstacle (D falls), reaching 0 at d*_obst.
    assert np.all(np.diff(u[inside]) < 0)
    assert u[12] == 0
    assert np.all(repulsive_potential(D[1:], 40.0, 0.0) == 0)  # δ = 0 switches it off


def test_field_potential_is_sum_and_blocked_cells_are_infinite(fence_scenario):
    params = FieldParams(beta=0.3, gamma=30.0, delta=0.6)
    field = PotentialField.build(fence_scenario, params)
    g = field.geometry
    free = ~g.blocked & g.reachable
    expected = attractive_potential(g.goal_distance, 1.0, 0.3 * g.d_goal_max) + repulsive_potential(
        g.obstacle_distance, 30.0, 0.6 * g.d_obst_max
    )
    assert np.allclose(field.potential[free], expected[free])
    assert np.all(np.isinf(field.potential[g.blocked]))


# --------------------------------------------------------------------------- gradient


def _random_map_geometry(seed: int, rows: int, cols: int, n_boxes: int) -> FieldGeometry:
    """A grid with random rectangular obstacles and a free goal cell."""
    rng = np.random.default_rng(seed)
    blocked = np.zeros((rows, cols), dtype=bool)
    for _ in range(n_boxes):
        r0, c0 = rng.integers(rows), rng.integers(cols)
        h, w = rng.integers(1, max(2, rows // 3)), rng.integers(1, max(2, cols // 3))
        blocked[r0 : r0 + h, c0 : c0 + w] = True
    free = np.argwhere(~blocked)
    goal = tuple(free[rng.integers(len(free))])
    return FieldGeometry.from_blocked(blocked, goal, cell=0.5)


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.integers(0, 2**32 - 1),
    st.integers(8, 40),
    st.integers(8, 40),
    st.integers(0, 12),
    st.floats(0.01, 1.0),
    st.sampled_from([0.5, 1.0, 1.5, 2.0]),
)
def test_following_the_gradient_reaches_the_goal_from_every_reachable_cell(
    seed, rows, cols, n_boxes, beta, grad_radius
):
    geometry = _random_map_geometry(seed, rows, cols, n_boxes)
    field = PotentialField(geometry, FieldParams(beta=beta, grad_radius=grad_radius))
    # (β = 0 is excluded: d* = 0 makes U_att identically 0, a flat field with no gradient.)
    reachable = geometry.reachable & ~geometry.blocked
    goal = geometry.goal_cell
    # Every reachable cell except the goal has a P_min that is reachable, free and of
    # strictly lower potential; so from any cell the hop chain strictly decreases, cannot
    # cycle on the finite grid, and can only stop at the goal (checked for all cells at once).
    cells = np.argwhere(reachable)
    targets = field.pmin[cells[:, 0], cells[:, 1]]
    stops = targets[:, 0] < 0
    assert [tuple(c) for c in cells[stops]] == [goal]
    moving, nxt = cells[~stops], targets[~stops]
    assert reachable[nxt[:, 0], nxt[:, 1]].all()
    assert (field.potential[nxt[:, 0], nxt[:, 1]] < field.potential[moving[:, 0], moving[:, 1]]).all()
    # And the walk itself, from the farthest cell.
    far = tuple(cells[np.argmax(geometry.goal_distance[reachable])])
    assert field.descend(far)[-1] == goal


@settings(max_examples=20, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.integers(0, 2**32 - 1),
    st.integers(0, 12),
    st.floats(0.0, 1.0),
    st.floats(1.0, 100.0),
    st.floats(0.0, 1.0),
    st.sampled_from([0.5, 1.0, 2.0]),
)
def test_blocked_cells_never_attract(seed, n_boxes, beta, gamma, delta, grad_radius):
    geometry = _random_map_geometry(seed, 30, 30, n_boxes)
    field = PotentialField(geometry, FieldParams(beta=beta, gamma=gamma, delta=delta, grad_radius=grad_radius))
    blocked = geometry.blocked
    # Blocked cells have no gradient of their own, infinite potential ...
    assert np.all(field.magnitude[blocked] == 0) and np.all(field.direction[blocked] == 0)
    # ... and are never any cell's P_min, nor on the straight line to it.
    moving = np.argwhere(field.magnitude > 0)
    target = field.pmin[moving[:, 0], moving[:, 1]]
    assert not blocked[target[:, 0], target[:, 1]].any()
    t = np.linspace(0.0, 1.0, 21)[:, None, None]
    samples = np.floor(moving + t * (target - moving) + 0.5).astype(int)  # (21, K, 2)
    assert not blocked[samples[..., 0], samples[..., 1]].any()
    # The force at a blocked cell (a sheep pressed on a fence) is a free cell's force,
    # so it never points into the obstacle it stands for more than it points along it.
    assert np.all(np.isfinite(field.force_grid))


def test_gradient_direction_is_unit_and_magnitude_is_the_potential_drop(fence_scenario):
    field = PotentialField.build(fence_scenario, FieldParams(beta=0.4, gamma=20.0, delta=0.4))
    moving = field.magnitude > 0
    assert np.allclose(np.linalg.norm(field.direction[moving], axis=-1), 1.0)
    r, c = np.argwhere(moving)[0]
    pr, pc = field.pmin[r, c]
    assert field.magnitude[r, c] == pytest.approx(field.potential[r, c] - field.potential[pr, pc])
    assert field.magnitude[field.geometry.goal_cell] == 0


def test_force_at_is_batched_and_clipped(fence_scenario):
    params = FieldParams(beta=1.0, force_scale=1.0, max_force=7.0)
    field = PotentialField.build(fence_scenario, params)
    points = np.random.default_rng(0).uniform(0, 50, size=(3, 5, 2))
    forces = field.force_at(points)
    assert forces.shape == (3, 5, 2)
    assert np.linalg.norm(forces, axis=-1).max() <= 7.0 + 1e-9
    rc = field.cells_of(points[1, 2])
    assert np.allclose(forces[1, 2], field.force_grid[rc[0], rc[1]])


def test_min_point_near_returns_the_lowest_visible_cell(fence_scenario):
    field = PotentialField.build(fence_scenario, FieldParams(beta=0.5))
    point = np.array([[25.0, 8.0]])
    target = field.min_point_near(point, radius=3.0)
    assert target.shape == (1, 2)
    assert np.hypot(*(target[0] - point[0])) <= 3.0 + field.cell
    rc_t = field.cells_of(target[0])
    rc_p = field.cells_of(point[0])
    assert field.potential[rc_t[0], rc_t[1]] < field.potential[rc_p[0], rc_p[1]]
    goal = np.array(fence_scenario.goal.center)
    assert np.allclose(field.min_point_near(goal, 3.0), (np.array(field.geometry.goal_cell[::-1]) + 0.5) * 0.5)


def test_save_load_round_trip(tmp_path, fence_scenario):
    field = PotentialField.build(fence_scenario, FieldParams(beta=0.35, gamma=11.0, delta=0.4))
    field.save(tmp_path / "field.npz")
    again = PotentialField.load(tmp_path / "field.npz")
    assert again.params == field.params
    for name in ("potential", "direction", "magnitude", "blocked", "goal_distance", "force_grid"):
        assert np.array_equal(getattr(again, name), getattr(field, name))
    assert field.to_json()["beta"] == 0.35


# --------------------------------------------------------------------------- field-flow


def test_field_flow_controller_matches_the_public_step_api(fence_scenario):
    field = PotentialField.build(fence_scenario, FieldParams(beta=0.5))
    sim = FlockSimulator()
    coeffs = field_flow_coefficients(None, 4)
    a = sim.reset(fence_scenario, seeds=range(4), n_sheep=[7, 5, 7, 6], coefficients=coeffs)
    b = a.copy()
    controller = FieldFlowController(sim, field, a)
    for _ in range(60):
        controller.step()
        sim.step(b, external_force=field_flow_force(field, b))
    assert np.array_equal(a.positions, b.positions)
    forces = field_flow_force([field] * 4, b)
    assert np.all(forces[~b.alive] == 0)
    assert np.allclose(forces[b.alive], field.force_at(b.positions[b.alive]))


def test_field_flow_herds_the_flock_to_the_goal(fence_scenario):
    field = PotentialField.build(fence_scenario, FieldParams(beta=0.5))
    result = run_field_flow(FlockSimulator(), fence_scenario, seeds=range(8), n_sheep=7, field=field)
    assert result.success_rate == 1.0
    assert np.all(result.steps < fence_scenario.max_steps)
    assert np.all(result.max_radius > 0)
    assert result.runs()[0]["termination"] == "success"


def _maze_scenario(name: str, seed: int):
    """A map of our own the layouts never produce: random bars, start and goal apart."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for k, y in enumerate((14.0, 27.0, 38.0)):
        gap = rng.uniform(8.0, 40.0)
        obstacles.append({"polygon": [[0.0, y], [gap - 4.5, y], [gap - 4.5, y + 1.2], [0.0, y + 1.2]]})
        obstacles.append({"polygon": [[gap + 4.5, y], [50.0, y], [50.0, y + 1.2], [gap + 4.5, y + 1.2]]})
    return scenario_from_dict(
        {
            "version": 1,
            "name": name,
            "world": [50.0, 50.0],
            "obstacles": obstacles,
            "start": {"center": [float(rng.uniform(8, 42)), 6.0], "radius": 3.0},
            "goal": {"center": [float(rng.uniform(8, 42)), 44.5], "radius": 5.0},
            "max_steps": 6000,
        }
    )


@pytest.mark.parametrize("seed", [1, 2])
def test_field_flow_succeeds_on_unseen_maps(seed):
    scenario = _maze_scenario(f"maze-{seed}", seed)
    field = PotentialField.build(scenario, FieldParams(beta=0.5))
    result = run_field_flow(FlockSimulator(), scenario, seeds=range(10), n_sheep=7, field=field)
    assert result.success_rate >= 0.9


# --------------------------------------------------------------------------- optimiser


TINY = OptimizerParams(
    runs=2,
    n_sheep=4,
    beta_grid=(0.0, 1.0, 0.25),
    gamma_grid=(1.0, 60.0, 25.0),
    delta_grid=(0.0, 1.0, 0.5),
    max_steps=1500,
    workers=1,
)


def _short_scenario():
    return make_scenario(
        name="short", start={"center": [25.0, 10.0], "radius": 2.5}, goal={"center": [40.0, 32.0], "radius": 5.0}
    )


def test_grid_values_match_the_paper_grids():
    assert len(grid_values(0.0, 1.0, 0.05)) == 21 and grid_values(0.0, 1.0, 0.05)[-1] == 1.0
    assert list(grid_values(1.0, 100.0, 5.0)) == list(range(1, 100, 5))
    assert list(grid_values(0.0, 1.0, 0.2)) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]


def test_optimiser_returns_values_inside_its_grids_and_one_row_per_value():
    result = optimize_field(_short_scenario(), TINY)
    betas = grid_values(*TINY.beta_grid)
    gammas = grid_values(*TINY.gamma_grid)
    deltas = grid_values(*TINY.delta_grid)
    assert result.best.alpha == 1.0
    assert result.best.beta in betas and result.best.gamma in gammas and result.best.delta in deltas
    step1 = [r for r in result.rows if r.step == 1]
    step2 = [r for r in result.rows if r.step == 2]
    assert [r.beta for r in step1] == list(betas)
    assert all(r.gamma == 0 and r.delta == 0 for r in step1)
    assert len(step2) == len(gammas) * len(deltas)
    assert {(r.gamma, r.delta) for r in step2} == {(g, d) for g in gammas for d in deltas}
    assert all(r.beta == result.beta_row.beta for r in step2)
    assert result.beta_row.objective == min(r.objective for r in step1)
    assert result.best_row.objective == min(r.objective for r in step2)
    assert all(r.runs == TINY.runs for r in result.rows)
    # β = 0 gives a flat field: no sheep moves, every run times out at the limit.
    assert step1[0].success_rate == 0 and step1[0].mean_time_steps == TINY.max_steps
    # δ = 0 rows are the same field for every γ: run once, reused after.
    zero_delta = [r for r in step2 if r.delta == 0]
    assert sum(not r.reused for r in zero_delta) == 0  # identical to step 1's β* field
    assert len({r.objective for r in zero_delta}) == 1


def test_optimiser_is_deterministic_and_workers_do_not_change_results():
    settings = OptimizerParams(
        runs=2,
        n_sheep=3,
        beta_grid=(0.5, 1.0, 0.5),
        gamma_grid=(1.0, 30.0, 25.0),
        delta_grid=(0.0, 1.0, 1.0),
        max_steps=800,
        workers=1,
    )
    from dataclasses import replace

    a = optimize_field(_short_scenario(), settings)
    b = optimize_field(_short_scenario(), replace(settings, workers=2))
    assert [r.as_dict() for r in a.rows] == [r.as_dict() for r in b.rows]
    assert a.best == b.best


def test_optimizer_params_reject_bad_grids():
    from herdflow.errors import HerdflowError

    with pytest.raises(HerdflowError):
        OptimizerParams(beta_grid=(0.0, 1.0))
    with pytest.raises(HerdflowError):
        OptimizerParams(gamma_grid=(10.0, 1.0, 5.0))
    with pytest.raises(HerdflowError):
        OptimizerParams(runs=0)


# --------------------------------------------------------------------------- command line


def _params_file(tmp_path, text_extra: str = "") -> str:
    path = tmp_path / "params.yaml"
    path.write_text(
        "field:\n"
        "  potential: {grad_radius: 1.0}\n"
        "  optimize: {runs: 2, n_sheep: 3, beta_grid: [0.0, 1.0, 0.5], gamma_grid: [1.0, 30.0, 25.0],\n"
        "             delta_grid: [0.0, 1.0, 1.0], max_steps: 300, workers: 1}\n" + text_extra
    )
    return str(path)


def test_cli_optimize_writes_every_output(tmp_path):
    scenario_path = tmp_path / "short.yaml"
    save_scenario(_short_scenario(), scenario_path)
    out = tmp_path / "fields" / "short"
    result = CliRunner().invoke(
        app,
        [
            "field",
            "optimize",
            str(scenario_path),
            "--out",
            str(out),
            "--params",
            _params_file(tmp_path),
            "--runs",
            "2",
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.output
    for name in ("field.json", "sweep.csv", "field.npz", "field.png", "sweep_beta.csv", "sweep_repulsion.csv"):
        assert (out / name).is_file(), name
    data = json.loads((out / "field.json").read_text())
    assert {"alpha", "beta", "gamma", "delta", "objective"} <= set(data)
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(rows) == 3 + 2 * 2 == data["values_tried"]
    assert {"beta", "gamma", "delta", "success_rate", "mean_time_steps", "mean_max_radius_m", "objective"} <= set(
        rows[0]
    )
    assert load_field_params(out / "field.json").beta == data["beta"]
    assert PotentialField.load(out / "field.npz").params.beta == data["beta"]
    assert list(tmp_path.joinpath("fields").iterdir()) == [out]  # no temporary folder left


def test_cli_show_draws_a_field(tmp_path):
    scenario_path = tmp_path / "short.yaml"
    save_scenario(_short_scenario(), scenario_path)
    png = tmp_path / "f.png"
    result = CliRunner().invoke(
        app,
        [
            "field",
            "show",
            str(scenario_path),
            "--out",
            str(png),
            "--beta",
            "0.3",
            "--gamma",
            "20",
            "--delta",
            "0.4",
            "--params",
            _params_file(tmp_path),
        ],
    )
    assert result.exit_code == 0, result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _run_main(args, monkeypatch, capsys):
    from stages import cli

    monkeypatch.setattr("sys.argv", ["herdflow", *args])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    return exc.value.code, capsys.readouterr().err


def test_cli_bad_input_is_one_line_exit_2_nothing_written(tmp_path, monkeypatch, capsys):
    scenario_path = tmp_path / "short.yaml"
    save_scenario(_short_scenario(), scenario_path)
    out = tmp_path / "out"
    bad_params = _params_file(tmp_path, "")
    text = (tmp_path / "params.yaml").read_text().replace("runs: 2", "runs: two")
    (tmp_path / "params.yaml").write_text(text)
    code, err = _run_main(
        ["field", "optimize", str(scenario_path), "--out", str(out), "--params", bad_params], monkeypatch, capsys
    )
    assert code == 2 and err.startswith(f"error: {bad_params}: field.optimize.runs") and err.count("\n") == 1
    assert not out.exists()

    code, err = _run_main(["field", "optimize", str(tmp_path / "missing.yaml"), "--out", str(out)], monkeypatch, capsys)
    assert code == 2 and err.startswith(f"error: {tmp_path / 'missing.yaml'}: ") and not out.exists()

    code, err = _run_main(
        [
            "field",
            "show",
            str(scenario_path),
            "--out",
            str(tmp_path / "x.png"),
            "--beta",
            "1.5",
            "--params",
            _params_file(tmp_path),
        ],
        monkeypatch,
        capsys,
    )
    assert code == 2 and "beta" in err and err.count("\n") == 1
    assert not (tmp_path / "x.png").exists()


def test_compiled_rasteriser_equals_the_scenario_occupancy_grid(fence_scenario):
    from herdflow.field.potential import rasterise
    from herdflow.scenario import layouts
    from herdflow.scenario.grid import occupancy_grid

    maps = [
        fence_scenario,
        layouts.lattice(2),
        layouts.pachinko(1),
        layouts.three_layer(3),
        layouts.perturbed_three_layer(2, np.random.default_rng(7)),
    ]
    for scenario in maps:
        assert np.array_equal(rasterise(scenario), occupancy_grid(scenario)), scenario.name
    assert np.array_equal(rasterise(fence_scenario, 0.7), occupancy_grid(fence_scenario, 0.7))


def test_the_checks_numpy_rasteriser_blocks_the_cells_the_compiled_one_blocks(fence_scenario):
    # Loading and checking a map use blocked_cells (numpy, no numba start-up); the field
    # uses the compiled rasterise: both must block the same cells, at any clearance.
    from herdflow.field.potential import rasterise
    from herdflow.scenario import layouts
    from herdflow.scenario.grid import blocked_cells

    maps = [fence_scenario, layouts.lattice(3), layouts.pachinko(2), layouts.three_layer(1)]
    for scenario in maps:
        for cell, clearance in ((0.5, None), (0.1, 0.43), (0.7, 0.2)):
            expected = rasterise(scenario, cell, clearance)
            assert np.array_equal(blocked_cells(scenario, cell, clearance), expected), (scenario.name, cell)


def test_bench_field_rows_have_the_figures(monkeypatch):
    from herdflow.bench import field as bench

    monkeypatch.setattr(bench, "BENCH_MAPS", (("lattice", 1),))
    monkeypatch.setattr(bench, "OptimizerParams", lambda: TINY)
    rows = bench.bench_field(seconds=0.05)
    assert rows[0]["what"] == "field build" and rows[0]["grid"] == "100x100" and rows[0]["build_ms"] > 0
    assert rows[-1]["what"] == "optimisation" and rows[-1]["values"] == 5 + 3 * 3 and rows[-1]["seconds"] > 0


def test_sheep_pressed_on_a_fence_corner_slide_off_it():
    """Regression: a sheep on top of a fence's end (in a blocked cell) was pushed straight
    into the fence by a copied neighbour force and stayed there; now the force of a
    blocked cell points at the lowest free cell it can see, around the corner."""
    fence = [[0.0, 35.972], [35.3514, 36.532], [35.3277, 38.0318], [0.0, 37.4722]]
    short = [[43.6111, 36.0926], [50.0, 35.6601], [50.0, 37.1635], [43.7124, 37.5891]]
    scenario = scenario_from_dict(
        {
            "version": 1,
            "name": "corner",
            "world": [50.0, 50.0],
            "obstacles": [{"polygon": fence}, {"polygon": short}],
            "start": {"center": [45.8, 44.4], "radius": 3.0},
            "goal": {"center": [39.8, 20.0], "radius": 5.0},
            "max_steps": 3000,
        }
    )
    field = PotentialField.build(scenario, FieldParams(beta=0.65, gamma=96.0, delta=1.0))
    on_corner = np.array([35.05, 38.03])  # where the sheep used to stick
    r, c = field.cells_of(on_corner)
    assert field.blocked[r, c]
    assert field.force_at(on_corner)[0] > 0  # toward the gap, off the corner
    sim = FlockSimulator()
    state = sim.reset(scenario, seeds=[0], n_sheep=1, coefficients=field_flow_coefficients(None, 1))
    state.positions[0, 0] = on_corner
    FieldFlowController(sim, field, state).run()
    assert state.success[0]


def test_a_flock_that_never_reaches_the_goal_never_beats_one_that_does():
    from herdflow.field.flow import FlowResult
    from herdflow.field.optimize import OptimizerParams, objective

    settings = OptimizerParams()
    limit = np.full(10, 6000)
    # A flock that stays put at the start: small radius, but no success.
    stuck = FlowResult(np.arange(10), np.zeros(10, bool), limit.copy(), limit, np.full(10, 2.0))
    # A flock that arrives late and strung out far beyond the failure radius.
    strung_out = FlowResult(np.arange(10), np.ones(10, bool), np.full(10, 5000), limit, np.full(10, 25.0))
    assert objective(strung_out, settings) < objective(stuck, settings)
    # Both terms lie in [0, 1]: a failed run costs the full weight of each.
    assert objective(stuck, settings) == pytest.approx(settings.weight_time + settings.weight_radius)
