"""Factorised-Gaussian noisy linear layers (Fortunato et al., "Noisy Networks for Exploration").

The noise is switched by the layer's own flag, never by ``nn.Module.training``: SB3 calls
``policy.set_training_mode(False)`` before every ``predict`` and every rollout, so a layer
that only adds noise in training mode would act greedily on μ and never explore
(docs/method.md, the learner).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import torch as th
from torch import nn
from torch.nn import functional as F

# Fortunato et al. §3.2: σ0 = 0.5 for factorised noise.
DEFAULT_SIGMA0 = 0.5
# Weights up to this many elements (1 MB of float32) are formed with their noise and used in
# one matmul; larger ones run a second matmul on the noise instead. Forming a small weight
# stays in the CPU's cache and saves a matmul per pass (the state learner's 256-wide layers:
# 3.74 against 4.22 ms per gradient step); forming the frames' 3136 × 512 weight streams
# 6 MB through memory three times and was slower than the second matmul at every batch size
# measured (docs/learning.md, Cost).
FORM_WEIGHT_MAX_ELEMENTS = 1 << 18


def _draw_scaled_noise(out: th.Tensor, generator: th.Generator | None) -> None:
    """Fill ``out`` with f(x) = sgn(x)·√|x| of x ~ N(0, 1): the factorised-noise transform.

    In place, with two temporaries instead of five (a gradient step redraws 12 vectors).
    """
    th.randn(out.shape, generator=generator, out=out)
    th.mul(out.abs().sqrt_(), out.sign(), out=out)


class NoisyLinear(nn.Module):
    """Linear layer y = (μ_w + σ_w ⊙ ε_w) x + μ_b + σ_b ⊙ ε_b with factorised Gaussian noise.

    ε_w = f(ε_out) ⊗ f(ε_in) and ε_b = f(ε_out), f(x) = sgn(x)·√|x|. Parameters start at
    μ ~ U[−1/√p, 1/√p] and σ = σ0/√p, p the number of inputs. The noise vectors are buffers
    (saved with the weights, so a reloaded model reproduces the same noisy output) and only
    change on :meth:`reset_noise`.

    :param in_features: number of inputs p
    :param out_features: number of outputs q
    :param sigma0: initial noise scale σ0 (σ = σ0/√p); 0.5 in the paper, 0.1 is a known better
        choice on some tasks
    :param noisy: whether the layer starts with noise on (see :meth:`set_noise`)
    """

    def __init__(self, in_features: int, out_features: int, sigma0: float = DEFAULT_SIGMA0, noisy: bool = True) -> None:
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        self.sigma0 = sigma0
        # The layer's own switch; deliberately independent of `self.training`.
        self.noisy = noisy
        self.weight_mu = nn.Parameter(th.empty(out_features, in_features))
        self.weight_sigma = nn.Parameter(th.empty(out_features, in_features))
        self.bias_mu = nn.Parameter(th.empty(out_features))
        self.bias_sigma = nn.Parameter(th.empty(out_features))
        # Only the two factor vectors are kept (a small layer forms its q×p noise in each forward pass).
        self.register_buffer("epsilon_in", th.zeros(in_features))
        self.register_buffer("epsilon_out", th.zeros(out_features))
        self.reset_parameters()
        self.reset_noise()

    def reset_parameters(self) -> None:
        """Initialise μ ~ U[−1/√p, 1/√p] and σ = σ0/√p."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight_mu, -bound, bound)
        nn.init.uniform_(self.bias_mu, -bound, bound)
        nn.init.constant_(self.weight_sigma, self.sigma0 * bound)
        nn.init.constant_(self.bias_sigma, self.sigma0 * bound)

    @th.no_grad()
    def reset_noise(self, generator: th.Generator | None = None) -> None:
        """Draw fresh f(ε_in), f(ε_out).

        :param generator: optional torch generator (default: torch's global RNG, which SB3 seeds)
        """
        _draw_scaled_noise(self.epsilon_in, generator)
        _draw_scaled_noise(self.epsilon_out, generator)

    def set_noise(self, enabled: bool) -> None:
        """Switch the noise on (exploration, training) or off (evaluation: μ only).

        :param enabled: ``True`` adds σ ⊙ ε, ``False`` uses μ only
        """
        self.noisy = enabled

    def forward(self, x: th.Tensor) -> th.Tensor:
        if not self.noisy:
            return F.linear(x, self.weight_mu, self.bias_mu)
        bias = th.addcmul(self.bias_mu, self.bias_sigma, self.epsilon_out)
        if self.weight_mu.numel() <= FORM_WEIGHT_MAX_ELEMENTS:
            weight = th.addcmul(self.weight_mu, self.weight_sigma, th.outer(self.epsilon_out, self.epsilon_in))
            return F.linear(x, weight, bias)
        # (σ_w ⊙ (ε_out ⊗ ε_in)) x = ε_out ⊙ (σ_w (ε_in ⊙ x)): no q×p noise matrix.
        return F.linear(x, self.weight_mu, bias) + F.linear(x * self.epsilon_in, self.weight_sigma) * self.epsilon_out

    def extra_repr(self) -> str:
        return (
            f"in_features={self.in_features}, out_features={self.out_features}, "
            f"sigma0={self.sigma0}, noisy={self.noisy}"
        )


def noisy_layers(module: nn.Module) -> list[NoisyLinear]:
    """All :class:`NoisyLinear` layers inside ``module`` (possibly none)."""
    return [m for m in module.modules() if isinstance(m, NoisyLinear)]


def reset_noise(module: nn.Module) -> None:
    """Resample the noise of every noisy layer in ``module`` (no-op for a plain network)."""
    for layer in noisy_layers(module):
        layer.reset_noise()


def set_noise(module: nn.Module, enabled: bool) -> None:
    """Switch the noise of every noisy layer in ``module`` on or off.

    :param module: any network
    :param enabled: see :meth:`NoisyLinear.set_noise`
    """
    for layer in noisy_layers(module):
        layer.set_noise(enabled)


@contextmanager
def noise_disabled(module: nn.Module | Sequence[NoisyLinear]) -> Iterator[None]:
    """Evaluate ``module`` on μ only inside the block, restoring each layer's flag afterwards.

    :param module: a network, or the noisy layers themselves (no walk over the modules)
    """
    layers = list(module) if not isinstance(module, nn.Module) else noisy_layers(module)
    flags = [layer.noisy for layer in layers]
    try:
        for layer in layers:
            layer.set_noise(False)
        yield
    finally:
        for layer, flag in zip(layers, flags):
            layer.set_noise(flag)
