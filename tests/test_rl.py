"""herdflow.rl: noisy layers, prioritized replay, double-Q HerdDQN (the library part)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecEnvWrapper
from torch import nn
from torch.nn import functional as F

from herdflow.bench.cue_env import CueEnv
from herdflow.rl.buffers import PrioritizedReplayBuffer, SumTree
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.noisy import NoisyLinear, noise_disabled
from herdflow.rl.policies import NoisyCnnPolicy, NoisyQNetwork
from herdflow.rl.runs import RUN_RESULTS

# The two shared cores: one torch thread per test process.
th.set_num_threads(1)

# E[f(x)^2] = E|x| for x ~ N(0, 1), f(x) = sgn(x)·sqrt|x|.
E_F2 = math.sqrt(2.0 / math.pi)
# Chi-square tests reject at p < 0.001 (fixed seeds: the outcome is reproducible anyway).
CHI2_Z = 3.09


def chi2_critical(df: int, z: float = CHI2_Z) -> float:
    """Upper chi-square quantile by the Wilson–Hilferty approximation (no scipy here)."""
    a = 2.0 / (9.0 * df)
    return df * (1.0 - a + z * math.sqrt(a)) ** 3


def chi2_statistic(counts: np.ndarray, probabilities: np.ndarray) -> float:
    expected = counts.sum() * probabilities
    return float(((counts - expected) ** 2 / expected).sum())


class ConstantObservation(gym.ObservationWrapper):
    """Always shows the same image, so two action selections see the same observation."""

    def observation(self, observation: np.ndarray) -> np.ndarray:
        obs = np.zeros_like(observation)
        obs[:, :10, :10] = 255
        return obs


def small_model(n_envs: int = 1, **kwargs) -> HerdDQN:
    env = make_vec_env(lambda: CueEnv(), n_envs=n_envs, seed=0)
    defaults = dict(learning_starts=0, buffer_size=1_000, seed=0, device="cpu", policy_kwargs=dict(net_arch=[32]))
    defaults.update(kwargs)
    return HerdDQN("NoisyCnnPolicy", env, **defaults)


# --------------------------------------------------------------------------- noisy layer


def test_noisy_linear_init_and_output_moments_match_theory():
    th.manual_seed(0)
    p, q, sigma0 = 8, 3, 0.5
    layer = NoisyLinear(p, q, sigma0=sigma0)
    bound = 1 / math.sqrt(p)
    assert layer.weight_mu.abs().max() <= bound and layer.bias_mu.abs().max() <= bound
    assert th.allclose(layer.weight_sigma, th.full((q, p), sigma0 * bound))
    assert th.allclose(layer.bias_sigma, th.full((q,), sigma0 * bound))
    # Give σ some structure so the variance formula is really exercised.
    with th.no_grad():
        layer.weight_sigma.uniform_(0.05, 0.3)
        layer.bias_sigma.uniform_(0.05, 0.3)
    x = th.randn(p)
    draws = 10_000
    outs = th.empty(draws, q)
    with th.no_grad():
        for k in range(draws):
            layer.reset_noise()
            outs[k] = layer(x)
        mean = layer.weight_mu @ x + layer.bias_mu
        # y_j − mean_j = f(ε_out_j)·(Σ_i σ_ji f(ε_in_i) x_i + σb_j)  =>
        # Var y_j = E f² · (E f² · Σ_i σ_ji² x_i² + σb_j²).
        var = E_F2 * (E_F2 * (layer.weight_sigma**2 @ x**2) + layer.bias_sigma**2)
    std_err = (var / draws).sqrt()
    assert th.all((outs.mean(0) - mean).abs() < 4 * std_err)
    assert th.allclose(outs.var(0), var, rtol=0.06)


@pytest.mark.parametrize("shape", [(7, 5), (600, 500)])  # a formed weight, and one too large to form
def test_noisy_linear_output_and_gradients_follow_the_factorised_formula(shape):
    """y = (μ_w + σ_w ⊙ (ε_out ⊗ ε_in)) x + μ_b + σ_b ⊙ ε_out, and the gradients reach μ and σ as that formula says."""
    from herdflow.rl.noisy import FORM_WEIGHT_MAX_ELEMENTS

    th.manual_seed(3)
    layer = NoisyLinear(*shape, sigma0=0.4)
    assert (shape[0] * shape[1] <= FORM_WEIGHT_MAX_ELEMENTS) == (shape == (7, 5))
    with th.no_grad():
        layer.weight_sigma.uniform_(0.05, 0.3)
    x = th.randn(4, shape[0])
    upstream = th.randn(4, shape[1])
    (layer(x) * upstream).sum().backward()
    eps_w = th.outer(layer.epsilon_out, layer.epsilon_in)
    with th.no_grad():
        expected = (
            x @ (layer.weight_mu + layer.weight_sigma * eps_w).T + layer.bias_mu + layer.bias_sigma * layer.epsilon_out
        )
        assert th.allclose(layer(x), expected, rtol=1e-4, atol=1e-4)
    grad_weight = upstream.T @ x
    assert th.allclose(layer.weight_mu.grad, grad_weight, rtol=1e-4, atol=1e-4)
    assert th.allclose(layer.weight_sigma.grad, grad_weight * eps_w, rtol=1e-4, atol=1e-4)
    assert th.allclose(layer.bias_mu.grad, upstream.sum(0), rtol=1e-4, atol=1e-4)
    assert th.allclose(layer.bias_sigma.grad, upstream.sum(0) * layer.epsilon_out, rtol=1e-4, atol=1e-4)


def test_noise_changes_on_resample_is_independent_of_train_mode_and_vanishes_in_evaluation():
    th.manual_seed(1)
    layer = NoisyLinear(6, 4)
    x = th.randn(5, 6)
    layer.eval()  # what SB3 does before every predict/rollout: must not switch noise off
    with th.no_grad():
        first = layer(x)
        assert th.equal(layer(x), first)  # same noise until resampled
        layer.reset_noise()
        second = layer(x)
        assert not th.allclose(first, second)
        mu_only = F.linear(x, layer.weight_mu, layer.bias_mu)
        assert not th.allclose(second, mu_only)
        with noise_disabled(layer):
            assert th.allclose(layer(x), mu_only)
        assert layer.noisy  # flag restored
        layer.set_noise(False)
        layer.reset_noise()
        assert th.allclose(layer(x), mu_only)


def test_q_network_shapes_on_84px_frames():
    obs_space = spaces.Box(0, 255, (4, 84, 84), np.uint8)
    policy = NoisyCnnPolicy(obs_space, spaces.Discrete(8), lambda _: 1e-4)
    assert isinstance(policy.q_net, NoisyQNetwork)
    assert policy.q_net.features_dim == 3136
    noisy = [m for m in policy.q_net.q_net if isinstance(m, NoisyLinear)]
    assert [(m.in_features, m.out_features) for m in noisy] == [(3136, 512), (512, 8)]
    convs = [m for m in policy.q_net.features_extractor.modules() if isinstance(m, nn.Conv2d)]
    assert [(c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (32, (8, 8), (4, 4)),
        (64, (4, 4), (2, 2)),
        (64, (3, 3), (1, 1)),
    ]
    obs = th.as_tensor(obs_space.sample()[None])
    assert policy.q_net(obs).shape == (1, 8)


def test_noise_is_active_while_sb3_collects_rollouts():
    env = make_vec_env(lambda: ConstantObservation(CueEnv()), n_envs=1, seed=0)
    # gradient_steps=0: learn() only collects, through SB3's collect_rollouts -> predict.
    model = HerdDQN(
        "NoisyCnnPolicy",
        env,
        learning_starts=0,
        train_freq=1,
        gradient_steps=0,
        buffer_size=100,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[32]),
    )
    seen: list[tuple[bool, th.Tensor, th.Tensor]] = []

    def hook(module: nn.Module, inputs: tuple[th.Tensor], output: th.Tensor) -> None:
        seen.append((module.training, inputs[0].clone(), output.detach().clone()))

    handle = model.q_net.register_forward_hook(hook)
    model.learn(total_timesteps=6)
    handle.remove()
    assert len(seen) == 6
    assert all(not training for training, _, _ in seen)  # SB3 did put the net in eval mode
    assert all(th.equal(obs, seen[0][1]) for _, obs, _ in seen)  # one and the same observation
    q_values = [q for _, _, q in seen]
    for a, b in zip(q_values, q_values[1:]):
        assert not th.allclose(a, b)
    with th.no_grad(), noise_disabled(model.q_net):
        mu_q = model.q_net(seen[0][1])
    assert all(not th.allclose(q, mu_q) for q in q_values)
    # Evaluation acts on μ only: deterministic predictions are repeatable.
    obs = env.reset()
    actions = [model.predict(obs, deterministic=True)[0] for _ in range(3)]
    assert all(np.array_equal(a, actions[0]) for a in actions)
    assert model.q_net.q_net[0].noisy  # the flag is back on for the next rollout


# --------------------------------------------------------------------------- sum tree / replay


def test_sum_tree_totals_and_find():
    rng = np.random.default_rng(0)
    tree = SumTree(11)  # not a power of two
    values = rng.random(11)
    values[[3, 10]] = 0.0
    tree.update(np.arange(11), values)
    assert tree.total == pytest.approx(values.sum())
    tree.update(np.array([2, 2, 5]), np.array([7.0, 0.5, 2.0]))  # duplicates: the last wins
    values[[2, 5]] = [0.5, 2.0]
    assert tree.total == pytest.approx(values.sum())
    assert np.allclose(tree.leaves(), values)
    cumsum = np.cumsum(values)
    targets = rng.random(1000) * tree.total
    assert np.array_equal(tree.find(targets), np.searchsorted(cumsum, targets, side="right"))
    # At (or a hair past) the tree top the leaf is clamped onto the last non-empty one.
    top = tree.find(np.array([tree.total, tree.total * (1 + 1e-12)]))
    assert np.array_equal(top, [9, 9])


def _numpy_tree(capacity: int, updates) -> tuple[np.ndarray, int, int]:
    """The sum tree's nodes after ``updates``, level by level in numpy (the reference)."""
    depth = max(0, (capacity - 1).bit_length())
    first_leaf = 1 << depth
    nodes = np.zeros(2 * first_leaf)
    for indices, values in updates:
        node = first_leaf + np.asarray(indices, dtype=np.int64)
        nodes[node] = values
        for _ in range(depth):
            node //= 2
            nodes[node] = nodes[2 * node] + nodes[2 * node + 1]
    return nodes, depth, first_leaf


