"""This process's place in a ``torchrun`` launch, and the device it trains on."""

import dataclasses
import os

import torch
import torch.distributed as dist

from .recipe import TrainError


@dataclasses.dataclass
class Distributed:
    """This process's place in a ``torchrun`` launch (rank 0 of 1 without one)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    local_world_size: int = 1  # the processes of this launch on this machine

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls) -> "Distributed":
        """Reads ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK`` and ``LOCAL_WORLD_SIZE`` (set by ``torchrun``)."""
        try:
            world_size = int(os.environ.get("WORLD_SIZE", 1))
            return cls(int(os.environ.get("RANK", 0)), world_size, int(os.environ.get("LOCAL_RANK", 0)),
                       int(os.environ.get("LOCAL_WORLD_SIZE", world_size)))
        except ValueError as error:
            raise TrainError(f"bad torchrun environment (RANK, WORLD_SIZE, LOCAL_RANK, LOCAL_WORLD_SIZE): "
                             f"{error}") from None

    def all_reduce(self, values: torch.Tensor, op=dist.ReduceOp.SUM) -> torch.Tensor:
        """``values`` reduced over the processes, in place (unchanged without a launch)."""
        if self.enabled:
            dist.all_reduce(values, op=op)
        return values


def select_device(requested: str, ddp: Distributed) -> torch.device:
    """``--device``: ``auto``, ``cpu``, ``cuda`` (under torchrun: GPU ``LOCAL_RANK``) or ``cuda:N``."""
    if requested == "auto":
        requested = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(requested)
    except RuntimeError:
        raise TrainError(f"--device must be auto, cpu, cuda or cuda:N, got {requested!r}") from None
    if device.type == "cpu":
        return torch.device("cpu")
    if device.type != "cuda":
        raise TrainError(f"--device must be auto, cpu, cuda or cuda:N, got {requested!r}")
    if not torch.cuda.is_available():
        raise TrainError(f"--device {requested}: no CUDA GPU is available")
    if ddp.enabled and device.index is not None:
        raise TrainError(f"--device {requested}: under torchrun each process takes GPU LOCAL_RANK; pass --device cuda")
    index = ddp.local_rank if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise TrainError(f"--device {requested}: GPU {index} asked for, {torch.cuda.device_count()} present")
    torch.cuda.set_device(index)
    return torch.device("cuda", index)
