"""Synthetic depth-sensor noise, seeded per env: Gaussian -> dropout -> quantization.

Randomness is counter-based: every draw is a hash of ``(env seed, frame counter, pixel or
region index)`` (Warp's PCG ``rand_init``), so the noise of a frame depends only on the env's
seed and how many frames that env has seen — not on N or on how a launch is split over
threads — and there is no per-env Python loop. Each env's counter advances by one per call.

Gaussian draws read a 2^16-entry table of standard-normal quantiles at a hashed 16-bit index
(one 32-bit hash per two pixels): mean 0 and variance 1 by construction, tails to about
+-4.3 sigma, and several times cheaper on CPU than Box-Muller (log, sqrt, sin, cos per pair;
measured ~3x on this machine's stage timing).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch
import warp as wp

from guide.config.sensors import DepthNoiseConfig
from guide.sensors._launch import launch_frames
from guide.sensors.noise_tables import GAUSS_TABLE_BITS, STAGES, env_seeds, gaussian_table

__all__ = ["GAUSS_TABLE_BITS", "STAGES", "DepthNoise", "env_seeds", "gaussian_table"]


@wp.func
def _frame_key(seed: int, counter: int):
    st = wp.rand_init(seed, counter)
    return wp.randi(st)


@wp.kernel(enable_backward=False)
def _dropout_rect_kernel(
    env_seed: wp.array(dtype=wp.int32),
    counter: wp.array(dtype=wp.int32),
    env0: int,
    regions: int,
    prob: float,
    height: int,
    width: int,
    hmin: int,
    hmax: int,
    wmin: int,
    wmax: int,
    rects: wp.array2d(dtype=wp.vec4i),
):
    tid = wp.tid()
    k = tid // regions
    r = tid - k * regions
    n = env0 + k
    st = wp.rand_init(_frame_key(env_seed[n], counter[n]), -1 - r)
    active = wp.randf(st) < prob
    h = wp.randi(st, hmin, hmax + 1)
    w = wp.randi(st, wmin, wmax + 1)
    y0 = wp.randi(st, 0, height - h + 1)
    x0 = wp.randi(st, 0, width - w + 1)
    if active:
        rects[n, r] = wp.vec4i(y0, x0, y0 + h, x0 + w)
    else:
        rects[n, r] = wp.vec4i(0, 0, 0, 0)


@wp.kernel(enable_backward=False)
def _noise_kernel(
    depth: wp.array(dtype=float),
    env_seed: wp.array(dtype=wp.int32),
    counter: wp.array(dtype=wp.int32),
    rects: wp.array2d(dtype=wp.vec4i),
    env0: int,
    height: int,
    width: int,
    do_gauss: int,
    sigma: float,
    do_drop: int,
    do_quant: int,
    step: float,
    far: float,
    do_clip: int,
    clip_lo: float,
    clip_hi: float,
    gauss_table: wp.array(dtype=float),
    out: wp.array(dtype=float),
):
    # One thread per image row: the frame key and the row's dropout spans are computed once;
    # each 32-bit hash gives two Gaussian draws (16 bits each) from a quantile table.
    tid = wp.tid()
    k = tid // height
    i = tid - k * height
    n = env0 + k
    st = wp.rand_init(_frame_key(env_seed[n], counter[n]), i)
    row = (n * height + i) * width
    inv_step = 1.0 / step
    bits = wp.int32(0)
    for j in range(width):
        d = depth[row + j]
        if do_clip != 0 and not (d > 0.0):
            d = far  # invalid (NaN, -inf, <= 0) reads far, as preprocess_depth defines
        if do_gauss != 0:
            # Draw for every pixel (valid or not) so a pixel's noise does not depend on others.
            idx = wp.int32(0)
            if j % 2 == 0:
                bits = wp.randi(st)
                idx = bits & 65535
            else:
                idx = (bits >> 16) & 65535
            if d < far:
                d = d + sigma * gauss_table[idx]
        if do_quant != 0:
            d = wp.floor(d * inv_step + 0.5) * step
        if do_clip != 0:
            d = wp.clamp(d, clip_lo, clip_hi)
        out[row + j] = d
    if do_drop != 0:
        # Dropout comes before quantization: dropped pixels read quantize(far).
        dropped = far
        if do_quant != 0:
            dropped = wp.floor(far * inv_step + 0.5) * step
        if do_clip != 0:
            dropped = wp.clamp(dropped, clip_lo, clip_hi)
        for r in range(rects.shape[1]):
            q = rects[n, r]
            if i >= q[0] and i < q[2]:
                for j in range(q[1], q[3]):
                    out[row + j] = dropped


class DepthNoise:
    """Per-env seeded depth noise for ``num_envs`` cameras.

    Args:
        cfg: noise parameters and stage switches.
        num_envs: N, the number of frames each call receives.
        seed: run seed; env ``i`` uses an independent stream derived from ``(seed, i)``.
        device: torch device of the frames.
        far: the camera's max range [m]; pixels at ``far`` are invalid (no Gaussian noise) and
            dropout writes ``far``.
        num_threads: CPU threads per launch (default ``min(os.cpu_count(), 2)``).
    """

    def __init__(
        self,
        cfg: DepthNoiseConfig,
        num_envs: int,
        seed: int,
        device: torch.device | str = "cpu",
        far: float = 5.0,
        num_threads: int | None = None,
    ) -> None:
        if not isinstance(cfg, DepthNoiseConfig):
            raise ValueError(f"cfg must be a DepthNoiseConfig, got {type(cfg).__name__}")
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        wp.init()
        self.cfg = cfg
        self.num_envs = int(num_envs)
        self.seed = int(seed)
        self.device = torch.device(device)
        self.far = float(far)
        self.env_seed = torch.as_tensor(env_seeds(self.seed, self.num_envs), device=self.device)
        self.counter = torch.zeros(self.num_envs, dtype=torch.int32, device=self.device)
        """``(N,)`` int32 frames seen per env (advance by one per call); part of the state."""
        threads = num_threads if num_threads is not None else min(os.cpu_count() or 1, 2)
        self.num_threads = 1 if self.device.type == "cuda" else max(1, int(threads))
        self._pool = ThreadPoolExecutor(self.num_threads) if self.num_threads > 1 else None
        self._table_t = torch.as_tensor(gaussian_table(), device=self.device)
        self._table = wp.from_torch(self._table_t)
        wp.load_module(__name__, device="cpu" if self.device.type == "cpu" else str(self.device))

    def __del__(self) -> None:
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Per-env seeds and frame counters (what makes the next draws); for checkpoints."""
        return {"env_seed": self.env_seed.clone(), "counter": self.counter.clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`state_dict` output (same ``num_envs``); ValueError otherwise."""
        for key in ("env_seed", "counter"):
            v = torch.as_tensor(state[key]) if key in state else None
            if v is None or tuple(v.shape) != (self.num_envs,):
                raise ValueError(f"DepthNoise state needs {key!r} of shape ({self.num_envs},)")
            getattr(self, key).copy_(v.to(torch.int32))

    def reseed(self, env_ids: torch.Tensor, seeds: torch.Tensor) -> None:
        """Give envs ``env_ids (M,)`` new 31-bit ``seeds (M,)`` and restart their counters."""
        self.env_seed[env_ids] = torch.as_tensor(seeds, device=self.device).to(torch.int32)
        self.counter[env_ids] = 0

    def __call__(
        self, depth: Any, far: float | None = None, clip: tuple[float, float] | None = None
    ) -> Any:
        """All enabled stages on ``depth (N, H, W)`` [m]; advances the counters."""
        return self.apply(depth, far=far, clip=clip)

    def apply(
        self,
        depth: Any,
        stages: Iterable[str] | None = None,
        advance: bool = True,
        far: float | None = None,
        clip: tuple[float, float] | None = None,
    ) -> Any:
        """Noisy copy of ``depth``.

        Args:
            depth: ``(N, H, W)`` float z-depth [m] (torch tensor on ``device`` or numpy array).
            stages: subset of ``("gaussian", "dropout", "quantize")`` to run (always in that
                order); ``None`` = every stage enabled in the config. A stage disabled in the
                config never runs.
            advance: advance each env's frame counter afterwards (False re-draws the same
                noise on the next call; used to show the stages of one frame).
            far: max range [m] for this call (default: the constructor's ``far``);
                :func:`~guide.sensors.preprocess.preprocess_depth` passes the camera's.
            clip: ``(near, far)`` [m]: fuse preprocess_depth's structural steps around the
                noise into the same pass — invalid inputs (NaN, -inf, <= 0) read ``far``
                before the noise, the result is clipped to ``[near, far]`` after it. The
                values equal ``clip(noise(where(x > 0, x, far)))``.

        Returns:
            same type, shape and device as ``depth``, float32 [m].
        """
        is_np = isinstance(depth, np.ndarray)
        x = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)) if is_np else depth
        if not isinstance(x, torch.Tensor):
            raise ValueError(f"depth must be a torch.Tensor or numpy array, got {type(depth)}")
        if x.ndim != 3 or x.shape[0] != self.num_envs:
            raise ValueError(f"depth must have shape ({self.num_envs}, H, W), got {tuple(x.shape)}")
        want = set(STAGES if stages is None else stages)
        if not want <= set(STAGES):
            raise ValueError(f"unknown noise stages {sorted(want - set(STAGES))}; valid {STAGES}")
        c = self.cfg
        far_m = self.far if far is None else float(far)
        do_g = "gaussian" in want and c.gaussian and c.sigma > 0
        do_d = "dropout" in want and c.dropout and c.dropout_regions > 0 and c.dropout_prob > 0
        do_q = "quantize" in want and c.quantize
        n, h, w = x.shape
        x = x.to(device=self.device, dtype=torch.float32).contiguous().reshape(-1)
        out = torch.empty_like(x)
        rects = (
            self.dropout_rects(h, w)
            if do_d
            else torch.zeros((n, 1, 4), dtype=torch.int32, device=self.device)
        )
        rects_wp = wp.from_torch(rects, dtype=wp.vec4i)
        seed_wp = wp.from_torch(self.env_seed, dtype=wp.int32)
        cnt_wp = wp.from_torch(self.counter, dtype=wp.int32)
        x_wp, out_wp = wp.from_torch(x), wp.from_torch(out)
        clip_lo, clip_hi = (0.0, 0.0) if clip is None else (float(clip[0]), float(clip[1]))
        launch_frames(
            _noise_kernel, n, h,
            lambda a: [x_wp, seed_wp, cnt_wp, rects_wp, a, h, w, int(do_g), float(c.sigma),
                       int(do_d), int(do_q), float(c.quant_step), far_m, int(clip is not None),
                       clip_lo, clip_hi, self._table, out_wp],
            self.device, self._pool, self.num_threads,
        )  # fmt: skip
        if advance:
            self.counter += 1
        out = out.reshape(n, h, w)
        return out.cpu().numpy() if is_np else out

    def dropout_rects(self, height: int, width: int) -> torch.Tensor:
        """The dropout rectangles the next call draws, ``(N, regions, 4)`` int32
        ``[row0, col0, row1, col1)`` (all zero = inactive). For tests and figures."""
        c = self.cfg
        n, regions = self.num_envs, max(1, c.dropout_regions)
        rects = torch.zeros((n, regions, 4), dtype=torch.int32, device=self.device)
        hmin = max(1, round(c.dropout_min_frac * height))
        hmax = min(height, max(hmin, round(c.dropout_max_frac * height)))
        wmin = max(1, round(c.dropout_min_frac * width))
        wmax = min(width, max(wmin, round(c.dropout_max_frac * width)))
        rects_wp = wp.from_torch(rects, dtype=wp.vec4i)
        seed_wp = wp.from_torch(self.env_seed, dtype=wp.int32)
        cnt_wp = wp.from_torch(self.counter, dtype=wp.int32)
        launch_frames(
            _dropout_rect_kernel, n, regions,
            lambda a: [seed_wp, cnt_wp, a, regions, float(c.dropout_prob), height, width,
                       hmin, hmax, wmin, wmax, rects_wp],
            self.device, None, 1,
        )  # fmt: skip
        return rects