def _numpy_descent(nodes: np.ndarray, depth: int, targets: np.ndarray) -> np.ndarray:
    v = np.minimum(targets, np.nextafter(nodes[1], 0.0))
    node = np.ones(v.shape, dtype=np.int64)
    for _ in range(depth):
        left = nodes[2 * node]
        go_right = v >= left
        v = np.where(go_right, v - left, v)
        node = 2 * node + go_right
    return node


@settings(max_examples=60, deadline=None)
@given(
    capacity=st.integers(1, 70),
    updates=st.lists(
        st.lists(st.tuples(st.integers(0, 69), st.floats(0.0, 1e3, allow_subnormal=False)), min_size=1, max_size=12),
        min_size=1,
        max_size=6,
    ),
    fractions=st.lists(st.floats(0.0, 1.0), min_size=1, max_size=16),
)
def test_the_compiled_sum_tree_equals_the_numpy_tree_bit_for_bit(capacity, updates, fractions):
    """The tree's compiled loops change its speed, not one bit of its sums or its draws."""
    batches = [
        (np.array([i % capacity for i, _ in batch]), np.array([value for _, value in batch])) for batch in updates
    ]
    tree = SumTree(capacity)
    for indices, values in batches:
        tree.update(indices, values)
    nodes, depth, first_leaf = _numpy_tree(capacity, batches)
    assert np.array_equal(tree.nodes, nodes)
    if tree.total > 0:
        targets = np.array(fractions) * tree.total
        expected = np.minimum(_numpy_descent(nodes, depth, targets) - first_leaf, capacity - 1)
        found = tree.find(targets)
        landed = tree.leaves(expected) > 0  # the rest are clamped onto a non-empty leaf, as before
        assert np.array_equal(found[landed], expected[landed])
        assert (tree.leaves(found) > 0).all()


