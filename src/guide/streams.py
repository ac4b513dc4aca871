"""Counter-based random streams: per-episode keys of the fixed-episode mode (benchmarks).

A benchmark must be a function of ``(policy, setting, seed, episodes, layouts)`` only: not of
how many env slots play the episodes, which slot plays which, or in what order episodes end.
So in fixed-episode mode every random quantity of an episode comes from a key of ``(run seed,
episode index, channel)``, made when the episode starts: counter-based (a 32-bit integer hash
on int64 tensors, :func:`mix32`), batched (no per-env Python loop, no generator state), and the
same whichever slot starts it. The streams that walk on within an episode (the locomotion's
sub-step noise, the depth noise's frame counter, the policy's action noise) restart from these
keys at step 0. Curriculum training keeps the env's seeded generator and per-slot streams
(its fast path; it is deterministic per seed, not per episode).

Channels (:data:`CHANNELS`): ``command`` (the command filter's ``a_max`` / ``da_max``),
``locomotion`` (the backend's per-episode randomization and tracking / sensor noise),
``depth`` (the depth noise seed), ``action`` (a stochastic policy's action noise).
"""

from __future__ import annotations

import torch

_M32 = 0xFFFFFFFF
_GOLDEN = 0x9E3779B1

#: Stream channels, each an independent key per episode.
CHANNELS: tuple[str, ...] = ("command", "locomotion", "depth", "action")


def mix32(x: torch.Tensor) -> torch.Tensor:
    """32-bit integer hash (Wellons' ``lowbias32``) on int64 tensors holding [0, 2^32)."""
    x = ((x >> 16) ^ x) * 0x45D9F3B & _M32
    x = ((x >> 16) ^ x) * 0x45D9F3B & _M32
    return (x >> 16) ^ x


def seed_key(seed: int) -> int:
    """A 32-bit key of a run seed in [0, 2^64) (both halves of the seed count)."""
    lo = torch.tensor([int(seed) & _M32])
    hi = torch.tensor([(int(seed) >> 32) & _M32])
    return int(mix32(lo ^ mix32(hi ^ 0x2545F491)).item())


def episode_keys(key: int, episode: torch.Tensor, channel: str) -> torch.Tensor:
    """``(M,)`` int64 keys in [0, 2^32) of the episodes ``episode (M,)`` (indices; -1, an idle
    env, gets a key too) on ``channel`` for the run key ``key`` (:func:`seed_key`)."""
    if channel not in CHANNELS:
        raise ValueError(f"unknown stream channel {channel!r}; valid: {CHANNELS}")
    ch = (CHANNELS.index(channel) + 1) * 0x27D4EB2F & _M32
    e = mix32(episode.to(torch.int64) * _GOLDEN & _M32 ^ (int(key) & _M32))
    return mix32(e ^ ch)


def backend_keys(keys, m: int, backend_key: int, device=None) -> torch.Tensor:
    """A caller's episode keys ``(m,)`` (int64 in [0, 2^32)) for ``m`` resetting envs, mixed
    with a backend's own key (its seed's :func:`mix32`), so two backends seeded apart draw
    apart. Raises ``ValueError`` for another shape."""
    key = torch.as_tensor(keys, device=device).to(torch.int64).reshape(-1)
    if key.shape != (m,):
        raise ValueError(f"episode_keys must be ({m},), got {tuple(key.shape)}")
    return mix32((key & _M32) ^ (int(backend_key) & _M32))


def uniforms(keys: torch.Tensor, count: int, counter: torch.Tensor | None = None) -> torch.Tensor:
    """``(M, count)`` float32 uniforms in [0, 1) (24-bit grid, exact in float32) of the keys
    ``(M,)``, optionally at a per-key step ``counter (M,)`` (int): pure functions of both."""
    k = keys.to(torch.int64)
    if counter is not None:
        k = mix32(k ^ (counter.to(torch.int64) * 0x165667B1 & _M32))
    j = torch.arange(count, device=keys.device, dtype=torch.int64)
    h = mix32(k[:, None] ^ mix32(j * _GOLDEN & _M32 ^ 0x5BD1E995))
    return (h >> 8).to(torch.float32) * (1.0 / 16777216.0)


def normals(keys: torch.Tensor, count: int, counter: torch.Tensor | None = None) -> torch.Tensor:
    """``(M, count)`` float32 standard-normal draws (the quantile of :func:`uniforms` at the
    cell centre, so never infinite; tails to about +-5.3 sigma)."""
    u = uniforms(keys, count, counter) + 0.5 / 16777216.0
    # the top cell's centre rounds to 1.0 in float32 (ndtri: inf); keep it one ulp below
    return torch.special.ndtri(u.clamp(max=1.0 - 2.0**-24))
