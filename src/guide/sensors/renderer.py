"""Batched z-depth rendering of N cameras against a static box scene, with NVIDIA Warp.

Two backends, same inputs and outputs:

* ``"warp"`` — the general reference and the GPU path: one ``wp.Mesh`` (BVH) of the scene's
  triangle mesh and ``wp.mesh_query_ray`` per pixel. Works for any mesh.
* ``"extrusion"`` — the fast CPU path for scenes made of axis-aligned vertical boxes on a flat
  floor (every guide terrain): each ray is intersected in closed form with the floor plane and,
  walking a uniform 2-D grid of box lists of its own tile (2-D DDA over the ray's xy
  projection, nearest cells first, stopping once a hit is closer than the next cell), with the
  boxes of the cells it crosses (3-D slab test). No BVH, exact up to float rounding.

On CPU a launch is split over ``num_threads`` Python threads (a Warp CPU launch releases the
GIL); on CUDA it is one launch on torch's current stream. Inputs and the output are torch
tensors shared zero-copy with Warp.
"""

from __future__ import annotations

import logging
import math
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch
import warp as wp

from guide.config.sensors import CameraConfig
from guide.sensors._launch import launch_frames
from guide.sensors.camera import camera_pose_w, crop_pixel_dirs
from guide.sensors.scene import BoxScene, as_scene

log = logging.getLogger(__name__)

BACKENDS = ("warp", "extrusion")


@wp.kernel(enable_backward=False)
def _mesh_depth_kernel(
    mesh: wp.uint64,
    cam_o: wp.array(dtype=wp.vec3),
    cam_r: wp.array(dtype=wp.mat33),
    dirs: wp.array(dtype=wp.vec3),
    env0: int,
    far: float,
    out: wp.array2d(dtype=float),
):
    tid = wp.tid()
    npix = dirs.shape[0]
    k = tid // npix
    p = tid - k * npix
    n = env0 + k
    d = cam_r[n] * dirs[p]
    q = wp.mesh_query_ray(mesh, cam_o[n], d, far)
    z = far
    if q.result:
        z = wp.min(q.t, far)
    out[n, p] = z


@wp.func
def _safe_inv(x: float):
    if wp.abs(x) < 1.0e-12:
        if x < 0.0:
            return -1.0e12
        return 1.0e12
    return 1.0 / x


@wp.kernel(enable_backward=False)
def _extrusion_depth_kernel(
    cam_o: wp.array(dtype=wp.vec3),
    cam_r: wp.array(dtype=wp.mat33),
    dirs: wp.array(dtype=wp.vec3),
    env_tile: wp.array(dtype=wp.int32),
    env0: int,
    grid_origin: wp.array(dtype=wp.vec2),
    grid_nx: wp.array(dtype=wp.int32),
    grid_ny: wp.array(dtype=wp.int32),
    grid_cell0: wp.array(dtype=wp.int32),
    cell_start: wp.array(dtype=wp.int32),
    cell_boxes: wp.array(dtype=wp.int32),
    box_lo: wp.array(dtype=wp.vec3),
    box_hi: wp.array(dtype=wp.vec3),
    inv_cell: float,
    floor_z: float,
    far: float,
    out: wp.array2d(dtype=float),
):
    tid = wp.tid()
    npix = dirs.shape[0]
    k = tid // npix
    p = tid - k * npix
    n = env0 + k
    o = cam_o[n]
    d = cam_r[n] * dirs[p]  # optical-axis component 1: ray parameter == z-depth
    best = far
    if d[2] < 0.0:
        tf = (floor_z - o[2]) / d[2]
        if tf >= 0.0 and tf < best:
            best = tf
    inv = wp.vec3(_safe_inv(d[0]), _safe_inv(d[1]), _safe_inv(d[2]))

    tile = env_tile[n]
    g0 = grid_origin[tile]
    nx = grid_nx[tile]
    ny = grid_ny[tile]
    base = grid_cell0[tile]
    # Ray in grid units: cell (ix, iy) covers [ix, ix+1) x [iy, iy+1).
    px = (o[0] - g0[0]) * inv_cell
    py = (o[1] - g0[1]) * inv_cell
    ix_inv = inv[0] / inv_cell  # dt per grid unit along x
    iy_inv = inv[1] / inv_cell
    t0 = wp.float32(0.0)
    t1 = best
    ta = (0.0 - px) * ix_inv
    tb = (float(nx) - px) * ix_inv
    t0 = wp.max(t0, wp.min(ta, tb))
    t1 = wp.min(t1, wp.max(ta, tb))
    ta = (0.0 - py) * iy_inv
    tb = (float(ny) - py) * iy_inv
    t0 = wp.max(t0, wp.min(ta, tb))
    t1 = wp.min(t1, wp.max(ta, tb))
    if t0 <= t1:
        ix = wp.clamp(int(wp.floor(px + t0 * d[0] * inv_cell)), 0, nx - 1)
        iy = wp.clamp(int(wp.floor(py + t0 * d[1] * inv_cell)), 0, ny - 1)
        sx = wp.int32(1)
        nxt_x = (float(ix + 1) - px) * ix_inv
        if d[0] < 0.0:
            sx = -1
            nxt_x = (float(ix) - px) * ix_inv
        sy = wp.int32(1)
        nxt_y = (float(iy + 1) - py) * iy_inv
        if d[1] < 0.0:
            sy = -1
            nxt_y = (float(iy) - py) * iy_inv
        dtx = wp.abs(ix_inv)
        dty = wp.abs(iy_inv)
        going = wp.int32(1)
        while going == 1:
            c = base + iy * nx + ix
            for j in range(cell_start[c], cell_start[c + 1]):
                b = cell_boxes[j]
                la = wp.cw_mul(box_lo[b] - o, inv)
                ha = wp.cw_mul(box_hi[b] - o, inv)
                tmin = wp.max(
                    wp.max(wp.min(la[0], ha[0]), wp.min(la[1], ha[1])), wp.min(la[2], ha[2])
                )
                tmax = wp.min(
                    wp.min(wp.max(la[0], ha[0]), wp.max(la[1], ha[1])), wp.max(la[2], ha[2])
                )
                if tmax >= tmin and tmax >= 0.0:
                    th = tmin
                    if tmin < 0.0:
                        th = tmax  # origin inside the box: the exit face, as a mesh cast sees
                    if th < best:
                        best = th
            t_exit = wp.min(nxt_x, nxt_y)
            if best <= t_exit or t_exit >= t1:
                going = 0
            elif nxt_x < nxt_y:
                ix += sx
                nxt_x += dtx
                if ix < 0 or ix >= nx:
                    going = 0
            else:
                iy += sy
                nxt_y += dty
                if iy < 0 or iy >= ny:
                    going = 0
    out[n, p] = best


