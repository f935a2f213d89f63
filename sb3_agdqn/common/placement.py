"""
A learning signal of its own for the glimpse placement (issue 16; RAM's REINFORCE, not in the paper).

The Q-loss reaches a glimpse location only through bilinear sampling: the image gradient in a 1-px
neighbourhood. Measured over 20k steps, the saliency maps' learned gains never left their initial value, and the
placement stayed at the prior's mean (docs/results/remedies, "Round 4"). With ``placement_noise = sigma > 0`` the
encoder, while it trains, cuts its glimpses at ``L = mu + sigma * eps`` instead of at the emitted ``mu`` and
records ``log N(L; mu, sigma)``. This module turns those log-probabilities into a score-function (REINFORCE) loss
with the step's own training loss as the negative reward: a placement whose glimpses let the network fit its
target better than the batch's other placements at that step is made more likely. The gradient then carries what
a glimpse ``sigma`` away would have seen (a finite difference at the scale of the noise), not only the 1-px
neighbourhood. Acting and evaluation keep the deterministic ``mu``.

The baseline is leave-one-out: the mean reward of the batch's other sequences at the same step, so it does not
depend on the sequence it scores. Advantages are divided by their root mean square over the batch, so the
coefficient does not depend on the scale of the loss (Huber TD errors, cross-entropy).
"""

from __future__ import annotations

import math

import torch as th


def check_placement_noise(value: object) -> float:
    """``placement_noise`` as a float, or a ``ValueError`` naming the argument and what is allowed."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(
            f"`placement_noise` must be a number >= 0 (the standard deviation of the sampled glimpse offsets, in "
            f"normalised image units where the image spans 2; 0 turns the placement signal off), got {value!r}"
        )
    return float(value)


def check_placement_loss_coef(value: object) -> float:
    """``placement_loss_coef`` as a float, or a ``ValueError`` naming the argument and what is allowed."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ValueError(f"`placement_loss_coef` must be a number >= 0, got {value!r}")
    return float(value)


def placement_reinforce_loss(log_probs: th.Tensor, step_losses: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """
    Score-function loss of the sampled glimpse placements.

    :param log_probs: ``(B, T)`` log-density of each step's sampled placement (with gradient to the emitter)
    :param step_losses: ``(B, T)`` the step's training loss (the reward is its negative; no gradient is taken)
    :param mask: ``(B, T)`` 1 for trained steps, 0 for padding (their values are ignored, even if not finite)
    :return: a scalar; 0 (with gradient) when fewer than 2 sequences are trained at every step
    """
    if log_probs.shape != step_losses.shape or log_probs.shape != mask.shape:
        raise ValueError(
            f"log_probs, step_losses and mask must have one shape, got {tuple(log_probs.shape)}, "
            f"{tuple(step_losses.shape)} and {tuple(mask.shape)}"
        )
    valid = mask > 0
    with th.no_grad():
        reward = th.where(valid, -step_losses, th.zeros_like(step_losses))
        count = valid.sum(dim=0, keepdim=True)
        # Leave-one-out baseline: the mean over the other trained sequences at the same step.
        others = (count - valid.long()).clamp(min=1)
        baseline = (reward.sum(dim=0, keepdim=True) - reward) / others
        scored = valid & (count >= 2)
        advantage = th.where(scored, reward - baseline, th.zeros_like(reward))
        n_scored = scored.sum().clamp(min=1)
        scale = advantage.pow(2).sum().div(n_scored).sqrt().clamp(min=1e-8)
        advantage = advantage / scale
    return -(th.where(scored, advantage * log_probs, th.zeros_like(log_probs))).sum() / n_scored


def take_placement_log_probs(encoder: object) -> th.Tensor | None:
    """
    The ``(B, T)`` placement log-densities an encoder recorded since the last call (``None`` for an encoder
    without placement noise, or when none were recorded). Call it once before a loss's forward pass too, so that
    placements sampled outside the loss are dropped.
    """
    take = getattr(encoder, "take_placement_log_probs", None)
    return take() if take is not None else None
