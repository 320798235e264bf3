"""Learning from demonstrations: the rule's demonstrations, DQfD replay and margin loss, other setups, budgets."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_util import make_vec_env

from herdflow.bench.cue_env import CueEnv
from herdflow.errors import HerdflowError, ParamsError
from herdflow.loader import dataclass_from_section
from herdflow.rl import demos as demo_io
from herdflow.rl.bc import action_agreement, clone_behaviour
from herdflow.rl.buffers import DemoPrioritizedReplayBuffer
from herdflow.rl.config import learner_params_from
from herdflow.rl.dqn import HerdDQN

th.set_num_threads(1)
ROOT = Path(__file__).parents[1]
# The frames recipe: demonstrations and the Nature CNN (params.yaml is the state learner).
FRAMES = ROOT / "experiments" / "params" / "frames.yaml"


def fake_demos(
    episodes: int = 3, length: int = 5, shape=(4, 4), depth: int = 1, seed: int = 0
) -> demo_io.Demonstrations:
    """Episodes whose frames carry their own frame number (so gathers can be checked)."""
    rng = np.random.default_rng(seed)
    n = episodes * (length + 1)
    frames = np.zeros((n, *shape), dtype=np.uint8)
    frames[:] = np.arange(n, dtype=np.uint8).reshape(-1, *([1] * len(shape)))
    first = np.repeat(np.arange(episodes) * (length + 1), length + 1)
    newest = np.arange(n)
    stacks = np.maximum(newest[:, None] - np.arange(depth - 1, -1, -1)[None, :], first[:, None])
    index = np.concatenate([k * (length + 1) + np.arange(length) for k in range(episodes)])
    dones = np.zeros(episodes * length, dtype=bool)
    dones[length - 1 :: length] = True
    return demo_io.Demonstrations(
        frames=frames,
        stacks=stacks,
        obs_index=index,
        actions=rng.integers(0, 3, size=len(index)),
        rewards=rng.normal(size=len(index)).astype(np.float32),
        dones=dones,
        episode=np.repeat(np.arange(episodes), length),
        episode_success=np.ones(episodes, dtype=bool),
    )


def demo_buffer(demos, size: int = 8, **kwargs) -> DemoPrioritizedReplayBuffer:
    space = spaces.Box(0, 255, shape=demos.observation_shape, dtype=np.uint8)
    buffer = DemoPrioritizedReplayBuffer(size, space, spaces.Discrete(3), device="cpu", **kwargs)
    buffer.add_demonstrations(demos)
    return buffer


def add_agent(buffer, count: int, value: int = 200) -> None:
    shape = buffer.obs_shape
    for k in range(count):
        obs = np.full((1, *shape), value, dtype=np.uint8)
        buffer.add(obs, obs, np.array([[1]]), np.array([0.5]), np.array([False]), [{}])


def test_demonstration_n_step_returns_stop_at_their_episodes_end():
    demos = fake_demos(episodes=3, length=5)
    buffer = demo_buffer(demos, n_steps=3, gamma=0.5)
    add_agent(buffer, 4)
    leaves = buffer.agent_leaves + np.arange(len(demos))
    samples = buffer._samples_at(leaves, np.ones(len(leaves)))
    for k in range(len(demos)):
        same = [j for j in range(k, min(k + 3, len(demos))) if demos.episode[j] == demos.episode[k]]
        ret = sum(0.5**i * float(demos.rewards[j]) for i, j in enumerate(same))
        assert samples.rewards[k, 0].item() == pytest.approx(ret, rel=1e-5)
        assert samples.discounts[k, 0].item() == pytest.approx(0.5 ** len(same))
        assert samples.dones[k, 0].item() == float(demos.dones[same[-1]])
        assert np.array_equal(samples.next_observations[k].numpy(), demos.next_observation(np.array([same[-1]]))[0])
    # A mixed batch carries the discounts of both parts.
    mixed = buffer.sample(24)
    assert mixed.discounts.shape == (24, 1)


# --------------------------------------------------------------------------- rule actions


def shepherd_settings(stop: bool = False, directions: int = 8):
    from herdflow.env.config import ActionParams
    from herdflow.sim import SimParams

    return ActionParams(directions=directions, stop=stop), SimParams()


@settings(max_examples=50, deadline=None)
@given(st.floats(-math.pi, math.pi), st.integers(4, 16), st.booleans())
def test_a_far_target_gets_the_nearest_direction(angle, directions, stop):
    action, sim = shepherd_settings(stop, directions)
    target = 40.0 * np.array([[math.cos(angle), math.sin(angle)]])
    chosen = int(demo_io.rule_actions(target, np.zeros((1, 2)), np.zeros((1, 2)), action, sim, 5)[0])
    step = 2 * math.pi / directions
    gap = abs((angle - chosen * step + math.pi) % (2 * math.pi) - math.pi)
    assert 0 <= chosen < directions and gap <= step / 2 + 1e-9


def test_a_shepherd_at_its_target_stops_when_it_can():
    action, sim = shepherd_settings(stop=True)
    here = np.array([[10.0, 10.0]])
    assert demo_io.rule_actions(here, here, np.zeros((1, 2)), action, sim, 5).tolist() == [8]
    # Without the stop action it takes some direction (there is nothing better).
    action, _ = shepherd_settings(stop=False)
    assert 0 <= demo_io.rule_actions(here, here, np.zeros((1, 2)), action, sim, 5)[0] < 8


@settings(max_examples=30, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(1.0, 3.0))
def test_waypoint_actions_head_for_a_far_target_and_hold_at_it(angle, waypoint_m):
    from herdflow.env.config import ActionParams
    from herdflow.sim import SimParams

    action, sim = ActionParams(stop=True, waypoint_m=waypoint_m), SimParams()
    target = 40.0 * np.array([[math.cos(angle), math.sin(angle)]])
    chosen = int(demo_io.rule_actions(target, np.zeros((1, 2)), np.zeros((1, 2)), action, sim, 5)[0])
    gap = abs((angle - chosen * math.pi / 4 + math.pi) % (2 * math.pi) - math.pi)
    assert chosen < 8 and gap <= math.pi / 8 + 1e-9
    here = np.array([[10.0, 10.0]])
    assert demo_io.rule_actions(here, here, np.zeros((1, 2)), action, sim, 5).tolist() == [8]


@settings(max_examples=30, deadline=None)
@given(st.floats(-15.0, 15.0), st.floats(-15.0, 15.0), st.floats(1.0, 3.0))
def test_labels_from_rest_depend_on_positions_only(vx, vy, waypoint_m):
    from herdflow.env.config import ActionParams
    from herdflow.sim import SimParams

    action, sim = ActionParams(stop=True, waypoint_m=waypoint_m), SimParams()
    target, here = np.array([[3.0, -2.0]]), np.zeros((1, 2))
    moving = demo_io.rule_actions(target, here, np.array([[vx, vy]]), action, sim, 5, momentum=False)
    assert moving.tolist() == demo_io.rule_actions(target, here, np.zeros((1, 2)), action, sim, 5).tolist()


def test_predicted_positions_follow_the_simulators_shepherd_update():
    _, sim = shepherd_settings()
    forces = np.array([[15.0, 0.0], [0.0, 0.0]])
    v0 = np.array([[1.0, 2.0]])
    end = demo_io.predicted_positions(np.zeros((1, 2)), v0, forces, sim, 1)
    v1 = v0 + sim.dt * (forces - sim.shepherd_damping * v0) / sim.shepherd_mass
    assert np.allclose(end[0], sim.dt * v1)
    # The speed cap holds however long the force acts.
    far = demo_io.predicted_positions(np.zeros((1, 2)), np.zeros((1, 2)), forces[:1] * 100, sim, 50)
    assert far[0, 0, 0] <= 50 * sim.dt * sim.shepherd_max_speed + 1e-9


# --------------------------------------------------------------------------- demonstrations


def test_demonstrations_store_each_observation_once_and_round_trip(tmp_path):
    demos = fake_demos()
    demos = fake_demos(depth=4)
    assert len(demos) == 15 and demos.n_episodes == 3 and len(demos.frames) == 18
    assert demos.observation_shape == (4, 4, 4)
    # The next observation of the last step of episode 0 ends in that episode's terminal frame.
    assert demos.next_observation(np.array([4]))[0, :, 0, 0].tolist() == [2, 3, 4, 5]
    # An episode's first observation repeats its first frame.
    assert demos.observation(np.array([5]))[0, :, 0, 0].tolist() == [6, 6, 6, 6]
    path = tmp_path / "demos.npz"
    demo_io.save(demos, path)
    back = demo_io.load(path, observation_shape=(4, 4, 4))
    for key in demo_io.FILE_KEYS:
        assert np.array_equal(getattr(back, key), getattr(demos, key)), key
    assert [p.name for p in tmp_path.iterdir()] == ["demos.npz"]  # no temporary left beside it
    assert len(back.take_episodes(2)) == 10 and back.take_episodes(2).n_episodes == 2


def test_demonstrations_file_errors_name_the_file(tmp_path):
    with pytest.raises(HerdflowError, match="not found"):
        demo_io.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(HerdflowError, match="not a demonstrations file"):
        demo_io.load(tmp_path / "other.npz")
    demo_io.save(fake_demos(), tmp_path / "small.npz")
    with pytest.raises(HerdflowError, match="observe"):
        demo_io.load(tmp_path / "small.npz", observation_shape=(4, 84, 84))


def test_the_complex_rule_plays_successful_demonstrations_of_the_training_env():
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.loader import load_params
    from herdflow.shepherds import ShepherdsParams, make_shepherd
    from herdflow.training.settings import env_options

    params = load_params(FRAMES)
    env = HerdVecEnv.from_options(4, **env_options(params, None))
    env.seed(7)
    rule = make_shepherd(
        "complex-rule", dataclass_from_section(ShepherdsParams, params["shepherds"], "params.yaml", "shepherds")
    )
    seen = []  # every observation the env hands out, in order, per slot
    step = env.step_wait

    def recording_step():
        result = step()
        seen.append((result[0].copy(), [i.get("terminal_observation") for i in result[3]]))
        return result

    env.step_wait = recording_step
    demos = demo_io.collect(env, rule, 2)
    assert demos.n_episodes == 2 and demos.episode_success.all()
    # The stored frames rebuild the env's stacked observations: each kept episode's terminal
    # observation is one the env returned.
    for k in range(2):
        last = np.flatnonzero(demos.episode == k)[-1]
        final = demos.next_observation(np.array([last]))[0]
        assert any(t is not None and np.array_equal(t, final) for _, terminals in seen for t in terminals)
    # Every kept episode ends in a terminal (success) transition, and only there.
    assert demos.dones.sum() == 2 and demos.dones[-1]
    assert demos.observation_shape == env.observation_space.shape
    assert set(np.unique(demos.actions)) <= set(range(env.action_space.n))
    # The success reward is in each episode's return.
    assert (demos.returns() > 0).all()


# --------------------------------------------------------------------------- DQfD replay


def test_demonstrations_are_sampled_with_their_own_data_and_flag():
    demos = fake_demos()
    buffer = demo_buffer(demos)
    np.random.seed(0)
    samples = buffer.sample(64)
    assert samples.is_demo.min() == 1.0  # no agent data yet
    t = samples.indices - buffer.agent_leaves
    assert np.array_equal(samples.observations[:, 0, 0, 0].numpy(), demos.obs_index[t])
    assert np.array_equal(samples.next_observations[:, 0, 0, 0].numpy(), demos.obs_index[t] + 1)
    assert np.array_equal(samples.actions[:, 0].numpy(), demos.actions[t])
    assert np.array_equal(samples.dones[:, 0].numpy(), demos.dones[t].astype(np.float32))


def test_mixed_batches_flag_agent_and_demonstration_samples():
    buffer = demo_buffer(fake_demos())
    add_agent(buffer, 5)
    np.random.seed(1)
    samples = buffer.sample(200)
    agent = samples.is_demo[:, 0].numpy() == 0
    assert 0 < agent.sum() < 200
    assert (samples.observations[agent, 0, 0, 0].numpy() == 200).all()
    assert (samples.observations[~agent, 0, 0, 0].numpy() < 200).all()
    assert buffer.n_transitions() == 5 + 15


def test_demonstrations_survive_when_the_agent_ring_wraps():
    buffer = demo_buffer(fake_demos(), size=4)
    add_agent(buffer, 20)
    leaves = buffer.tree.leaves()
    assert (leaves[buffer.agent_leaves :] > 0).all() and len(leaves) == 4 + 15
    assert buffer.n_transitions() == 3 + 15  # compact storage: the oldest agent slot is not sampled


def test_demonstration_priorities_get_the_bonus():
    buffer = demo_buffer(fake_demos(), demo_bonus=0.5, alpha=0.6, priority_eps=1e-6)
    add_agent(buffer, 2)
    demo_leaf, agent_leaf = buffer.agent_leaves + 3, 0
    buffer.update_priorities(np.array([demo_leaf, agent_leaf]), np.array([0.2, -0.2]))
    assert buffer.tree.leaves(np.array([demo_leaf]))[0] == pytest.approx((0.2 + 1e-6 + 0.5) ** 0.6)
    assert buffer.tree.leaves(np.array([agent_leaf]))[0] == pytest.approx((0.2 + 1e-6) ** 0.6)


def test_importance_weights_cover_demonstrations_and_agent_data():
    buffer = demo_buffer(fake_demos(), alpha=1.0)
    add_agent(buffer, 5)
    buffer.beta = 0.5
    rng = np.random.default_rng(0)
    leaves = np.concatenate([np.arange(5), buffer.agent_leaves + np.arange(15)])
    buffer.update_priorities(leaves, rng.uniform(0, 3, size=len(leaves)))
    np.random.seed(2)
    samples = buffer.sample(32)
    p = buffer.tree.leaves(samples.indices) / buffer.tree.total
    expected = (20 * p) ** -0.5
    assert np.allclose(samples.weights[:, 0].numpy(), expected / expected.max(), rtol=1e-5)


# --------------------------------------------------------------------------- margin loss


def small_model(**kwargs) -> HerdDQN:
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=0)
    defaults = dict(learning_starts=0, buffer_size=64, seed=0, device="cpu", policy_kwargs=dict(net_arch=[16]))
    defaults.update(kwargs)
    return HerdDQN("NoisyCnnPolicy", env, **defaults)


def test_margin_loss_is_zero_only_when_the_demonstrated_action_leads_by_the_margin():
    model = small_model(margin=0.8)
    q = th.tensor([[1.0, 2.0, 0.5], [3.0, 2.0, 2.5], [0.0, 0.0, 0.0]])
    actions = th.tensor([[1], [0], [2]])
    loss = model.margin_loss(q, actions)[:, 0]
    # row 0: 2 vs max(1 + .8, .5 + .8) = 1.8 -> 0; row 1: 3 vs 2.5 + .8 -> .3; row 2: all equal -> .8
    assert th.allclose(loss, th.tensor([0.0, 0.3, 0.8]))


def cue_demos(model, count: int = 64) -> demo_io.Demonstrations:
    """Demonstrations of CueEnv's right answer, in the shape of its observations."""
    env = model.get_env()
    frames, index, actions = [], [], []
    obs = env.reset()
    depth = obs.shape[1]
    for t in range(count):
        answer = int(env.envs[0].unwrapped._cue)
        frames.extend([obs[0][-1], obs[0][-1]])  # CueEnv draws the cue in every channel
        index.append(2 * t)
        actions.append(answer)
        obs, _, _, _ = env.step(np.array([answer]))
    stacks = np.repeat(np.arange(2 * count)[:, None], depth, axis=1)
    return demo_io.Demonstrations(
        np.stack(frames),
        stacks,
        np.array(index),
        np.array(actions),
        np.ones(count, np.float32),
        np.ones(count, bool),
        np.arange(count),
        np.ones(count, bool),
    )


