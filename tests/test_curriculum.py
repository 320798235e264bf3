"""The curricula: head starts along the field (reset options ``flock_advance_m``, ``flock_back_m``,
``max_steps``), the linear schedule and the reverse curriculum that grows with success."""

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
from herdflow.rl.curriculum import (
    ADVANCE_OPTION,
    BACK_OPTION,
    LIMIT_OPTION,
    REACH_ATTRIBUTE,
    FlockAdvanceCurriculum,
    GoalEdgeCurriculum,
)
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

    from herdflow.loader import load_params
    from herdflow.training.settings import stage_params_from

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    params["train"][key] = value
    with pytest.raises(ParamsError, match=f"train.{key}"):
        stage_params_from(params)


def test_the_train_stage_runs_its_training_episodes_on_the_curriculum(tmp_path):
    from test_rl import _tiny_train_params

    from herdflow.training.run import train

    params = _tiny_train_params(
        max_steps=20, budget_s=None, expert="none", curriculum_advance_m=40.0, curriculum_steps=16, eval_every=1_000
    )
    model = train(params, tmp_path, device="cpu", progress=False)
    herd_env = model.get_env().venv  # VecMonitor around the training HerdVecEnv
    curriculum = herd_env.reset_options
    assert isinstance(curriculum, FlockAdvanceCurriculum)
    assert curriculum.agent_steps == model.num_timesteps == 32 and curriculum.bound() == 0.0


# -- the reverse curriculum ---------------------------------------------------------------


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(back=st.floats(0.0, 200.0))
def test_counting_back_from_the_goal_is_the_head_start_that_leaves_that_much_path(fence_map, back):
    scenario, field = fence_map
    _, reach = advance_start(scenario, field, 1e6)  # as far as the disc may go: the goal's edge
    moved, advanced = advance_start(scenario, field, back, from_goal=True)
    # The same path: the advance that leaves `back` metres (a path point at or before it).
    assert advanced == advance_start(scenario, field, max(reach - back, 0.0))[1]
    assert 0.0 <= advanced <= reach and reach - advanced >= min(back, reach) - 1e-9  # never nearer than asked
    assert reach - advanced <= back + 2.0 * field.cell * np.sqrt(2)  # hops are a cell or two
    if back >= reach:
        assert moved is scenario  # farther back than the path is long: the map's own start


def test_flock_back_starts_the_flock_near_the_goal_and_max_steps_shortens_the_episode():
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=4)
    _, plain = env.reset(seed=3)
    plain_distance = np.linalg.norm(env.state.flock_center()[0] - env.state.goal_center[0])
    _, info = env.reset(seed=3, options={BACK_OPTION: 2.0, LIMIT_OPTION: 25})
    state = env.state
    near_distance = np.linalg.norm(state.flock_center()[0] - state.goal_center[0])
    assert info[ADVANCE_OPTION] > 0.0 and near_distance < plain_distance
    assert info["max_steps"] == 25 and int(state.max_steps[0]) == 25 < plain["max_steps"]
    assert not FlockSimulator.inside_obstacles(state, state.positions).any()
    for _ in range(5):  # 5 decisions of 5 simulation steps: the shortened limit
        _, _, terminated, truncated, step_info = env.step(0)
        if terminated or truncated:
            break
    assert terminated or truncated
    assert terminated or step_info["sim_step"] == 25
    # A limit above the env's own changes nothing: an option shortens episodes, never lengthens them.
    _, longer = env.reset(seed=3, options={LIMIT_OPTION: 10 * plain["max_steps"]})
    assert longer["max_steps"] == plain["max_steps"]


@pytest.mark.parametrize(
    "options, field",
    [
        ({BACK_OPTION: -1.0}, "flock_back_m"),
        ({BACK_OPTION: "near"}, "flock_back_m"),
        ({BACK_OPTION: 3.0, ADVANCE_OPTION: 3.0}, "exclude each other"),
        ({LIMIT_OPTION: 0}, "max_steps"),
        ({LIMIT_OPTION: 2.5}, "max_steps"),
        ({LIMIT_OPTION: True}, "max_steps"),
    ],
)
def test_bad_reverse_curriculum_options_are_typed_errors(options, field):
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=3)
    with pytest.raises(HerdflowError, match=field):
        env.reset(seed=0, options=options)


