"""Behaviour cloning of demonstrations into a HerdDQN's Q-network (the baseline DQfD must beat).

The Q-values are read as the logits of a softmax policy and trained by cross-entropy on the
demonstrator's actions, uniformly over the demonstrations, with the model's own optimiser
and noise (reset every step, as in HerdDQN's updates). The greedy policy of the result is
the cloned policy; saved as a HerdDQN, it is evaluated exactly as a learned shepherd.
"""

from __future__ import annotations

import numpy as np
import torch as th
from torch.nn import functional as F

from herdflow.rl.noisy import reset_noise


def clone_behaviour(
    model, demos, gradient_steps: int, batch_size: int | None = None, rng: np.random.Generator | None = None
) -> list[float]:
    """Train ``model.q_net`` by cross-entropy on ``demos`` (in place).

    :param model: a :class:`~herdflow.rl.dqn.HerdDQN`
    :param demos: :class:`~herdflow.rl.demos.Demonstrations`
    :param gradient_steps: gradient steps
    :param batch_size: minibatch size (default: the model's)
    :param rng: generator of the minibatch draws (default: seeded from ``model.seed``)
    :return: the loss of every step
    """
    batch_size = batch_size or model.batch_size
    rng = rng if rng is not None else np.random.default_rng(model.seed)
    policy = model.policy
    policy.set_training_mode(True)
    losses = []
    for _ in range(gradient_steps):
        t = rng.integers(0, len(demos), size=batch_size)
        observations = th.as_tensor(demos.observation(t), device=model.device)
        actions = th.as_tensor(demos.actions[t], device=model.device)
        reset_noise(model.q_net)
        logits = model.q_net(observations)
        loss = F.cross_entropy(logits, actions)
        policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
        policy.optimizer.step()
        losses.append(float(loss.item()))
    model.q_net_target.load_state_dict(model.q_net.state_dict())
    policy.set_training_mode(False)
    return losses


def action_agreement(model, demos, batch_size: int = 256) -> float:
    """Fraction of demonstration states where the model's greedy (μ-only) action is the demonstrator's."""
    agree = 0
    for start in range(0, len(demos), batch_size):
        index = np.arange(start, min(start + batch_size, len(demos)))
        observations = demos.observation(index)
        actions, _ = model.predict(observations, deterministic=True)
        agree += int(np.sum(np.asarray(actions) == demos.actions[index]))
    return agree / max(len(demos), 1)