def test_margin_loss_reaches_the_gradient_only_through_demonstration_samples():
    model = small_model(margin_loss_weight=1.0, replay_buffer_class=DemoPrioritizedReplayBuffer, batch_size=16)
    demos = cue_demos(model)
    model.replay_buffer.add_demonstrations(demos)
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, [""]))
    model.pretrain(3)
    assert model.logger.name_to_value["train/demo_fraction"] == 1.0
    assert model.logger.name_to_value["train/margin_loss"] >= 0.0
    # Without demonstrations in the batch the loss is the TD loss alone.
    samples = model.replay_buffer.sample(8)
    q = model.q_net(samples.observations)
    assert th.all(model.margin_loss(q, samples.actions.long()) * th.zeros_like(samples.is_demo) == 0)


def test_pretraining_copies_the_target_network():
    model = small_model(
        margin_loss_weight=1.0, replay_buffer_class=DemoPrioritizedReplayBuffer, batch_size=8, target_update_interval=2
    )
    model.replay_buffer.add_demonstrations(cue_demos(model, 16))
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, [""]))
    model.pretrain(4)
    for online, target in zip(model.q_net.parameters(), model.q_net_target.parameters()):
        assert th.equal(online, target)


def test_behaviour_cloning_runs_and_agreement_is_a_fraction():
    model = small_model(batch_size=8)
    demos = cue_demos(model, 16)
    losses = clone_behaviour(model, demos, 5)
    assert len(losses) == 5 and all(np.isfinite(losses))
    assert 0.0 <= action_agreement(model, demos) <= 1.0


