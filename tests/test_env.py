"""The learning environment herdflow/Herd-v0 (``docs/env.md``)."""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import cv2
import gymnasium
import numpy as np
import pytest
from conftest import make_scenario

import herdflow  # noqa: F401  (registers herdflow/Herd-v0)
from herdflow.env.config import EnvParams
from herdflow.env.herd_env import HerdEnv
from herdflow.env.observation import ObservationParams, PixelValues
from herdflow.env.reward import RewardParams, evaluate_reward
from herdflow.env.vec_env import HerdVecEnv
from herdflow.errors import HerdflowError, InvalidValue, ParamsError

VALUES = PixelValues()
OBS = ObservationParams()
C = OBS.center_px


def open_map(**kw):
    base = dict(
        name="open",
        obstacles=[],
        start={"center": [25.0, 25.0], "radius": 3.0},
        goal={"center": [42.0, 42.0], "radius": 5.0},
        max_steps=3000,
    )
    base.update(kw)
    return make_scenario(**base)


@pytest.fixture(scope="module")
def open_env():
    env = HerdEnv.from_scenario(open_map(), n_sheep=6, render_mode="rgb_array")
    env.reset(seed=0)
    return env


def place(env, sheep, shepherd):
    """Put the flock and the shepherd where a test wants them (sheep at rest)."""
    state = env.state
    sheep = np.asarray(sheep, dtype=float)
    n = len(sheep)
    state.alive[0] = False
    state.alive[0, :n] = True
    state.positions[0] = sheep[0]
    state.positions[0, :n] = sheep
    state.velocities[0] = 0.0
    state.shepherd_position[0] = shepherd
    state.shepherd_velocity[0] = 0.0
    return env.batch.current_frames()[0]


def pixel_of(point, shepherd):
    """Frame (row, col) of a world point, by the renderer's own rule."""
    px = OBS.px_per_m
    col = C + math.floor(point[0] * px) - math.floor(shepherd[0] * px)
    row = C - (math.floor(point[1] * px) - math.floor(shepherd[1] * px))
    return row, col


# ---------------------------------------------------------------------------------------
# the API contract


def test_spaces_and_registration():
    env = gymnasium.make("herdflow/Herd-v0", scenario=open_map(), n_sheep=5)
    assert env.observation_space == gymnasium.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    assert env.action_space == gymnasium.spaces.Discrete(8)
    obs, info = env.reset(seed=3)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8 and info["n_sheep"] == 5
    obs, reward, terminated, truncated, info = env.step(0)
    assert obs in env.observation_space and isinstance(reward, float)
    assert not terminated and not truncated and info["sim_step"] == EnvParams().frame_skip


def test_gymnasium_check_env():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker reports problems as warnings too
        env = gymnasium.make("herdflow/Herd-v0", scenario=open_map(), n_sheep=5, render_mode="rgb_array")
        check_env(env.unwrapped)


def test_sb3_check_env():
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(HerdEnv.from_scenario(open_map(), n_sheep=5), warn=True)


def _rollout(env, seed, steps=40):
    """Observations, rewards and infos of ``steps`` fixed actions from ``reset(seed=seed)``."""
    obs, info = env.reset(seed=seed)
    out = [(obs, None, info)]
    for a in np.random.default_rng(seed).integers(8, size=steps).tolist():
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, info))
        if terminated or truncated:
            out.append(env.reset() + (None,))
    return out


def _same_rollouts(a, b):
    assert len(a) == len(b)
    for (obs_a, reward_a, info_a), (obs_b, reward_b, info_b) in zip(a, b):
        assert obs_a.dtype == obs_b.dtype and np.array_equal(obs_a, obs_b)
        assert reward_a == reward_b and info_a == info_b  # bit for bit, the floats too


