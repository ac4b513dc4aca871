"""Per-group generalized advantage estimation and the Multi-Critic combined advantage.

Each reward group ``k`` (``sparse``, ``dense``) has its own critic ``V^k`` and its own GAE
``A^k``; the policy is trained on ``normalize(sum_k w_k A^k)`` (paper Section 3.3, Eq. 3) and
each critic on its own return ``R^k = A^k + V^k``. Timeouts are not terminal: the reward of a
step that ended by truncation gets ``gamma * V(s_T)`` added (timeout bootstrapping).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["combine_advantages", "compute_gae"]


def compute_gae(
    rewards: Tensor,
    values: Tensor,
    last_values: Tensor,
    dones: Tensor,
    time_outs: Tensor,
    gamma: float,
    lam: float,
    bootstrap_values: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """GAE for every reward group at once.

    Args:
        rewards: ``(T, N, G)`` reward of each step, per group.
        values: ``(T, N, G)`` critic values ``V^k(s_t)`` of the observation each step acted on.
        last_values: ``(N, G)`` values of the observation after the last step (``s_T``).
        dones: ``(T, N)`` bool, the episode ended at step ``t`` (terminated or truncated).
        time_outs: ``(T, N)`` bool, the episode ended by truncation only (not also terminated):
            these steps bootstrap.
        gamma: discount per policy step.
        lam: GAE lambda.
        bootstrap_values: ``(T, N, G)`` value of the true final state of truncated episodes;
            ``None`` uses ``values`` (the state the last action was taken in), as rsl_rl does,
            because the env returns the next episode's first observation after a reset.

    Returns:
        ``(advantages, returns)``, both ``(T, N, G)``; ``returns = advantages + values``.
    """
    if rewards.dim() != 3 or values.shape != rewards.shape:
        raise ValueError(
            f"rewards and values must both be (T, N, G); got {tuple(rewards.shape)} and "
            f"{tuple(values.shape)}"
        )
    t_len, n, g = rewards.shape
    if last_values.shape != (n, g):
        raise ValueError(f"last_values must be (N, G) = {(n, g)}; got {tuple(last_values.shape)}")
    if dones.shape != (t_len, n) or time_outs.shape != (t_len, n):
        raise ValueError(
            f"dones and time_outs must be (T, N) = {(t_len, n)}; got {tuple(dones.shape)} and "
            f"{tuple(time_outs.shape)}"
        )
    boot = values if bootstrap_values is None else bootstrap_values
    # r'_t = r_t + gamma * V(s_T) on a timeout: the return continues past the cut.
    rewards = rewards + gamma * boot * time_outs.unsqueeze(-1).to(rewards.dtype)
    not_done = (~dones.bool()).unsqueeze(-1).to(rewards.dtype)  # (T, N, 1)
    advantages = torch.zeros_like(rewards)
    gae = torch.zeros_like(last_values)
    for t in reversed(range(t_len)):
        next_values = last_values if t == t_len - 1 else values[t + 1]
        # delta_t = r_t + gamma * V(s_{t+1}) * (1 - d_t) - V(s_t)
        delta = rewards[t] + gamma * next_values * not_done[t] - values[t]
        # A_t = delta_t + gamma * lambda * (1 - d_t) * A_{t+1}
        gae = delta + gamma * lam * not_done[t] * gae
        advantages[t] = gae
    return advantages, advantages + values


def combine_advantages(
    advantages: Tensor,
    weights: Tensor,
    eps: float = 1e-8,
    all_reduce: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """The Multi-Critic advantage ``(sum_k w_k A^k - mu) / sigma`` (paper Eq. 3).

    Args:
        advantages: ``(T, N, G)`` per-group GAE.
        weights: ``(G,)`` reward-group weights ``w_k``.
        eps: added to the standard deviation.
        all_reduce: sums a tensor over all ranks (distributed training), so that ``mu`` and
            ``sigma`` are the statistics of the global batch; ``None`` on one process.

    Returns:
        ``(T, N)`` advantage with mean 0 and (unbiased) std 1 over the (global) batch.
    """
    if advantages.dim() != 3 or weights.shape != advantages.shape[-1:]:
        raise ValueError(
            f"advantages must be (T, N, G) and weights (G,); got {tuple(advantages.shape)} and "
            f"{tuple(weights.shape)}"
        )
    combined = (advantages * weights.to(advantages)).sum(-1)
    c64 = combined.double()
    n = torch.full((), float(c64.numel()), dtype=torch.float64, device=c64.device)
    stats = torch.stack([c64.sum(), (c64 * c64).sum(), n])
    if all_reduce is not None:
        stats = all_reduce(stats)
    total, sq, count = stats[0], stats[1], stats[2]
    # the count is known on the host unless it is summed over ranks (then one host read)
    if (c64.numel() if all_reduce is None else count) < 2:
        raise ValueError("advantage normalisation needs at least 2 samples")
    mean = total / count
    var = (sq - count * mean**2).clamp_min(0.0) / (count - 1)
    return ((combined - mean.to(combined.dtype)) / (var.sqrt().to(combined.dtype) + eps)).to(
        advantages.dtype
    )
