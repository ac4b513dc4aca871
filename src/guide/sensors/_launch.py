"""Launch a per-pixel Warp kernel over N frames, split across CPU threads."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch
import warp as wp


def launch_frames(
    kernel: Any,
    n: int,
    npix: int,
    args: Callable[[int], list[Any]],
    device: torch.device,
    pool: ThreadPoolExecutor | None,
    threads: int,
) -> None:
    """Launch ``kernel`` with ``dim = frames * npix`` for frames ``[a, b)`` of ``n``.

    ``args(a)`` builds the kernel inputs for a chunk starting at frame ``a`` (the kernel adds
    ``a`` to its frame index). On CPU the frames are split into ``threads`` chunks run
    concurrently (a Warp CPU launch releases the GIL); on CUDA one launch on torch's current
    stream.
    """
    if n == 0:
        return
    if device.type == "cuda":
        stream = wp.stream_from_torch(device)
        wp.launch(kernel, dim=n * npix, inputs=args(0), device=f"cuda:{device.index or 0}",
                  stream=stream)  # fmt: skip
        return
    chunks = max(1, min(threads, n))
    bounds = [round(i * n / chunks) for i in range(chunks + 1)]

    def run(i: int) -> None:
        a, b = bounds[i], bounds[i + 1]
        if b > a:
            wp.launch(kernel, dim=(b - a) * npix, inputs=args(a), device="cpu")

    if chunks == 1 or pool is None:
        for i in range(chunks):
            run(i)
        return
    futures = [pool.submit(run, i) for i in range(1, chunks)]
    run(0)
    for f in futures:
        f.result()
