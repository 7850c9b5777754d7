"""torchrun detection: process group, device and rank for single-process or DDP training."""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = ["DistContext", "setup_distributed"]


@dataclass(frozen=True)
class DistContext:
    """Where this process trains: rank, world size, its device, and whether DDP is on."""

    rank: int
    world_size: int
    device: torch.device
    enabled: bool

    @property
    def is_main(self) -> bool:
        """True on the process that writes checkpoints and shows progress."""
        return self.rank == 0

    def barrier(self) -> None:
        """Wait for all ranks (no-op without DDP)."""
        if self.enabled:
            dist.barrier()


def check_device(device) -> torch.device:
    """A torch device named by ``device`` ("cpu", "cuda", "cuda:1", a torch.device) that this machine has, or
    ValueError naming ``device``."""
    try:
        dev = device if isinstance(device, torch.device) else torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ValueError(f"device must name a torch device such as 'cpu', 'cuda' or 'cuda:0', got {device!r}") \
            from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {device!r} requested but CUDA is not available on this machine (or this "
                             f"torch build); use device='cpu'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ValueError(f"device {device!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type != "cpu":
        if dev.type == "mps" and getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return dev
        raise ValueError(f"device {device!r} is not available here; use 'cpu' or 'cuda'")
    return dev


def _resolve_device(device, local_rank: int) -> torch.device:
    if device is not None:
        return check_device(device)
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank % max(1, torch.cuda.device_count()))
    return torch.device("cpu")


def setup_distributed(device=None) -> DistContext:
    """Detect torchrun (WORLD_SIZE, LOCAL_RANK) or an existing process group -> DistContext.

    Under torchrun with WORLD_SIZE > 1 this initialises the process group (NCCL on CUDA, gloo
    on CPU) once; without it, training is single-process on ``device`` (default: CUDA if present).
    """
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if dist.is_available() and not dist.is_initialized() and world > 1:
        dev = _resolve_device(device, local_rank)
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
    if dist.is_available() and dist.is_initialized():
        dev = _resolve_device(device, local_rank)
        if dev.type == "cuda":
            torch.cuda.set_device(dev)
        return DistContext(dist.get_rank(), dist.get_world_size(), dev, True)
    return DistContext(0, 1, _resolve_device(device, local_rank), False)
