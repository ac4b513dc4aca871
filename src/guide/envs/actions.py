"""Checks of the raw action handed to :meth:`guide.envs.nav_env.NavEnv.step`."""

from __future__ import annotations

from typing import Any

import torch


def check_action(
    action: Any, num_envs: int, device: torch.device, invalid_action: str
) -> tuple[torch.Tensor, int]:
    """The raw twists ``(N, 3)`` float32 on ``device`` and the number of envs whose row was
    replaced by a zero twist.

    Raises:
        ValueError: a shape other than ``(num_envs, 3)``, a complex or non-numeric dtype, or
            a non-finite (NaN/inf) row with ``invalid_action == "raise"`` (``"zero"``
            replaces such rows by a zero twist instead).
    """
    a = torch.as_tensor(action)
    if a.shape != (num_envs, 3):
        raise ValueError(
            f"action must have shape ({num_envs}, 3) = (num_envs, [vx, vy, wz]), got "
            f"{tuple(a.shape)}"
        )
    if a.dtype.is_complex or not (a.dtype.is_floating_point or a.dtype == torch.long):
        raise ValueError(f"action must be a real float tensor, got dtype {a.dtype}")
    a = a.to(device=device, dtype=torch.float32)
    finite = torch.isfinite(a).all(dim=-1)
    if bool(finite.all()):
        return a, 0
    bad = (~finite).nonzero().flatten().tolist()
    if invalid_action == "raise":
        raise ValueError(
            f"non-finite action (NaN/inf) for envs {bad[:16]}{' ...' if len(bad) > 16 else ''}"
            f" ({len(bad)} of {num_envs}); set EnvConfig.invalid_action='zero' to "
            "replace them by a zero twist"
        )
    return torch.where(finite[:, None], a, torch.zeros_like(a)), len(bad)
