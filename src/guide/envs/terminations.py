"""Termination and truncation terms of NavEnv as pure batched functions."""

from __future__ import annotations

import torch


def within_goal(
    d_euc: torch.Tensor, yaw_error: torch.Tensor, distance: float, heading: float
) -> torch.Tensor:
    """(N,) bool: base within ``distance`` [m] of the goal and ``|yaw_error| < heading`` [rad]."""
    return (d_euc < distance) & (yaw_error.abs() < heading)


def update_hold(hold_steps: torch.Tensor, within: torch.Tensor) -> torch.Tensor:
    """Consecutive steps spent within the goal tolerance: +1 while within, else back to 0."""
    return torch.where(within, hold_steps + 1, torch.zeros_like(hold_steps))


def success(hold_steps: torch.Tensor, hold_needed: int) -> torch.Tensor:
    """(N,) bool: within tolerance for at least ``hold_needed`` consecutive steps (``T_hold``)."""
    return hold_steps >= hold_needed


def time_out(
    episode_steps: torch.Tensor, max_steps: int | torch.Tensor, terminated: torch.Tensor
) -> torch.Tensor:
    """(N,) bool truncation: the time limit (an int, or (N,) per env) is reached and the
    episode did not terminate."""
    return (episode_steps >= max_steps) & ~terminated
