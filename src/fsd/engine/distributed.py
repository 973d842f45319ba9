"""Multi-process training through ``torchrun`` and DistributedDataParallel (no custom launcher).

``torchrun --nproc_per_node=8 -m fsd.cli train waymo`` sets RANK / WORLD_SIZE / LOCAL_RANK / MASTER_ADDR;
:func:`init_distributed` reads them and joins the process group (NCCL on CUDA, gloo on CPU). With one process
nothing is initialised and the same code path runs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the job and the device it computes on."""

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


def pick_device(preference: str = "auto", local_rank: int = 0) -> torch.device:
    """``auto``: this process's CUDA device when there is one, else CPU; otherwise the named device."""
    if preference == "auto":
        return torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    try:
        dev = torch.device(preference)
    except RuntimeError:
        raise ValueError(f"device {preference!r}: not a device (auto, cpu, cuda, cuda:N)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"train.device={preference!r} but CUDA is not available")
    return dev


def init_distributed(device_preference: str = "auto") -> DistInfo:
    """Join the torchrun job described by the environment (or run alone when WORLD_SIZE is unset / 1)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = pick_device(device_preference, local_rank)
    if world > 1 and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(
            backend="nccl" if device.type == "cuda" else "gloo", rank=rank, world_size=world
        )
    return DistInfo(rank=rank, world_size=world, local_rank=local_rank, device=device)


def wrap_model(model: nn.Module, info: DistInfo) -> nn.Module:
    """DDP around ``model`` in a multi-process job (unused parameters allowed: empty groups skip heads).

    On CUDA its BatchNorm layers become SyncBatchNorm first (in place: the same parameters and running
    statistics, so an optimizer built before keeps them), as the release trains (naiveSyncBN1d): with 1-2
    samples per GPU the per-GPU batch statistics of the sparse features are too noisy. CPU (gloo) jobs keep
    BatchNorm (SyncBatchNorm needs CUDA)."""
    if not info.distributed:
        return model
    if info.device.type == "cuda" and any(
        isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules()
    ):
        synced = nn.SyncBatchNorm.convert_sync_batchnorm(model)
        assert synced is model  # the root is not a BatchNorm: its children were replaced in place
    ids = [info.device.index] if info.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=ids, find_unused_parameters=True)


def unwrap_model(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def any_true(flag: bool, info: DistInfo) -> bool:
    """True on every rank when ``flag`` is true on any rank (so all ranks stop together)."""
    if not info.distributed:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=info.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def mean_over_ranks(value: float, info: DistInfo) -> float:
    if not info.distributed:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=info.device)
    dist.all_reduce(t)
    return float(t.item()) / info.world_size


def barrier(info: DistInfo) -> None:
    if info.distributed:
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    if info.distributed and dist.is_initialized():
        dist.destroy_process_group()
