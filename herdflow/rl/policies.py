"""Q-network with a Nature-DQN convolutional torso and a noisy fully connected head (the paper's Fig. 2).

Three conv layers (32·8×8/4, 64·4×4/2, 64·3×3/1, ReLU) flatten to 3136 features on an
84×84 input; two :class:`~herdflow.rl.noisy.NoisyLinear` layers (3136 → 512 → n_actions,
ReLU between) give the Q-values. Images are uint8 and divided by 255 by SB3's
``preprocess_obs`` (``normalize_images=True``), as for ``NatureCNN``.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.dqn.policies import DQNPolicy, QNetwork
from torch import nn

from herdflow.rl.noisy import DEFAULT_SIGMA0, NoisyLinear, noise_disabled, noisy_layers, set_noise

# The paper's (Nature DQN's) fully connected width.
DEFAULT_HIDDEN = 512
# The noisy head's widths on the state observation (no torso before it): two layers, as
# docs/learning.md measured it (params.yaml train.state_net_arch gives the train stage's).
DEFAULT_STATE_HIDDEN = (256, 256)


class NatureConv(BaseFeaturesExtractor):
    """The convolutional part of SB3's ``NatureCNN`` alone: its flattened output is the feature.

    ``NatureCNN`` ends in a plain ``Linear(3136, 512)``; here that layer is noisy and belongs
    to the Q-head, so the extractor stops at the flatten.

    :param observation_space: channel-first image space (C, H, W), H and W ≥ 36
    :param normalized_image: whether the images are already in [0, 1] (skips the dtype/bounds check)
    """

    def __init__(self, observation_space: spaces.Box, normalized_image: bool = False) -> None:
        assert is_image_space(observation_space, check_channels=False, normalized_image=normalized_image), (
            f"NatureConv needs channel-first images, not {observation_space}"
        )
        n_input_channels = observation_space.shape[0]
        cnn = nn.Sequential(
            nn.Conv2d(n_input_channels, 32, kernel_size=8, stride=4, padding=0),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2, padding=0),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1, padding=0),
            nn.ReLU(),
            nn.Flatten(),
        )
        with th.no_grad():
            # Zeros, not a sample: sampling would seed the space's generator from the OS, and
            # the space (pickled into every model file) would differ from run to run.
            n_flatten = cnn(th.zeros((1, *observation_space.shape))).shape[1]
        super().__init__(observation_space, features_dim=n_flatten)
        self.cnn = cnn

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.cnn(observations)


class NoisyQNetwork(QNetwork):
    """SB3 ``QNetwork`` whose MLP head is made of :class:`NoisyLinear` layers.

    :param observation_space: observation space
    :param action_space: discrete action space
    :param features_extractor: the (conv) feature extractor
    :param features_dim: its output size (3136 for 84×84 images)
    :param net_arch: hidden widths of the noisy head (default ``[512]``)
    :param activation_fn: activation between the noisy layers
    :param normalize_images: divide uint8 images by 255
    :param sigma0: initial noise scale of every noisy layer
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        sigma0: float = DEFAULT_SIGMA0,
    ) -> None:
        net_arch = [DEFAULT_HIDDEN] if net_arch is None else net_arch
        super().__init__(
            observation_space, action_space, features_extractor, features_dim, net_arch, activation_fn, normalize_images
        )
        self.sigma0 = sigma0
        # Replace the plain MLP the parent built by the same shape made of noisy layers.
        widths = [features_dim, *net_arch, int(action_space.n)]
        layers: list[nn.Module] = []
        for k, (n_in, n_out) in enumerate(zip(widths[:-1], widths[1:])):
            if k > 0:
                layers.append(activation_fn())
            layers.append(NoisyLinear(n_in, n_out, sigma0=sigma0))
        self.q_net = nn.Sequential(*layers)
        # Listed once: walking the modules at every action and every gradient step (twice,
        # online and target) cost the state learner about 0.1 ms a step.
        self.noisy_layers: tuple[NoisyLinear, ...] = tuple(noisy_layers(self.q_net))

    def reset_noise(self) -> None:
        """Resample the noise of every noisy layer (in the network's order)."""
        for layer in self.noisy_layers:
            layer.reset_noise()

    def extract_features(self, obs: PyTorchObs, features_extractor: BaseFeaturesExtractor) -> th.Tensor:
        if (
            isinstance(obs, th.Tensor)
            and th.is_autocast_enabled(device := obs.device.type)
            and obs.dtype == th.uint8
            and self.normalize_images
            and is_image_space(self.observation_space)
        ):
            # Under autocast a uint8 image goes straight to the autocast dtype: the division is
            # done in float32 and rounded once, the same values as SB3's x / 255 cast by the
            # first convolution, in one pass over the batch instead of three.
            return features_extractor(obs.to(th.get_autocast_dtype(device)).div_(255.0))
        return super().extract_features(obs, features_extractor)

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        features = self.extract_features(obs, self.features_extractor)
        device = features.device.type
        if not th.is_autocast_enabled(device):
            return self.q_net(features)
        *hidden_layers, last = self.q_net
        for layer in hidden_layers:
            features = layer(features)
        # The Q-values in float32 even under bfloat16 autocast (HerdDQN's precision): the last
        # layer is tiny, and bfloat16's 8-bit mantissa would blur action gaps and TD errors.
        with th.autocast(device, enabled=False):
            return last(features.float())

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(sigma0=self.sigma0)
        return data


