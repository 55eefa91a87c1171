"""Distributed data parallel: process-group set-up from torchrun's environment, and deterministic sharding.

Under ``torchrun`` (``WORLD_SIZE``, ``RANK``, ``LOCAL_RANK`` and ``MASTER_ADDR/PORT`` in the environment,
multi-node by torchrun's own flags) every process joins one group: NCCL when it trains on CUDA, gloo on
the CPU. Without those variables the run is a single process and nothing is initialized.

Batches are drawn from one permutation per epoch (seeded by ``seed`` and the epoch), cut into *global*
batches of ``batch_size``; process ``rank`` takes the slice ``[rank * b, (rank + 1) * b)`` of each, with
``b = batch_size / world_size``. So N processes see exactly the samples one process sees with the same
global batch, and resuming at batch k of an epoch only needs k.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from ..errors import InputError


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto`` -> ``cuda:LOCAL_RANK`` when CUDA is available, else CPU; ``cuda`` -> ``cuda:LOCAL_RANK``."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        name = f"cuda:{local_rank}"
    try:
        device = torch.device(name)
    except RuntimeError:  # torch's own message lists every backend it knows
        raise InputError(f"device {name!r} is not a device: use auto, cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device {name!r} requested but CUDA is not available")
    return device


def init_distributed(device: str = "auto") -> DistContext:
    """Join the process group torchrun describes (if any) and pick this process's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device, local_rank)
    if world > 1 and not dist.is_initialized():
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo", rank=rank, world_size=world)
    return DistContext(rank=rank, world_size=world, local_rank=local_rank, device=dev)


def shutdown() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier(ctx: DistContext) -> None:
    if ctx.distributed:
        dist.barrier()


def all_reduce_sum(x: torch.Tensor, ctx: DistContext) -> torch.Tensor:
    """Sum of ``x`` over all processes (a new tensor; ``x`` itself is not changed)."""
    if not ctx.distributed:
        return x
    y = x.detach().clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y


def broadcast_object(obj, ctx: DistContext):
    """Rank 0's ``obj`` on every process."""
    if not ctx.distributed:
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def wrap_model(model: torch.nn.Module, ctx: DistContext, batchnorm: str = "train") -> torch.nn.Module:
    """Move ``model`` to the context's device, apply the BatchNorm policy and wrap it in DDP when distributed.

    ``batchnorm="sync"`` converts BatchNorm layers to SyncBatchNorm (CUDA only; PyTorch does not sync on CPU).
    """
    model = model.to(ctx.device)
    if batchnorm == "sync" and ctx.distributed:
        if ctx.device.type != "cuda":
            raise InputError("run.batchnorm=sync needs CUDA (SyncBatchNorm does not run on the CPU); use frozen or train")
        model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
    if not ctx.distributed:
        return model
    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(model, device_ids=ids)


def local_batch_size(global_batch: int, ctx: DistContext) -> int:
    if global_batch % ctx.world_size:
        raise InputError(f"optim.batch_size={global_batch} is not divisible by the {ctx.world_size} processes")
    return global_batch // ctx.world_size


def epoch_batches(n_items: int, global_batch: int, epoch: int, seed: int, rank: int = 0, world_size: int = 1,
                  shuffle: bool = True) -> list[list[int]]:
    """This process's index batches for ``epoch``: the rank's slice of every full global batch.

    The last incomplete global batch is dropped so every process runs the same number of steps.
    """
    if shuffle:
        g = torch.Generator().manual_seed(seed * 100_003 + epoch)
        order = torch.randperm(n_items, generator=g).tolist()
    else:
        order = list(range(n_items))
    local = global_batch // world_size
    n_batches = n_items // global_batch
    return [order[b * global_batch + rank * local: b * global_batch + (rank + 1) * local] for b in range(n_batches)]


def shard_indices(n_items: int, ctx: DistContext) -> list[int]:
    """Items ``rank, rank + world, ...``: an evaluation shard (no item twice, none dropped)."""
    return list(range(ctx.rank, n_items, ctx.world_size))