def test_a_scalar_priority_sets_every_given_leaf():
    tree = SumTree(5)
    tree.update(np.array([0, 3]), 2.5)
    assert np.array_equal(tree.leaves(), [2.5, 0.0, 0.0, 2.5, 0.0]) and tree.total == 5.0


def filled_buffer(priorities: np.ndarray, n_envs: int = 1) -> PrioritizedReplayBuffer:
    obs_space = spaces.Box(0, 255, (2,), np.uint8)
    n = len(priorities)
    buffer = PrioritizedReplayBuffer(n + n_envs, obs_space, spaces.Discrete(3), device="cpu", n_envs=n_envs)
    for k in range(n // n_envs):
        obs = np.full((n_envs, 2), k, np.uint8)
        buffer.add(obs, obs + 1, np.zeros(n_envs), np.zeros(n_envs), np.zeros(n_envs), [{}] * n_envs)
    buffer.tree.update(np.arange(n), priorities)
    return buffer


def test_prioritized_sampling_frequencies_match_priorities_chi_square():
    np.random.seed(0)
    priorities = np.random.default_rng(1).uniform(0.1, 2.0, 12)
    buffer = filled_buffer(priorities, n_envs=2)
    counts = np.zeros(len(priorities))
    for _ in range(500):
        leaves = buffer.sample(64).indices
        np.add.at(counts, leaves, 1)
    stat = chi2_statistic(counts, priorities / priorities.sum())
    assert stat < chi2_critical(len(priorities) - 1)
    # The invalid slot (compact storage: the one the next add writes) is never drawn.
    assert counts[len(priorities) :].sum() == 0


def test_importance_weights_equal_the_formula_and_priority_update():
    np.random.seed(2)
    priorities = np.array([0.2, 1.0, 3.0, 0.5, 0.05, 2.0])
    buffer = filled_buffer(priorities)
    buffer.beta = 0.7
    samples = buffer.sample(16)
    n = buffer.n_transitions()
    assert n == len(priorities)
    probabilities = priorities[samples.indices] / priorities.sum()
    expected = (n * probabilities) ** -buffer.beta
    expected /= expected.max()
    assert np.allclose(samples.weights.numpy().ravel(), expected, rtol=1e-6)
    # Observations are the ones stored at those leaves.
    assert np.array_equal(samples.observations.numpy()[:, 0], samples.indices)
    td = np.array([0.5, -2.0, 0.0])
    buffer.update_priorities(np.array([0, 1, 2]), td)
    assert np.allclose(buffer.tree.leaves(np.array([0, 1, 2])), (np.abs(td) + buffer.priority_eps) ** buffer.alpha)
    assert buffer.max_priority == pytest.approx((2.0 + buffer.priority_eps) ** buffer.alpha)


def test_compact_storage_matches_sb3_storage_with_time_outs_and_n_envs():
    """Every transition reads back the same from one observation array as from SB3's two."""
    rng = np.random.default_rng(3)
    n_envs, size = 2, 40
    obs_space = spaces.Box(0, 255, (3, 4), np.uint8)
    compact = PrioritizedReplayBuffer(size, obs_space, spaces.Discrete(4), device="cpu", n_envs=n_envs)
    full = ReplayBuffer(size, obs_space, spaces.Discrete(4), device="cpu", n_envs=n_envs)
    assert not hasattr(compact, "next_observations")
    obs = rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8)
    for step in range(70):  # wraps around the buffer
        next_obs = rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8)
        terminated = rng.random(n_envs) < 0.1
        truncated = ~terminated & (rng.random(n_envs) < 0.15)
        done = (terminated | truncated).astype(np.float32)
        infos = [{"TimeLimit.truncated": bool(t)} for t in truncated]
        action, reward = rng.integers(0, 4, n_envs), rng.random(n_envs).astype(np.float32)
        for buffer in (compact, full):
            buffer.add(obs, next_obs, action, reward, done, infos)
        # What a VecEnv returns next: a reset observation where an episode ended.
        reset_obs = rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8)
        obs = np.where(done[:, None, None] > 0, reset_obs, next_obs)
        if step == 50:  # a new learn() call resets every env without an episode end
            obs = rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8)
    valid = np.flatnonzero(compact.tree.leaves() > 0)
    assert len(valid) == compact.n_transitions() == size - n_envs
    batch, env = valid // n_envs, valid % n_envs
    a = compact._get_samples(batch, env_indices=env)
    full_next = full.next_observations[batch, env]
    live = full.dones[batch, env] * (1 - full.timeouts[batch, env]) == 0
    assert np.array_equal(a.observations.numpy(), full.observations[batch, env])
    assert np.array_equal(a.next_observations.numpy()[live], full_next[live])
    assert np.array_equal(a.dones.numpy().ravel(), 1.0 - live)
    assert np.allclose(a.rewards.numpy().ravel(), full.rewards[batch, env])
    assert len(compact.final_observations) < size  # the side store holds only the cuts