# --------------------------------------------------------------------------- other setups


def test_a_params_file_that_extends_another_changes_only_its_own_keys(tmp_path):
    from herdflow.loader import load_params

    (tmp_path / "base.yaml").write_text(
        "train: {timesteps: 10, gamma: 0.9}\nenv: {reward: {radius_terminate_m: 25.0}}\n"
    )
    (tmp_path / "setups").mkdir()
    (tmp_path / "setups" / "fast.yaml").write_text(
        "extends: ../base.yaml\ntrain: {timesteps: 5}\nenv: {reward: {radius_terminate_m: 8.0}}\n"
    )
    resolved = load_params(tmp_path / "setups" / "fast.yaml")
    assert resolved == {"train": {"timesteps": 5, "gamma": 0.9}, "env": {"reward": {"radius_terminate_m": 8.0}}}


def test_a_loop_of_extends_and_a_missing_base_name_the_file(tmp_path):
    from herdflow.loader import load_params

    (tmp_path / "a.yaml").write_text("extends: b.yaml\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\n")
    with pytest.raises(ParamsError, match=r"a\.yaml: extends: the files extend each other in a loop"):
        load_params(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("extends: nowhere.yaml\n")
    with pytest.raises(ParamsError, match=r"nowhere\.yaml: \(file\): no such file"):
        load_params(tmp_path / "c.yaml")


@pytest.mark.parametrize("setup", sorted((ROOT / "experiments" / "params").glob("*.yaml")), ids=lambda p: p.stem)
def test_every_shipped_setup_resolves_to_valid_settings(setup):
    from herdflow.loader import load_params
    from herdflow.training.settings import stage_params_from

    resolved = load_params(setup)
    learner_params_from(resolved, str(setup))
    stage_params_from(resolved, str(setup))
    assert resolved != load_params(ROOT / "params.yaml")


# --------------------------------------------------------------------------- bad input at the CLI


def run_train(tmp_path, overrides: dict, *extra: str, base: Path = ROOT / "params.yaml"):
    import subprocess
    import sys

    import yaml

    from herdflow.loader import load_params

    params = load_params(base)
    for key, value in overrides.items():
        node = params
        *parents, leaf = key.split(".")
        for part in parents:
            node = node[part]
        node[leaf] = value
    path = tmp_path / "bad-params.yaml"
    path.write_text(yaml.safe_dump(params))
    out = tmp_path / "models"
    fields = tmp_path / "fields"
    (fields / "three-layer-3gap").mkdir(parents=True)
    (fields / "three-layer-3gap" / "field.json").write_text('{"alpha": 1, "beta": 0.5, "gamma": 0, "delta": 0}')
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "stages.cli",
            "train",
            "--params",
            str(path),
            "--out",
            str(out),
            "--fields",
            str(fields),
            "--model",
            "perturbed",
            "--no-progress",
            *extra,
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    return result, out


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"train.keep": "first"}, "bad-params.yaml: train.keep: expected one of last, best, got 'first'"),
        (
            {"train.demos": "missing-demos.npz"},
            "bad-params.yaml: train.demos: 'missing-demos.npz' is neither a rule",
        ),
        (
            {"train.demos": "complex-rule", "env.observation.kind": "state"},
            "bad-params.yaml: train.demos: demonstrations keep frames, but env.observation.kind is not frames",
        ),
    ],
)
def test_train_refuses_bad_settings_and_demonstration_sources_in_one_line(tmp_path, overrides, message):
    result, out = run_train(tmp_path, overrides, base=FRAMES)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in result.stderr
    assert not out.exists()  # nothing half-written


