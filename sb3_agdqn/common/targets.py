"""TD targets inside replayed sequences: n-step returns and gathers along time and actions."""

import torch as th


def n_step_targets(
    rewards: th.Tensor, terminated: th.Tensor, mask: th.Tensor, gamma: float, n_steps: int
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """
    n-step returns inside sequences of ``L`` steps (all inputs ``(B, L)``).

    From step t, rewards accumulate over at most ``n_steps`` steps, stopping after a termination and
    before the first masked step (an episode's end or the sequence's). The bootstrap observation is the one
    after the last accumulated step: index ``t + m`` of the ``L + 1`` observations, which after a truncation
    holds the episode's final observation.

    :return: discounted reward sums, bootstrap indices ``t + m`` (int64), and bootstrap discounts
        ``gamma ** m`` (0 after a termination)
    """
    batch, steps = rewards.shape
    device = rewards.device
    time = th.arange(steps, device=device)
    returns = th.zeros_like(rewards)
    accumulated = th.zeros_like(rewards)
    alive = th.ones_like(rewards)
    ended = th.zeros_like(rewards)
    for k in range(n_steps):
        index = time + k
        in_sequence = (index < steps).float()
        index = index.clamp(max=steps - 1).expand(batch, -1)
        step_mask = mask.gather(1, index) * in_sequence
        active = alive * step_mask
        returns = returns + active * (gamma**k) * rewards.gather(1, index)
        accumulated = accumulated + active
        terminal = active * terminated.gather(1, index)
        ended = th.maximum(ended, terminal)
        alive = active * (1.0 - terminal)
    bootstrap_index = time.expand(batch, -1) + accumulated.long()
    bootstrap_discount = th.pow(th.full_like(rewards, gamma), accumulated) * (1.0 - ended)
    return returns, bootstrap_index, bootstrap_discount


def take_steps(outputs: th.Tensor, index: th.Tensor) -> th.Tensor:
    """outputs (B, T, ...) gathered at time indices (B, L) -> (B, L, ...)."""
    expanded = index.view(*index.shape, *([1] * (outputs.dim() - 2))).expand(-1, -1, *outputs.shape[2:])
    return outputs.gather(1, expanded)


def take_actions(outputs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """outputs (B, L, A[, atoms]) at actions (B, L) -> (B, L[, atoms])."""
    expanded = actions.view(*actions.shape, 1, *([1] * (outputs.dim() - 3))).expand(-1, -1, 1, *outputs.shape[3:])
    return outputs.gather(2, expanded).squeeze(2)
