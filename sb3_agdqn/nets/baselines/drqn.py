"""DRQN's and Double DQN's encoder (a CNN or MLP per frame), and the NatureCNN trunk DARQN shares."""

import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from sb3_agdqn.nets.core import EncoderDiagnostics, RecurrentEncoder, RecurrentState

NATURE_CNN_MIN_SIDE = 36  # NatureCNN's 8/4, 4/2, 3/1 convolutions need at least 36x36 pixels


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

    def attend_and_report(
        self, encoded: th.Tensor, state: RecurrentState | None
    ) -> tuple[th.Tensor, EncoderDiagnostics]:
        return encoded, EncoderDiagnostics()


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
