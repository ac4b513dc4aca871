"""Warp-free pieces of the depth noise shared by its Warp and torch versions: the stage
names, the Gaussian quantile table and the per-env seeds."""

from __future__ import annotations

import numpy as np
import torch

STAGES = ("gaussian", "dropout", "quantize")
"""Noise stages, in the order they run."""

GAUSS_TABLE_BITS = 16


def gaussian_table(bits: int = GAUSS_TABLE_BITS) -> np.ndarray:
    """``(2**bits,)`` float32 standard-normal quantiles ``Phi^-1((k + 0.5) / 2**bits)``,
    rescaled to unit variance: a uniform random index into it is a N(0, 1) draw (tails to
    about +-4.3 sigma at 16 bits)."""
    u = (torch.arange(2**bits, dtype=torch.float64) + 0.5) / 2**bits
    z = torch.special.ndtri(u)
    return (z / z.pow(2).mean().sqrt()).to(torch.float32).numpy()


def env_seeds(seed: int, num_envs: int) -> np.ndarray:
    """Per-env 31-bit seeds ``(num_envs,)`` int32 derived from a run seed (SplitMix64)."""
    mask = (1 << 64) - 1
    z = (np.uint64(seed & mask) + np.arange(1, num_envs + 1, dtype=np.uint64) * np.uint64(
        0x9E3779B97F4A7C15
    ))  # fmt: skip
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(33)).astype(np.int32)


