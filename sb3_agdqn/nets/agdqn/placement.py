"""
A learning signal of its own for the glimpse placement (issue 16; RAM's REINFORCE, not in the paper).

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