def _reference_n_step(full: ReplayBuffer, newest: int, slot: int, env: int, n: int, gamma: float):
    """The n-step return of one stored transition, walked slot by slot in SB3's two-array storage."""
    ret, k = 0.0, 0
    while True:
        ret += gamma**k * float(full.rewards[slot, env])
        k += 1
        ended = full.dones[slot, env] > 0
        following = (slot + 1) % full.buffer_size
        continues = np.array_equal(full.next_observations[slot, env], full.observations[following, env])
        if k == n or ended or slot == newest or not continues:
            done = float(full.dones[slot, env] * (1 - full.timeouts[slot, env]))
            return ret, gamma**k, full.next_observations[slot, env], done
        slot = following


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 5))
def test_n_step_samples_sum_rewards_until_an_episode_ends_or_the_trajectory_is_cut(seed, n):
    """Every transition's n-step sample equals a slot-by-slot walk over SB3's storage,
    across terminations, time-outs, a cut between learn() calls and the ring's wrap-around."""
    rng = np.random.default_rng(seed)
    n_envs, size, gamma = 2, 30, 0.9
    obs_space = spaces.Box(0, 255, (3, 4), np.uint8)
    buffer = PrioritizedReplayBuffer(
        size, obs_space, spaces.Discrete(4), device="cpu", n_envs=n_envs, n_steps=n, gamma=gamma
    )
    full = ReplayBuffer(size, obs_space, spaces.Discrete(4), device="cpu", n_envs=n_envs)
    obs = rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8)
    for step in range(int(rng.integers(size // 2, 2 * size))):
        next_obs = rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8)
        terminated = rng.random(n_envs) < 0.1
        truncated = ~terminated & (rng.random(n_envs) < 0.1)
        done = (terminated | truncated).astype(np.float32)
        infos = [{"TimeLimit.truncated": bool(t)} for t in truncated]
        action, reward = rng.integers(0, 4, n_envs), rng.normal(size=n_envs).astype(np.float32)
        for b in (buffer, full):
            b.add(obs, next_obs, action, reward, done, infos)
        obs = np.where(done[:, None, None] > 0, rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8), next_obs)
        if step == 12:  # a new learn() call: every env restarts without an episode end
            obs = rng.integers(0, 256, (n_envs, 3, 4), dtype=np.uint8)
    leaves = np.flatnonzero(buffer.tree.leaves() > 0)
    samples = buffer._get_samples(leaves // n_envs, env_indices=leaves % n_envs)
    newest = (buffer.pos - 1) % size
    for k, leaf in enumerate(leaves):
        ret, discount, next_obs, done = _reference_n_step(full, newest, leaf // n_envs, leaf % n_envs, n, gamma)
        assert samples.rewards[k, 0].item() == pytest.approx(ret, rel=1e-5, abs=1e-5)
        assert samples.discounts[k, 0].item() == pytest.approx(discount, rel=1e-6)
        assert samples.dones[k, 0].item() == done
        if not done:  # a terminal target ignores s'
            assert np.array_equal(samples.next_observations[k].numpy(), next_obs)


def test_n_step_samples_keep_the_start_transitions_priority_weights():
    """Multi-step returns change the target, not which transition was drawn or its weight."""
    np.random.seed(4)
    priorities = np.array([0.2, 1.0, 3.0, 0.5, 0.05, 2.0])
    obs_space = spaces.Box(0, 255, (2,), np.uint8)
    buffer = PrioritizedReplayBuffer(7, obs_space, spaces.Discrete(3), device="cpu", n_steps=3, gamma=0.5)
    for k in range(6):
        obs = np.full((1, 2), k, np.uint8)
        buffer.add(obs, obs + 1, np.zeros(1), np.array([float(k + 1)]), np.array([k == 3], float), [{}])
    buffer.tree.update(np.arange(6), priorities)
    buffer.beta = 0.7
    samples = buffer.sample(32)
    probabilities = priorities[samples.indices] / priorities.sum()
    expected = (6 * probabilities) ** -buffer.beta
    assert np.allclose(samples.weights.numpy().ravel(), expected / expected.max(), rtol=1e-6)
    assert np.array_equal(samples.observations.numpy()[:, 0], samples.indices)
    # Rewards 1..6, episode ends (terminal) after the 4th; the newest (6th) has nothing after it.
    returns = {0: 1 + 0.5 * 2 + 0.25 * 3, 1: 2 + 0.5 * 3 + 0.25 * 4, 2: 3 + 0.5 * 4, 3: 4.0, 4: 5 + 0.5 * 6, 5: 6.0}
    discounts = {0: 0.125, 1: 0.125, 2: 0.25, 3: 0.5, 4: 0.25, 5: 0.5}
    for leaf, ret, discount, done in zip(samples.indices, samples.rewards, samples.discounts, samples.dones):
        assert ret.item() == pytest.approx(returns[int(leaf)])
        assert discount.item() == pytest.approx(discounts[int(leaf)])
        assert done.item() == float(leaf in (1, 2, 3))


def test_n_step_returns_need_compact_storage():
    obs_space = spaces.Box(0, 255, (2,), np.uint8)
    with pytest.raises(ValueError, match="compact"):
        PrioritizedReplayBuffer(8, obs_space, spaces.Discrete(3), device="cpu", compact=False, n_steps=3)
    with pytest.raises(ValueError, match="n_steps"):
        PrioritizedReplayBuffer(8, obs_space, spaces.Discrete(3), device="cpu", n_steps=0)


def test_replay_memory_for_25000_frames_under_1_gb():
    obs_space = spaces.Box(0, 255, (4, 84, 84), np.uint8)
    # np.zeros only reserves pages, so building the buffers costs no real memory here.
    compact = PrioritizedReplayBuffer(25_000, obs_space, spaces.Discrete(8), device="cpu")
    sb3 = PrioritizedReplayBuffer(25_000, obs_space, spaces.Discrete(8), device="cpu", compact=False)
    assert compact.memory_bytes() <= 1e9 < sb3.memory_bytes()


# --------------------------------------------------------------------------- HerdDQN


class FixedQ(nn.Module):
    """A 'network' returning a fixed Q table row per observation index."""

    def __init__(self, table: list[list[float]]) -> None:
        super().__init__()
        self.table = th.tensor(table)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return self.table[obs[:, 0].long()]


def test_double_q_target_equals_hand_computation():
    model = small_model(gamma=0.9)
    model.q_net = FixedQ([[1.0, 5.0, 2.0], [3.0, 0.0, 1.0], [0.0, 0.0, 9.0]])
    model.q_net_target = FixedQ([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0], [7.0, 8.0, 1.0]])
    batch = ReplayBufferSamples(
        observations=th.zeros(3, 1),
        actions=th.zeros(3, 1),
        next_observations=th.tensor([[0.0], [1.0], [2.0]]),
        dones=th.tensor([[0.0], [1.0], [0.0]]),
        rewards=th.tensor([[1.0], [2.0], [-1.0]]),
    )
    # a* = argmax online = 1, 0, 2; target net at a*: 20, (done), 1.
    expected = th.tensor([[1.0 + 0.9 * 20.0], [2.0], [-1.0 + 0.9 * 1.0]])
    assert th.allclose(model.td_targets(batch), expected)


def test_double_q_target_bootstraps_with_the_samples_n_step_discount():
    model = small_model(gamma=0.9)
    model.q_net = FixedQ([[1.0, 5.0, 2.0], [3.0, 0.0, 1.0]])
    model.q_net_target = FixedQ([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]])
    batch = ReplayBufferSamples(
        observations=th.zeros(2, 1),
        actions=th.zeros(2, 1),
        next_observations=th.tensor([[0.0], [1.0]]),
        dones=th.tensor([[0.0], [0.0]]),
        rewards=th.tensor([[1.5], [2.0]]),
        discounts=th.tensor([[0.9**3], [0.9]]),
    )
    expected = th.tensor([[1.5 + 0.9**3 * 20.0], [2.0 + 0.9 * 40.0]])
    assert th.allclose(model.td_targets(batch), expected)


def test_herd_dqn_learns_with_n_step_prioritized_replay():
    model = small_model(
        n_envs=2, batch_size=16, train_freq=4, gradient_steps=1, replay_buffer_kwargs=dict(n_steps=3, gamma=0.99)
    )
    model.learn(96)
    assert model.replay_buffer.n_steps == 3 and model._n_updates > 0
    samples = model.replay_buffer.sample(16)
    assert samples.discounts is not None and (samples.discounts <= 0.99 + 1e-6).all()


def test_train_step_resamples_both_networks_and_updates_priorities():
    model = small_model(learning_starts=16, batch_size=16, train_freq=16, gradient_steps=1)
    model.learn(total_timesteps=16)  # fill, no update yet (needs num_timesteps > learning_starts)
    online, target = model.q_net.q_net[0], model.q_net_target.q_net[0]
    before = online.epsilon_out.clone(), target.epsilon_out.clone()
    leaves_before = model.replay_buffer.tree.leaves().copy()
    model.train(gradient_steps=1, batch_size=16)
    assert not th.equal(online.epsilon_out, before[0]) and not th.equal(target.epsilon_out, before[1])
    assert not th.equal(online.epsilon_out, target.epsilon_out)
    assert not np.allclose(model.replay_buffer.tree.leaves(), leaves_before)
    assert model.replay_buffer.beta == pytest.approx(model.beta_schedule(model._current_progress_remaining))


def test_bfloat16_train_step_updates_every_weight_of_the_online_network():
    """Gradients reach every parameter through the autocast region, whose bfloat16 copies of the
    online weights are first made for the target pass, under no_grad."""
    model = small_model(learning_starts=16, batch_size=16, train_freq=16, gradient_steps=1, precision="bfloat16")
    model.learn(total_timesteps=16)
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.train(gradient_steps=1, batch_size=16)
    unchanged = [name for (name, p), b in zip(model.q_net.named_parameters(), before) if th.equal(p, b)]
    assert not unchanged
    assert all(p.dtype == th.float32 for p in model.policy.parameters())  # the weights stay float32


def test_bfloat16_q_values_targets_and_gradients_follow_float32():
    model = small_model(learning_starts=0, batch_size=32, train_freq=64, gradient_steps=0, policy_kwargs={})
    model.learn(total_timesteps=64)
    samples = model.replay_buffer.sample(32)

    def pass_in(precision: str):
        model.precision = precision
        model.q_net.zero_grad()
        with model.network_precision():
            q_values = model.q_net(samples.observations)
            with th.no_grad():
                targets = model.td_targets(samples)
        F.smooth_l1_loss(q_values.gather(1, samples.actions.long()), targets).backward()
        grads = th.cat([p.grad.flatten() for p in model.q_net.parameters()])
        return q_values.detach(), targets, grads

    q32, t32, g32 = pass_in("float32")
    q16, t16, g16 = pass_in("bfloat16")
    assert q16.dtype == t16.dtype == th.float32
    scale = q32.abs().max()
    assert (q16 - q32).abs().max() <= 0.02 * scale and (t16 - t32).abs().max() <= 0.02 * scale
    assert F.cosine_similarity(g16, g32, dim=0) > 0.99


def test_images_reach_the_first_convolution_as_under_float32_then_cast():
    model = small_model(policy_kwargs={})
    obs = th.as_tensor(np.stack([model.observation_space.sample() for _ in range(4)]))
    seen = []
    extractor = model.q_net.features_extractor
    handle = extractor.register_forward_pre_hook(lambda module, args: seen.append(args[0]))
    with th.autocast("cpu", dtype=th.bfloat16):
        model.q_net(obs)
    handle.remove()
    assert seen[0].dtype == th.bfloat16 and th.equal(seen[0], (obs.float() / 255.0).to(th.bfloat16))


def test_an_unknown_precision_is_refused():
    from herdflow.errors import ParamsError
    from herdflow.rl.config import learner_params_from

    with pytest.raises(ParamsError, match=r"train\.precision"):
        learner_params_from({"train": {"precision": "float16"}})
    with pytest.raises(ValueError, match="precision"):
        small_model(precision="half")


def test_save_load_keeps_predictions(tmp_path):
    model = small_model(learning_starts=8, train_freq=4, precision="bfloat16")
    model.learn(total_timesteps=24)
    obs = np.stack([model.observation_space.sample() for _ in range(6)])
    actions, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        q_mu = model.q_net(th.as_tensor(obs))
    model.save(tmp_path / "model.zip")
    loaded = HerdDQN.load(tmp_path / "model.zip", device="cpu")
    assert isinstance(loaded.policy, NoisyCnnPolicy)
    assert loaded.policy.sigma0 == model.policy.sigma0
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], actions)
    with th.no_grad():
        assert th.allclose(loaded.q_net(th.as_tensor(obs)), q_mu)  # same μ, σ and noise
    assert loaded.exploration_rate == 0.0
    assert loaded.precision == "bfloat16"


