"""Batched z-depth rendering of N cameras against a static box scene, with NVIDIA Warp.

Two backends, same inputs and outputs:

* ``"warp"`` — the general reference and the GPU path: one ``wp.Mesh`` (BVH) of the scene's
  triangle mesh and ``wp.mesh_query_ray`` per pixel. Works for any mesh.
* ``"extrusion"`` — the fast CPU path for scenes made of axis-aligned vertical boxes on a flat
  floor (every guide terrain). A first pass per camera lists the boxes of its own tile that
  some ray of the frustum could reach (within ``far`` and inside the wedge of ray directions
  seen from above), sorted by their horizontal distance from the camera. Then each ray is
  intersected in closed form with the floor plane and with those boxes, nearest first (3-D
  slab test), stopping as soon as the next box's distance exceeds the current hit: a ray can
  only reach box k at ``t >= dist_k / |d_xy|``. No BVH, exact up to float rounding, and a
  camera usually tests one to three boxes per ray.

On CPU a launch is split over ``num_threads`` Python threads (a Warp CPU launch releases the
GIL); on CUDA it is one launch on torch's current stream. Inputs and the output are torch
tensors shared zero-copy with Warp.
"""

from __future__ import annotations

import logging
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


@wp.kernel(enable_backward=False)
def _extrusion_candidates_kernel(
    cam_o: wp.array(dtype=wp.vec3),
    cam_r: wp.array(dtype=wp.mat33),
    env_tile: wp.array(dtype=wp.int32),
    tile_start: wp.array(dtype=wp.int32),
    box_lo: wp.array(dtype=wp.vec3),
    box_hi: wp.array(dtype=wp.vec3),
    yz_lo: wp.vec2,
    yz_hi: wp.vec2,
    reach: float,
    cand: wp.array2d(dtype=wp.int32),
    cand_d: wp.array2d(dtype=float),
    count: wp.array(dtype=wp.int32),
):
    # One thread per camera: the boxes of its tile that some ray could hit, sorted by their xy
    # distance from the camera (a ray can only hit box k at t >= dist_k / |d_xy|).
    n = wp.tid()
    o = cam_o[n]
    r = cam_r[n]
    ex = wp.vec2(r[0, 0], r[1, 0])
    ey = wp.vec2(r[0, 1], r[1, 1])
    ez = wp.vec2(r[0, 2], r[1, 2])
    h = wp.vec2(0.0, 0.0)
    le = wp.length(ex)
    if le > 1.0e-6:
        h = ex / le
        f0 = wp.dot(ex, h)
        fy = wp.dot(ey, h)
        fz = wp.dot(ez, h)
        fmin = f0 + wp.min(fy * yz_lo[0], fy * yz_hi[0]) + wp.min(fz * yz_lo[1], fz * yz_hi[1])
        if fmin <= 0.0:
            h = wp.vec2(0.0, 0.0)
    # Wedge of ray xy directions: spanned by the 4 corner rays (a parallelogram of directions
    # that excludes the origin when all rays move along +h).
    nl = wp.vec2(0.0, 0.0)
    nr = wp.vec2(0.0, 0.0)
    if h[0] != 0.0 or h[1] != 0.0:
        amin = wp.float32(1.0e9)
        amax = wp.float32(-1.0e9)
        cmin = wp.vec2(0.0, 0.0)
        cmax = wp.vec2(0.0, 0.0)
        for c in range(4):
            yy = yz_lo[0]
            if c % 2 == 1:
                yy = yz_hi[0]
            zz = yz_lo[1]
            if c >= 2:
                zz = yz_hi[1]
            v = ex + yy * ey + zz * ez
            a = wp.atan2(h[0] * v[1] - h[1] * v[0], wp.dot(h, v))
            if a < amin:
                amin = a
                cmin = v
            if a > amax:
                amax = a
                cmax = v
        # outward normals of the two edge lines (through the camera)
        nl = wp.vec2(-cmax[1], cmax[0])  # left of the most counter-clockwise edge
        nr = wp.vec2(cmin[1], -cmin[0])  # right of the most clockwise edge
    t = env_tile[n]
    m = wp.int32(0)
    for b in range(tile_start[t], tile_start[t + 1]):
        lo = box_lo[b]
        hi = box_hi[b]
        # xy distance from the camera to the box footprint
        dx = wp.max(wp.max(lo[0] - o[0], o[0] - hi[0]), 0.0)
        dy = wp.max(wp.max(lo[1] - o[1], o[1] - hi[1]), 0.0)
        dist = wp.sqrt(dx * dx + dy * dy)
        # farthest corner along h (all rays move along +h when h != 0)
        fx = wp.max((lo[0] - o[0]) * h[0], (hi[0] - o[0]) * h[0])
        fyy = wp.max((lo[1] - o[1]) * h[1], (hi[1] - o[1]) * h[1])
        # the footprint's nearest corner to each edge line's inside
        sl = wp.min((lo[0] - o[0]) * nl[0], (hi[0] - o[0]) * nl[0]) + wp.min(
            (lo[1] - o[1]) * nl[1], (hi[1] - o[1]) * nl[1]
        )
        sr = wp.min((lo[0] - o[0]) * nr[0], (hi[0] - o[0]) * nr[0]) + wp.min(
            (lo[1] - o[1]) * nr[1], (hi[1] - o[1]) * nr[1]
        )
        if dist <= reach and fx + fyy >= 0.0 and sl <= 0.0 and sr <= 0.0:
            j = m
            while j > 0 and cand_d[n, j - 1] > dist:
                cand[n, j] = cand[n, j - 1]
                cand_d[n, j] = cand_d[n, j - 1]
                j -= 1
            cand[n, j] = b
            cand_d[n, j] = dist
            m += 1
    count[n] = m


