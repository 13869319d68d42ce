"""Where a training process stands in a (possibly distributed) run: its rank, world size and
device, and the torch.distributed process group it starts and ends under torchrun."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Distributed:
    """This process's place in the run: `rank` of `world` processes, training on `device`;
    started: whether this call started the process group (and so must end it)."""

    rank: int
    world: int
    device: torch.device
    started: bool

    @property
    def writes(self) -> bool:
        """Whether this process writes the run directory (rank 0 alone does)."""
        return self.rank == 0


def start_distributed() -> Distributed:
    """This process's rank and device; under torchrun (WORLD_SIZE > 1) the process group is
    started here unless the caller already did."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    started = world > 1 and not dist.is_initialized()
    if started:
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    rank = dist.get_rank() if world > 1 else 0
    if torch.cuda.is_available():
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return Distributed(rank, world, torch.device("cuda", local), started)
    return Distributed(rank, world, torch.device("cpu"), started)


def end_distributed(place: Distributed) -> None:
    """End the process group this call started."""
    if place.started:
        dist.barrier()  # rank 0 may still be writing predictions
        dist.destroy_process_group()
