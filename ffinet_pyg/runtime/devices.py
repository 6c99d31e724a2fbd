"""Which device a command runs on, and its place in a torchrun job."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Optional

import torch
import torch.distributed as dist

from ..errors import UserError


def pick_device(name: Optional[str] = None, local_rank: int = 0) -> torch.device:
    """``name`` if given, else CUDA when present (this process's GPU under torchrun), else CPU.
    A device that does not exist here is a :class:`UserError` (before any file is read)."""
    if name:
        try:
            device = torch.device(name)
        except (RuntimeError, ValueError):
            raise UserError(f"--device {name!r} is not a device name (cpu, cuda, cuda:1, mps, ...)") from None
        if device.type == "cuda":
            if not torch.cuda.is_available():
                why = "torch was built without CUDA" if torch.version.cuda is None else "no CUDA GPU is visible"
                raise UserError(f"--device {name}: CUDA is not available on this machine ({why}; torch "
                                f"{torch.__version__})")
            if device.index is not None and device.index >= torch.cuda.device_count():
                raise UserError(f"--device {name}: this machine has {torch.cuda.device_count()} CUDA device(s)")
        elif device.type == "mps" and not torch.backends.mps.is_available():
            raise UserError(f"--device {name}: MPS is not available on this machine")
        elif device.type not in ("cpu", "cuda", "mps"):
            raise UserError(f"--device {name}: only cpu, cuda and mps are supported")
        return device
    if torch.cuda.is_available():
        return torch.device("cuda", local_rank % torch.cuda.device_count())
    return torch.device("cpu")


@dataclass
class Distributed:
    """This process's place in a torchrun job (a single process is rank 0 of 1)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        return cls(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))

    def init(self, device: torch.device) -> None:
        if self.enabled and not dist.is_initialized():
            backend = "nccl" if device.type == "cuda" else "gloo"
            if device.type == "cuda":
                torch.cuda.set_device(device)
            dist.init_process_group(backend, rank=self.rank, world_size=self.world_size)

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def all_sum(self, t: torch.Tensor) -> torch.Tensor:
        if self.enabled:
            t = t.clone()
            dist.all_reduce(t)
        return t

    def close(self) -> None:
        if self.enabled and dist.is_initialized():
            dist.destroy_process_group()