@pytest.mark.parametrize(
    "make_keywords, constructor",
    [
        (
            dict(
                scenario=open_map(),
                n_sheep=[3, 5],
                randomize_coefficients=True,
                max_steps=150,
                reward={"distance_terminate_m": 30.0},
            ),
            lambda: HerdEnv.from_scenario(
                open_map(),
                n_sheep=(3, 5),
                randomize_coefficients=True,
                max_steps=150,
                reward={"distance_terminate_m": 30.0},
            ),
        ),
        (
            dict(family="three-layer", perturb=True, family_variants=[1, 2], n_sheep=5, field={"beta": 0.8}),
            lambda: HerdEnv.from_family("three-layer", variants=[1, 2], perturb=True, n_sheep=5, field={"beta": 0.8}),
        ),
        (
            dict(family="lattice", family_variants=[2], coefficients={"fear": 9.0}, params="params.yaml"),
            lambda: HerdEnv.from_family("lattice", variants=[2], coefficients={"fear": 9.0}, params="params.yaml"),
        ),
    ],
)
def test_make_keywords_and_named_constructors_are_the_same_env(make_keywords, constructor):
    made = _rollout(gymnasium.make("herdflow/Herd-v0", **make_keywords), seed=5)
    _same_rollouts(made, _rollout(constructor(), seed=5))
    # The typed constructor of the resolved settings is the same env again.
    settings = constructor().settings
    typed = HerdEnv(
        settings.source,
        settings.params,
        n_sheep=settings.n_sheep,
        randomize_coefficients=settings.randomize_coefficients,
        max_steps=settings.max_steps,
        reset_field=settings.reset_field,
    )
    _same_rollouts(made, _rollout(typed, seed=5))


def test_default_env_is_the_three_gap_map():
    settings = HerdEnv.from_options().settings
    three_gaps = HerdEnv.from_family("three-layer", [3]).settings
    assert [s.name for s in settings.source.scenarios] == [s.name for s in three_gaps.source.scenarios]
    assert settings.n_sheep == EnvParams().n_sheep and not settings.randomize_coefficients


def test_bad_make_keywords_are_typed_errors():
    with pytest.raises(HerdflowError, match="n_sheep"):
        gymnasium.make("herdflow/Herd-v0", scenario=open_map(), n_sheep=(6, 4))
    with pytest.raises(HerdflowError, match="perturb"):
        gymnasium.make("herdflow/Herd-v0", family="lattice", perturb=True)
    with pytest.raises(HerdflowError, match="either scenario= or family="):
        gymnasium.make("herdflow/Herd-v0", scenario=open_map(), family="lattice")
    with pytest.raises(HerdflowError, match="render_mode"):
        HerdEnv.from_scenario(open_map(), render_mode="human")
    with pytest.raises(ParamsError, match="reward"):
        HerdEnv.from_scenario(open_map(), reward={"radius_penalty_m": 30.0, "radius_terminate_m": 20.0})


