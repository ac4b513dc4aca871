"""Pure-torch depth noise, draw for draw the same as the Warp kernels of
:mod:`guide.sensors.noise` (no Warp needed).

The Warp version hashes ``(env seed, frame counter, row / region)`` with Warp's PCG
(``rand_init``, ``randi``, ``randf``); this module reimplements that hash on int64 tensors
(uint32 arithmetic masked to 32 bits), so for the same seeds and counters it draws the same
Gaussian table indices, dropout rectangles and quantization, pixel for pixel, for any N and on
any device. It subclasses nothing from the Warp module, so importing it imports no Warp.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
import torch

from guide.config.sensors import DepthNoiseConfig
from guide.sensors.noise_tables import STAGES, env_seeds, gaussian_table

_M32 = 0xFFFFFFFF


def pcg(state: torch.Tensor) -> torch.Tensor:
    """Warp's ``rand_pcg`` on uint32 values held in int64 tensors."""
    b = (state * 747796405 + 2891336453) & _M32
    c = (((b >> ((b >> 28) + 4)) ^ b) * 277803737) & _M32
    return (c >> 22) ^ c


def rand_init(seed: torch.Tensor, offset: torch.Tensor | int) -> torch.Tensor:
    """Warp's ``rand_init(seed, offset)``: a generator state from a seed and an offset."""
    off = torch.as_tensor(offset, dtype=torch.int64, device=seed.device) & _M32
    return pcg(((seed & _M32) + pcg(off)) & _M32)


def _frame_key(seed: torch.Tensor, counter: torch.Tensor) -> torch.Tensor:
    return pcg(rand_init(seed, counter))  # the value of randi(st), as uint32


class TorchDepthNoise:
    """The :class:`guide.sensors.noise.DepthNoise` interface and draws, in torch.

    Args: as ``DepthNoise`` (``num_threads`` is accepted and ignored).
    """

    backend = "torch"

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
        del num_threads
        self.cfg = cfg
        self.num_envs = int(num_envs)
        self.seed = int(seed)
        self.device = torch.device(device)
        self.far = float(far)
        self.env_seed = torch.as_tensor(env_seeds(self.seed, self.num_envs), device=self.device)
        self.counter = torch.zeros(self.num_envs, dtype=torch.int32, device=self.device)
        self._table = torch.as_tensor(gaussian_table(), device=self.device)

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

    def _keys(self) -> torch.Tensor:
        return _frame_key(self.env_seed.long(), self.counter.long())  # (N,)

    def dropout_rects(self, height: int, width: int) -> torch.Tensor:
        """``(N, regions, 4)`` int32 ``[row0, col0, row1, col1)`` of the next call."""
        c = self.cfg
        regions = max(1, c.dropout_regions)
        hmin = max(1, round(c.dropout_min_frac * height))
        hmax = min(height, max(hmin, round(c.dropout_max_frac * height)))
        wmin = max(1, round(c.dropout_min_frac * width))
        wmax = min(width, max(wmin, round(c.dropout_max_frac * width)))
        r = torch.arange(regions, device=self.device)
        st = rand_init(self._keys()[:, None], -1 - r[None])  # (N, R)
        draws = []
        for _ in range(5):
            st = pcg(st)
            draws.append(st)
        active = (draws[0] >> 8).float() * (1.0 / 16777216.0) < c.dropout_prob
        h = draws[1] % (hmax + 1 - hmin) + hmin
        w = draws[2] % (wmax + 1 - wmin) + wmin
        y0 = draws[3] % (height - h + 1)
        x0 = draws[4] % (width - w + 1)
        rects = torch.stack([y0, x0, y0 + h, x0 + w], -1)
        return torch.where(active[..., None], rects, torch.zeros_like(rects)).to(torch.int32)

    def apply(
        self,
        depth: Any,
        stages: Iterable[str] | None = None,
        advance: bool = True,
        far: float | None = None,
        clip: tuple[float, float] | None = None,
    ) -> Any:
        """Noisy copy of ``depth``; the arguments as ``DepthNoise.apply``."""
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
        d = x.to(device=self.device, dtype=torch.float32)
        if clip is not None:
            d = torch.where(d > 0, d, torch.full_like(d, far_m))
        if do_g:
            d = d + torch.where(d < far_m, c.sigma * self._gauss(n, h, w), torch.zeros_like(d))
        if do_q:
            d = torch.floor(d * (1.0 / c.quant_step) + 0.5) * c.quant_step
        if clip is not None:
            d = d.clamp(float(clip[0]), float(clip[1]))
        if do_d:
            dropped = torch.full((), far_m, device=self.device)  # no host-to-device copy
            if do_q:
                dropped = torch.floor(dropped * (1.0 / c.quant_step) + 0.5) * c.quant_step
            if clip is not None:
                dropped = dropped.clamp(float(clip[0]), float(clip[1]))
            rects = self.dropout_rects(h, w).long()  # (N, R, 4)
            rows = torch.arange(h, device=self.device).view(1, 1, h, 1)
            cols = torch.arange(w, device=self.device).view(1, 1, 1, w)
            q = rects[..., None, None]
            inside = (rows >= q[:, :, 0]) & (rows < q[:, :, 2]) & (cols >= q[:, :, 1])
            inside = (inside & (cols < q[:, :, 3])).any(1)
            d = torch.where(inside, dropped, d)
        if advance:
            self.counter += 1
        return d.cpu().numpy() if is_np else d

    def _gauss(self, n: int, h: int, w: int) -> torch.Tensor:
        """``(N, H, W)`` standard-normal draws: one 32-bit hash per two pixels of a row."""
        rows = torch.arange(h, device=self.device)
        st = rand_init(self._keys()[:, None], rows[None])  # (N, H) the row's generator
        pairs = (w + 1) // 2
        hashes = []
        for _ in range(pairs):
            st = pcg(st)
            hashes.append(st)
        bits = torch.stack(hashes, -1)  # (N, H, pairs)
        idx = torch.stack([bits & 65535, (bits >> 16) & 65535], -1).flatten(-2)[..., :w]
        return self._table[idx]