@wp.func
def _safe_inv(x: float):
    if wp.abs(x) < 1.0e-12:
        if x < 0.0:
            return -1.0e12
        return 1.0e12
    return 1.0 / x


@wp.func
def _cast_candidates(
    o: wp.vec3,
    d: wp.vec3,
    n: int,
    m: int,
    cand: wp.array2d(dtype=wp.int32),
    cand_d: wp.array2d(dtype=float),
    box_lo: wp.array(dtype=wp.vec3),
    box_hi: wp.array(dtype=wp.vec3),
    floor_z: float,
    far: float,
):
    # The floor plane in closed form, then slab tests of camera n's m candidate boxes nearest
    # first, stopping once the next box is farther (horizontally) than the current hit.
    best = far
    if d[2] < 0.0:
        tf = (floor_z - o[2]) / d[2]
        if tf >= 0.0 and tf < best:
            best = tf
    dxy = wp.sqrt(d[0] * d[0] + d[1] * d[1])
    inv = wp.vec3(_safe_inv(d[0]), _safe_inv(d[1]), _safe_inv(d[2]))
    j = wp.int32(0)
    while j < m:
        if cand_d[n, j] > best * dxy:
            j = m
        else:
            b = cand[n, j]
            la = wp.cw_mul(box_lo[b] - o, inv)
            ha = wp.cw_mul(box_hi[b] - o, inv)
            tmin = wp.max(wp.max(wp.min(la[0], ha[0]), wp.min(la[1], ha[1])), wp.min(la[2], ha[2]))
            tmax = wp.min(wp.min(wp.max(la[0], ha[0]), wp.max(la[1], ha[1])), wp.max(la[2], ha[2]))
            if tmax >= tmin and tmax >= 0.0:
                # origin inside the box: its exit face, as a mesh cast would see it
                th = wp.where(tmin < 0.0, tmax, tmin)
                best = wp.min(best, th)
            j += 1
    return best


@wp.kernel(enable_backward=False)
def _extrusion_depth_kernel(
    cam_o: wp.array(dtype=wp.vec3),
    cam_r: wp.array(dtype=wp.mat33),
    dirs: wp.array(dtype=wp.vec3),
    env0: int,
    width: int,
    height: int,
    cand: wp.array2d(dtype=wp.int32),
    cand_d: wp.array2d(dtype=float),
    count: wp.array(dtype=wp.int32),
    box_lo: wp.array(dtype=wp.vec3),
    box_hi: wp.array(dtype=wp.vec3),
    floor_z: float,
    far: float,
    out: wp.array2d(dtype=float),
):
    # CPU layout: one thread per image row (per-camera loads once per row, not per ray).
    tid = wp.tid()
    k = tid // height
    i = tid - k * height
    n = env0 + k
    o = cam_o[n]
    rm = cam_r[n]
    m = count[n]
    for jj in range(width):
        p = i * width + jj
        out[n, p] = _cast_candidates(
            o, rm * dirs[p], n, m, cand, cand_d, box_lo, box_hi, floor_z, far
        )


