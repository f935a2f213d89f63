"""
The Q-Network of the paper (Fig. 3, item 4): fully connected layers from a feature vector to the outputs,
with the DQN extensions of the section "DQN extensions" as switches that combine freely.

- ``dueling=True``: separate value and advantage streams, ``Q = V + (A - mean_a A)`` (paper eq. 1,
  Wang et al. 2016). For C51 the combination is applied per atom to the logits, as in Rainbow.
- ``noisy=True``: every linear layer of the head (hidden and output) is a factorised Gaussian
  :class:`NoisyLinear` (Fortunato et al. 2017). Noise is resampled only by :meth:`QHead.reset_noise`;
  in eval mode the mean weights are used.
- ``n_atoms > 1``: C51 categorical head (Bellemare et al. 2017); ``forward`` returns log-probabilities
  over a fixed support ``linspace(v_min, v_max, n_atoms)``, :meth:`QHead.q_values` their expectation.

The head knows no training loop: the loss and the target projection live in
:mod:`sb3_agdqn.common.distributional`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch as th
import torch.nn.functional as F
from torch import nn


class NoisyLinear(nn.Module):
    """
    Linear layer with factorised Gaussian parameter noise (Fortunato et al. 2017, section 3.2).

    ``w = mu_w + sigma_w * (f(eps_out) f(eps_in)^T)``, ``b = mu_b + sigma_b * f(eps_out)`` with
    ``f(x) = sign(x) sqrt(|x|)`` and ``eps ~ N(0, 1)``. The noise is held in buffers and changes only when
    :meth:`reset_noise` is called, so several forwards of one training step see the same network.
    In eval mode (``self.training == False``) the layer is the mean-weight linear layer.
    Initialisation and noise draw from torch's global generator, so they are reproducible under
    ``torch.manual_seed``.

    :param in_features: size of each input sample
    :param out_features: size of each output sample
    :param sigma_0: initial noise scale; ``sigma`` starts at ``sigma_0 / sqrt(in_features)``
    """

    eps_in: th.Tensor  # registered buffers, typed for mypy
    eps_out: th.Tensor

    def __init__(self, in_features: int, out_features: int, sigma_0: float = 0.5) -> None:
        super().__init__()
        if in_features < 1:
            raise ValueError(f"in_features must be >= 1, got {in_features}")
        if out_features < 1:
            raise ValueError(f"out_features must be >= 1, got {out_features}")
        if not sigma_0 > 0:
            raise ValueError(f"sigma_0 must be > 0, got {sigma_0}")
        self.in_features = in_features
        self.out_features = out_features
        self.sigma_0 = float(sigma_0)

        self.weight_mu = nn.Parameter(th.empty(out_features, in_features))
        self.weight_sigma = nn.Parameter(th.empty(out_features, in_features))
        self.bias_mu = nn.Parameter(th.empty(out_features))
        self.bias_sigma = nn.Parameter(th.empty(out_features))
        # Factorised noise: only in + out random numbers per draw instead of in * out.
        self.register_buffer("eps_in", th.zeros(in_features))
        self.register_buffer("eps_out", th.zeros(out_features))
        self.reset_parameters()
        self.reset_noise()

    def reset_parameters(self) -> None:
        """Initialise as in the paper: ``mu ~ U(-1/sqrt(p), 1/sqrt(p))``, ``sigma = sigma_0 / sqrt(p)``."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight_mu, -bound, bound)
        nn.init.uniform_(self.bias_mu, -bound, bound)
        nn.init.constant_(self.weight_sigma, self.sigma_0 * bound)
        nn.init.constant_(self.bias_sigma, self.sigma_0 * bound)

    @staticmethod
    def _scaled_noise(size: int, device: th.device) -> th.Tensor:
        x = th.randn(size, device=device)
        return x.sign() * x.abs().sqrt()

    @th.no_grad()
    def reset_noise(self) -> None:
        """Draw new factorised noise ``eps_in``, ``eps_out``."""
        device = self.weight_mu.device
        self.eps_in.copy_(self._scaled_noise(self.in_features, device))
        self.eps_out.copy_(self._scaled_noise(self.out_features, device))

    def forward(self, x: th.Tensor) -> th.Tensor:
        """
        :param x: ``(..., in_features)``
        :return: ``(..., out_features)``; noisy weights in training mode, mean weights in eval mode
        """
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        weight = self.weight_mu + self.weight_sigma * th.outer(self.eps_out, self.eps_in)
        bias = self.bias_mu + self.bias_sigma * self.eps_out
        return F.linear(x, weight, bias)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, sigma_0={self.sigma_0}"


def _make_mlp(
    in_dim: int,
    net_arch: Sequence[int],
    out_dim: int,
    activation_fn: type[nn.Module],
    noisy: bool,
    sigma_0: float,
) -> nn.Sequential:
    """Hidden layers ``net_arch`` with activations, then a linear output layer without activation."""

    def linear(i: int, o: int) -> nn.Module:
        return NoisyLinear(i, o, sigma_0) if noisy else nn.Linear(i, o)

    layers: list[nn.Module] = []
    last = in_dim
    for width in net_arch:
        layers += [linear(last, width), activation_fn()]
        last = width
    layers.append(linear(last, out_dim))
    return nn.Sequential(*layers)


