"""Pinhole camera geometry: per-pixel ray directions and the camera pose from the base pose.

Frames: body ``b`` (x forward, y left, z up); camera ``c`` with x along the optical axis,
y left, z up (see :mod:`guide.config.sensors`). The camera is the body frame translated to
``pos_b`` and pitched about its y axis by ``pitch_deg`` (positive = looking down).

Ray directions are returned **un-normalised with unit optical-axis component** (``d_c.x == 1``),
so a ray parameter ``t`` along ``d`` *is* the z-depth of the point ``o + t d``.
"""

from __future__ import annotations

import math

import torch

from guide.config.sensors import CameraConfig


def camera_rotation_b(cfg: CameraConfig) -> torch.Tensor:
    """Rotation camera -> body ``R_bc`` ``(3, 3)`` float32 (pitch about body y, + = down)."""
    p = math.radians(cfg.pitch_deg)
    c, s = math.cos(p), math.sin(p)
    return torch.tensor([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]], dtype=torch.float32)


def crop_pixel_dirs(cfg: CameraConfig, device: torch.device | str = "cpu") -> torch.Tensor:
    """Camera-frame ray directions of the centre-crop pixels, row-major.

    Returns:
        ``(crop_height * crop_width, 3)`` float32; direction of crop pixel ``(i, j)`` (row ``i``
        from the top, column ``j`` from the left) at index ``i * crop_width + j``, with x = 1,
        y = -(u + 0.5 - W/2) / fx, z = -(v + 0.5 - H/2) / fy where ``(v, u)`` is the pixel in
        the full frame.
    """
    u0 = (cfg.width - cfg.crop_width) // 2
    v0 = (cfg.height - cfg.crop_height) // 2
    u = torch.arange(cfg.crop_width, dtype=torch.float64) + u0 + 0.5
    v = torch.arange(cfg.crop_height, dtype=torch.float64) + v0 + 0.5
    y = -(u - 0.5 * cfg.width) / cfg.fx
    z = -(v - 0.5 * cfg.height) / cfg.fy
    zz, yy = torch.meshgrid(z, y, indexing="ij")
    d = torch.stack([torch.ones_like(yy), yy, zz], dim=-1).reshape(-1, 3)
    return d.to(device=device, dtype=torch.float32)


_MOUNTS: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}


def _mount(
    cfg: CameraConfig, device: torch.device, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(pos_b (3,), R_bc (3, 3))`` of the camera mount on ``device`` (cached: a host to
    device copy every render would be a stream sync on a GPU)."""
    key = (tuple(cfg.pos_b), cfg.pitch_deg, device, dtype)
    out = _MOUNTS.get(key)
    if out is None:
        out = (
            torch.tensor(cfg.pos_b, device=device, dtype=dtype),
            camera_rotation_b(cfg).to(device=device, dtype=dtype),
        )
        _MOUNTS[key] = out
    return out


def camera_pose_w(
    cfg: CameraConfig, base_pos_w: torch.Tensor, base_rot_w: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """World pose of the camera from the base pose.

    Args:
        cfg: camera model (mount ``pos_b`` [m], ``pitch_deg``).
        base_pos_w: ``(N, 3)`` base position in the world [m].
        base_rot_w: ``(N, 3, 3)`` body -> world rotation.

    Returns:
        ``(origin_w (N, 3), rot_wc (N, 3, 3))``: optical centre [m] and camera -> world rotation.
    """
    pos_b, r_bc = _mount(cfg, base_pos_w.device, base_pos_w.dtype)
    origin = base_pos_w + base_rot_w @ pos_b
    rot = base_rot_w @ r_bc
    return origin, rot


def yaw_rotation(yaw: torch.Tensor) -> torch.Tensor:
    """Body -> world rotation ``(N, 3, 3)`` of an upright base with heading ``yaw (N,)`` [rad]
    (counter-clockwise from world +x)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    z, o = torch.zeros_like(yaw), torch.ones_like(yaw)
    return torch.stack([c, -s, z, s, c, z, z, z, o], dim=-1).reshape(-1, 3, 3)
