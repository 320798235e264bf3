"""Learner (docs/method.md, the learner): noisy layers, prioritized replay and the double-Q DQN subclass on SB3."""

from herdflow.rl.buffers import PrioritizedReplayBuffer, PrioritizedReplayBufferSamples, SumTree
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.noisy import NoisyLinear, noise_disabled, reset_noise, set_noise
from herdflow.rl.policies import NatureConv, NoisyCnnPolicy, NoisyMlpPolicy, NoisyQNetwork

__all__ = [
    "HerdDQN",
    "NatureConv",
    "NoisyCnnPolicy",
    "NoisyMlpPolicy",
    "NoisyLinear",
    "NoisyQNetwork",
    "PrioritizedReplayBuffer",
    "PrioritizedReplayBufferSamples",
    "SumTree",
    "noise_disabled",
    "reset_noise",
    "set_noise",
]
