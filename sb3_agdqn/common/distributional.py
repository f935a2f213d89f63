"""
C51 (Bellemare et al. 2017, Algorithm 1): projection of the distributional Bellman target onto the fixed
support, and the cross-entropy loss. Pure tensor functions, vectorised over the batch and the atoms.
"""

from __future__ import annotations

import torch as th


def categorical_projection(
    next_probs: th.Tensor,
    rewards: th.Tensor,
    discounts: th.Tensor,
    support: th.Tensor,
) -> th.Tensor:
    """
    Project the distribution of ``r + discount * Z`` onto ``support`` (the C51 target ``Phi T Z``).

    Each atom ``z_j`` with probability ``p_j`` moves to ``Tz_j = clip(r + discount * z_j, v_min, v_max)``;
    its mass is split between the two neighbouring atoms ``l = floor(b)`` and ``u = ceil(b)``
    (``b = (Tz_j - v_min) / delta_z``) in proportion to closeness. When ``Tz_j`` lands exactly on an atom
    (``l == u``) the whole mass goes to that atom (Algorithm 1 would drop it). Call it under
    ``torch.no_grad()`` for targets.

    :param next_probs: ``(N, n_atoms)`` probabilities of the next state's (Double-Q selected) action
    :param rewards: ``(N,)`` (n-step discounted) rewards
    :param discounts: ``(N,)`` discount of the bootstrap, ``gamma^n * (1 - terminated)``; 0 for terminals,
        whose target is then all mass at ``clip(r)``
    :param support: ``(n_atoms,)`` evenly spaced atoms ``linspace(v_min, v_max, n_atoms)``, ``n_atoms >= 2``
    :return: ``(N, n_atoms)`` projected probabilities (each row sums to the row sum of ``next_probs``)
    """
    if support.dim() != 1 or support.shape[0] < 2:
        raise ValueError(f"support must be 1-D with at least 2 atoms, got shape {tuple(support.shape)}")
    n_atoms = support.shape[0]
    if next_probs.dim() != 2 or next_probs.shape[1] != n_atoms:
        raise ValueError(f"next_probs must be (N, {n_atoms}), got shape {tuple(next_probs.shape)}")
    n = next_probs.shape[0]
    if rewards.shape != (n,):
        raise ValueError(f"rewards must be ({n},), got shape {tuple(rewards.shape)}")
    if discounts.shape != (n,):
        raise ValueError(f"discounts must be ({n},), got shape {tuple(discounts.shape)}")

    dtype = next_probs.dtype
    support = support.to(dtype)
    v_min, v_max = support[0], support[-1]
    delta_z = (v_max - v_min) / (n_atoms - 1)

    tz = rewards.to(dtype).unsqueeze(1) + discounts.to(dtype).unsqueeze(1) * support.unsqueeze(0)
    tz = tz.clamp(v_min, v_max)
    # The clamp guards against rounding pushing b a hair outside [0, n_atoms - 1] (index out of range).
    b = ((tz - v_min) / delta_z).clamp(0, n_atoms - 1)
    lower = b.floor()
    upper = b.ceil()
    on_atom = (upper == lower).to(dtype)  # exact hit: u - b = b - l = 0, so give the mass to l explicitly

    projected = th.zeros_like(next_probs)
    projected.scatter_add_(1, lower.long(), next_probs * (upper - b + on_atom))
    projected.scatter_add_(1, upper.long(), next_probs * (b - lower))
    return projected


def categorical_loss(log_probs_taken: th.Tensor, target_probs: th.Tensor) -> th.Tensor:
    """
    Cross-entropy ``-sum_i m_i log p_i`` between the projected target and the predicted distribution.

    :param log_probs_taken: ``(N, n_atoms)`` log-probabilities of the taken actions (online network)
    :param target_probs: ``(N, n_atoms)`` projected target probabilities (no gradient expected)
    :return: ``(N,)`` per-sample loss (reduce with masks / importance weights outside); its detached value
        is the usual PER priority for C51
    """
    if log_probs_taken.shape != target_probs.shape or log_probs_taken.dim() != 2:
        raise ValueError(
            "log_probs_taken and target_probs must both be (N, n_atoms), got "
            f"{tuple(log_probs_taken.shape)} and {tuple(target_probs.shape)}"
        )
    return -(target_probs * log_probs_taken).sum(dim=-1)
