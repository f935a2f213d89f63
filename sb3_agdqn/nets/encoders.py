"""
Encoders of the whole-image baselines: DRQN / Double DQN (a CNN or MLP per frame) and DARQN
(a CNN feature map read as location vectors, soft attention conditioned on the previous hidden state).
"""

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_agdqn.common.policies import RecurrentEncoder
from sb3_agdqn.common.type_aliases import RecurrentState
from sb3_agdqn.nets.attention import SoftAttention


class FrameEncoder(RecurrentEncoder):
    """
    DRQN's encoder: an SB3 features extractor applied to each frame on its own (NatureCNN for images,
    flattening for vectors). It never looks at the recurrent state, so sequences run in one batch.

    :param features_extractor: the SB3 features extractor
    """

    def __init__(self, features_extractor: BaseFeaturesExtractor) -> None:
        super().__init__(features_extractor.features_dim)
        self.features_extractor = features_extractor

    def encode_frames(self, frames: th.Tensor) -> th.Tensor:
        return self.features_extractor(frames)

    def attend(self, encoded: th.Tensor, h_prev: th.Tensor | None, extra: RecurrentState) -> th.Tensor:
        return encoded


def nature_cnn_trunk(n_channels: int) -> nn.Sequential:
    """The convolutions of NatureCNN (Mnih et al. 2015) without the final flatten and linear layer."""
    return nn.Sequential(
        nn.Conv2d(n_channels, 32, kernel_size=8, stride=4),
        nn.ReLU(),
        nn.Conv2d(32, 64, kernel_size=4, stride=2),
        nn.ReLU(),
        nn.Conv2d(64, 64, kernel_size=3, stride=1),
        nn.ReLU(),
    )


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
        self.last_attention_weights: th.Tensor | None = None  # (B, L) of the latest step, for the visualiser
        self.feature_map_hw = tuple(feature_map.shape[2:])

    def encode_frames(self, frames: th.Tensor) -> th.Tensor:
        # (N, D, h, w) -> (N, L, D): one vector per location of the feature map
        return self.cnn(frames).flatten(2).transpose(1, 2)

    def attend(self, encoded: th.Tensor, h_prev: th.Tensor | None, extra: RecurrentState) -> th.Tensor:
        assert h_prev is not None, "DARQN attention needs the previous hidden state"
        context, weights = self.attention(encoded, h_prev)
        self.last_attention_weights = weights.detach()
        return context
