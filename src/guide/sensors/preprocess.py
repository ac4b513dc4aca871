"""The one depth preprocessing function shared by simulation and deployment.

Works on ``torch.Tensor`` and ``numpy.ndarray`` alike and imports no torch itself, so the
onboard runner (numpy + onnxruntime only) uses exactly the code the policy was trained with.

Pipeline (paper appendix, in order): [synthetic noise: Gaussian -> dropout -> quantization]
-> clip to [near, far] -> normalize to [-0.5, 0.5] -> centre crop -> average pool.
(Normalization runs after the pool — it is affine, so the result is the same on 4x fewer
values; with noise, the invalid-pixel mapping and the clip run fused in the noise kernel.)

Accepted raw resolutions, for any integer ``k >= 1`` (``k`` = 1 is the simulated camera):

* the full frame ``(k * height, k * width)`` — e.g. 60x106, or a D435i stream at 480x848
  (k = 8) or 240x424 (k = 4); it is centre-cropped to ``(k * crop_height, k * crop_width)``;
* the crop itself ``(k * crop_height, k * crop_width)`` — e.g. the 60x86 simulation render.

Both are pooled with a ``k * pool`` kernel to ``(crop_height / pool, crop_width / pool)`` =
30x43. Invalid raw pixels (NaN, inf, <= 0 — a RealSense reports 0 for "no data") read
``far``, the value simulated dropout uses.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from guide.config.sensors import CameraConfig


def _is_torch(x: Any) -> bool:
    return type(x).__module__.split(".")[0] == "torch"


def raw_scale(shape: tuple[int, ...], cfg: CameraConfig) -> tuple[int, bool]:
    """``(k, is_full_frame)`` of a raw frame of trailing shape ``(H, W)``; ValueError listing
    the accepted shapes if it is neither ``k`` x the full frame nor ``k`` x the crop."""
    if len(shape) < 2:
        raise ValueError(f"depth must have shape (..., H, W), got {tuple(shape)}")
    h, w = int(shape[-2]), int(shape[-1])
    for full, (bh, bw) in ((False, (cfg.crop_height, cfg.crop_width)),
                           (True, (cfg.height, cfg.width))):  # fmt: skip
        if h % bh == 0 and w % bw == 0 and h // bh == w // bw and h >= bh:
            return h // bh, full
    raise ValueError(
        f"depth frame {h}x{w} is neither k x the crop {cfg.crop_height}x{cfg.crop_width} nor "
        f"k x the full frame {cfg.height}x{cfg.width} for an integer k >= 1 "
        f"(e.g. {cfg.height * 8}x{cfg.width * 8})"
    )


def preprocess_depth(depth_m: Any, cfg: CameraConfig, noise: Any = None) -> Any:
    """Raw z-depth [m] -> policy depth frame in [-0.5, 0.5].

    Args:
        depth_m: ``(..., H, W)`` z-depth [m], torch tensor (any device) or numpy array; see
            the module docstring for the accepted ``(H, W)``.
        cfg: the camera model (near, far, crop, pool).
        noise: a :class:`~guide.sensors.noise.DepthNoise` in simulation (its frames must be
            ``(N, H, W)`` with its ``num_envs``; it advances its counters), ``None`` on the
            robot.

    Returns:
        ``(..., crop_height / pool, crop_width / pool)`` float32 (30x43 by default) of the same
        array type and device; 0.1 m -> -0.5 and 5.0 m -> +0.5, linear in between.
    """
    if not isinstance(cfg, CameraConfig):
        raise ValueError(f"cfg must be a CameraConfig, got {type(cfg).__name__}")
    torch_in = _is_torch(depth_m)
    if not torch_in and not isinstance(depth_m, np.ndarray):
        raise ValueError(f"depth_m must be a torch.Tensor or numpy.ndarray, got {type(depth_m)}")
    k, full = raw_scale(tuple(depth_m.shape), cfg)
    near, far = float(cfg.near), float(cfg.far)
    if noise is not None:
        # Simulation: the noise kernel also maps invalid pixels to far (before the noise) and
        # clips (after it) in the same pass -- the steps below, fused (DepthNoise.apply).
        x = noise(depth_m, far=far, clip=(near, far))
    elif torch_in:
        import torch  # only reached with a torch input, so torch is installed

        # `x > 0` is False for NaN, -inf, 0 and negatives -> far; +inf is clipped to far.
        x = depth_m.to(torch.float32)
        x = torch.where(x > 0, x, far)
        x.clamp_(near, far)  # x is a fresh tensor: in place is safe
    else:
        x = np.asarray(depth_m, dtype=np.float32)
        with np.errstate(invalid="ignore"):
            x = np.where(x > 0, x, np.float32(far)).astype(np.float32, copy=False)
        np.clip(x, np.float32(near), np.float32(far), out=x)
    if full:
        r0 = k * (cfg.height - cfg.crop_height) // 2
        c0 = k * (cfg.width - cfg.crop_width) // 2
        x = x[..., r0 : r0 + k * cfg.crop_height, c0 : c0 + k * cfg.crop_width]
    # Normalization is affine, so it commutes with the average pool; applying it after the
    # pool gives the paper's clip -> normalize -> crop -> pool result on 4x fewer values.
    kp = k * cfg.pool
    lead = tuple(x.shape[:-2])
    if torch_in:
        import torch

        x = torch.nn.functional.avg_pool2d(x.reshape(-1, 1, *x.shape[-2:]), kp)
        x = x.reshape(*lead, cfg.out_height, cfg.out_width)
    else:
        x = x.reshape(*lead, cfg.out_height, kp, cfg.out_width, kp).mean(
            axis=(-3, -1), dtype=np.float32
        )
    if torch_in:
        return x.sub_(near).div_(far - near).sub_(0.5).clamp_(-0.5, 0.5)
    x = (x - np.float32(near)) / np.float32(far - near) - np.float32(0.5)
    return np.clip(x, np.float32(-0.5), np.float32(0.5)).astype(np.float32, copy=False)
