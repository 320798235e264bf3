"""The curriculum: head starts along the field (reset option ``flock_advance_m``) and their schedule."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_scenario
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from herdflow.env.herd_env import HerdEnv
from herdflow.env.maps import advance_start
from herdflow.env.vec_env import HerdVecEnv
from herdflow.errors import HerdflowError, ParamsError
from herdflow.field import PotentialField
from herdflow.rl.curriculum import ADVANCE_OPTION, FlockAdvanceCurriculum
from herdflow.sim import FlockSimulator


@pytest.fixture(scope="module")
def fence_map():
    """The one-fence map (start below the fence, goal above it) and its field."""
    scenario = make_scenario()
    return scenario, PotentialField.build(scenario)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(metres=st.floats(0.0, 200.0))
def test_a_head_start_moves_the_start_down_the_field_and_never_into_the_goal(fence_map, metres):
    scenario, field = fence_map
    moved, advanced = advance_start(scenario, field, metres)
    assert 0.0 <= advanced <= metres
    if advanced == 0.0:
        assert moved is scenario
        return
    start, goal = np.asarray(moved.start.center), np.asarray(scenario.goal.center)
    assert np.linalg.norm(start - goal) >= scenario.goal.radius + scenario.start.radius
    cell = tuple(field.cells_of(start))
    assert not field.blocked[cell]
    # Down the field: the new start's potential is below the old one's.
    assert field.potential[cell] < field.potential[tuple(field.cells_of(np.asarray(scenario.start.center)))]
    assert moved.start.radius == scenario.start.radius and moved.obstacles == scenario.obstacles


def test_the_head_start_is_monotone_and_stops_short_of_the_goal(fence_map):
    scenario, field = fence_map
    advances = [advance_start(scenario, field, m)[1] for m in (5.0, 10.0, 20.0, 40.0, 500.0)]
    assert advances == sorted(advances) and advances[0] > 3.0
    assert advance_start(scenario, field, 1000.0)[1] == advances[-1]  # the room runs out, then stays
    potentials = [
        field.potential[tuple(field.cells_of(np.asarray(advance_start(scenario, field, m)[0].start.center)))]
        for m in (5.0, 10.0, 20.0, 40.0)
    ]
    assert potentials == sorted(potentials, reverse=True)


def test_the_shepherd_starts_behind_the_moved_flock_on_the_fields_path(fence_map):
    scenario, field = fence_map
    moved, advanced = advance_start(scenario, field, 30.0)
    assert advanced > 20.0 and moved.shepherd is not None
    shepherd, start = np.asarray(moved.shepherd), np.asarray(moved.start.center)
    # Up the field from the flock (where it came from) and free.
    assert field.potential[tuple(field.cells_of(shepherd))] > field.potential[tuple(field.cells_of(start))]
    assert not field.blocked[tuple(field.cells_of(shepherd))]
    # The map's own start distance: default_shepherd_start puts it radius + 2 m from the centre.
    assert np.linalg.norm(shepherd - start) <= scenario.start.radius + 2.0 + 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sheep_of_a_head_start_episode_start_outside_obstacles_at_step_zero(seed):
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=6)
    _, plain = env.reset(seed=seed)
    plain_center = env.state.flock_center()[0]
    _, info = env.reset(seed=seed, options={ADVANCE_OPTION: 30.0})
    state = env.state
    assert ADVANCE_OPTION not in plain and info[ADVANCE_OPTION] > 20.0 and state.step[0] == 0
    assert not FlockSimulator.inside_obstacles(state, state.positions).any()
    assert not FlockSimulator.inside_obstacles(state, state.shepherd_position[:, None, :]).any()
    # The fence lies between start and goal: compare along the field, not in a straight line.
    field = env.batch.maps[0].field
    potential = [field.potential[tuple(field.cells_of(c))] for c in (state.flock_center()[0], plain_center)]
    assert potential[0] < potential[1]


def test_a_zero_head_start_is_the_plain_episode():
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=5)
    obs_plain, info_plain = env.reset(seed=4)
    positions = env.state.positions.copy()
    obs_zero, info_zero = env.reset(seed=4, options={ADVANCE_OPTION: 0.0})
    assert np.array_equal(obs_plain, obs_zero) and np.array_equal(positions, env.state.positions)
    assert info_zero.pop(ADVANCE_OPTION) == 0.0 and info_zero == info_plain


@pytest.mark.parametrize("bad", [-1.0, True, "far", float("nan")])
def test_a_bad_head_start_is_a_typed_error(bad):
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=3)
    with pytest.raises(HerdflowError, match="flock_advance_m"):
        env.reset(seed=0, options={ADVANCE_OPTION: bad})


@given(
    max_advance=st.floats(0.0, 150.0),
    anneal=st.integers(1, 10_000),
    steps=st.integers(0, 20_000),
    seed=st.integers(0, 2**16),
)
@settings(max_examples=60, deadline=None)
def test_the_curriculum_draws_below_a_bound_that_falls_linearly_to_zero(max_advance, anneal, steps, seed):
    curriculum = FlockAdvanceCurriculum(max_advance, anneal, seed=seed)
    curriculum.agent_steps = steps
    bound = max_advance * max(0.0, 1.0 - steps / anneal)
    assert curriculum.bound() == pytest.approx(bound)
    draws = [curriculum(slot) for slot in range(5)]
    if bound <= 0.0:
        assert draws == [None] * 5
        return
    values = [d[ADVANCE_OPTION] for d in draws]
    assert all(0.0 <= v <= bound for v in values)
    again = FlockAdvanceCurriculum(max_advance, anneal, seed=seed)
    again.agent_steps = steps
    assert [again(slot)[ADVANCE_OPTION] for slot in range(5)] == values  # seeded: the same draws


@pytest.mark.parametrize("max_advance, anneal", [(-1.0, 10), (10.0, 0)])
def test_a_bad_curriculum_is_refused(max_advance, anneal):
    with pytest.raises(ValueError):
        FlockAdvanceCurriculum(max_advance, anneal)


def test_automatic_resets_of_the_vec_env_take_the_curriculums_head_starts():
    venv = HerdVecEnv.from_scenario(2, make_scenario(), n_sheep=3, max_steps=10)
    curriculum = FlockAdvanceCurriculum(30.0, 1_000, seed=0)
    curriculum.attach(venv)
    venv.seed(0)
    venv.reset()
    assert all(0.0 <= info[ADVANCE_OPTION] <= 30.0 for info in venv.reset_infos)
    curriculum.agent_steps = 500  # the bound is now 15 m
    ended = 0
    for _ in range(2):  # 10 simulation steps: two decisions of 5
        _, _, dones, _ = venv.step(np.zeros(2, dtype=np.int64))
        ended += int(dones.sum())
    assert ended == 2  # both slots timed out and were reset
    assert all(0.0 <= info[ADVANCE_OPTION] <= 15.0 for info in venv.reset_infos)
    curriculum.agent_steps = 1_000  # the full task from now on: no options at all
    for _ in range(2):
        venv.step(np.zeros(2, dtype=np.int64))
    assert all(ADVANCE_OPTION not in info for info in venv.reset_infos)


@pytest.mark.parametrize("key, value", [("curriculum_advance_m", -5.0), ("curriculum_steps", 0)])
def test_bad_curriculum_params_name_the_field(key, value):
    from pathlib import Path

    from herdflow.params import load_params
    from stages.train import stage_params_from

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    params["train"][key] = value
    with pytest.raises(ParamsError, match=f"train.{key}"):
        stage_params_from(params)


def test_the_train_stage_runs_its_training_episodes_on_the_curriculum(tmp_path):
    from test_rl import _tiny_train_params

    from stages.train import train

    params = _tiny_train_params(
        max_steps=20, budget_s=None, expert="none", curriculum_advance_m=40.0, curriculum_steps=16, eval_every=1_000
    )
    model = train(params, tmp_path, device="cpu", progress=False)
    herd_env = model.get_env().venv  # VecMonitor around the training HerdVecEnv
    curriculum = herd_env.reset_options
    assert isinstance(curriculum, FlockAdvanceCurriculum)
    assert curriculum.agent_steps == model.num_timesteps == 32 and curriculum.bound() == 0.0