@wp.kernel(enable_backward=False)
def _extrusion_depth_pixel_kernel(
    cam_o: wp.array(dtype=wp.vec3),
    cam_r: wp.array(dtype=wp.mat33),
    dirs: wp.array(dtype=wp.vec3),
    env0: int,
    width: int,
    height: int,
    cand: wp.array2d(dtype=wp.int32),
    cand_d: wp.array2d(dtype=float),
    count: wp.array(dtype=wp.int32),
    box_lo: wp.array(dtype=wp.vec3),
    box_hi: wp.array(dtype=wp.vec3),
    floor_z: float,
    far: float,
    out: wp.array2d(dtype=float),
):
    # GPU layout: one thread per ray (coalesced writes, enough threads for the device).
    tid = wp.tid()
    npix = width * height
    k = tid // npix
    p = tid - k * npix
    n = env0 + k
    out[n, p] = _cast_candidates(
        cam_o[n], cam_r[n] * dirs[p], n, count[n], cand, cand_d, box_lo, box_hi, floor_z, far
    )


def check_extrusion_scene(scene: BoxScene, tol: float = 1e-3) -> None:
    """Raise ValueError unless every mesh vertex lies on the floor plane or is a box corner.

    The extrusion backend renders ``boxes_w`` and the floor, not the mesh; this guards against
    a world whose mesh holds geometry its boxes do not describe (then use ``backend="warp"``).
    """
    v = np.asarray(scene.vertices, dtype=np.float64)
    b = np.asarray(scene.boxes_w, dtype=np.float64)
    bits = np.arange(8)
    corners = np.stack(
        [np.where(bits & 1, b[:, None, 2], b[:, None, 0]),
         np.where(bits & 2, b[:, None, 3], b[:, None, 1]),
         np.where(bits & 4, b[:, None, 5], b[:, None, 4])], axis=-1,
    ).reshape(-1, 3)  # fmt: skip

    def key(x: np.ndarray) -> np.ndarray:
        q = np.round(x / tol).astype(np.int64)
        with np.errstate(over="ignore"):
            return (
                q[:, 0] * np.int64(73856093)
                ^ q[:, 1] * np.int64(19349663)
                ^ q[:, 2] * np.int64(83492791)
            )

    on_floor = np.abs(v[:, 2] - scene.floor_z) <= tol
    bad = ~on_floor & ~np.isin(key(v), key(corners))
    if bad.any():
        raise ValueError(
            f"backend 'extrusion' renders boxes on a flat floor, but {int(bad.sum())} of the "
            f"world mesh's {len(v)} vertices are neither on the floor (z = {scene.floor_z}) nor "
            f"box corners (first: {v[bad][0].round(3).tolist()}); use backend='warp'"
        )