class QHead(nn.Module):
    """
    The Q-Network: feature vector -> Q-values, optionally dueling, noisy and/or distributional (C51).

    Inputs may have extra leading dimensions (e.g. ``(B, T, F)`` from a recurrent core); they are
    flattened for the layers and restored on the outputs.

    :param features_dim: size of the input feature vector ``F``
    :param n_actions: number of discrete actions ``A``
    :param net_arch: widths of the hidden layers (of each stream when dueling); ``()`` for a linear head
    :param activation_fn: activation class after each hidden layer
    :param dueling: separate value and advantage streams combined as ``V + (A - mean_a A)``
    :param noisy: use :class:`NoisyLinear` for every linear layer (exploration without epsilon-greedy)
    :param noisy_sigma_0: ``sigma_0`` of the noisy layers
    :param n_atoms: number of atoms of the return distribution; 1 gives the ordinary Q head, 51 is C51
    :param v_min: smallest atom of the support (C51)
    :param v_max: largest atom of the support (C51)
    """

    support: th.Tensor  # registered buffer (C51 only), typed for mypy

    def __init__(
        self,
        features_dim: int,
        n_actions: int,
        net_arch: Sequence[int] = (256,),
        activation_fn: type[nn.Module] = nn.ReLU,
        dueling: bool = False,
        noisy: bool = False,
        noisy_sigma_0: float = 0.5,
        n_atoms: int = 1,
        v_min: float = -10.0,
        v_max: float = 10.0,
    ) -> None:
        super().__init__()
        if features_dim < 1:
            raise ValueError(f"features_dim must be >= 1, got {features_dim}")
        if n_actions < 1:
            raise ValueError(f"n_actions must be >= 1, got {n_actions}")
        if int(n_atoms) != n_atoms or n_atoms < 1:
            raise ValueError(f"n_atoms must be an integer >= 1 (1: ordinary head, 51: C51), got {n_atoms}")
        if not v_min < v_max:
            raise ValueError(f"v_min must be < v_max, got v_min={v_min}, v_max={v_max}")
        if not noisy_sigma_0 > 0:
            raise ValueError(f"noisy_sigma_0 must be > 0, got {noisy_sigma_0}")
        net_arch = tuple(int(w) for w in net_arch)
        if any(w < 1 for w in net_arch):
            raise ValueError(f"net_arch widths must be >= 1, got {net_arch}")

        self.features_dim = features_dim
        self.n_actions = n_actions
        self.net_arch = net_arch
        self.dueling = dueling
        self.noisy = noisy
        self.n_atoms = int(n_atoms)
        self.v_min = float(v_min)
        self.v_max = float(v_max)

        def mlp(out_dim: int) -> nn.Sequential:
            return _make_mlp(features_dim, net_arch, out_dim, activation_fn, noisy, noisy_sigma_0)

        if dueling:
            # Each stream has its own hidden layers, as in Wang et al. 2016.
            self.value_net = mlp(self.n_atoms)
            self.advantage_net = mlp(n_actions * self.n_atoms)
        else:
            self.q_net = mlp(n_actions * self.n_atoms)
        if self.n_atoms > 1:
            self.register_buffer("support", th.linspace(self.v_min, self.v_max, self.n_atoms))

    def _logits(self, features: th.Tensor) -> th.Tensor:
        """Flat ``(N, F)`` -> ``(N, A, n_atoms)`` (dueling-combined) logits or Q-values."""
        n = features.shape[0]
        if not self.dueling:
            return self.q_net(features).view(n, self.n_actions, self.n_atoms)
        value = self.value_net(features).view(n, 1, self.n_atoms)
        advantage = self.advantage_net(features).view(n, self.n_actions, self.n_atoms)
        return value + advantage - advantage.mean(dim=1, keepdim=True)

    def forward(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: ``(*lead, F)``, usually ``(N, F)`` or ``(B, T, F)``
        :return: Q-values ``(*lead, A)`` when ``n_atoms == 1``, else log-probabilities
            ``(*lead, A, n_atoms)`` (log-softmax over the atoms)
        """
        if features.shape[-1] != self.features_dim:
            raise ValueError(f"expected features of size {self.features_dim}, got shape {tuple(features.shape)}")
        lead = features.shape[:-1]
        out = self._logits(features.reshape(-1, self.features_dim))
        if self.n_atoms == 1:
            return out.reshape(*lead, self.n_actions)
        return F.log_softmax(out, dim=-1).reshape(*lead, self.n_actions, self.n_atoms)

    def q_values(self, features: th.Tensor) -> th.Tensor:
        """
        :param features: ``(*lead, F)``
        :return: ``(*lead, A)``: the expectation ``sum_i p_i z_i`` over the support for C51,
            :meth:`forward` otherwise
        """
        out = self.forward(features)
        if self.n_atoms == 1:
            return out
        return (out.exp() * self.support).sum(dim=-1)

    def reset_noise(self) -> None:
        """Resample the noise of every noisy layer; no-op when ``noisy=False``."""
        for module in self.modules():
            if isinstance(module, NoisyLinear):
                module.reset_noise()