def _wp_device(device: torch.device) -> str:
    return "cpu" if device.type == "cpu" else f"cuda:{device.index or 0}"


def build_tile_grids(scene: BoxScene, cell: float) -> dict[str, np.ndarray]:
    """Uniform 2-D grids of box lists, one per tile, in CSR form.

    Each tile's grid covers the xy bounding box of its boxes (plus a 1 mm margin) with square
    cells of side ``cell`` [m]; a box is listed in every cell its footprint overlaps.

    Returns numpy arrays: ``origin (T, 2)`` [m], ``nx``, ``ny``, ``cell0`` (T,) int32 (first
    global cell of each tile), ``cell_start (C+1,)`` int32 and ``cell_boxes (L,)`` int32.
    """
    t_count = scene.num_tiles
    boxes = scene.boxes_w.astype(np.float64)
    tiles = scene.box_tile
    origin = scene.tile_origins.astype(np.float64).copy()
    upper = origin + cell
    if len(boxes):
        lo = np.full((t_count, 2), np.inf)
        hi = np.full((t_count, 2), -np.inf)
        np.minimum.at(lo, tiles, boxes[:, 0:2])
        np.maximum.at(hi, tiles, boxes[:, 2:4])
        has = np.isfinite(lo[:, 0])
        origin[has] = lo[has] - 1e-3
        upper[has] = hi[has] + 1e-3
    nxy = np.maximum(np.ceil((upper - origin) / cell).astype(np.int64), 1)
    ncell = nxy[:, 0] * nxy[:, 1]
    cell0 = np.concatenate([[0], np.cumsum(ncell)[:-1]]).astype(np.int64)
    total = int(ncell.sum())
    if len(boxes):
        g = (boxes[:, 0:4] - np.tile(origin[tiles], 2)) / cell
        eps = 1e-6
        i0 = np.clip(np.floor(g[:, 0:2] - eps), 0, nxy[tiles] - 1).astype(np.int64)
        i1 = np.clip(np.floor(g[:, 2:4] + eps), 0, nxy[tiles] - 1).astype(np.int64)
        span = i1 - i0 + 1
        count = span[:, 0] * span[:, 1]
        box_id = np.repeat(np.arange(len(boxes)), count)
        local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        sx = np.repeat(span[:, 0], count)
        cx = np.repeat(i0[:, 0], count) + local % sx
        cy = np.repeat(i0[:, 1], count) + local // sx
        gcell = cell0[tiles[box_id]] + cy * nxy[tiles[box_id], 0] + cx
        order = np.argsort(gcell, kind="stable")
        cell_boxes = box_id[order]
        counts = np.bincount(gcell, minlength=total)
    else:
        cell_boxes = np.zeros(0, dtype=np.int64)
        counts = np.zeros(total, dtype=np.int64)
    cell_start = np.concatenate([[0], np.cumsum(counts)])
    return {
        "origin": origin.astype(np.float32),
        "nx": nxy[:, 0].astype(np.int32),
        "ny": nxy[:, 1].astype(np.int32),
        "cell0": cell0.astype(np.int32),
        "cell_start": cell_start.astype(np.int32),
        "cell_boxes": cell_boxes.astype(np.int32),
    }


