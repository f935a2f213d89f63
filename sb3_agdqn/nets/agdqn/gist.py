"""
Gist Network (issue 16, remedy b; not in the paper): a coarse summary of the whole frame for the Emission
Network, EDRAM's / DRAM's *context network*.

The frame is average-pooled to ``gist_size x gist_size`` (about 16x16), then two ``conv 3x3, stride 2 + ReLU``
layers (16 and 32 channels) and a ``Linear + ReLU`` give a ``gist_dim`` vector. At 227x227 it costs about
0.15 M multiply-accumulates per frame (the pooling reads every pixel once, about 0.15 M additions): cheap next
to the Extraction Network, and it gives the glimpse placement a signal that depends on the image, which the
location gradient through bilinear sampling (zero wherever the image is flat) rarely does.
"""

from __future__ import annotations

import torch as th
import torch.nn.functional as F
from torch import nn


class GistNetwork(nn.Module):
    """
    :param n_channels: channels of the frame.
    :param image_hw: frame ``(H, W)``; ``gist_size`` must not exceed either side.
    :param gist_size: side of the pooled frame the convolutions read.
    :param gist_dim: size of the gist vector.
    """

    def __init__(self, n_channels: int, image_hw: tuple[int, int], gist_size: int = 16, gist_dim: int = 64) -> None:
        super().__init__()
        if not isinstance(gist_size, int) or gist_size < 4:
            raise ValueError(f"`gist_size` must be an int >= 4, got {gist_size!r}")
        if gist_size > min(image_hw):
            raise ValueError(
                f"`gist_size` ({gist_size}) must not exceed the image's smaller side ({min(image_hw)}); "
                f"the image is {image_hw[0]}x{image_hw[1]}"
            )
        if gist_dim < 1:
            raise ValueError(f"`gist_dim` must be >= 1, got {gist_dim}")
        self.gist_size, self.gist_dim = gist_size, gist_dim
        self.convs = nn.Sequential(
            nn.Conv2d(n_channels, 16, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(), nn.Flatten(),
        )
        with th.no_grad():
            flat = self.convs(th.zeros(1, n_channels, gist_size, gist_size)).shape[1]
        self.fc = nn.Sequential(nn.Linear(flat, gist_dim), nn.ReLU())

    def forward(self, frames: th.Tensor) -> th.Tensor:
        """
        :param frames: ``(B, C, H, W)`` preprocessed frames.
        :return: ``(B, gist_dim)``.
        """
        pooled = F.adaptive_avg_pool2d(frames, self.gist_size)
        return self.fc(self.convs(pooled))
