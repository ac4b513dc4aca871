"""Choosing a depth backend: which renderer and which noise, importing Warp only when used.

``"extrusion"`` and ``"warp"`` are the Warp kernels of :mod:`guide.sensors.renderer` and
:mod:`guide.sensors.noise` (the CPU fast path and the reference); ``"torch"`` is
:mod:`guide.sensors.torch_renderer` with :mod:`guide.sensors.torch_noise` (any torch device,
no Warp: what a bare CUDA machine runs). ``"auto"`` picks ``"torch"`` on CUDA and
``"extrusion"`` on a CPU, falling back to ``"torch"`` where Warp does not import.
"""

from __future__ import annotations

import importlib.util
import logging
from typing import Any

import torch

log = logging.getLogger(__name__)

DEPTH_BACKENDS = ("auto", "extrusion", "warp", "torch")
"""Valid ``EnvConfig.depth_backend`` values."""


def warp_available() -> bool:
    """Whether ``import warp`` can work here (blocked or missing: False)."""
    import sys

    if "warp" in sys.modules:
        return sys.modules["warp"] is not None
    return importlib.util.find_spec("warp") is not None


def resolve_backend(backend: str, device: torch.device | str) -> str:
    """The concrete backend ``backend`` means on ``device``: ``"auto"`` as the module says;
    a Warp backend where Warp does not import becomes ``"torch"`` (same depth within float
    rounding, same noise draws) with a warning, so a checkpoint trained with Warp still
    evaluates on a machine without it."""
    if backend not in DEPTH_BACKENDS:
        raise ValueError(f"unknown depth backend {backend!r}; valid: {', '.join(DEPTH_BACKENDS)}")
    if backend == "torch":
        return backend
    if not warp_available():
        if backend != "auto":
            log.warning("depth backend %r needs warp, which does not import: using 'torch'", backend)
        return "torch"
    if backend == "auto":
        return "torch" if torch.device(device).type == "cuda" else "extrusion"
    return backend


def make_renderer(camera_cfg, world: Any, device: torch.device | str, backend: str = "auto"):
    """A renderer with ``render(base_pos_w, base_rot_w, tile_ids)`` for ``backend``."""
    backend = resolve_backend(backend, device)
    if backend == "torch":
        from guide.sensors.torch_renderer import TorchBoxRenderer

        return TorchBoxRenderer(camera_cfg, world, device)
    from guide.sensors.renderer import DepthRenderer

    return DepthRenderer(camera_cfg, world, device, backend=backend)


def make_depth_noise(
    cfg, num_envs: int, seed: int, device: torch.device | str, far: float, backend: str = "auto"
):
    """The depth noise of ``backend``: Warp's kernels, or their draw-for-draw torch copy."""
    if resolve_backend(backend, device) == "torch":
        from guide.sensors.torch_noise import TorchDepthNoise

        return TorchDepthNoise(cfg, num_envs, seed=seed, device=device, far=far)
    from guide.sensors.noise import DepthNoise

    return DepthNoise(cfg, num_envs, seed=seed, device=device, far=far)