def checkpoint_with(tmp_path, **env_overrides) -> Path:
    """A checkpoint of an untrained HerdDQN on the training env with some env settings changed."""
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.loader import load_params
    from herdflow.rl.runs import RUN_ID_ATTRIBUTE, RunRecord, checkpoint_name, write_run_record
    from herdflow.training.settings import env_options

    params = load_params(FRAMES)
    params["env"]["observation"].update(env_overrides)
    env = HerdVecEnv.from_options(1, **env_options(params, None))
    model = HerdDQN(
        "NoisyCnnPolicy",
        env,
        buffer_size=16,
        learning_starts=0,
        device="cpu",
        **{
            k: v
            for k, v in learner_params_from(params).herd_dqn_kwargs().items()
            if k not in ("buffer_size", "learning_starts")
        },
    )
    run = tmp_path / "models" / "perturbed" / "seed-0"  # run_train's run folder
    folder = run / "checkpoints"
    folder.mkdir(parents=True)
    record = RunRecord.new()
    write_run_record(run, record)  # the folder's own run, so that --resume considers the checkpoint
    setattr(model, RUN_ID_ATTRIBUTE, record.run_id)
    model.save(folder / checkpoint_name(record.run_id, 16))
    return folder


def test_resume_refuses_a_checkpoint_with_other_observations(tmp_path):
    checkpoint_with(tmp_path, size_px=64)
    frames = {"train.n_envs": 1, "train.buffer_size": 16}
    result, _ = run_train(tmp_path, frames, "--resume", base=FRAMES)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--resume: the checkpoint does not fit" in lines[0], lines