@given(
    start=st.floats(1.0, 50.0),
    grow=st.floats(1.0, 20.0),
    promote_at=st.floats(0.05, 1.0),
    window=st.integers(1, 12),
    outcomes=st.lists(st.booleans(), max_size=80),
)
def test_the_reach_grows_exactly_when_a_full_window_wins_often_enough(start, grow, promote_at, window, outcomes):
    curriculum = GoalEdgeCurriculum(start, grow, promote_at, window, 100.0, seed=0)
    reach, pending = start, []
    for success in outcomes:
        pending = [*pending, success][-window:]
        grew = curriculum.record(success)
        # The rule, written out: a full window whose success rate reaches promote_at.
        expected = len(pending) == window and np.mean(pending) >= promote_at
        assert grew == expected
        if expected:
            reach, pending = reach + grow, []  # the window starts afresh
        assert curriculum.reach_m == pytest.approx(reach)


@given(reach=st.floats(0.5, 150.0), steps_per_m=st.floats(1.0, 500.0), seed=st.integers(0, 2**16))
def test_reverse_curriculum_draws_stay_within_the_reach_and_their_limits_follow(reach, steps_per_m, seed):
    curriculum = GoalEdgeCurriculum(reach, 10.0, 0.5, 4, steps_per_m, seed=seed)
    draws = [curriculum(slot) for slot in range(6)]
    assert all(0.0 <= d[BACK_OPTION] <= reach for d in draws)
    assert all(d[LIMIT_OPTION] == int(np.ceil(steps_per_m * (d[BACK_OPTION] + 10.0))) for d in draws)
    again = GoalEdgeCurriculum(reach, 10.0, 0.5, 4, steps_per_m, seed=seed)
    assert [again(slot) for slot in range(6)] == draws  # seeded


@pytest.mark.parametrize(
    "args",
    [
        (0.0, 10.0, 0.5, 4, 100.0),
        (5.0, 0.0, 0.5, 4, 100.0),
        (5.0, 10.0, 0.0, 4, 100.0),
        (5.0, 10.0, 1.5, 4, 100.0),
        (5.0, 10.0, 0.5, 0, 100.0),
        (5.0, 10.0, 0.5, 4, 0.0),
    ],
)
def test_a_bad_reverse_curriculum_is_refused(args):
    with pytest.raises(ValueError):
        GoalEdgeCurriculum(*args)


@pytest.mark.parametrize(
    "key, value",
    [
        ("goal_curriculum_m", -1.0),
        ("goal_curriculum_grow_m", 0.0),
        ("goal_curriculum_promote_at", 1.5),
        ("goal_curriculum_window", 0),
        ("goal_curriculum_steps_per_m", -3.0),
    ],
)
def test_bad_reverse_curriculum_params_name_the_field(key, value):
    from pathlib import Path

    from herdflow.loader import load_params
    from herdflow.training.settings import stage_params_from

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    params["train"][key] = value
    with pytest.raises(ParamsError, match=f"train.{key}"):
        stage_params_from(params)


def test_two_curricula_at_once_are_refused():
    from pathlib import Path

    from herdflow.loader import load_params
    from herdflow.training.settings import stage_params_from

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    params["train"].update(curriculum_advance_m=20.0, goal_curriculum_m=10.0)
    with pytest.raises(ParamsError, match="train.goal_curriculum_m"):
        stage_params_from(params)


def test_the_train_stage_feeds_the_reverse_curriculum_and_a_resume_keeps_its_reach(tmp_path):
    from test_rl import _tiny_train_params

    from herdflow.training.run import train

    # Every episode lasts 10 simulation steps (2 decisions) and fails: a window of 1 and a
    # success rate of 1 never promote; the reach stays, and travels in the checkpoint.
    params = _tiny_train_params(
        max_steps=10,
        budget_s=None,
        expert="none",
        goal_curriculum_m=7.0,
        goal_curriculum_window=1,
        goal_curriculum_promote_at=1.0,
        eval_every=1_000,
        checkpoint_every=16,
    )
    model = train(params, tmp_path, device="cpu", progress=False)
    curriculum = model.get_env().venv.reset_options
    assert isinstance(curriculum, GoalEdgeCurriculum) and curriculum.reach_m == 7.0
    assert all(BACK_OPTION not in info and 0 < info["max_steps"] <= 10 for info in model.get_env().venv.reset_infos)
    assert getattr(model, REACH_ATTRIBUTE) == 7.0
    # A checkpoint carries the reach: pretend the run had grown it, then resume.
    from herdflow.rl.dqn import HerdDQN
    from herdflow.rl.runs import last_checkpoint

    checkpoint = last_checkpoint(tmp_path / "checkpoints")
    saved = HerdDQN.load(checkpoint, device="cpu")
    setattr(saved, REACH_ATTRIBUTE, 27.0)
    saved.save(checkpoint)
    resumed = train(params, tmp_path, timesteps=64, resume=True, device="cpu", progress=False)
    assert resumed.get_env().venv.reset_options.reach_m == 27.0
