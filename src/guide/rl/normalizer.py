"""Running per-group return statistics: the critics learn normalised returns.

The dense group's returns are O(100-1000) (progress 60, collision -50 per step, gamma 0.99), the
sparse group's O(1): an Adam-trained value head cannot track such targets quickly. Each critic
therefore predicts ``(R^k - mu_k) / sigma_k``; the runner de-normalises its outputs before GAE
(advantages and returns stay in reward units) and the value loss compares normalised numbers.
Statistics are exact running moments over every return seen (Chan et al.'s parallel update),
reduced over all ranks so every replica holds the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["ValueNormalizer"]


class ValueNormalizer:
    """Running mean / variance of ``G`` value groups.

    Args:
        num_groups: ``G``.
        device: where the statistics live.
        eps: floor of the variance [reward units^2] (avoids dividing by ~0 at the start).
    """

    def __init__(self, num_groups: int, device: torch.device | str, eps: float = 1e-4) -> None:
        self.mean = torch.zeros(num_groups, dtype=torch.float64, device=device)
        self.var = torch.ones(num_groups, dtype=torch.float64, device=device)
        self.count = torch.zeros((), dtype=torch.float64, device=device)
        self.eps = eps

    @torch.no_grad()
    def update(self, x: Tensor, all_reduce: Callable[[Tensor], Tensor] | None = None) -> None:
        """Fold the samples ``x (..., G)`` into the statistics (``all_reduce`` sums over ranks)."""
        x = x.detach().double().reshape(-1, self.mean.numel())
        count = torch.full((1,), float(x.shape[0]), dtype=torch.float64, device=x.device)
        stats = torch.cat([x.sum(0), (x * x).sum(0), count])
        if all_reduce is not None:
            stats = all_reduce(stats)
        g = self.mean.numel()
        n = stats[-1]
        # the count is known on the host unless it is summed over ranks (then one host read)
        if (x.shape[0] if all_reduce is None else n) < 1:
            return
        b_mean = stats[:g] / n
        b_var = (stats[g : 2 * g] / n - b_mean**2).clamp_min(0.0)
        total = self.count + n
        delta = b_mean - self.mean
        m2 = self.var * self.count + b_var * n + delta**2 * self.count * n / total
        self.mean = self.mean + delta * n / total
        self.var = m2 / total
        self.count = total

    @property
    def std(self) -> Tensor:
        """``(G,)`` float64 standard deviation (with the variance floor)."""
        return self.var.clamp_min(self.eps).sqrt()

    def normalize(self, x: Tensor) -> Tensor:
        """``(x - mu) / sigma`` for ``x (..., G)`` in reward units."""
        return ((x - self.mean.to(x.dtype)) / self.std.to(x.dtype)).to(x.dtype)

    def denormalize(self, x: Tensor) -> Tensor:
        """``x * sigma + mu``: normalised critic outputs ``(..., G)`` to reward units."""
        return x * self.std.to(x.dtype) + self.mean.to(x.dtype)

    def state_dict(self) -> dict[str, Tensor]:
        """The statistics, for checkpoints."""
        return {"mean": self.mean.clone(), "var": self.var.clone(), "count": self.count.clone()}

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        """Restore :meth:`state_dict` output (shapes must match)."""
        if state["mean"].shape != self.mean.shape:
            raise ValueError(
                f"value normaliser of {tuple(state['mean'].shape)} groups, expected "
                f"{tuple(self.mean.shape)}"
            )
        dev = self.mean.device
        self.mean = state["mean"].to(dev, torch.float64)
        self.var = state["var"].to(dev, torch.float64)
        self.count = state["count"].to(dev, torch.float64)
