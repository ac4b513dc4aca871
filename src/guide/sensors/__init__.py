"""Depth camera: pinhole model, batched ray casting (NVIDIA Warp), noise and preprocessing.

Submodules are imported lazily, so ``from guide.sensors.preprocess import preprocess_depth``
(the deployment path) needs neither torch nor warp.

* :class:`DepthRenderer` (``renderer``): ``render(base_pos_w, base_rot_w, tile_ids)`` ->
  ``(N, 60, 86)`` z-depth [m], backends ``"warp"`` and ``"extrusion"``.
* :class:`DepthNoise` (``noise``): per-env seeded Gaussian / dropout / quantization.
* :class:`TorchBoxRenderer`, :class:`TorchDepthNoise`: the same in pure torch (no Warp);
  :func:`make_renderer` / :func:`make_depth_noise` (``backends``) pick one per
  ``EnvConfig.depth_backend`` and import Warp only for the Warp backends.
* :func:`preprocess_depth` (``preprocess``): clip, normalize, crop, pool to ``(N, 30, 43)``.
* :class:`BoxScene`, :func:`as_scene` (``scene``): what the renderer casts against.
* ``viz.save_depth_pipeline``: a PNG of every stage of one frame.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "DepthRenderer": "guide.sensors.renderer",
    "BACKENDS": "guide.sensors.renderer",
    "DepthNoise": "guide.sensors.noise",
    "TorchBoxRenderer": "guide.sensors.torch_renderer",
    "TorchDepthNoise": "guide.sensors.torch_noise",
    "DEPTH_BACKENDS": "guide.sensors.backends",
    "make_renderer": "guide.sensors.backends",
    "make_depth_noise": "guide.sensors.backends",
    "preprocess_depth": "guide.sensors.preprocess",
    "BoxScene": "guide.sensors.scene",
    "as_scene": "guide.sensors.scene",
    "camera_pose_w": "guide.sensors.camera",
    "crop_pixel_dirs": "guide.sensors.camera",
    "save_depth_pipeline": "guide.sensors.viz",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'guide.sensors' has no attribute {name!r}")