def _wp_device(device: torch.device) -> str:
    return "cpu" if device.type == "cpu" else f"cuda:{device.index or 0}"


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
        per_pixel: extrusion kernel layout, one thread per ray (True, default on CUDA) or per
            image row (False, default on CPU); both compute the same values.
    """

    def __init__(
        self,
        camera_cfg: CameraConfig,
        world: Any,
        device: torch.device | str = "cpu",
        backend: str = "warp",
        num_threads: int | None = None,
        per_pixel: bool | None = None,
    ) -> None:
        if backend not in BACKENDS:
            raise ValueError(f"unknown depth backend {backend!r}; valid: {', '.join(BACKENDS)}")
        if not isinstance(camera_cfg, CameraConfig):
            raise ValueError(f"camera_cfg must be a CameraConfig, got {type(camera_cfg).__name__}")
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
            sc = self.scene
            check_extrusion_scene(sc)
            order = np.argsort(sc.box_tile, kind="stable")
            boxes = sc.boxes_w[order]
            per_tile = np.bincount(sc.box_tile, minlength=self.num_tiles)
            tile_start = np.concatenate([[0], np.cumsum(per_tile)]).astype(np.int32)
            self._max_candidates = max(1, int(per_tile.max()) if len(per_tile) else 1)

            def arr(x: np.ndarray, dtype: Any) -> Any:
                return wp.array(np.ascontiguousarray(x), dtype=dtype, device=self._wp_dev)

            self._boxes = (
                arr(tile_start, wp.int32),
                arr(boxes[:, [0, 1, 4]].reshape(-1, 3), wp.vec3),
                arr(boxes[:, [2, 3, 5]].reshape(-1, 3), wp.vec3),
            )
            d = self._dirs_t
            self._yz_lo = wp.vec2(float(d[:, 1].min()), float(d[:, 2].min()))
            self._yz_hi = wp.vec2(float(d[:, 1].max()), float(d[:, 2].max()))
            # farthest horizontal reach of a ray within z-depth `far` [m]
            self._reach = float(camera_cfg.far * d.norm(dim=1).max()) + 1e-3
            self.per_pixel = self.device.type == "cuda" if per_pixel is None else bool(per_pixel)
            self._kernel = (
                _extrusion_depth_pixel_kernel if self.per_pixel else _extrusion_depth_kernel
            )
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
        ortho = (rot.transpose(1, 2) @ rot - torch.eye(3, device=self.device)).abs().amax((1, 2))
        # every check in one host read; the messages' details are read only on failure
        finite, orthonormal, lo, hi = torch.stack([
            (torch.isfinite(pos).all() & torch.isfinite(rot).all()).long(),
            (ortho <= 1e-3).all().long(), tiles.min().long(), tiles.max().long(),
        ]).tolist()  # fmt: skip
        if not finite:
            bad = (~torch.isfinite(pos).all(1)) | (~torch.isfinite(rot).flatten(1).all(1))
            raise ValueError(
                f"non-finite base pose (NaN/inf) for envs {bad.nonzero().flatten()[:8].tolist()}"
            )
        if not orthonormal:
            raise ValueError(
                "base_rot_w must be rotation matrices (R^T R = I); worst deviation "
                f"{float(ortho.max()):.3g} at env {int(ortho.argmax())}"
            )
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

            self._launch(n, self.rays_per_frame, args)
        else:
            cand, cand_d, count = self._candidates(o_wp, r_wp, tiles)
            cw, cdw, cntw = wp.from_torch(cand), wp.from_torch(cand_d), wp.from_torch(count)
            h, w = self.shape
            floor_z = float(self.scene.floor_z)
            _, lo, hi = self._boxes

            def args(env0: int) -> list[Any]:
                return [o_wp, r_wp, self._dirs, env0, w, h, cw, cdw, cntw, lo, hi, floor_z,
                        far, out_wp]  # fmt: skip

            self._launch(n, h * w if self.per_pixel else h, args)
        return out.reshape(n, *self.shape)

    def _candidates(
        self, o_wp: Any, r_wp: Any, tiles: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Extrusion pass 1: per camera, the boxes some ray could hit, nearest first.

        Returns ``cand (N, K) int32`` box indices (into the tile-sorted box arrays),
        ``cand_d (N, K) float32`` their horizontal distances [m] and ``count (N,) int32``."""
        n, k = tiles.shape[0], self._max_candidates
        cand = torch.empty((n, k), dtype=torch.int32, device=self.device)
        cand_d = torch.empty((n, k), dtype=torch.float32, device=self.device)
        count = torch.empty((n,), dtype=torch.int32, device=self.device)
        t_wp = wp.from_torch(tiles.contiguous(), dtype=wp.int32)
        start, lo, hi = self._boxes
        outs = [wp.from_torch(cand), wp.from_torch(cand_d), wp.from_torch(count)]

        def args(env0: int) -> list[Any]:
            return [o_wp, r_wp, t_wp, start, lo, hi, self._yz_lo, self._yz_hi, self._reach, *outs]

        launch_frames(_extrusion_candidates_kernel, n, 1, args, self.device, None, 1)
        return cand, cand_d, count

    def _launch(self, n: int, per_frame: int, args: Any) -> None:
        launch_frames(self._kernel, n, per_frame, args, self.device, self._pool, self.num_threads)
