"""The output command filter of the paper's Appendix A, shared by the env and the onboard runner.

The actor emits a raw egocentric twist ``a_raw = [vx, vy, wz]`` (m/s, m/s, rad/s, body frame).
Before it reaches the locomotion controller it is smoothed and bounded, in this order:

1. EMA:                ``a_tilde = alpha * a_prev + (1 - alpha) * a_raw``
2. per-step change:    ``a_bar = a_prev + clip(a_tilde - a_prev, -da_max, da_max)``
3. magnitude clip:     ``a = clip(a_bar, -a_max, a_max)``

The same function runs on ``torch.Tensor`` (training, any device) and ``numpy.ndarray``
(deployment, no torch at run time): the module imports neither at load time.
"""

from __future__ import annotations

from typing import Any


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def filter_command(raw: Any, prev: Any, alpha: Any, da_max: Any, a_max: Any) -> Any:
    """Filter a raw twist command (EMA, per-step change limit, magnitude clip).

    Args:
        raw: ``(..., 3)`` raw twist ``[vx, vy, wz]`` [m/s, m/s, rad/s], body frame.
        prev: ``(..., 3)`` previous *filtered* command ``a_{t-1}``, same units.
        alpha: EMA factor in [0, 1) (weight of ``prev``): a float or an array broadcastable to
            ``raw`` (e.g. ``(N, 1)`` per env).
        da_max: per-step change limit ``Delta a_max`` (> 0), broadcastable to ``raw``, e.g.
            ``(N, 3)`` per env or ``(3,)`` [m/s, m/s, rad/s per policy step].
        a_max: magnitude limit (> 0), broadcastable to ``raw`` [m/s, m/s, rad/s].

    Returns:
        The filtered command ``a_t``, same shape and array type as ``raw``; it satisfies
        ``|a_t - prev| <= da_max`` whenever ``|prev| <= a_max``, and ``|a_t| <= a_max``.

    The arguments must all be torch tensors (on one device) or all numpy arrays / floats.
    """
    if _is_torch(raw):
        import torch

        def as_t(v: Any) -> Any:
            return v if isinstance(v, torch.Tensor) else torch.as_tensor(v, dtype=raw.dtype)

        prev_t, alpha_t, da_t, amax_t = (
            as_t(v).to(raw.device) for v in (prev, alpha, da_max, a_max)
        )
        smoothed = alpha_t * prev_t + (1.0 - alpha_t) * raw
        step = torch.maximum(torch.minimum(smoothed - prev_t, da_t), -da_t)
        bounded = prev_t + step
        return torch.maximum(torch.minimum(bounded, amax_t), -amax_t)

    import numpy as np

    raw_a = np.asarray(raw)
    dtype = raw_a.dtype if np.issubdtype(raw_a.dtype, np.floating) else np.float64
    raw_a = raw_a.astype(dtype, copy=False)
    prev_a, alpha_a, da_a, amax_a = (
        np.asarray(v, dtype=dtype) for v in (prev, alpha, da_max, a_max)
    )
    smoothed = alpha_a * prev_a + (1.0 - alpha_a) * raw_a
    bounded = prev_a + np.clip(smoothed - prev_a, -da_a, da_a)
    return np.clip(bounded, -amax_a, amax_a)
