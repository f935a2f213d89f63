"""
DARQN's encoder (Sorokin et al. 2015, soft attention): a CNN feature map read as location vectors, an additive
soft attention conditioned on the LSTM's previous hidden state, and their weighted sum as the LSTM input.

:class:`SoftAttention`: additive scores ``w^T tanh(W_v v_i + W_h h)``, softmax over the L locations, context
``sum_i a_i v_i``.
"""

import torch as th
from gymnasium import spaces
from torch import nn

from sb3_agdqn.nets.baselines.drqn import nature_cnn_trunk
from sb3_agdqn.nets.core import (
    EncoderDiagnostics,
    RecurrentEncoder,
    RecurrentState,
    check_attention_inputs,
    state_field,
)


def flatten_feature_map(feature_map: th.Tensor) -> th.Tensor:
    """
    Read a CNN feature map as DARQN's location vectors.

    :param feature_map: ``(B, D, h, w)``.
    :return: ``(B, L = h * w, D)``, locations in row-major order.
    """
    return feature_map.flatten(2).transpose(1, 2)


class SoftAttention(nn.Module):
    """
    DARQN's soft attention: a weighted sum of the L location vectors, weights from ``h_{t-1}``.

    :param feature_dim: size ``D`` of one location vector (the CNN's channel count).
    :param hidden_dim: size ``H`` of the LSTM hidden state ``h_{t-1}``.
    :param attention_dim: size of the additive-attention hidden layer.
    """

    def __init__(self, feature_dim: int, hidden_dim: int, attention_dim: int = 256) -> None:
        super().__init__()
        self.feature_dim, self.hidden_dim = feature_dim, hidden_dim
        self.w_v = nn.Linear(feature_dim, attention_dim, bias=False)
        self.w_h = nn.Linear(hidden_dim, attention_dim)
        self.w = nn.Linear(attention_dim, 1, bias=False)

    def forward(self, location_vectors: th.Tensor, h_prev: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param location_vectors: ``(B, L, D)`` (see :func:`flatten_feature_map`).
        :param h_prev: ``(B, H)`` LSTM hidden state of the previous step.
        :return: ``(context (B, D), weights (B, L))``; the weights sum to 1 over L.
        """
        check_attention_inputs(location_vectors, h_prev, self.feature_dim, self.hidden_dim, "location_vectors", "L")
        scores = self.w(th.tanh(self.w_v(location_vectors) + self.w_h(h_prev).unsqueeze(1))).squeeze(-1)
        weights = th.softmax(scores, dim=1)  # (B, L)
        context = th.bmm(weights.unsqueeze(1), location_vectors).squeeze(1)
        return context, weights


class DARQNEncoder(RecurrentEncoder):
    """
    DARQN's encoder (Sorokin et al. 2015, soft attention): the CNN's last feature map ``(D, h, w)`` is
    read as ``L = h * w`` location vectors of size ``D``; at each step a soft attention conditioned on
    the LSTM's previous hidden state weighs them, and their weighted sum is the LSTM input.

    :param observation_space: channel-first image space
    :param hidden_dim: size of the LSTM hidden state the attention is conditioned on
    :param attention_dim: size of the attention's hidden layer
    """

    uses_hidden = True

    def __init__(self, observation_space: spaces.Box, hidden_dim: int, attention_dim: int = 256) -> None:
        n_channels = observation_space.shape[0]
        cnn = nature_cnn_trunk(n_channels)
        with th.no_grad():
            feature_map = cnn(th.zeros(1, *observation_space.shape))
        super().__init__(feature_map.shape[1])
        self.cnn = cnn
        self.n_locations = feature_map.shape[2] * feature_map.shape[3]
        self.attention = SoftAttention(feature_map.shape[1], hidden_dim, attention_dim)
        self.feature_map_hw: tuple[int, int] = (int(feature_map.shape[2]), int(feature_map.shape[3]))

    def encode_frames(self, frames: th.Tensor) -> th.Tensor:
        return flatten_feature_map(self.cnn(frames))  # (N, D, h, w) -> (N, L, D)

    def attend_and_report(
        self, encoded: th.Tensor, state: RecurrentState | None
    ) -> tuple[th.Tensor, EncoderDiagnostics]:
        assert state is not None, "DARQN attention needs the previous hidden state"
        context, weights = self.attention(encoded, state_field(state, "h"))
        return context, EncoderDiagnostics(attention_weights=weights.detach(), grid_hw=self.feature_map_hw)

    def describe(self) -> str:
        h, w = self.feature_map_hw
        return f"DARQN: soft attention over {h}x{w} cells"