def test_resume_refuses_a_frames_checkpoint_under_the_state_observation(tmp_path):
    checkpoint_with(tmp_path)
    result, _ = run_train(tmp_path, {"train.n_envs": 1}, "--resume")
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Observation spaces do not match" in lines[0], lines


def test_resume_refuses_a_checkpoint_with_other_network_settings(tmp_path):
    checkpoint_with(tmp_path)
    frames = {"train.n_envs": 1, "train.buffer_size": 16}
    result, _ = run_train(tmp_path, {**frames, "train.sigma0": 0.1}, "--resume", base=FRAMES)
    assert result.returncode == 2, result.stderr
    assert "network settings" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_resume_builds_the_replay_with_this_runs_replay_settings_and_precision(tmp_path):
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.loader import load_params
    from herdflow.training.run import load_checkpoint
    from herdflow.training.settings import env_options

    folder = checkpoint_with(tmp_path)
    params = load_params(FRAMES)
    params["train"].update(n_steps=3, per_alpha=0.5, precision="bfloat16")
    kwargs = learner_params_from(params).herd_dqn_kwargs()
    env = HerdVecEnv.from_options(1, **env_options(params, None))
    model = load_checkpoint(next(folder.glob("*.zip")), env, kwargs, "cpu")
    assert model.replay_buffer.n_steps == 3 and model.replay_buffer.alpha == 0.5
    assert model.precision == "bfloat16"  # the arithmetic is this run's, not the checkpoint's