class NoisyCnnPolicy(DQNPolicy):
    """DQN policy (online ``q_net`` + ``q_net_target``) with :class:`NoisyQNetwork` on images.

    Acting with ``deterministic=False`` resamples the online network's noise and acts
    greedily on the noisy Q-values (the exploration); ``deterministic=True`` acts on μ only
    (evaluation). Neither depends on ``training`` mode, which SB3 turns off for every rollout.

    :param observation_space: channel-first image observation space
    :param action_space: discrete action space
    :param lr_schedule: learning-rate schedule
    :param net_arch: hidden widths of the noisy head (default ``[512]``)
    :param activation_fn: activation function
    :param features_extractor_class: feature extractor (default: :class:`NatureConv`)
    :param features_extractor_kwargs: its keyword arguments
    :param normalize_images: divide uint8 images by 255
    :param optimizer_class: optimizer (Adam)
    :param optimizer_kwargs: optimizer keyword arguments other than the learning rate
        (default for Adam: ``{"fused": True}``)
    :param sigma0: initial noise scale σ0 of the noisy layers
    """

    q_net: NoisyQNetwork
    q_net_target: NoisyQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureConv,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        sigma0: float = DEFAULT_SIGMA0,
    ) -> None:
        # Needed by make_q_net, which the parent's constructor calls.
        self.sigma0 = sigma0
        if optimizer_kwargs is None and optimizer_class is th.optim.Adam:
            # The noisy head doubles the 1.6 M weights of the 3136 -> 512 layer; the fused
            # Adam kernel updates them in one pass (~5x less CPU time per step than the
            # default per-tensor loop, same update rule).
            optimizer_kwargs = {"fused": True}
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            [DEFAULT_HIDDEN] if net_arch is None else net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
        )

    def make_q_net(self) -> NoisyQNetwork:
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return NoisyQNetwork(**net_args, sigma0=self.sigma0).to(self.device)

    def reset_noise(self) -> None:
        """Resample the noise of the online and of the target network (independently)."""
        self.q_net.reset_noise()
        self.q_net_target.reset_noise()

    def set_noise(self, enabled: bool) -> None:
        """Switch the noise of both networks on or off (off: μ only).

        :param enabled: noise on or off
        """
        set_noise(self.q_net, enabled)
        set_noise(self.q_net_target, enabled)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        if deterministic:
            with noise_disabled(self.q_net.noisy_layers):
                return self.q_net._predict(obs, deterministic=True)
        # A fresh noise sample per action selection is the exploration (ε-greedy is off).
        self.q_net.reset_noise()
        return self.q_net._predict(obs, deterministic=False)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(sigma0=self.sigma0)
        return data


class NoisyMlpPolicy(NoisyCnnPolicy):
    """:class:`NoisyCnnPolicy` on a flat vector observation (``env.observation.kind: state``,
    :mod:`herdflow.env.state`): the observation itself is the feature, and the noisy head
    (default widths ``[256, 256]``) is the whole network. As SB3's ``MlpPolicy`` and
    ``CnnPolicy``, the two differ only in their default feature extractor and widths.

    :param observation_space: a flat ``Box`` observation space
    :param action_space: discrete action space
    :param lr_schedule: learning-rate schedule
    :param net_arch: hidden widths of the noisy head (default ``[256, 256]``)
    :param features_extractor_class: feature extractor (default: SB3's ``FlattenExtractor``)
    :param kwargs: :class:`NoisyCnnPolicy`'s other parameters (``activation_fn``,
        ``optimizer_class``, ``sigma0``, ...)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        **kwargs: Any,
    ) -> None:
        widths = list(DEFAULT_STATE_HIDDEN) if net_arch is None else net_arch
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=widths,
            features_extractor_class=features_extractor_class,
            **kwargs,
        )
