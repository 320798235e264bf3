"""Learner (docs/method.md, the learner): noisy layers, prioritized replay and the double-Q DQN subclass on SB3.

Kept light on purpose: the train command's options come from :mod:`herdflow.rl.config`, which
must not bring torch and Stable-Baselines3 to every command, so the names below load lazily,
on first use.
"""

from __future__ import annotations

from herdflow.lazy import lazy_names

_LAZY = {
    "PrioritizedReplayBuffer": "herdflow.rl.buffers",
    "PrioritizedReplayBufferSamples": "herdflow.rl.buffers",
    "SumTree": "herdflow.rl.buffers",
    "HerdDQN": "herdflow.rl.dqn",
    "NoisyLinear": "herdflow.rl.noisy",
    "noise_disabled": "herdflow.rl.noisy",
    "reset_noise": "herdflow.rl.noisy",
    "set_noise": "herdflow.rl.noisy",
    "NatureConv": "herdflow.rl.policies",
    "NoisyCnnPolicy": "herdflow.rl.policies",
    "NoisyMlpPolicy": "herdflow.rl.policies",
    "NoisyQNetwork": "herdflow.rl.policies",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_names(__name__, _LAZY)