# --------------------------------------------------------------------------- interactive labels


def test_rule_labels_tag_each_transition_with_the_rules_action_for_its_state():
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.loader import load_params
    from herdflow.shepherds import ShepherdsParams, make_shepherd
    from herdflow.training.settings import env_options

    params = load_params(FRAMES)
    env = HerdVecEnv.from_options(3, **env_options(params, None))
    env.seed(11)
    labelled = demo_io.RuleLabels(
        env,
        make_shepherd(
            "complex-rule", dataclass_from_section(ShepherdsParams, params["shepherds"], "params.yaml", "shepherds")
        ),
    )
    twin = make_shepherd(
        "complex-rule", dataclass_from_section(ShepherdsParams, params["shepherds"], "params.yaml", "shepherds")
    )
    labelled.reset()
    twin.reset(env.state)
    rng = np.random.default_rng(0)
    for _ in range(5):
        twin.act(env.state)  # the rule's plan on the state the learner is about to act from
        s = env.state
        expected = demo_io.rule_actions(
            twin.last_plan.target,
            s.shepherd_position,
            s.shepherd_velocity,
            env.params.action,
            env.params.sim,
            env.params.frame_skip,
        )
        _, _, _, infos = labelled.step(rng.integers(0, env.action_space.n, size=3))  # the learner's own actions
        assert [info[demo_io.EXPERT_ACTION] for info in infos] == expected.tolist()