def test_learn_runs_with_several_envs():
    model = small_model(n_envs=2, learning_starts=20, train_freq=2, batch_size=8, target_update_interval=10)
    model.learn(total_timesteps=60)
    assert model.num_timesteps == 60
    assert model._n_updates > 0
    assert model.replay_buffer.size() * model.replay_buffer.n_envs == 60
    assert model.exploration_rate == 0.0


def test_learning_is_real_herd_dqn_beats_random_on_the_cue_task():
    """CueEnv: the reward is 1 when the action names the cell with the cue; random earns 1/4."""
    episode_length = 8
    env = make_vec_env(lambda: CueEnv(episode_length=episode_length), n_envs=1, seed=0)
    model = HerdDQN(
        "NoisyCnnPolicy",
        env,
        learning_rate=1e-3,
        learning_starts=100,
        train_freq=4,
        target_update_interval=100,
        gamma=0.9,
        buffer_size=5_000,
        seed=0,
        device="cpu",
    )
    model.learn(total_timesteps=500)
    eval_env = make_vec_env(lambda: CueEnv(episode_length=episode_length), n_envs=1, seed=123)
    learned, _ = evaluate_policy(model, eval_env, n_eval_episodes=20, deterministic=True)
    rng = np.random.default_rng(0)
    cue = CueEnv(episode_length=episode_length)
    random_return = []
    for episode in range(20):
        cue.reset(seed=1000 + episode)
        total, done = 0.0, False
        while not done:
            _, r, terminated, truncated, _ = cue.step(int(rng.integers(cue.n_actions)))
            total += r
            done = terminated or truncated
        random_return.append(total)
    assert learned / episode_length >= 0.9
    assert np.mean(random_return) / episode_length < 0.5


