"""Proportional prioritized experience replay (Schaul et al. 2016) on SB3's ``ReplayBuffer``.

Priorities live in an array-backed sum tree (:class:`SumTree`): a batch is drawn in one
vectorised descent, stratified over ``batch_size`` equal slices of the total priority.
New transitions enter at the largest priority seen so far; ``update_priorities`` sets
p = (|δ| + ε)^α from the batch's TD errors; importance weights are (N·P(i))^−β divided by
the batch's largest weight (as Dopamine does), β being set by the algorithm from its
training progress.

Memory: SB3 keeps ``observations`` *and* ``next_observations``, 2 × 0.7 GB for
25 000 frame-stacked 84×84×4 images. With ``compact=True`` (default) each observation is
stored once, as SB3's ``optimize_memory_usage`` does (the next observation of slot i is the
observation of slot i + 1), but unlike SB3's variant time-outs stay correct: whenever the
observation that follows a transition is not its next observation (an episode that ended by
time-out, or a trajectory cut between two ``learn`` calls), the true next observation is kept
aside in a small per-transition store. Terminal transitions need none: their target ignores s′.

n-step returns (``n_steps`` > 1, Sutton 1988; Rainbow's multi-step targets): a sampled
transition t carries R = Σ_{k<m} γ^k r_{t+k}, the next observation and done flag of
transition t+m−1 and the discount γ^m, where m ≤ n stops early at the end of an episode
(terminal or time-out), at a trajectory cut, and at the newest transition. Priorities and
importance weights stay those of transition t; :meth:`HerdDQN.td_targets` reads the
discount from the samples.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numba as nb
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

# Schaul et al. 2016, proportional variant (Atari): α = 0.6, β0 = 0.4.
DEFAULT_ALPHA = 0.6
DEFAULT_BETA0 = 0.4
# Keeps every transition sampleable once its TD error is zero.
DEFAULT_PRIORITY_EPS = 1e-6


class PrioritizedReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` (same fields, same order) plus what prioritized replay adds.

    ``weights`` are the importance-sampling weights, shape (batch, 1); ``indices`` the
    tree leaves to pass back to :meth:`PrioritizedReplayBuffer.update_priorities`.
    """

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    weights: th.Tensor | None = None
    indices: np.ndarray | None = None
    is_demo: th.Tensor | None = None
    expert_actions: th.Tensor | None = None
    teacher_q_values: th.Tensor | None = None