class DepthRenderer:
    """Renders the centre crop of N depth cameras mounted on N robots.

    Args:
        camera_cfg: the camera model (:class:`~guide.config.sensors.CameraConfig`).
        world: a ``TerrainWorld``, ``Layout``, :class:`~guide.sensors.scene.BoxScene` or any
            object :func:`~guide.sensors.scene.as_scene` accepts.
        device: torch device of inputs and outputs (``"cpu"`` or ``"cuda[:i]"``).
        backend: ``"warp"`` (mesh BVH, the reference) or ``"extrusion"`` (boxes on a floor).
        num_threads: CPU threads a launch is split over (default: ``min(os.cpu_count(), 2)``);
            ignored on CUDA.
        grid_cell: side of the extrusion backend's 2-D box-list cells [m].
    """

    def __init__(
        self,
        camera_cfg: CameraConfig,
        world: Any,
        device: torch.device | str = "cpu",
        backend: str = "warp",
        num_threads: int | None = None,
        grid_cell: float = 0.5,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown depth backend {backend!r}; valid: {', '.join(BACKENDS)}")
        if not isinstance(camera_cfg, CameraConfig):
            raise ValueError(f"camera_cfg must be a CameraConfig, got {type(camera_cfg).__name__}")
        if not (grid_cell > 0 and math.isfinite(grid_cell)):
            raise ValueError(f"grid_cell must be a positive length [m], got {grid_cell}")
        wp.init()
        self.cfg = camera_cfg
        self.backend = backend
        self.device = torch.device(device)
        if self.device.type not in ("cpu", "cuda"):
            raise ValueError(f"device must be cpu or cuda, got {self.device}")
        self.scene = as_scene(world)
        self.num_tiles = self.scene.num_tiles
        self._wp_dev = _wp_device(self.device)
        threads = num_threads if num_threads is not None else min(os.cpu_count() or 1, 2)
        if threads < 1:
            raise ValueError(f"num_threads must be >= 1, got {threads}")
        self.num_threads = 1 if self.device.type == "cuda" else int(threads)
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        self.shape = (camera_cfg.crop_height, camera_cfg.crop_width)
        self._dirs_t = crop_pixel_dirs(camera_cfg, self.device)
        self._dirs = wp.from_torch(self._dirs_t, dtype=wp.vec3)
        if backend == "warp":
            verts = torch.as_tensor(self.scene.vertices, dtype=torch.float32, device=self.device)
            faces = torch.as_tensor(
                self.scene.faces.reshape(-1), dtype=torch.int32, device=self.device
            )
            if len(faces) == 0:
                raise ValueError("the scene mesh has no triangles")
            self._mesh_buffers = (verts.contiguous(), faces.contiguous())
            self._mesh = wp.Mesh(
                points=wp.from_torch(self._mesh_buffers[0], dtype=wp.vec3),
                indices=wp.from_torch(self._mesh_buffers[1], dtype=wp.int32),
            )
            self._kernel = _mesh_depth_kernel
        else:
            grids = build_tile_grids(self.scene, grid_cell)
            self.grid_cell = float(grid_cell)

            def arr(x: np.ndarray, dtype: Any) -> Any:
                return wp.array(np.ascontiguousarray(x), dtype=dtype, device=self._wp_dev)

            self._grid = (
                arr(grids["origin"], wp.vec2),
                arr(grids["nx"], wp.int32),
                arr(grids["ny"], wp.int32),
                arr(grids["cell0"], wp.int32),
                arr(grids["cell_start"], wp.int32),
                arr(grids["cell_boxes"], wp.int32),
                arr(self.scene.boxes_w[:, [0, 1, 4]].reshape(-1, 3), wp.vec3),
                arr(self.scene.boxes_w[:, [2, 3, 5]].reshape(-1, 3), wp.vec3),
            )
            self._kernel = _extrusion_depth_kernel
        wp.load_module(__name__, device=self._wp_dev)  # compile now, not inside the worker threads

    def __del__(self) -> None:
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    @property
    def rays_per_frame(self) -> int:
        """Rays cast per camera (crop_height * crop_width)."""
        return self.shape[0] * self.shape[1]

    def _check(
        self, base_pos_w: Any, base_rot_w: Any, tile_ids: Any
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        pos = torch.as_tensor(base_pos_w)
        rot = torch.as_tensor(base_rot_w)
        tiles = torch.as_tensor(tile_ids)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"base_pos_w must have shape (N, 3), got {tuple(pos.shape)}")
        n = pos.shape[0]
        if tuple(rot.shape) != (n, 3, 3):
            raise ValueError(f"base_rot_w must have shape ({n}, 3, 3), got {tuple(rot.shape)}")
        if tuple(tiles.shape) != (n,):
            raise ValueError(f"tile_ids must have shape ({n},), got {tuple(tiles.shape)}")
        if tiles.dtype.is_floating_point or tiles.dtype == torch.bool or tiles.is_complex():
            raise ValueError(f"tile_ids must be an integer tensor, got {tiles.dtype}")
        pos = pos.to(device=self.device, dtype=torch.float32)
        rot = rot.to(device=self.device, dtype=torch.float32)
        tiles = tiles.to(device=self.device)
        if n == 0:
            return pos, rot, tiles.to(torch.int32)
        if not bool(torch.isfinite(pos).all()) or not bool(torch.isfinite(rot).all()):
            bad = (~torch.isfinite(pos).all(1)) | (~torch.isfinite(rot).flatten(1).all(1))
            raise ValueError(
                f"non-finite base pose (NaN/inf) for envs {bad.nonzero().flatten()[:8].tolist()}"
            )
        ortho = (rot.transpose(1, 2) @ rot - torch.eye(3, device=self.device)).abs().amax((1, 2))
        if bool((ortho > 1e-3).any()):
            raise ValueError(
                "base_rot_w must be rotation matrices (R^T R = I); worst deviation "
                f"{float(ortho.max()):.3g} at env {int(ortho.argmax())}"
            )
        lo, hi = int(tiles.min()), int(tiles.max())
        if lo < 0 or hi >= self.num_tiles:
            raise ValueError(f"tile_ids must be in [0, {self.num_tiles}), got range [{lo}, {hi}]")
        return pos, rot, tiles.to(torch.int32)

    def render(
        self, base_pos_w: torch.Tensor, base_rot_w: torch.Tensor, tile_ids: torch.Tensor
    ) -> torch.Tensor:
        """Z-depth of the centre crop for N robots.

        Args:
            base_pos_w: ``(N, 3)`` base position, world frame [m].
            base_rot_w: ``(N, 3, 3)`` body -> world rotation.
            tile_ids: ``(N,)`` integer tile each robot is in (the extrusion backend casts only
                against that tile's boxes; the warp backend against the whole mesh).

        Returns:
            ``(N, crop_height, crop_width)`` float32 on ``device``: distance of the first hit
            along the optical axis [m]; misses and hits farther than ``far`` read ``far``.
            Row 0 is the top of the image, column 0 its left.

        Raises:
            ValueError: wrong shapes or dtypes, NaN / inf poses, non-rotation matrices, tile
                ids out of range.
        """
        pos, rot, tiles = self._check(base_pos_w, base_rot_w, tile_ids)
        n = pos.shape[0]
        out = torch.empty((n, self.rays_per_frame), dtype=torch.float32, device=self.device)
        if n == 0:
            return out.reshape(0, *self.shape)
        origin, rot_wc = camera_pose_w(self.cfg, pos, rot)
        origin, rot_wc = origin.contiguous(), rot_wc.contiguous()
        o_wp = wp.from_torch(origin, dtype=wp.vec3)
        r_wp = wp.from_torch(rot_wc, dtype=wp.mat33)
        out_wp = wp.from_torch(out)
        far = float(self.cfg.far)
        if self.backend == "warp":

            def args(env0: int) -> list[Any]:
                return [self._mesh.id, o_wp, r_wp, self._dirs, env0, far, out_wp]

        else:
            t_wp = wp.from_torch(tiles.contiguous(), dtype=wp.int32)

            def args(env0: int) -> list[Any]:
                return [
                    o_wp, r_wp, self._dirs, t_wp, env0, *self._grid[:8],
                    1.0 / self.grid_cell, float(self.scene.floor_z), far, out_wp,
                ]  # fmt: skip

        self._launch(n, args)
        return out.reshape(n, *self.shape)

    def _launch(self, n: int, args: Any) -> None:
        launch_frames(
            self._kernel, n, self.rays_per_frame, args, self.device, self._pool, self.num_threads
        )