# --------------------------------------------------------------------------- params and bench


def test_train_section_of_params_yaml_builds_a_herd_dqn():
    from pathlib import Path

    from herdflow.errors import ParamsError
    from herdflow.loader import load_params
    from herdflow.rl.config import LearnerParams, learner_params_from

    params = load_params(Path(__file__).parents[1] / "experiments" / "params" / "frames.yaml")
    learner = learner_params_from(params)
    # The paper's values (Sec. V).
    assert (learner.learning_rate, learner.gamma, learner.buffer_size, learner.batch_size) == (1e-4, 0.99, 25_000, 32)
    assert learner == LearnerParams()  # the code defaults are the frames recipe's
    kwargs = learner.herd_dqn_kwargs()
    kwargs.update(buffer_size=100, learning_starts=0)
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=0)
    model = HerdDQN("NoisyCnnPolicy", env, device="cpu", seed=0, **kwargs)
    assert model.replay_buffer.alpha == learner.per_alpha
    assert model.policy.sigma0 == learner.sigma0
    with pytest.raises(ParamsError):
        learner_params_from({"train": {"per_beta": 0.4}})
    with pytest.raises(ParamsError):
        learner_params_from({"train": {"learning_rat": 1e-4}})
    with pytest.raises(ParamsError, match="n_steps"):
        learner_params_from({"train": {"n_steps": 0}})
    assert learner_params_from({"train": {"n_steps": 3}}).herd_dqn_kwargs()["replay_buffer_kwargs"]["n_steps"] == 3
    with pytest.raises(ParamsError, match=r"train\.state_net_arch\[1\]: must be >= 1, got 0"):
        learner_params_from({"train": {"state_net_arch": [64, 0]}})
    with pytest.raises(ParamsError, match=r"train\.state_net_arch: expected at least one width"):
        learner_params_from({"train": {"state_net_arch": []}})
    narrow = learner_params_from({"train": {"state_net_arch": [64]}})
    assert narrow.herd_dqn_kwargs(observation="state")["policy_kwargs"] == {"sigma0": 0.5, "net_arch": [64]}
    assert "net_arch" not in narrow.herd_dqn_kwargs()["policy_kwargs"]  # the frames keep the paper's network


@pytest.mark.slow
def test_bench_train_rows():
    from herdflow.bench import BENCHES
    from herdflow.bench.train import STAGE_N_ENVS
    from herdflow.training.settings import TrainStageParams

    rows = BENCHES["train"](0.1)
    assert [r["algorithm"] for r in rows] == [
        "HerdDQN (noisy+PER+double)",
        "HerdDQN bfloat16 (noisy+PER+double)",
        "HerdDQN double only",
        "SB3 DQN CnnPolicy",
        f"HerdDQN, train stage schedule ({STAGE_N_ENVS} episodes)",
    ]
    assert rows[0]["replay_gb_25k"] <= 1.0 < rows[3]["replay_gb_25k"]
    assert rows[0]["replay_rss_gb_25k"] <= 1.0
    assert rows[3]["cpu_throughput_vs_sb3_dqn"] == 1.0
    assert all(row["grad_steps_per_s"] > 0 for row in rows[:2])
    assert STAGE_N_ENVS == TrainStageParams().n_envs  # the bench's last row is the stage's default schedule


