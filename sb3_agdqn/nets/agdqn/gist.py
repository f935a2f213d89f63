"""
Gist Network (issue 16, remedy b; not in the paper): a coarse summary of the whole frame for the Emission
Network, EDRAM's / DRAM's *context network*.

The frame is average-pooled to ``gist_size x gist_size`` (about 16x16), then two ``conv 3x3, stride 2 + ReLU``
layers (16 and 32 channels) and a ``Linear + ReLU`` give a ``gist_dim`` vector. It gives the glimpse placement a
signal that depends on the image, which the location gradient through bilinear sampling (zero wherever the image
is flat) rarely does.

The pooling is ``adaptive_avg_pool2d``'s, written as two matrix products with fixed averaging matrices
(``P_h x P_w^T``): ONNX cannot export adaptive pooling to a size that does not divide the image (227 -> 16). At
227x227 the products cost 2.6 M multiply-accumulates and the convolutions and FC 0.13 M, about a tenth of the
Extraction Network.
"""

from __future__ import annotations

import math

import torch as th
from torch import nn


def adaptive_pool_matrix(size: int, out: int) -> th.Tensor:
    """``(out, size)`` matrix whose product with a vector is ``adaptive_avg_pool1d`` of it to ``out`` bins."""
    matrix = th.zeros(out, size)
    for i in range(out):
        start, end = (i * size) // out, math.ceil((i + 1) * size / out)
        matrix[i, start:end] = 1.0 / (end - start)
    return matrix


def check_pooled_size(name: str, size: int, image_hw: tuple[int, int], minimum: int) -> None:
    """A ``ValueError`` naming ``name`` unless ``size`` is an int in ``[minimum, smaller image side]``."""
    if not isinstance(size, int) or size < minimum:
        raise ValueError(f"`{name}` must be an int >= {minimum}, got {size!r}")
    if size > min(image_hw):
        raise ValueError(
            f"`{name}` ({size}) must not exceed the image's smaller side ({min(image_hw)}); "
            f"the image is {image_hw[0]}x{image_hw[1]}"
        )


class GistNetwork(nn.Module):
    """
    Coarse summary of a whole frame (EDRAM's context network).

    :param n_channels: channels of the frame.
    :param image_hw: frame ``(H, W)``; ``gist_size`` must not exceed either side.
    :param gist_size: side of the pooled frame the convolutions read.
    :param gist_dim: size of the gist vector.
    """

    pool_h: th.Tensor  # registered buffers, typed for mypy
    pool_w: th.Tensor

    def __init__(self, n_channels: int, image_hw: tuple[int, int], gist_size: int = 16, gist_dim: int = 64) -> None:
        super().__init__()
        check_pooled_size("gist_size", gist_size, image_hw, minimum=4)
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
        # Fixed, so not in the state_dict (persistent=False): rebuilt from the image size.
        self.register_buffer("pool_h", adaptive_pool_matrix(image_hw[0], gist_size), persistent=False)
        self.register_buffer("pool_w", adaptive_pool_matrix(image_hw[1], gist_size), persistent=False)

    def forward(self, frames: th.Tensor) -> th.Tensor:
        """
        :param frames: ``(B, C, H, W)`` preprocessed frames.
        :return: ``(B, gist_dim)``.
        """
        pooled = th.matmul(self.pool_h, th.matmul(frames, self.pool_w.t()))  # (B, C, s, s)
        return self.fc(self.convs(pooled))
