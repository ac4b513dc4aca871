"""Data-parallel scale-out with ``torch.distributed`` (``torchrun``; gloo on CPU, NCCL on CUDA).

Each rank simulates its own env shard (seed offset by rank) and keeps a full model replica;
the initial weights are broadcast from rank 0, gradients are averaged with one all-reduce per
mini-batch, and the advantage statistics and KL are reduced globally, so every rank takes the
identical optimizer step and the weights stay identical. Only rank 0 writes files.
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import os

import torch
import torch.distributed as dist
from torch import Tensor, nn

__all__ = ["DistContext", "init_distributed"]

log = logging.getLogger(__name__)


@dataclasses.dataclass
class DistContext:
    """Where this process sits in a (possibly one-process) job."""

    rank: int = 0
    """Global rank of this process."""
    world_size: int = 1
    """Number of processes."""
    local_rank: int = 0
    """Rank on this node (selects the GPU)."""
    backend: str = ""
    """``"gloo"`` / ``"nccl"``, empty for a single process."""

    @property
    def enabled(self) -> bool:
        """True when more than one process takes part."""
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """True on rank 0, the only rank that logs and writes checkpoints."""
        return self.rank == 0

    def all_reduce_sum(self, x: Tensor) -> Tensor:
        """Sum of ``x`` over all ranks (a new tensor; ``x`` itself on one process)."""
        if not self.enabled:
            return x
        y = x.clone()
        dist.all_reduce(y, op=dist.ReduceOp.SUM)
        return y

    def all_reduce_mean(self, x: Tensor) -> Tensor:
        """Mean of ``x`` over all ranks."""
        if not self.enabled:
            return x
        return self.all_reduce_sum(x) / self.world_size

    def broadcast_module(self, module: nn.Module) -> None:
        """Copy rank 0's parameters and buffers to every rank (in place)."""
        if not self.enabled:
            return
        with torch.no_grad():
            for t in list(module.parameters()) + list(module.buffers()):
                dist.broadcast(t.data, src=0)

    def barrier(self) -> None:
        """Wait for every rank."""
        if self.enabled:
            dist.barrier()


def init_distributed(device: str) -> tuple[DistContext, torch.device]:
    """Join the torchrun job described by the environment, if any.

    Reads ``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK`` (set by ``torchrun``). A CUDA ``device``
    uses NCCL and the GPU ``cuda:<LOCAL_RANK>``; otherwise gloo on the CPU. Without
    ``WORLD_SIZE`` (> 1) this is a single process and nothing is initialised.

    Returns:
        ``(context, device)`` where ``device`` is the one this rank should use.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    dev = torch.device(device)
    if world <= 1:
        return DistContext(), dev
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    backend = "nccl" if dev.type == "cuda" else "gloo"
    if dev.type == "cuda":
        dev = torch.device("cuda", local)
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        dist.init_process_group(backend, timeout=datetime.timedelta(minutes=30))
    log.info("rank %d/%d joined (%s, %s)", rank, world, backend, dev)
    return DistContext(rank, world, local, backend), dev