# --------------------------------------------------------------------------- train stage


def test_train_stage_params_and_last_checkpoint(tmp_path):
    from pathlib import Path

    from herdflow.loader import load_params
    from herdflow.rl.runs import last_checkpoint
    from herdflow.training.settings import TrainStageParams, stage_params_from

    params = load_params(Path(__file__).parents[1] / "experiments" / "params" / "frames.yaml")
    assert stage_params_from(params) == TrainStageParams()  # the code defaults are the frames recipe's
    assert last_checkpoint(tmp_path) is None
    for steps in (500, 10_000, 2_000):
        (tmp_path / f"herd_dqn_{steps}_steps.zip").write_bytes(b"")
    (tmp_path / "other.zip").write_bytes(b"")
    assert last_checkpoint(tmp_path).name == "herd_dqn_10000_steps.zip"


def _tiny_train_params(**overrides) -> dict:
    """The frames recipe (experiments/params/frames.yaml) with a train section small enough for
    a test run, without demonstrations."""
    from pathlib import Path

    from herdflow.loader import load_params

    params = load_params(Path(__file__).parents[1] / "experiments" / "params" / "frames.yaml")
    params["train"].update(
        timesteps=32, n_envs=2, buffer_size=200, batch_size=8, eval_episodes=2, demos="none", pretrain_steps=0
    )
    params["train"].update(overrides)
    return params


@pytest.mark.slow
def test_train_writes_the_run_directory_and_resumes(tmp_path):
    from herdflow.rl.runs import read_run_record
    from herdflow.training.run import train

    params = _tiny_train_params(learning_starts=8, checkpoint_every=16, eval_every=16, max_steps=50, budget_s=None)
    model = train(params, tmp_path, device="cpu", progress=False)
    assert model.num_timesteps == 32
    run_id = read_run_record(tmp_path).run_id
    last = f"checkpoints/herd_dqn_{run_id}_32_steps.zip"
    for name in ("model.zip", "train.json", "learning_curve.csv", "monitor.csv", last):
        assert (tmp_path / name).exists(), name
    resumed = train(params, tmp_path, timesteps=48, resume=True, device="cpu", progress=False)
    assert resumed.num_timesteps == 48


def test_a_budget_spent_before_the_first_env_step_still_writes_every_output(tmp_path):
    """A slow machine may spend the whole budget on demonstrations and pre-training; DVC
    still needs every output of the train stage."""
    from pathlib import Path

    import yaml

    from herdflow.training.run import train

    params = _tiny_train_params(max_steps=20, budget_s=1e-9, expert="none")
    model = train(params, tmp_path, device="cpu", progress=False)
    assert model.num_timesteps == 0
    stage = yaml.safe_load((Path(__file__).parents[1] / "dvc.yaml").read_text())["stages"]["train"]
    # The stage's outs are the models' folders, each run's folder in them whole.
    assert stage["outs"] == ["data/models/predefined", "data/models/perturbed"]
    for name in RUN_RESULTS:
        assert (tmp_path / name).exists(), name


def test_a_run_stopped_at_stop_steps_is_the_start_of_the_full_run(tmp_path):
    """``stop_steps`` ends the run early on the full run's schedules: its last model is the
    full run's checkpoint at that step, weight for weight, and train.json says what stopped it."""
    import json

    from herdflow.rl.runs import checkpoint_name, read_run_record
    from herdflow.training.run import train

    common = dict(max_steps=20, budget_s=None, expert="none", timesteps=64, checkpoint_every=32, eval_every=32)
    train(_tiny_train_params(**common), tmp_path / "full", device="cpu", progress=False)
    stopped = train(_tiny_train_params(**common, stop_steps=32), tmp_path / "stopped", device="cpu", progress=False)
    assert stopped.num_timesteps == 32
    full_run = read_run_record(tmp_path / "full").run_id
    full_at_32 = HerdDQN.load(tmp_path / "full" / "checkpoints" / checkpoint_name(full_run, 32), device="cpu")
    for name, weight in stopped.policy.state_dict().items():
        assert th.equal(weight, full_at_32.policy.state_dict()[name]), name
    summaries = {run: json.loads((tmp_path / run / "train.json").read_text()) for run in ("full", "stopped")}
    assert summaries["stopped"]["stopped_by"] == "stop_steps" and summaries["full"]["stopped_by"] == "timesteps"
    with (tmp_path / "stopped" / "learning_curve.csv").open() as rows:
        assert [int(row["timesteps"]) for row in csv.DictReader(rows)] == [32]  # no second look at the same model


def test_evaluations_do_not_change_the_training_run(tmp_path):
    """The held-out evaluations play their own seeded env: evaluating more often changes the
    curve, never the weights (so eval_every is a cost, not a hyper-parameter of learning)."""
    from herdflow.training.run import train

    weights = []
    for eval_every in (16, 64):
        params = _tiny_train_params(max_steps=20, budget_s=None, expert="none", timesteps=64, eval_every=eval_every)
        model = train(params, tmp_path / str(eval_every), device="cpu", progress=False)
        weights.append(model.policy.state_dict())
    for name, weight in weights[0].items():
        assert th.equal(weight, weights[1][name]), name


def test_a_run_the_budget_stopped_says_so(tmp_path):
    import json

    from herdflow.training.run import train

    train(_tiny_train_params(max_steps=20, budget_s=1e-9, expert="none"), tmp_path, device="cpu", progress=False)
    assert json.loads((tmp_path / "train.json").read_text())["stopped_by"] == "budget_s"


