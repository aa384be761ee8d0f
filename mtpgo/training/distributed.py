"""Process-group helpers for ``torchrun`` training (DDP, gloo backend on CPU).

A plain ``mtpgo train`` is a world of one process; under ``torchrun`` (``python -m
torch.distributed.run --nproc_per_node K -m mtpgo.cli train ...``) the environment variables
``WORLD_SIZE``, ``RANK``, ``MASTER_ADDR``/``MASTER_PORT`` set up a gloo process group. Rank 0 validates,
writes checkpoints and logs; the stop decisions it makes are broadcast so that every rank leaves the
loop at the same step.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

__all__ = ["World", "setup_world"]

_RELEASE_PAUSE_S = 0.2  # s the GIL is left free before the process group is destroyed


@dataclass(frozen=True)
class World:
    """The process group seen by one process."""

    rank: int
    size: int

    @property
    def main(self) -> bool:
        """Whether this is rank 0 (the one that validates and writes)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """Whether more than one process trains."""
        return self.size > 1

    def broadcast_flag(self, flag: bool) -> bool:
        """Rank 0's ``flag`` on every rank."""
        if not self.distributed:
            return flag
        t = torch.tensor([1 if flag else 0], dtype=torch.int64)
        dist.broadcast(t, src=0)
        return bool(t.item())

    def broadcast_int(self, value: int) -> int:
        """Rank 0's ``value`` on every rank."""
        if not self.distributed:
            return value
        t = torch.tensor([value], dtype=torch.int64)
        dist.broadcast(t, src=0)
        return int(t.item())

    def gather(self, obj: Any) -> list[Any]:
        """Every rank's ``obj`` (in rank order), on every rank."""
        if not self.distributed:
            return [obj]
        out: list[Any] = [None] * self.size
        dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        """Wait for every rank."""
        if self.distributed:
            dist.barrier()

    def close(self) -> None:
        """Wait for every rank, then destroy the process group (if this module created one).

        Gloo's worker threads release a finished collective's tensors after the caller has seen it
        finish, and that takes the GIL; destroying the group joins those threads while holding the
        GIL. The pause (the GIL released) lets them finish first: without it a rank could hang in
        ``~ProcessGroupGloo`` for good (seen as a torchrun test that hung in 1 of ~8 runs).
        """
        if self.distributed and dist.is_initialized():
            dist.barrier()
            time.sleep(_RELEASE_PAUSE_S)
            dist.destroy_process_group()


def setup_world() -> World:
    """Join the ``torchrun`` process group if ``WORLD_SIZE`` > 1 (gloo backend), else a world of one."""
    size = int(os.environ.get("WORLD_SIZE", "1"))
    if size <= 1:
        return World(0, 1)
    if not dist.is_initialized():
        dist.init_process_group(backend="gloo")
    return World(dist.get_rank(), dist.get_world_size())
