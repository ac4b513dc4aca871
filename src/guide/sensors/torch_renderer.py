"""Pure-torch z-depth of N cameras against vertical boxes on a flat floor (no Warp).

Every guide obstacle is an axis-aligned box standing on the floor, so a pixel's depth is the
nearest of one closed-form floor intersection and one slab test per box of the camera's tile.
The whole batch is tensor algebra: ``(envs, pixels, boxes)`` per axis, chunked over envs so
that a chunk's temporaries stay under ``max_elements``. It runs wherever torch does (CUDA
machines without Warp, CPUs); it is exact up to float32 rounding, like the Warp kernels, and
slower than them on a CPU.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from guide.config.sensors import CameraConfig
from guide.sensors.camera import camera_pose_w, crop_pixel_dirs
from guide.sensors.scene import as_scene


class TorchBoxRenderer:
    """Depth of the centre crop of N cameras, batched in torch (see the module docstring).

    Args:
        camera_cfg: the camera model.
        world: anything :func:`guide.sensors.scene.as_scene` accepts.
        device: torch device of inputs, tables and outputs.
        max_elements: bound on ``envs x pixels x boxes`` per chunk (memory ~ 20 B each).
    """

    backend = "torch"

    def __init__(
        self,
        camera_cfg: CameraConfig,
        world: Any,
        device: torch.device | str = "cpu",
        max_elements: int = 2**25,
    ) -> None:
        if not isinstance(camera_cfg, CameraConfig):
            raise ValueError(f"camera_cfg must be a CameraConfig, got {type(camera_cfg).__name__}")
        self.cfg = camera_cfg
        self.device = torch.device(device)
        self.scene = as_scene(world)
        self.num_tiles = self.scene.num_tiles
        self.shape = (camera_cfg.crop_height, camera_cfg.crop_width)
        self.max_elements = int(max_elements)
        self._dirs = crop_pixel_dirs(camera_cfg, self.device)  # (P, 3), x = 1: t is z-depth
        sc = self.scene
        per_tile = np.bincount(sc.box_tile, minlength=self.num_tiles)
        k = max(1, int(per_tile.max()) if len(per_tile) else 1)
        lo = np.full((self.num_tiles, k, 3), np.inf, dtype=np.float32)  # padding: never hit
        hi = np.full((self.num_tiles, k, 3), -np.inf, dtype=np.float32)
        slot = np.zeros(self.num_tiles, dtype=np.int64)
        for b, t in zip(sc.boxes_w, sc.box_tile):
            lo[t, slot[t]] = b[[0, 1, 4]]
            hi[t, slot[t]] = b[[2, 3, 5]]
            slot[t] += 1
        self._lo = torch.from_numpy(lo).to(self.device)
        self._hi = torch.from_numpy(hi).to(self.device)
        self._floor_z = float(sc.floor_z)

    @property
    def rays_per_frame(self) -> int:
        """Rays cast per camera (crop_height * crop_width)."""
        return self.shape[0] * self.shape[1]

    def render(
        self, base_pos_w: torch.Tensor, base_rot_w: torch.Tensor, tile_ids: torch.Tensor
    ) -> torch.Tensor:
        """``(N, crop_height, crop_width)`` z-depth [m] (misses and farther hits read ``far``);
        the arguments as ``DepthRenderer.render``."""
        pos = torch.as_tensor(base_pos_w).to(self.device, torch.float32)
        rot = torch.as_tensor(base_rot_w).to(self.device, torch.float32)
        tiles = torch.as_tensor(tile_ids).to(self.device).long()
        n = pos.shape[0]
        if pos.shape != (n, 3) or rot.shape != (n, 3, 3) or tiles.shape != (n,):
            raise ValueError(
                f"render needs base_pos_w (N, 3), base_rot_w (N, 3, 3), tile_ids (N,); got "
                f"{tuple(pos.shape)}, {tuple(rot.shape)}, {tuple(tiles.shape)}"
            )
        if n:  # both checks in one host read
            bad_tile, bad_pose = torch.stack([
                (tiles.min() < 0) | (tiles.max() >= self.num_tiles),
                ~(torch.isfinite(pos).all() & torch.isfinite(rot).all()),
            ]).tolist()  # fmt: skip
            if bad_tile:
                raise ValueError(f"tile_ids must be in [0, {self.num_tiles})")
            if bad_pose:
                raise ValueError("non-finite base pose (NaN/inf)")
        out = torch.empty((n, self.rays_per_frame), device=self.device)
        origin, rot_wc = camera_pose_w(self.cfg, pos, rot)
        p, k = self.rays_per_frame, self._lo.shape[1]
        chunk = max(1, self.max_elements // (p * k))
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            out[s:e] = self._depth(origin[s:e], rot_wc[s:e], tiles[s:e])
        return out.view(n, *self.shape)

    def _depth(self, o: torch.Tensor, r: torch.Tensor, tiles: torch.Tensor) -> torch.Tensor:
        """``(C, P)`` depth of a chunk of cameras (origins ``o (C, 3)``, rotations ``r``)."""
        far = float(self.cfg.far)
        d = torch.einsum("cij,pj->cpi", r, self._dirs)  # (C, P, 3) world directions
        safe = torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
        inv = 1.0 / safe
        lo, hi = self._lo[tiles], self._hi[tiles]  # (C, K, 3)
        t_near = torch.full((o.shape[0], d.shape[1], lo.shape[1]), -torch.inf, device=d.device)
        t_far = torch.full_like(t_near, torch.inf)
        for a in range(3):  # slab test, one axis at a time: (C, P, K) temporaries
            ta = (lo[:, None, :, a] - o[:, None, None, a]) * inv[..., a, None]
            tb = (hi[:, None, :, a] - o[:, None, None, a]) * inv[..., a, None]
            t_near = torch.maximum(t_near, torch.minimum(ta, tb))
            t_far = torch.minimum(t_far, torch.maximum(ta, tb))
        hit = (t_far >= t_near) & (t_far > 0)
        t_box = torch.where(t_near > 0, t_near, t_far)  # from inside a box: its far face
        t_box = torch.where(hit, t_box, torch.full_like(t_box, torch.inf)).amin(-1)  # (C, P)
        down = d[..., 2] < 0
        t_floor = (self._floor_z - o[:, None, 2]) / torch.where(down, d[..., 2], -1.0)
        t_floor = torch.where(down & (t_floor > 0), t_floor, torch.full_like(t_floor, torch.inf))
        return torch.minimum(torch.minimum(t_box, t_floor), torch.full_like(t_box, far))
