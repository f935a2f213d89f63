"""
Learning signals of their own for the glimpse placement (issue 16; neither is in the paper): RAM's REINFORCE on the
step's TD loss, and a supervised target from the env's geometry (:func:`placement_target_loss`, at the end).

The Q-loss reaches a glimpse location only through bilinear sampling: the image gradient in a 1-px
neighbourhood. Measured over 20k steps, the saliency maps' learned gains never left their initial value, and the
placement stayed at the prior's mean (docs/results/remedies, "Round 4"). With ``placement_noise = sigma > 0`` the
encoder, while it trains, cuts its glimpses at ``L = mu + sigma * eps`` instead of at the emitted ``mu`` and
records ``log N(L; mu, sigma)``. This module turns those log-probabilities into a score-function (REINFORCE) loss
with the step's own training loss as the negative reward: an offset whose glimpses let the network fit its target
better than the emitted placement does is made more likely. The gradient then carries what
a glimpse ``sigma`` away would have seen (a finite difference at the scale of the noise), not only the 1-px
neighbourhood. Acting and evaluation keep the deterministic ``mu``.

The baseline is self-critical (as in SCST, Rennie et al. 2017): the same step's loss in a second pass without
noise, from the same state and frames. The advantage then measures what the offset itself changed, not how hard
the sequence is; a baseline over the batch's other sequences would mostly score the states. The second pass runs
without gradient. Advantages are divided by their root mean square over the batch, so the coefficient does not
depend on the scale of the loss (Huber TD errors, cross-entropy).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import torch as th


def check_non_negative(name: str, value: object, meaning: str = "") -> float:
    """``value`` as a float, or a ``ValueError`` naming the argument ``name`` and what is allowed."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"`{name}` must be a number >= 0{meaning}, got {value!r}")
    return float(value)


def check_placement_noise(value: object) -> float:
    """``placement_noise`` as a float, or a ``ValueError`` naming the argument and what is allowed."""
    return check_non_negative("placement_noise", value, " (the standard deviation of the sampled glimpse offsets, in "
                              "normalised image units where the image spans 2; 0 turns the placement signal off)")


def placement_reinforce_loss(
    log_probs: th.Tensor, step_losses: th.Tensor, baseline_losses: th.Tensor, mask: th.Tensor
) -> th.Tensor:
    """
    Score-function loss of the sampled glimpse placements, with a self-critical baseline.

    :param log_probs: ``(B, T)`` log-density of each step's sampled placement (with gradient to the emitter)
    :param step_losses: ``(B, T)`` the step's training loss with the sampled placements (the reward is its negative)
    :param baseline_losses: ``(B, T)`` the same loss with the emitted placements themselves (no noise)
    :param mask: ``(B, T)`` 1 for trained steps, 0 for padding (their values are ignored, even if not finite)
    :return: a scalar (no gradient reaches the losses)
    """
    shapes = {tuple(t.shape) for t in (log_probs, step_losses, baseline_losses, mask)}
    if len(shapes) != 1:
        raise ValueError(
            f"log_probs, step_losses, baseline_losses and mask must have one shape, got "
            f"{[tuple(t.shape) for t in (log_probs, step_losses, baseline_losses, mask)]}"
        )
    valid = mask > 0
    with th.no_grad():
        # The sampled placement did better than the emitted one where its loss is lower.
        advantage = th.where(valid, baseline_losses - step_losses, th.zeros_like(step_losses))
        n_valid = valid.sum().clamp(min=1)
        scale = advantage.pow(2).sum().div(n_valid).sqrt().clamp(min=1e-8)
        advantage = advantage / scale
    return -(th.where(valid, advantage * log_probs, th.zeros_like(log_probs))).sum() / n_valid


def take_placement_log_probs(encoder: object) -> th.Tensor | None:
    """
    The ``(B, T)`` placement log-densities an encoder recorded since the last call (``None`` for an encoder
    without placement noise, or when none were recorded). Call it once before a loss's forward pass too, so that
    placements sampled outside the loss are dropped.
    """
    take = getattr(encoder, "take_placement_log_probs", None)
    return take() if take is not None else None


# --- a supervised target for the placement (privileged: from the env's geometry, in training only) ---------------