@pytest.mark.parametrize("value", [0, -5])
def test_stop_steps_must_be_positive(value):
    from herdflow.errors import ParamsError
    from herdflow.training.settings import stage_params_from

    with pytest.raises(ParamsError, match=r"train\.stop_steps"):
        stage_params_from({"train": {"stop_steps": value}})


class _ResetLog(VecEnvWrapper):
    """Keeps the first observations of every ``reset`` (an evaluation's episode starts)."""

    def __init__(self, venv) -> None:
        super().__init__(venv)
        self.starts: list[np.ndarray] = []

    def reset(self):
        observations = self.venv.reset()
        self.starts.append(observations.copy())
        return observations

    def step_wait(self):
        return self.venv.step_wait()


def test_every_evaluation_plays_the_same_held_out_episodes():
    from herdflow.rl.callbacks import HeldOutEvalCallback

    eval_env = _ResetLog(make_vec_env(lambda: CueEnv(noise=60), n_envs=2, seed=5))
    callback = HeldOutEvalCallback(eval_env, seed=7, n_eval_episodes=2, eval_freq=8, verbose=0)
    small_model().learn(32, callback=callback)
    assert len(eval_env.starts) == 4
    for later in eval_env.starts[1:]:
        np.testing.assert_array_equal(later, eval_env.starts[0])
    eval_env.seed(8)
    assert not np.array_equal(eval_env.reset(), eval_env.starts[0])  # the seed, not the env, fixes them


def test_the_best_evaluation_wins_by_success_then_return_and_ties_keep_the_earlier(tmp_path):
    from herdflow.rl.callbacks import BestModelCallback, LearningCurveCallback, best_row

    class Saves:
        def __init__(self) -> None:
            self.saved: list[int] = []

        def save(self, path) -> None:
            Path(path).write_bytes(b"model")
            self.saved.append(self.steps)

    model = Saves()
    curve = LearningCurveCallback(tmp_path / "curve.csv")
    best = BestModelCallback(curve, tmp_path / "best.zip")
    evaluations = [(10, 0.25, -50.0), (20, 0.5, -80.0), (30, 0.5, -20.0), (40, 0.5, -20.0), (50, 0.25, 90.0)]
    for steps, success, mean_return in evaluations:
        model.steps = steps
        curve.append(steps, [mean_return], [100], [success])
        best.consider(model)
    assert model.saved == [10, 20, 30]
    assert int(best.best["timesteps"]) == 30 and (tmp_path / "best.zip").exists()
    rows = list(csv.DictReader((tmp_path / "curve.csv").open(encoding="utf-8")))
    assert int(best_row(rows)["timesteps"]) == 30  # a resumed run finds the same best in the curve
    assert best_row([]) is None


def _policy_weights(path) -> dict:
    return {k: v.clone() for k, v in HerdDQN.load(path, device="cpu").policy.state_dict().items()}


@pytest.mark.parametrize("keep", ["best", "last"])
def test_the_run_keeps_the_model_it_is_told_to_and_says_which(tmp_path, keep):
    import json

    from herdflow.rl.callbacks import best_row
    from herdflow.rl.runs import checkpoint_name, read_run_record
    from herdflow.training.run import train

    params = _tiny_train_params(
        learning_starts=8, checkpoint_every=16, eval_every=16, max_steps=50, budget_s=None, timesteps=48, keep=keep
    )
    model = train(params, tmp_path, device="cpu", progress=False)
    summary = json.loads((tmp_path / "train.json").read_text())
    rows = list(csv.DictReader((tmp_path / "learning_curve.csv").open(encoding="utf-8")))
    assert int(rows[-1]["timesteps"]) == model.num_timesteps == 48  # the last model is evaluated too
    expected = best_row(rows) if keep == "best" else rows[-1]
    assert summary["model"]["keep"] == keep
    assert summary["model"]["timesteps"] == int(expected["timesteps"])
    assert summary["model"]["eval_success_rate"] == float(expected["success_rate"])
    kept = _policy_weights(tmp_path / "model.zip")
    last = f"checkpoints/{checkpoint_name(read_run_record(tmp_path).run_id, 48)}"
    source = tmp_path / ("best_model.zip" if keep == "best" else last)
    reference = _policy_weights(source)
    assert all(th.equal(kept[k], reference[k]) for k in reference)
    assert (tmp_path / "best_model.zip").exists()


@pytest.mark.parametrize("keep", ["first", "", 3])
def test_an_unknown_model_choice_is_refused_naming_the_field(keep):
    from herdflow.errors import ParamsError
    from herdflow.training.settings import stage_params_from

    with pytest.raises(ParamsError, match=r"train\.keep"):
        stage_params_from({"train": {"keep": keep}})


def test_a_resumed_run_keeps_the_best_model_of_its_earlier_part(tmp_path):
    import json

    from herdflow.training.run import train

    params = _tiny_train_params(
        learning_starts=8, checkpoint_every=16, eval_every=16, max_steps=50, budget_s=None, timesteps=32, keep="best"
    )
    train(params, tmp_path, device="cpu", progress=False)
    curve = tmp_path / "learning_curve.csv"
    rows = list(csv.DictReader(curve.open(encoding="utf-8")))
    rows[0]["success_rate"] = "1.5"  # an earlier evaluation no later one can beat
    with curve.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    earlier_best = (tmp_path / "best_model.zip").read_bytes()
    train(params, tmp_path, timesteps=48, resume=True, device="cpu", progress=False)
    assert (tmp_path / "best_model.zip").read_bytes() == earlier_best
    assert (tmp_path / "model.zip").read_bytes() == earlier_best
    assert json.loads((tmp_path / "train.json").read_text())["model"]["timesteps"] == int(rows[0]["timesteps"])
