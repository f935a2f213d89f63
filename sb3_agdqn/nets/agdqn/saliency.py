"""
Saliency Emission (issue 16, remedy "saliency"; not in the paper): glimpse centres read off maps of the frame.

The paper's Emission Network maps ``h2`` to coordinates through fully connected layers. Even given the frame (the
"gist" remedy), such a network has to learn from scratch that an obstacle at pixel (u, v) should move a glimpse to
(u, v), and the measured spread of its placements stayed below 1 px. This module builds that correspondence in:

    pooled   = frame average-pooled to ``map_size x map_size``           (the Gist Network's fixed pooling)
    logits_k = gain_k * z(Conv(pooled)_k) + prior_k + TopDown(condition)_k   K maps of map_size x map_size
    L_k      = sum_ij softmax(logits_k)_ij * centre_ij                    soft-argmax: an expected position

The convolutions are translation-equivariant, so whatever makes a place worth a glimpse moves the glimpse with it,
and the soft-argmax is differentiable, so the Q-loss's gradient at a location (through bilinear sampling) reaches
the convolutions. ``z`` standardises each map over its bins (zero mean, unit deviation; a flat frame gives a zero
map; the convolutions pad by replication so that the image border is no feature): at a default initialisation the
convolutions' output varies by a few hundredths across a frame, which moved the glimpses by 0.03 px, so the frame
would have had no say in the placement unless training grew the weights. With ``z`` the frame's share is set by the
learned ``gain_k`` (``saliency_gain`` at the start). ``prior_k`` is a learned map per glimpse, initialised to a
Gaussian bump on the glimpse's initial layout position, so placement starts near the paper's layout. ``TopDown`` is
a linear map of the recurrent condition (``h2_{t-1}``, or ``h1_{t-1}`` without the second LSTM) to K additive maps,
zero at the start: the memory can learn to steer where the frame alone does not decide. The centres ``centre_ij`` of
the map's bins are scaled by ``extent`` (the "centre" remedy keeps boxes inside the image).
"""

from __future__ import annotations

import torch as th
from torch import nn

from sb3_agdqn.nets.agdqn.gist import adaptive_pool_matrix, check_pooled_size


def bin_centres(n_bins: int, extent: float) -> th.Tensor:
    """Normalised coordinates (``align_corners=False``) of the centres of ``n_bins`` equal bins, times ``extent``."""
    return (2.0 * (th.arange(n_bins, dtype=th.float32) + 0.5) / n_bins - 1.0) * extent


SALIENCY_PRIORS = ("gaussian", "calibrated")
# A calibrated target is kept this far (normalised units; 0.3 px at 64 px) inside the outermost bin centres, which a
# finite prior can approach but never reach.
_CALIBRATION_MARGIN = 0.01


def soft_argmax_1d(means: th.Tensor, centres: th.Tensor, width: float) -> th.Tensor:
    """The expected bin centre of ``softmax(-(centres - mean)^2 / (2 width^2))`` for each of ``means`` ``(N,)``."""
    logits = -(centres.view(1, -1) - means.view(-1, 1)) ** 2 / (2.0 * width**2)
    return (th.softmax(logits, dim=-1) * centres).sum(dim=-1)


def calibrated_prior_means(targets: th.Tensor, centres: th.Tensor, width: float) -> th.Tensor:
    """
    The Gaussian means whose soft-argmax over ``centres`` (bins of one axis) is ``targets`` ``(N,)``.

    A bump of ``width`` centred on a target near an edge has part of its mass cut off by the map, so its soft-argmax
    lies nearer the centre than the target (a bump of 0.5 on 16 bins puts a target at 0.75 at 0.50). The soft-argmax
    grows monotonically with the mean, so bisection finds the mean that puts it on the target. Targets beyond the
    outermost bin centres are first brought ``_CALIBRATION_MARGIN`` inside them.
    """
    centres64 = centres.double()
    reach = float(centres64.abs().max()) - _CALIBRATION_MARGIN
    goal = targets.double().clamp(-reach, reach)
    low = th.full_like(goal, -100.0)
    high = th.full_like(goal, 100.0)
    for _ in range(80):  # the bracket shrinks to 200 / 2^80: far below float32's resolution
        mid = (low + high) / 2
        above = soft_argmax_1d(mid, centres64, width) > goal
        high, low = th.where(above, mid, high), th.where(above, low, mid)
    return ((low + high) / 2).float()


def spatial_softmax(logits: th.Tensor) -> th.Tensor:
    """Softmax over the last two dimensions of ``(B, K, s, s)`` logits."""
    batch, k, s_y, s_x = logits.shape
    return th.softmax(logits.reshape(batch, k, s_y * s_x), dim=-1).view(batch, k, s_y, s_x)