def region_bins(regions: th.Tensor, centres_x: th.Tensor, centres_y: th.Tensor) -> th.Tensor:
    """
    ``(N, s_y, s_x)`` bool: the bins of a placement map whose cell overlaps each region.

    :param regions: ``(N, 4)`` finite ``(u0, v0, u1, v1)`` in image coordinates; clamped to the bins' span first, so a
        region beyond it (the centre layout's extent stops short of the edges) targets the nearest bins
    :param centres_x: ``(s_x,)`` equally spaced bin centres (columns), as ``saliency.bin_centres`` gives
    :param centres_y: ``(s_y,)`` the same for the rows
    """

    def overlap(low: th.Tensor, high: th.Tensor, centres: th.Tensor) -> th.Tensor:
        half = (centres[1] - centres[0]) / 2 if len(centres) > 1 else centres.new_tensor(1.0)
        edge = centres[-1] + half
        low, high = low.clamp(-edge, edge).unsqueeze(-1), high.clamp(-edge, edge).unsqueeze(-1)
        return (centres + half >= low) & (centres - half <= high)  # (N, s)

    columns = overlap(regions[:, 0], regions[:, 2], centres_x)
    rows = overlap(regions[:, 1], regions[:, 3], centres_y)
    return rows.unsqueeze(-1) & columns.unsqueeze(-2)


def placement_target_loss(
    maps: th.Tensor, regions: th.Tensor, mask: th.Tensor, centres_x: th.Tensor, centres_y: th.Tensor
) -> tuple[th.Tensor, th.Tensor]:
    """
    Negative log of the placement probability a glimpse's map puts on the target region, over the steps with one.

    The UAV env knows where the obstacle a forward flight would hit appears in the frame (``info["obstacle_ahead"]``).
    With it as a target, one glimpse learns to look at that obstacle from the frame alone; acting never reads the
    target. Not in the paper: a privileged auxiliary task, like the depth targets of Mirowski et al. (2017).

    :param maps: ``(B, T, s_y, s_x)`` placement probabilities (each step's sum to 1), with gradient
    :param regions: ``(B, T, 4)`` target regions; rows with a NaN have no target
    :param mask: ``(B, T)`` 1 for trained steps
    :param centres_x: ``(s_x,)`` the maps' column centres
    :param centres_y: ``(s_y,)`` the maps' row centres
    :return: the mean loss over steps with a target (0, with gradient, if none has one) and, without gradient, the
        mean probability on the region there (NaN if none)
    """
    if maps.dim() != 4 or regions.shape != (*maps.shape[:2], 4) or mask.shape != maps.shape[:2]:
        raise ValueError(f"maps (B, T, s, s), regions (B, T, 4) and mask (B, T) disagree: {tuple(maps.shape)}, "
                         f"{tuple(regions.shape)}, {tuple(mask.shape)}")
    valid = (mask > 0) & th.isfinite(regions).all(dim=-1)
    if not bool(valid.any()):
        return maps.sum() * 0.0, maps.new_tensor(float("nan"))
    inside = region_bins(regions[valid], centres_x, centres_y)
    mass = (maps[valid] * inside).sum(dim=(1, 2))
    return -mass.clamp(min=1e-8).log().mean(), mass.detach().mean()


def take_placement_maps(encoder: object) -> th.Tensor | None:
    """The targeted glimpse's ``(B, T, s, s)`` maps an encoder recorded since the last call, or ``None``."""
    take = getattr(encoder, "take_placement_maps", None)
    return take() if take is not None else None


def supports_placement_target(encoder: object) -> bool:
    """Whether an encoder has placement maps a target can supervise (AG-DQN with the remedy "saliency")."""
    try:
        encoder.placement_bin_centres()  # type: ignore[attr-defined]
    except (AttributeError, ValueError):
        return False
    return True


@contextmanager
def recording_placement_maps(encoder: Any, enabled: bool = True) -> Iterator[None]:
    """
    Within, the encoder keeps the targeted glimpse's maps of its training passes (read them with
    :func:`take_placement_maps`); maps recorded before are dropped. ``enabled=False`` does nothing.
    """
    if not enabled:
        yield
        return
    take_placement_maps(encoder)
    encoder.record_placement_maps = True
    try:
        yield
    finally:
        encoder.record_placement_maps = False