def test_labelled_agent_transitions_reach_the_margin_loss():
    buffer = demo_buffer(fake_demos())
    shape = buffer.obs_shape
    obs = np.full((1, *shape), 200, dtype=np.uint8)
    buffer.add(obs, obs, np.array([[1]]), np.array([0.0]), np.array([False]), [{demo_io.EXPERT_ACTION: 2}])
    buffer.add(obs, obs, np.array([[1]]), np.array([0.0]), np.array([False]), [{}])
    np.random.seed(3)
    samples = buffer.sample(400)
    agent = samples.is_demo[:, 0] == 0
    leaves = samples.indices[agent.numpy()]
    labels = samples.expert_actions[agent][:, 0].numpy()
    assert set(labels[leaves == 0]) == {2} and set(labels[leaves == 1]) <= {-1}
    demo = ~agent
    assert th.equal(samples.expert_actions[demo], samples.actions[demo].long())


def test_cross_entropy_expert_loss_is_the_softmax_loss():
    model = small_model(expert_loss="cross_entropy")
    q = th.tensor([[1.0, 2.0, 0.5]])
    expected = -th.log_softmax(q, dim=1)[0, 1]
    assert th.allclose(model.expert_loss_values(q, th.tensor([[1]]))[0, 0], expected)
    with pytest.raises(ValueError):
        small_model(expert_loss="hinge")


def test_the_labelling_rule_takes_its_own_roadmap_size_and_the_rules_keep_theirs():
    from pathlib import Path

    from herdflow.loader import load_params
    from herdflow.training.settings import rule_shepherd

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    own = params["shepherds"]["roadmap"]["nodes"]
    labeller = rule_shepherd("complex-rule", params, "params.yaml", roadmap_nodes=own * 5)
    assert labeller.params.roadmap.nodes == own * 5
    assert params["shepherds"]["roadmap"]["nodes"] == own  # the section (the evaluated rules) is untouched
    assert rule_shepherd("complex-rule", params, "params.yaml").params.roadmap.nodes == own


@pytest.mark.parametrize("nodes", [0, -4])
def test_a_labelling_roadmap_without_nodes_is_refused_naming_the_field(nodes):
    from pathlib import Path

    from herdflow.loader import load_params
    from herdflow.training.settings import stage_params_from

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    params["train"]["expert_roadmap_nodes"] = nodes
    with pytest.raises(ParamsError, match="train.expert_roadmap_nodes"):
        stage_params_from(params)