class SaliencyEmission(nn.Module):
    """
    K glimpse centres for a frame, each the soft-argmax of a map computed from the frame and a condition.

    :param n_channels: channels of the frame.
    :param image_hw: frame ``(H, W)``; ``map_size`` must not exceed either side.
    :param n_glimpses: K.
    :param init_locations: ``(K, 2)`` layout the priors are centred on.
    :param condition_dim: size of the recurrent condition (0: none).
    :param map_size: side of the saliency maps (the frame is pooled to it).
    :param hidden_channels: channels of the two ``conv 3x3`` layers before the ``conv 1x1`` to K maps.
    :param prior_width: standard deviation of the initial Gaussian prior, in normalised units (the image spans 2).
    :param gain: initial weight of the standardised frame maps against the prior.
    :param extent: ``(x_max, y_max)`` of the bin centres, each in ``(0, 1]``.
    :param prior: ``"gaussian"`` (each bump centred on its glimpse's initial position; its soft-argmax is pulled
        towards the image centre wherever the map cuts the bump off) or ``"calibrated"`` (each bump's centre moved so
        that on a flat frame the soft-argmax is the initial position itself; not in the paper)
    """

    pool_h: th.Tensor  # registered buffers, typed for mypy
    pool_w: th.Tensor
    centres_x: th.Tensor
    centres_y: th.Tensor

    def __init__(
        self,
        n_channels: int,
        image_hw: tuple[int, int],
        n_glimpses: int,
        init_locations: th.Tensor,
        condition_dim: int = 0,
        map_size: int = 16,
        hidden_channels: int = 16,
        prior_width: float = 0.5,
        gain: float = 1.0,
        extent: tuple[float, float] = (1.0, 1.0),
        prior: str = "gaussian",
    ) -> None:
        super().__init__()
        check_pooled_size("saliency_map_size", map_size, image_hw, minimum=2)
        if prior not in SALIENCY_PRIORS:
            raise ValueError(f"`saliency_prior` must be one of {SALIENCY_PRIORS}, got {prior!r}")
        if not prior_width > 0:
            raise ValueError(f"`saliency_prior_width` must be > 0, got {prior_width!r}")
        if not all(0.0 < e <= 1.0 for e in extent):
            raise ValueError(f"extent must lie in (0, 1], got {extent!r}")
        init_locations = th.as_tensor(init_locations, dtype=th.float32)
        if init_locations.shape != (n_glimpses, 2):
            raise ValueError(f"init_locations must have shape ({n_glimpses}, 2), got {tuple(init_locations.shape)}")
        self.n_glimpses, self.map_size = n_glimpses, map_size
        self.convs = nn.Sequential(
            nn.Conv2d(n_channels, hidden_channels, 3, padding=1, padding_mode="replicate"), nn.ReLU(),
            nn.Conv2d(hidden_channels, hidden_channels, 3, padding=1, padding_mode="replicate"), nn.ReLU(),
            nn.Conv2d(hidden_channels, n_glimpses, 1),
        )
        self.register_buffer("pool_h", adaptive_pool_matrix(image_hw[0], map_size), persistent=False)
        self.register_buffer("pool_w", adaptive_pool_matrix(image_hw[1], map_size), persistent=False)
        self.register_buffer("centres_x", bin_centres(map_size, extent[0]), persistent=False)
        self.register_buffer("centres_y", bin_centres(map_size, extent[1]), persistent=False)
        # Gaussian bump on each glimpse's initial position: log-density up to a constant. It is separable in x and y,
        # so a flat frame's soft-argmax on each axis is that of the axis' own bump, and each axis calibrates alone.
        means_x, means_y = init_locations[:, 0], init_locations[:, 1]
        if prior == "calibrated":
            means_x = calibrated_prior_means(means_x, self.centres_x, prior_width)
            means_y = calibrated_prior_means(means_y, self.centres_y, prior_width)
        dx = self.centres_x.view(1, 1, -1) - means_x.view(-1, 1, 1)
        dy = self.centres_y.view(1, -1, 1) - means_y.view(-1, 1, 1)
        self.gain = nn.Parameter(th.full((n_glimpses, 1, 1), float(gain)))
        self.prior = nn.Parameter(-(dx**2 + dy**2) / (2.0 * prior_width**2))  # (K, s, s)
        self.top_down: nn.Linear | None = None
        if condition_dim > 0:
            self.top_down = nn.Linear(condition_dim, n_glimpses * map_size * map_size)
            nn.init.zeros_(self.top_down.weight)
            nn.init.zeros_(self.top_down.bias)

    def maps(self, frames: th.Tensor, condition: th.Tensor | None = None) -> th.Tensor:
        """``(B, K, s, s)`` probabilities of each glimpse's placement over the map's bins."""
        return self.maps_from_logits(self.bottom_up_logits(frames), condition)

    def bottom_up_logits(self, frames: th.Tensor) -> th.Tensor:
        """``(B, K, s, s)`` the frame's part of the logits, ``gain * z(Conv(pooled)) + prior`` (no memory)."""
        pooled = th.matmul(self.pool_h, th.matmul(frames, self.pool_w.t()))  # (B, C, s, s)
        maps = self.convs(pooled)
        mean = maps.mean(dim=(2, 3), keepdim=True)
        deviation = (maps - mean).pow(2).mean(dim=(2, 3), keepdim=True).add(1e-6).sqrt()
        return self.gain * (maps - mean) / deviation + self.prior

    def maps_from_logits(self, bottom_up: th.Tensor, condition: th.Tensor | None = None) -> th.Tensor:
        """:meth:`maps` from :meth:`bottom_up_logits`: the memory's top-down map added, then the spatial softmax."""
        logits = bottom_up
        if self.top_down is not None:
            if condition is None:
                raise ValueError("this SaliencyEmission was built with a condition: pass `condition`")
            logits = logits + self.top_down(condition).view_as(logits)
        return spatial_softmax(logits)

    def forward(self, frames: th.Tensor, condition: th.Tensor | None = None) -> th.Tensor:
        """
        :param frames: ``(B, C, H, W)`` preprocessed frames.
        :param condition: ``(B, condition_dim)`` recurrent condition, if the module has one.
        :return: ``(B, K, 2)`` locations ``(x, y)`` in ``[-extent, extent]``.
        """
        return self.locate(self.maps(frames, condition))

    def locate(self, probs: th.Tensor) -> th.Tensor:
        """``(B, K, 2)`` expected positions ``(x, y)`` of ``(B, K, s, s)`` placement probabilities (:meth:`maps`)."""
        x = (probs.sum(dim=2) * self.centres_x).sum(dim=-1)  # marginal over rows, then E[x]
        y = (probs.sum(dim=3) * self.centres_y).sum(dim=-1)
        return th.stack([x, y], dim=-1)