def _truncated_returns(
    steps: np.ndarray, rewards: np.ndarray, stop: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The n-step returns of rows of consecutive transitions, each cut after its first ``stop``.

    :param steps: (batch, n) the transitions' indices, row b starting at its sampled transition
    :param rewards: (batch, n) their rewards
    :param stop: (batch, n) True where a return must end after that transition
    :param gamma: the discount
    :return: the index of each row's last transition, (batch,); the return
        Σ_{k<m} γ^k r_k, (batch, 1); and the discount γ^m of the bootstrap, (batch,)
    """
    stop = stop.copy()
    stop[:, -1] = True
    used = stop.argmax(axis=1) + 1  # m: transitions in each return
    powers = gamma ** np.arange(steps.shape[1])
    inside = np.arange(steps.shape[1])[None, :] < used[:, None]
    returns = (rewards * powers * inside).sum(axis=1, keepdims=True).astype(np.float32)
    return steps[np.arange(len(steps)), used - 1], returns, gamma**used


@nb.njit(cache=True)
def _set_leaves(nodes: np.ndarray, first_leaf: int, depth: int, leaves: np.ndarray, values: np.ndarray) -> None:
    """Set ``nodes[first_leaf + leaves] = values`` and refresh their ancestors, level by level."""
    node = first_leaf + leaves
    for i in range(node.shape[0]):
        nodes[node[i]] = values[i]
    for _ in range(depth):
        # Shared ancestors appear several times but all get the same (complete) sum: a level
        # is refreshed only after the level below it.
        for i in range(node.shape[0]):
            node[i] //= 2
            nodes[node[i]] = nodes[2 * node[i]] + nodes[2 * node[i] + 1]


@nb.njit(cache=True)
def _descend(nodes: np.ndarray, depth: int, targets: np.ndarray, largest: float) -> np.ndarray:
    """The node each prefix-sum target (capped at ``largest``) ends at after ``depth`` steps down."""
    found = np.empty(targets.shape[0], dtype=np.int64)
    for i in range(targets.shape[0]):
        v = min(targets[i], largest)
        node = 1
        for _ in range(depth):
            left = nodes[2 * node]
            if v >= left:
                v -= left
                node = 2 * node + 1
            else:
                node = 2 * node
        found[i] = node
    return found


class SumTree:
    """Binary sum tree over ``capacity`` non-negative leaves, stored in one float64 array.

    Node k has children 2k and 2k + 1; the root is node 1 and the leaves are the last
    ``2**depth`` nodes (``capacity`` rounded up to a power of two, so every leaf has the
    same depth). Updates and descents are compiled loops (numba): at the state learner's
    200 000 leaves the numpy version's 18 levels of small array operations cost about
    0.3 ms of each gradient step.

    :param capacity: number of leaves
    """

    def __init__(self, capacity: int) -> None:
        assert capacity > 0, "SumTree needs at least one leaf"
        self.capacity = capacity
        self.depth = max(0, (capacity - 1).bit_length())
        self.first_leaf = 1 << self.depth
        self.nodes = np.zeros(2 * self.first_leaf, dtype=np.float64)

    @property
    def total(self) -> float:
        """Sum of all leaves."""
        return float(self.nodes[1])

    def leaves(self, indices: np.ndarray | None = None) -> np.ndarray:
        """The leaf values (all, or at ``indices``)."""
        values = self.nodes[self.first_leaf : self.first_leaf + self.capacity]
        return values if indices is None else values[indices]

    def update(self, indices: np.ndarray, values: np.ndarray | float) -> None:
        """Set leaves ``indices`` to ``values`` and refresh their ancestors.

        :param indices: leaf indices (duplicates allowed: the last value wins)
        :param values: new non-negative leaf values
        """
        leaves = np.asarray(indices, dtype=np.int64).reshape(-1)
        values = np.ascontiguousarray(np.broadcast_to(np.asarray(values, dtype=np.float64).reshape(-1), leaves.shape))
        _set_leaves(self.nodes, self.first_leaf, self.depth, leaves, values)

    def find(self, values: np.ndarray) -> np.ndarray:
        """Leaf i with cumsum[i−1] ≤ v < cumsum[i] for each v in [0, total), vectorised.

        :param values: prefix-sum targets, one per draw
        :return: leaf indices, each with a positive value
        """
        total = self.nodes[1]
        # Float round-off: a target at (or a hair above) the total would walk off the right end.
        targets = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))
        node = _descend(self.nodes, self.depth, targets, float(np.nextafter(total, 0.0)))
        leaf = np.minimum(node - self.first_leaf, self.capacity - 1)
        # A parent is the rounded sum of its children, so a descent can still end a few ulps
        # into an empty leaf; clamp such a leaf to the nearest non-empty one on its left.
        empty = self.leaves(leaf) <= 0.0
        if empty.any():
            positive = np.flatnonzero(self.leaves() > 0.0)
            assert positive.size, "SumTree.find on an empty tree"
            j = np.searchsorted(positive, leaf[empty])
            leaf[empty] = positive[np.maximum(j - 1, 0)]
        return leaf


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritized replay: SB3's ``ReplayBuffer`` with a sum tree of priorities.

    Transitions are addressed by tree leaf ``pos * n_envs + env``. ``sample`` returns
    :class:`PrioritizedReplayBufferSamples`; the algorithm sets :attr:`beta` and calls
    :meth:`update_priorities` after each gradient step.

    :param buffer_size: number of transitions kept (all envs together, as in SB3)
    :param observation_space: observation space
    :param action_space: action space
    :param device: torch device of the sampled tensors
    :param n_envs: number of parallel environments
    :param optimize_memory_usage: accepted for SB3 compatibility; ``True`` implies ``compact``
    :param handle_timeout_termination: treat time-outs as non-terminal (bootstrap from s′)
    :param alpha: priority exponent α (0: uniform replay)
    :param beta: initial importance-sampling exponent β (the algorithm anneals it)
    :param priority_eps: ε in p = (|δ| + ε)^α
    :param compact: store each observation once (half the memory), keeping time-outs exact
    :param n_steps: rewards summed into one sample's return (1: one-step targets)
    :param gamma: the discount of the n-step return (the algorithm's γ)
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        alpha: float = DEFAULT_ALPHA,
        beta: float = DEFAULT_BETA0,
        priority_eps: float = DEFAULT_PRIORITY_EPS,
        compact: bool = True,
        n_steps: int = 1,
        gamma: float = 0.99,
    ) -> None:
        if n_steps < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        compact = compact or optimize_memory_usage
        if n_steps > 1 and not compact:
            # Only compact storage knows where a trajectory was cut (its side store).
            raise ValueError("n-step returns need compact=True")
        # SB3 refuses compact storage with time-out handling (its issue #934); we handle
        # time-outs ourselves below, so build the arrays without it and restore the flag.
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=n_envs,
            optimize_memory_usage=compact,
            handle_timeout_termination=handle_timeout_termination and not compact,
        )
        self.handle_timeout_termination = handle_timeout_termination
        self.alpha = alpha
        self.beta = beta
        self.priority_eps = priority_eps
        self.n_steps = n_steps
        self.gamma = gamma
        self.tree = SumTree(self.buffer_size * self.n_envs)
        # New transitions enter at the largest priority so far (in p^α units).
        self.max_priority = 1.0
        # Compact storage: leaf -> true next observation, where slot pos+1 does not hold it.
        self.final_observations: dict[int, np.ndarray] = {}

    def _leaves(self, pos: int) -> np.ndarray:
        return pos * self.n_envs + np.arange(self.n_envs)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        pos = self.pos
        if self.optimize_memory_usage:
            self._keep_next_observations(pos, np.asarray(obs).reshape((self.n_envs, *self.obs_shape)))
        super().add(obs, next_obs, action, reward, done, infos)
        if self.optimize_memory_usage and self.full:
            # Slot pos+1 now holds this transition's next observation, so the transition that
            # was stored there (the oldest) lost its observation: never sample it. One tree
            # update for both slots (the tree walk dominates the cost of an add).
            leaves = np.concatenate([self._leaves(pos), self._leaves(self.pos)])
            self.tree.update(leaves, np.repeat([self.max_priority, 0.0], self.n_envs))
        else:
            self.tree.update(self._leaves(pos), self.max_priority)

    def _keep_next_observations(self, pos: int, obs: np.ndarray) -> None:
        """Before slot ``pos`` is overwritten by ``obs``, save the previous transition's s′ if
        ``obs`` is not it (episode ended by time-out, or a new ``learn`` reset the env)."""
        for leaf in self._leaves(pos):
            self.final_observations.pop(int(leaf), None)
        if not (self.full or pos > 0):
            return
        prev = (pos - 1) % self.buffer_size
        # A terminal transition's target does not use s′.
        needs_next = (self.dones[prev] == 0) | (self.timeouts[prev] > 0)
        for env in np.flatnonzero(needs_next):
            if not np.array_equal(self.observations[pos, env], obs[env]):
                self.final_observations[int(prev * self.n_envs + env)] = self.observations[pos, env].copy()

    def n_transitions(self) -> int:
        """Number of transitions that can be sampled (N in the importance weights)."""
        n = self.size() * self.n_envs
        if self.optimize_memory_usage and self.full:
            n -= self.n_envs
        return n

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> PrioritizedReplayBufferSamples:
        """Draw ``batch_size`` transitions with probability P(i) = p_i / Σ p, stratified.

        :param batch_size: number of transitions
        :param env: associated VecNormalize, to normalise observations and rewards
        :return: the samples with their importance weights and tree indices
        """
        total = self.tree.total
        assert total > 0.0, "PrioritizedReplayBuffer.sample on an empty buffer"
        # One uniform draw inside each of batch_size equal slices of [0, total).
        targets = (np.arange(batch_size) + np.random.random(batch_size)) * (total / batch_size)
        leaves = self.tree.find(targets)
        probabilities = self.tree.leaves(leaves) / total
        weights = (self.n_transitions() * probabilities) ** (-self.beta)
        weights /= weights.max()
        return self._samples_at(leaves, weights, env)

    def _samples_at(
        self, leaves: np.ndarray, weights: np.ndarray, env: VecNormalize | None = None
    ) -> PrioritizedReplayBufferSamples:
        """The transitions at tree ``leaves``, with their importance ``weights``."""
        return self._get_samples(
            leaves // self.n_envs, env=env, env_indices=leaves % self.n_envs, weights=weights, leaves=leaves
        )

    def _get_samples(  # type: ignore[override]
        self,
        batch_inds: np.ndarray,
        env: VecNormalize | None = None,
        env_indices: np.ndarray | None = None,
        weights: np.ndarray | None = None,
        leaves: np.ndarray | None = None,
    ) -> PrioritizedReplayBufferSamples:
        if env_indices is None:  # called the uniform way (BaseBuffer.sample): SB3's behaviour
            env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        if leaves is None:
            leaves = batch_inds * self.n_envs + env_indices
        if weights is None:
            weights = np.ones(len(batch_inds))
        discounts = None
        rewards = self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)
        last = batch_inds
        if self.n_steps > 1:
            last, rewards, discounts = self._n_step_returns(batch_inds, env_indices, env)
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices], env),
            self.actions[batch_inds, env_indices],
            self._normalize_obs(self._next_observations(last, env_indices), env),
            # Time-outs are not terminal: bootstrap from s' (SB3's rule).
            (self.dones[last, env_indices] * (1 - self.timeouts[last, env_indices])).reshape(-1, 1),
            rewards,
        )
        # Every array here is a fresh copy (fancy indexing): the tensors may share its memory.
        obs, actions, next_obs_t, dones, rewards_t = (self.to_torch(array, copy=False) for array in data)
        return PrioritizedReplayBufferSamples(
            obs,
            actions,
            next_obs_t,
            dones,
            rewards_t,
            None if discounts is None else self.to_torch(discounts.astype(np.float32).reshape(-1, 1), copy=False),
            self.to_torch(weights.astype(np.float32).reshape(-1, 1), copy=False),
            np.asarray(leaves),
        )

    def _next_observations(self, batch_inds: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """The true next observations s′ of transitions ``(batch_inds, env_indices)``."""
        if not self.optimize_memory_usage:
            return self.next_observations[batch_inds, env_indices]
        next_obs = self.observations[(batch_inds + 1) % self.buffer_size, env_indices]
        for k, leaf in enumerate(batch_inds * self.n_envs + env_indices):
            final = self.final_observations.get(int(leaf))
            if final is not None:
                next_obs[k] = final
        return next_obs

    def _n_step_returns(
        self, batch_inds: np.ndarray, env_indices: np.ndarray, env: VecNormalize | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For transitions ``(batch_inds, env_indices)``: the slot of the last transition of each
        n-step return, the returns (batch, 1) and their discounts γ^m (batch,)."""
        steps = (batch_inds[:, None] + np.arange(self.n_steps)) % self.buffer_size  # (batch, n)
        envs = env_indices[:, None]
        rewards = self._normalize_reward(self.rewards[steps, envs], env)
        # After step k the return stops: the episode ended (terminal or time-out), the
        # trajectory was cut (s' of step k is not the next slot's observation), or step k is
        # the newest transition (nothing follows it yet).
        cut = np.array([[int(leaf) in self.final_observations for leaf in row] for row in steps * self.n_envs + envs])
        stop = (self.dones[steps, envs] > 0) | (self.timeouts[steps, envs] > 0) | cut
        stop |= steps == (self.pos - 1) % self.buffer_size
        return _truncated_returns(steps, rewards, stop, self.gamma)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Set p_i = (|δ_i| + ε)^α for the sampled leaves.

        :param indices: tree leaves, as returned in ``samples.indices``
        :param td_errors: TD errors δ of those transitions
        """
        priorities = (np.abs(np.asarray(td_errors, dtype=np.float64).reshape(-1)) + self.priority_eps) ** self.alpha
        self.tree.update(indices, priorities)
        self.max_priority = max(self.max_priority, float(priorities.max()))

    def reset(self) -> None:
        super().reset()
        self.tree = SumTree(self.buffer_size * self.n_envs)
        self.max_priority = 1.0
        self.final_observations.clear()

    def memory_bytes(self) -> int:
        """Bytes held by the stored transitions, the side store of next observations and the tree."""
        arrays = [self.observations, self.actions, self.rewards, self.dones, self.timeouts, self.tree.nodes]
        if not self.optimize_memory_usage:
            arrays.append(self.next_observations)
        return int(sum(a.nbytes for a in arrays) + sum(a.nbytes for a in self.final_observations.values()))


class DemoPrioritizedReplayBuffer(PrioritizedReplayBuffer):
    """Prioritized replay with a permanent demonstration part (DQfD, Hester et al. 2018).

    The agent's transitions live in the ring buffer of :class:`PrioritizedReplayBuffer`;
    the demonstrations (:class:`~herdflow.rl.demos.Demonstrations`) are never overwritten.
    Both share one sum tree, so a batch mixes them in proportion to their priorities; a
    demonstration's priority is (|δ| + ε + ``demo_bonus``)^α, which keeps demonstrations
    sampled after their TD errors have become small. Samples carry ``is_demo`` (batch, 1),
    1.0 for demonstrations, and ``expert_actions`` (batch, 1): a demonstration's own action,
    an agent transition's ``info["expert_action"]`` when the env labels its transitions
    (:class:`~herdflow.rl.demos.RuleLabels`), else −1; the algorithm adds its large-margin
    loss where there is one.

    :param demo_bonus: ε_d added to a demonstration's |δ| before the exponent
    :param kwargs: every :class:`PrioritizedReplayBuffer` parameter
    """

    def __init__(self, *args: Any, demo_bonus: float = 1.0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.demo_bonus = demo_bonus
        self.demos = None
        self.agent_leaves = self.buffer_size * self.n_envs
        self.expert_actions = np.full((self.buffer_size, self.n_envs), -1, dtype=np.int64)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        from herdflow.rl.demos import EXPERT_ACTION

        self.expert_actions[self.pos] = [int(info.get(EXPERT_ACTION, -1)) for info in infos]
        super().add(obs, next_obs, action, reward, done, infos)

    @property
    def n_demos(self) -> int:
        return 0 if self.demos is None else len(self.demos)

    def add_demonstrations(self, demos) -> None:
        """Keep ``demos`` for the rest of training, each at the largest priority so far.

        :param demos: a :class:`~herdflow.rl.demos.Demonstrations` with this buffer's
            observation shape
        """
        if demos.observation_shape != tuple(self.obs_shape):
            raise ValueError(f"demonstrations observe {demos.observation_shape}, the buffer {self.obs_shape}")
        old = self.tree
        self.tree = SumTree(self.agent_leaves + len(demos))
        self.tree.update(np.arange(self.agent_leaves), old.leaves()[: self.agent_leaves])
        self.demos = demos
        self.tree.update(self.agent_leaves + np.arange(len(demos)), self.max_priority)

    def n_transitions(self) -> int:
        return super().n_transitions() + self.n_demos

    def _samples_at(
        self, leaves: np.ndarray, weights: np.ndarray, env: VecNormalize | None = None
    ) -> PrioritizedReplayBufferSamples:
        demo = leaves >= self.agent_leaves
        parts = []
        if (~demo).any():
            parts.append(super()._samples_at(leaves[~demo], weights[~demo], env))
        if demo.any():
            parts.append(self._demo_samples(leaves[demo], weights[demo], env))
        if len(parts) == 1:
            return parts[0]
        # Agent part first, then demonstrations: the order within a batch does not matter.
        return PrioritizedReplayBufferSamples(
            *(
                th.cat([getattr(p, f) for p in parts])
                for f in ("observations", "actions", "next_observations", "dones", "rewards")
            ),
            None if parts[0].discounts is None else th.cat([p.discounts for p in parts]),
            th.cat([p.weights for p in parts]),
            np.concatenate([p.indices for p in parts]),
            th.cat([p.is_demo for p in parts]),
            th.cat([p.expert_actions for p in parts]),
        )

    def _get_samples(self, *args: Any, **kwargs: Any) -> PrioritizedReplayBufferSamples:  # type: ignore[override]
        samples = super()._get_samples(*args, **kwargs)
        leaves = samples.indices
        experts = self.expert_actions[leaves // self.n_envs, leaves % self.n_envs].reshape(-1, 1)
        return samples._replace(is_demo=th.zeros_like(samples.rewards), expert_actions=self.to_torch(experts).long())

    def _demo_samples(self, leaves: np.ndarray, weights: np.ndarray, env: VecNormalize | None):
        demos = self.demos
        t = leaves - self.agent_leaves
        rewards = self._normalize_reward(demos.rewards[t].astype(np.float32).reshape(-1, 1), env)
        last, discounts = t, None
        if self.n_steps > 1:
            last, rewards, discounts = self._demo_n_step_returns(t, env)
        data = (
            self._normalize_obs(demos.observation(t), env),
            demos.actions[t].reshape(-1, 1).astype(self.actions.dtype),
            self._normalize_obs(demos.next_observation(last), env),
            demos.dones[last].astype(np.float32).reshape(-1, 1),
            rewards,
        )
        obs, actions, next_obs, dones, rewards_t = map(self.to_torch, data)
        return PrioritizedReplayBufferSamples(
            obs,
            actions,
            next_obs,
            dones,
            rewards_t,
            None if discounts is None else self.to_torch(discounts.astype(np.float32).reshape(-1, 1)),
            self.to_torch(weights.astype(np.float32).reshape(-1, 1)),
            leaves,
            th.ones_like(rewards_t),
            actions.long(),
        )

    def _demo_n_step_returns(
        self, t: np.ndarray, env: VecNormalize | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`PrioritizedReplayBuffer._n_step_returns`, for demonstration transitions
        ``t``: a return stops at its episode's last transition (terminal or not)."""
        demos = self.demos
        steps = np.minimum(t[:, None] + np.arange(self.n_steps), len(demos) - 1)
        following = np.minimum(steps + 1, len(demos) - 1)
        episode_ends = (demos.episode[following] != demos.episode[steps]) | (steps + 1 >= len(demos))
        stop = demos.dones[steps] | episode_ends
        rewards = self._normalize_reward(demos.rewards[steps].astype(np.float32), env)
        return _truncated_returns(steps, rewards, stop, self.gamma)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """As :meth:`PrioritizedReplayBuffer.update_priorities`, plus ``demo_bonus`` on demonstrations."""
        indices = np.asarray(indices)
        bonus = np.where(indices >= self.agent_leaves, self.demo_bonus, 0.0)
        super().update_priorities(indices, np.abs(np.asarray(td_errors, dtype=np.float64).reshape(-1)) + bonus)

    def reset(self) -> None:
        super().reset()
        self.expert_actions.fill(-1)
        if self.demos is not None:
            self.add_demonstrations(self.demos)


class TeacherReplayBuffer(PrioritizedReplayBuffer):
    """Prioritized replay that keeps a teacher's Q-values with every transition (policy distillation).

    The env's step infos carry ``info["teacher_q"]``, the teacher's Q-values of the
    transition's observation, and ``info["executed_action"]``, the action the env really
    took (the teacher's where it drove the episode:
    :class:`~herdflow.rl.distill.TeacherQValues`); the buffer stores that action, not the
    student's. Samples carry ``teacher_q_values`` (batch, n_actions) for
    :func:`~herdflow.rl.distill.distillation_loss`.

    :param kwargs: every :class:`PrioritizedReplayBuffer` parameter
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        n_actions = int(self.action_space.n)  # type: ignore[attr-defined]
        self.teacher_q = np.zeros((self.buffer_size, self.n_envs, n_actions), dtype=np.float32)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        from herdflow.rl.distill import EXECUTED_ACTION, TEACHER_Q

        missing = [e for e, info in enumerate(infos) if TEACHER_Q not in info]
        if missing:
            raise ValueError(f"no {TEACHER_Q!r} in the step infos of envs {missing}: wrap the env in TeacherQValues")
        self.teacher_q[self.pos] = np.stack([np.asarray(info[TEACHER_Q], dtype=np.float32) for info in infos])
        executed = np.array([info.get(EXECUTED_ACTION, -1) for info in infos]).reshape(self.n_envs, 1)
        stored = np.asarray(action).reshape(self.n_envs, -1)
        super().add(obs, next_obs, np.where(executed >= 0, executed, stored), reward, done, infos)

    def _get_samples(self, *args: Any, **kwargs: Any) -> PrioritizedReplayBufferSamples:  # type: ignore[override]
        samples = super()._get_samples(*args, **kwargs)
        leaves = samples.indices
        teacher = self.teacher_q[leaves // self.n_envs, leaves % self.n_envs]
        return samples._replace(teacher_q_values=self.to_torch(teacher))

    def reset(self) -> None:
        super().reset()
        self.teacher_q.fill(0.0)