def test_importing_herdflow_registers_without_torch():
    code = (
        "import sys, gymnasium, herdflow; assert 'herdflow/Herd-v0' in gymnasium.registry; "
        "assert 'torch' not in sys.modules and 'cv2' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_pixel_values_must_be_distinct_kinds():
    with pytest.raises(InvalidValue, match="own pixel value"):
        ObservationParams(values=PixelValues(goal=255))
    with pytest.raises(InvalidValue, match="blob density level"):
        ObservationParams(values=PixelValues(goal=40))


# ---------------------------------------------------------------------------------------
# observation content


def test_shepherd_is_the_centre_block(open_env):
    frame = place(open_env, [[25, 25], [26, 25]], [20.0, 20.0])
    block = frame[C - 1 : C + 2, C - 1 : C + 2]
    assert (block == VALUES.shepherd).all()
    assert (frame == VALUES.shepherd).sum() == 9


def test_goal_pixel_on_the_border_in_its_direction(open_env):
    shepherd = np.array([10.0, 25.0])
    frame = place(open_env, [[11.0, 26.0]], shepherd)
    rows, cols = np.nonzero(frame == VALUES.goal)
    assert len(rows) == 1
    row, col = rows[0], cols[0]
    assert col == OBS.size_px - 1  # the goal (42, 42) lies far east (and a little north)
    direction = np.array([42.0, 42.0]) - shepherd
    seen = np.array([col - C, C - row], dtype=float)
    assert np.dot(seen, direction) / (np.linalg.norm(seen) * np.linalg.norm(direction)) > 0.995
    # Within view the goal is drawn where it is.
    frame = place(open_env, [[40.0, 36.0]], [38.0, 38.0])
    assert frame[pixel_of((42.0, 42.0), (38.0, 38.0))] == VALUES.goal
    assert not (frame == VALUES.flock_center).any()  # the flock is in view: no centre marker
    # A flock out of view: its centre is marked on the border, towards it (south here).
    frame = place(open_env, [[25.0, 10.0], [25.5, 10.0]], [25.0, 25.0])
    rows, cols = np.nonzero(frame == VALUES.flock_center)
    assert rows.tolist() == [OBS.size_px - 1] and abs(cols[0] - C) <= 1


def test_blob_density_and_sub_groups(open_env):
    shepherd = np.array([25.0, 20.0])
    frame = place(open_env, [[22.0, 25.0], [22.6, 25.0], [28.5, 25.0]], shepherd)
    step = OBS.blob_step
    assert frame[pixel_of((22.3, 25.0), shepherd)] == 2 * step  # two blobs overlap
    assert frame[pixel_of((21.3, 25.0), shepherd)] == step  # only the first sheep's blob
    assert frame[pixel_of((28.5, 25.0), shepherd)] == step
    blob = np.isin(frame, OBS.blob_levels()).astype(np.uint8)
    count, _ = cv2.connectedComponents(blob, connectivity=8)
    assert count - 1 == 2  # two separated sub-groups, two components
    # Stacked sheep raise the value further.
    frame = place(open_env, [[25.0, 25.0]] * 4, shepherd)
    assert frame[pixel_of((25.0, 25.0), shepherd)] == 4 * step


def test_obstacle_and_wall_pixels():
    fence = [[10.0, 20.0], [30.0, 20.0], [30.0, 22.0], [10.0, 22.0]]
    env = HerdEnv.from_scenario(open_map(name="fence", obstacles=[{"polygon": fence}]), n_sheep=3)
    env.reset(seed=0)
    shepherd = np.array([20.0, 17.0])
    frame = place(env, [[20.0, 15.0]], shepherd)
    expected = np.zeros(frame.shape, dtype=bool)
    for r in range(frame.shape[0]):
        for c in range(frame.shape[1]):
            # World centre of pixel (r, c).
            x = (math.floor(shepherd[0] * 5) + c - C + 0.5) / 5
            y = (math.floor(shepherd[1] * 5) - (r - C) + 0.5) / 5
            expected[r, c] = 10.0 < x < 30.0 and 20.0 < y < 22.0
    got = frame == VALUES.obstacle
    # Exact up to the pixels an edge passes between (OpenCV fills those: one pixel at most).
    kernel = np.ones((3, 3), np.uint8)
    inner = cv2.erode(expected.astype(np.uint8), kernel).astype(bool)
    outer = cv2.dilate(expected.astype(np.uint8), kernel).astype(bool)
    drawn_over = np.isin(frame, [VALUES.field_line, VALUES.velocity_line, VALUES.bounding_circle])  # lines cross
    assert (got | drawn_over)[inner].all() and not got[~outer].any() and got[expected].mean() > 0.97
    # Near the world's corner the outside is wall.
    frame = place(env, [[3.0, 3.0]], [1.0, 1.0])
    assert frame[C + 10, C - 10] == VALUES.wall and frame[0, 0] == VALUES.wall
    assert frame[C - 5, C + 5] != VALUES.wall


def test_field_line_points_along_the_field(open_env):
    flock = np.array([[24.0, 24.0], [25.0, 24.5], [24.5, 25.5]])
    shepherd = np.array([20.0, 20.0])
    frame = place(open_env, flock, shepherd)
    rows, cols = np.nonzero(frame == VALUES.field_line)
    assert len(rows) >= 5
    centre = flock.mean(axis=0)
    c_row, c_col = pixel_of(centre, shepherd)
    line = np.stack([cols - c_col, c_row - rows], axis=1).astype(float).mean(axis=0)
    field = open_env.batch.maps[0].field.force_at(centre)
    assert np.dot(line, field) / (np.linalg.norm(line) * np.linalg.norm(field)) > 0.9
    # The inner part is cut: no line pixel inside the bounding circle.
    radius_px = (np.linalg.norm(flock - centre, axis=1).max() + OBS.blob_radius_m) * OBS.px_per_m
    assert np.hypot(rows - c_row, cols - c_col).min() >= radius_px - 1.5


def test_velocity_line_follows_the_flock(open_env):
    flock = np.array([[24.0, 24.0], [25.0, 24.5], [24.5, 25.5]])
    shepherd = np.array([20.0, 26.0])
    place(open_env, flock, shepherd)
    open_env.state.velocities[0, :3] = [2.0, 0.0]  # moving east
    frame = open_env.batch.current_frames()[0]
    rows, cols = np.nonzero(frame == VALUES.velocity_line)
    c_row, c_col = pixel_of(flock.mean(axis=0), shepherd)
    assert len(cols) >= 5 and (cols > c_col).all() and np.abs(rows - c_row).max() <= 1


def test_rgb_render_draws_the_world(open_env):
    image = open_env.render()
    assert image.dtype == np.uint8 and image.shape == (500, 500, 3)


# ---------------------------------------------------------------------------------------
# reward


def _step_from(env, sheep, shepherd, action):
    place(env, sheep, shepherd)
    return env.step(action)


@pytest.mark.parametrize("direction", [0, 3, 6])
def test_a_waypoint_action_moves_the_shepherd_about_its_distance_and_the_hold_stays(direction):
    import dataclasses

    from herdflow.env.config import ActionParams
    from herdflow.rl.demos import action_forces, predicted_positions

    action = ActionParams(angle_noise_std_deg=0.0, angle_noise_max_deg=0.0, stop=True, waypoint_m=1.5)
    env = HerdEnv.from_scenario(open_map(), n_sheep=3, params=dataclasses.replace(EnvParams(), action=action))
    env.reset(seed=0)
    start = np.array([20.0, 25.0])
    far_sheep = [[40.0, 10.0], [41.0, 10.0], [40.0, 11.0]]  # outside the fear range: they do not matter
    place(env, far_sheep, start)
    env.step(direction)
    end = env.state.shepherd_position[0].copy()
    predicted = predicted_positions(start[None], np.zeros((1, 2)), action_forces(action), env.params.sim, 5, action)
    assert np.allclose(end, predicted[0, direction], atol=1e-9)
    heading = np.array([math.cos(math.radians(45.0 * direction)), math.sin(math.radians(45.0 * direction))])
    assert np.linalg.norm(end - (start + 1.5 * heading)) < 0.5  # it reaches its waypoint's dead zone
    env.step(direction)  # a second waypoint 1.5 m on: two decisions of the paper's action run over 5 m
    assert np.linalg.norm(env.state.shepherd_position[0] - start) < 4.0
    place(env, far_sheep, start)
    env.step(8)  # hold: the waypoint is where the shepherd already is
    assert np.allclose(env.state.shepherd_position[0], start)


def test_the_paper_action_runs_its_whole_decision():
    env = HerdEnv.from_scenario(open_map(), n_sheep=3)
    env.reset(seed=0)
    start = np.array([20.0, 25.0])
    place(env, [[40.0, 10.0], [41.0, 10.0], [40.0, 11.0]], start)
    env.step(0)
    env.step(0)
    assert np.linalg.norm(env.state.shepherd_position[0] - start) > 5.0


def test_projection_reward_sign():
    env = HerdEnv.from_scenario(open_map(), n_sheep=4)
    env.reset(seed=1)
    flock = np.array([[24.0, 24.0], [25.0, 24.0], [24.0, 25.0], [25.0, 25.0]])
    centre = flock.mean(axis=0)
    along = env.batch.maps[0].field.force_at(centre)
    along /= np.linalg.norm(along)
    toward = int(round(math.atan2(along[1], along[0]) / (math.pi / 4))) % 8
    _, reward, *_, info = _step_from(env, flock, centre - 3.0 * along, toward)
    assert info["reward_terms"]["projection"] > 0.3 and reward > 0
    _, reward, *_, info = _step_from(env, flock, centre + 3.0 * along, (toward + 4) % 8)
    assert info["reward_terms"]["projection"] < -0.3 and reward < 0
    # No sheep within the fear range: the no-push penalty, no projection.
    _, reward, *_, info = _step_from(env, flock, centre + [9.0, 0.0], 0)
    assert info["reward_terms"]["projection"] == 0.0
    assert info["reward_terms"]["no_push"] == RewardParams().no_push_penalty


@pytest.mark.parametrize(
    "term, threshold, penalty",
    [
        ("radius", "radius_penalty_m", "radius_penalty"),
        ("distance", "distance_penalty_m", "distance_penalty"),
    ],
)
def test_violations_fire_at_their_thresholds(term, threshold, penalty):
    p = RewardParams()
    limit = getattr(p, threshold)
    values = np.array([limit - 1e-6, limit + 1e-6])
    other = np.zeros(2)
    radius, distance = (values, other) if term == "radius" else (other, values)
    out = evaluate_reward(
        p, np.zeros(2), np.ones(2, dtype=np.int64), radius, distance, np.zeros(2, bool), np.zeros(2, bool)
    )
    assert getattr(out, term).tolist() == [0.0, getattr(p, penalty)]
    assert not out.terminated.any()


@pytest.mark.parametrize("term, threshold", [("radius", "radius_terminate_m"), ("distance", "distance_terminate_m")])
def test_terminations_fire_at_their_thresholds(term, threshold):
    p = RewardParams()
    limit = getattr(p, threshold)
    values = np.array([limit - 1e-6, limit + 1e-6])
    other = np.zeros(2)
    radius, distance = (values, other) if term == "radius" else (other, values)
    out = evaluate_reward(
        p, np.zeros(2), np.ones(2, dtype=np.int64), radius, distance, np.zeros(2, bool), np.zeros(2, bool)
    )
    assert out.terminated.tolist() == [False, True] and out.cause == ["running", term]
    assert out.terminal.tolist() == [0.0, p.failure_reward] and not out.success.any()


PAPER_THRESHOLDS = {
    "radius_penalty_m": 6.0,
    "radius_terminate_m": 8.0,
    "distance_penalty_m": 12.0,
    "distance_terminate_m": 16.0,
}


def test_terminations_end_the_episode_with_failure():
    env = HerdEnv.from_scenario(open_map(), n_sheep=3, reward=PAPER_THRESHOLDS)
    env.reset(seed=2)
    _, reward, terminated, truncated, info = _step_from(env, [[25, 25], [25.5, 25], [25, 25.5]], [5.0, 5.0], 0)
    assert terminated and not truncated and not info["is_success"]
    assert info["termination"] == "distance" and info["reward_terms"]["terminal"] == -20.0
    env.reset(seed=2)
    _, reward, terminated, truncated, info = _step_from(env, [[15, 25], [25, 25], [34, 25]], [25.0, 20.0], 0)
    assert terminated and info["termination"] == "radius" and not info["is_success"]
    assert info["reward_terms"]["terminal"] == -20.0 and info["reward_terms"]["radius"] == -2.0


def test_reaching_the_goal_gives_20_and_success():
    env = HerdEnv.from_scenario(open_map(), n_sheep=3)
    env.reset(seed=4)
    _, reward, terminated, truncated, info = _step_from(env, [[42, 42], [42.5, 42], [42, 42.5]], [38.0, 38.0], 1)
    assert terminated and not truncated and info["is_success"] and info["termination"] == "success"
    assert info["reward_terms"]["terminal"] == 20.0 and reward >= 20.0 - 2.0


def test_reward_constants_are_options():
    env = HerdEnv.from_scenario(open_map(), n_sheep=3, reward={"distance_terminate_m": 30.0})
    env.reset(seed=2)
    _, _, terminated, _, info = _step_from(env, [[25, 25], [25.5, 25], [25, 25.5]], [5.0, 5.0], 0)
    assert not terminated and info["reward_terms"]["distance"] == RewardParams().distance_penalty


def _flock_goal_distance(env) -> float:
    """The flock's mean goal distance, looked up here from the map's grid, sheep by sheep."""
    state, data = env.state, env.batch.maps[0]
    cell = data.field.cell
    values = [data.goal_distance_m[int(y // cell), int(x // cell)] for (x, y) in state.positions[0][state.alive[0]]]
    return float(np.mean(values))


@pytest.mark.parametrize("scale", [0.0, 1.0, 2.5])
def test_the_progress_terms_add_up_to_the_flocks_progress_toward_the_goal(scale):
    env = HerdEnv.from_scenario(open_map(), n_sheep=4, reward={"progress_scale": scale})
    env.reset(seed=3)
    start, total = _flock_goal_distance(env), 0.0
    for step in range(12):
        # The shepherd walks up from behind the start: toward the goal, then away.
        _, reward, terminated, truncated, info = env.step(1 if step < 8 else 5)
        total += info["reward_terms"]["progress"]
        assert reward == pytest.approx(sum(info["reward_terms"].values()))
        assert not (terminated or truncated)
    moved = start - _flock_goal_distance(env)
    assert abs(moved) > 0.1  # the flock did move, so the sum is not zero by accident
    assert total == pytest.approx(scale * moved, abs=1e-9)
    if scale == 0.0:  # the paper's reward: the term is off
        assert total == 0.0


def test_progress_scale_is_checked():
    with pytest.raises(HerdflowError, match="progress_scale"):
        HerdEnv.from_scenario(open_map(), reward={"progress_scale": -1.0})


def test_time_limit_truncates():
    env = HerdEnv.from_scenario(open_map(), n_sheep=3, max_steps=10)
    env.reset(seed=0)
    env.step(0)
    _, reward, terminated, truncated, info = env.step(0)
    assert truncated and not terminated and info["termination"] == "timeout"
    assert info["reward_terms"]["terminal"] == -20.0


# ---------------------------------------------------------------------------------------
# single and vectorised alike


def test_vec_env_equals_single_envs():
    options = dict(scenario=open_map(), n_sheep=(4, 6), randomize_coefficients=True, max_steps=60)
    E, seed = 3, 11
    venv = HerdVecEnv.from_options(E, **options)
    singles = [HerdEnv.from_options(**options) for _ in range(E)]
    venv.seed(seed)
    obs = venv.reset()
    for e, env in enumerate(singles):
        single_obs, info = env.reset(seed=seed + e)
        assert np.array_equal(obs[e], single_obs) and info == venv.reset_infos[e]
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(30):
        actions = rng.integers(8, size=E)
        obs, rewards, dones, infos = venv.step(actions)
        for e, env in enumerate(singles):
            single_obs, reward, terminated, truncated, info = env.step(int(actions[e]))
            assert rewards[e] == np.float32(reward) and dones[e] == (terminated or truncated)
            assert infos[e]["TimeLimit.truncated"] == (truncated and not terminated)
            if dones[e]:
                ends += 1
                assert np.array_equal(infos[e]["terminal_observation"], single_obs)
                single_obs, _ = env.reset()
            assert np.array_equal(obs[e], single_obs)
    assert ends >= E  # every slot went through an automatic reset


def test_perturbed_family_draws_a_new_map_per_episode():
    env = HerdEnv.from_family("three-layer", variants=[2], perturb=True, n_sheep=5)
    fences = []
    for seed in (0, 1):
        env.reset(seed=seed)
        fences.append(env.batch.maps[0].scenario.obstacles[0].polygon)
    assert fences[0] != fences[1]
    env.reset(seed=0)
    assert env.batch.maps[0].scenario.obstacles[0].polygon == fences[0]  # seeded: the same map again


def test_field_parameters_from_a_field_stage_file(tmp_path):
    import json

    path = tmp_path / "field.json"
    path.write_text(
        json.dumps(
            {
                "alpha": 1.0,
                "beta": 0.35,
                "gamma": 21.0,
                "delta": 0.4,
                "field": {
                    "alpha": 1.0,
                    "beta": 0.35,
                    "gamma": 21.0,
                    "delta": 0.4,
                    "cell": 0.5,
                    "grad_radius": 1.0,
                    "force_scale": 0.05,
                    "max_force": 10.0,
                    "d_goal_max_cells": 120.0,
                },
            }
        )
    )
    env = HerdEnv.from_scenario(open_map(), n_sheep=3, field=str(path))
    env.reset(seed=0)
    params = env.batch.maps[0].field.params
    assert (params.beta, params.gamma, params.delta) == (0.35, 21.0, 0.4)
    env = HerdEnv.from_scenario(open_map(), n_sheep=3, field={"beta": 0.8})
    env.reset(seed=0)
    assert env.batch.maps[0].field.params.beta == 0.8
    path.write_text(json.dumps({"alpha": 1.0, "beta": 0.3}))
    with pytest.raises(HerdflowError, match="gamma: missing"):
        HerdEnv.from_scenario(open_map(), field=str(path))


def test_reset_options_change_one_episode():
    env = HerdEnv.from_scenario(open_map(), n_sheep=5)
    _, info = env.reset(seed=0, options={"n_sheep": 3, "scenario": open_map(name="other")})
    assert info["n_sheep"] == 3 and info["scenario"] == "other" and env.state.alive[0].sum() == 3
    _, info = env.reset(seed=0)
    assert info["n_sheep"] == 5 and info["scenario"] == "open"


def test_bad_options_are_typed_errors():
    with pytest.raises(HerdflowError, match="n_sheep"):
        HerdEnv.from_scenario(open_map(), n_sheep=(6, 4))
    with pytest.raises(HerdflowError, match="perturb"):
        HerdEnv.from_family("lattice", perturb=True)
    env = HerdEnv.from_scenario(open_map(), n_sheep=3)
    env.reset(seed=0)
    with pytest.raises(HerdflowError, match="action"):
        env.step(8)


# ---------------------------------------------------------------------------------------
# command line and bench


def test_env_show_writes_world_and_observation(tmp_path):
    from typer.testing import CliRunner

    from herdflow.scenario import save_scenario
    from stages.cli import app

    scenario = tmp_path / "open.yaml"
    save_scenario(open_map(), scenario)
    env = gymnasium.make("herdflow/Herd-v0", scenario=str(scenario))  # a scenario file, as users pass it
    assert env.reset(seed=0)[1]["scenario"] == "open"
    out = tmp_path / "env.png"
    result = CliRunner().invoke(app, ["env", "show", str(scenario), "--out", str(out), "--steps", "2"])
    assert result.exit_code == 0, result.output
    image = cv2.imread(str(out))
    assert image is not None and image.shape[1] > 500 + 5 * 84  # world and the enlarged frame side by side


def test_env_show_bad_scenario_is_a_typed_error(tmp_path):
    from typer.testing import CliRunner

    from stages.cli import app

    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nname: [unclosed\n")
    out = tmp_path / "x.png"
    # stages.cli.main turns this error into one "error: ..." line and exit code 2.
    result = CliRunner().invoke(app, ["env", "show", str(bad), "--out", str(out)])
    assert isinstance(result.exception, HerdflowError) and str(result.exception).startswith(f"{bad}:")
    assert not out.exists()


def test_bench_env_rows():
    from herdflow.bench import BENCHES

    rows = BENCHES["env"](0.05)
    assert [r["env"] for r in rows] == ["single", "vectorised"] and rows[1]["episodes"] == 16
    assert all(r["agent_steps_per_s"] > 0 for r in rows)


def open_env_drawn_with(n_sheep: int, **observation) -> HerdEnv:
    """An env on the open map whose frames use these observation settings, reset with seed 0."""
    import dataclasses

    defaults = EnvParams()
    params = dataclasses.replace(defaults, observation=dataclasses.replace(defaults.observation, **observation))
    env = HerdEnv.from_scenario(open_map(), n_sheep=n_sheep, params=params)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("from_circle", [False, True])
def test_the_field_line_of_a_wide_flock_starts_at_its_circle(from_circle):
    env = open_env_drawn_with(3, lines_from_circle=from_circle)
    flock = np.array([[15.0, 25.0], [25.0, 25.0], [35.0, 25.0]])  # 10 m radius: an 11 m bounding circle
    centre = flock.mean(axis=0)
    field = env.batch.maps[0].field.force_at(centre)
    shepherd = centre + 14.0 * field / np.linalg.norm(field)  # 14 m out along the field
    frame = place(env, flock, shepherd)
    rows, cols = np.nonzero(frame == VALUES.field_line)
    if not from_circle:
        # The paper's rule: the doubled 5 m line lies inside the circle, so nothing is drawn.
        assert len(rows) == 0
        return
    assert len(rows) >= 5
    c_row, c_col = pixel_of(centre, shepherd)
    distance_px = np.hypot(rows - c_row, cols - c_col)
    radius_px = (10.0 + OBS.blob_radius_m) * OBS.px_per_m
    assert distance_px.min() >= radius_px - 1.5
    line = np.stack([cols - c_col, c_row - rows], axis=1).astype(float).mean(axis=0)
    assert np.dot(line, field) / (np.linalg.norm(line) * np.linalg.norm(field)) > 0.9


@pytest.mark.parametrize("goal_circle", [False, True])
def test_the_goal_circle_shows_the_goal_discs_edge(goal_circle):
    env = open_env_drawn_with(1, goal_circle=goal_circle)
    goal = np.array([42.0, 42.0])
    shepherd = goal + np.array([-6.0, -2.0])  # the 5 m goal disc in view, its centre off the shepherd
    frame = place(env, [[10.0, 10.0]], shepherd)
    rows, cols = np.nonzero(frame == VALUES.goal)
    g_row, g_col = pixel_of(goal, shepherd)
    if not goal_circle:
        assert list(zip(rows, cols)) == [(g_row, g_col)]  # the paper's single pixel
        return
    distance_px = np.hypot(rows - g_row, cols - g_col)
    ring = distance_px[distance_px > 0]
    radius_px = 5.0 * OBS.px_per_m
    assert len(ring) > 60 and np.all(np.abs(ring - radius_px) <= 1.5)  # the disc's edge, nothing inside it
    assert frame[g_row, g_col] == VALUES.goal
