"""The state observation (``env.observation.kind: state``): the flock's geometry as numbers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import make_scenario
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env

from herdflow.env.config import EnvParams, env_params_from_params
from herdflow.env.herd_env import HerdEnv
from herdflow.env.state import POSITION_SCALE_M, SUMMARY_COLUMNS, obstacle_distances, state_observation, state_size
from herdflow.env.vec_env import HerdVecEnv
from herdflow.errors import ParamsError
from herdflow.sim import FlockSimulator, SimParams

STATE = dataclasses.replace(EnvParams(), observation=dataclasses.replace(EnvParams().observation, kind="state"))
OPEN = make_scenario(name="open", obstacles=[], start={"center": [25.0, 25.0], "radius": 3.0})


def _state(scenario, n_sheep: int = 5, episodes: int = 1):
    return FlockSimulator(SimParams()).reset([scenario] * episodes, seeds=list(range(episodes)), n_sheep=n_sheep)


@settings(max_examples=40, deadline=None)
@given(
    x=st.floats(1.0, 49.0),
    y=st.floats(1.0, 49.0),
    range_m=st.floats(1.0, 80.0),
)
def test_rays_in_an_open_world_end_at_its_walls(x, y, range_m):
    state = _state(OPEN)
    state.shepherd_position[0] = (x, y)
    rays = obstacle_distances(state, 4, range_m)[0]  # +x, +y, -x, -y
    np.testing.assert_allclose(rays, np.minimum([50.0 - x, 50.0 - y, x, y], range_m), atol=1e-9)


def test_a_ray_stops_at_the_first_obstacle_edge_it_crosses():
    state = _state(make_scenario())  # the fence spans x 0..35 at y 20..21.5
    state.shepherd_position[0] = (10.0, 15.0)
    up = obstacle_distances(state, 4, 50.0)[0, 1]
    assert up == pytest.approx(5.0)
    state.shepherd_position[0] = (40.0, 15.0)  # beside the fence's end: the ray passes it
    assert obstacle_distances(state, 4, 50.0)[0, 1] == pytest.approx(35.0)


@settings(max_examples=30, deadline=None)
@given(
    alive=st.lists(st.booleans(), min_size=6, max_size=6),
    seed=st.integers(0, 1000),
    listed=st.integers(1, 8),
)
def test_rows_list_the_nearest_living_sheep_first_and_zeros_after_the_last(alive, seed, listed):
    state = _state(OPEN, n_sheep=6)
    rng = np.random.default_rng(seed)
    state.positions[0] = rng.uniform(5, 45, (6, 2))
    state.alive[0] = alive
    zeros = np.zeros((1, 2))
    row = state_observation(state, zeros, np.zeros(1), zeros, zeros, listed, 0, 10.0)[0]
    offsets = row[SUMMARY_COLUMNS:].reshape(listed, 2) * POSITION_SCALE_M
    living = state.positions[0][np.asarray(alive)] - state.shepherd_position[0]
    shown = min(listed, len(living))
    expected = living[np.argsort(np.linalg.norm(living, axis=1))][:shown]
    np.testing.assert_allclose(offsets[:shown], expected, rtol=1e-5, atol=1e-5)
    assert not offsets[shown:].any()


def test_the_state_env_keeps_the_gymnasium_contract_and_its_declared_space():
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=5, params=STATE)
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert env.observation_space.shape == (state_size(8, 16),) and env.observation_space.contains(obs)


def test_a_vec_env_slot_observes_as_the_single_env_seeded_alike():
    venv = HerdVecEnv.from_scenario(3, make_scenario(), n_sheep=5, params=STATE)
    venv.seed(4)
    batch = venv.reset()
    actions = [[0, 3, 6], [1, 1, 2], [5, 7, 4]]
    rows = [batch]
    for step in actions:
        rows.append(venv.step(np.array(step))[0])
    for slot in range(3):
        env = HerdEnv.from_scenario(make_scenario(), n_sheep=5, params=STATE)
        single = [env.reset(seed=4 + slot)[0]]
        for step in actions:
            single.append(env.step(step[slot])[0])
        np.testing.assert_array_equal(np.stack(single), np.stack([r[slot] for r in rows]))


def test_an_unknown_observation_kind_names_the_field():
    with pytest.raises(ParamsError, match=r"env\.observation\.kind: expected one of frames, state, got 'pixels'"):
        env_params_from_params({"env": {"observation": {"kind": "pixels"}}})
