"""Data-parallel training with torch.distributed, when a trainer is started by torchrun
(sdv-train-policy and sdv-train-segmenter; here, below both, so either may use it).

torchrun sets RANK / WORLD_SIZE / LOCAL_RANK / MASTER_ADDR / MASTER_PORT; without them
(a plain `sdv-train-policy` or `sdv-train-segmenter`) everything here is a no-op and the trainer runs as one
process, as before. With them, each rank draws its own share of every global batch
(`--batch` stays the global batch, so the schedule, the learning rate and the number of
steps are those of one process), DistributedDataParallel averages the gradients, and
rank 0 alone validates, prints and writes checkpoints while the others wait for it.
Backend: gloo on CPU, NCCL when CUDA is there.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    backend: str | None = None

    @classmethod
    def from_env(cls) -> Dist:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        return cls(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")))

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def main(self) -> bool:
        return self.rank == 0

    def init(self) -> None:
        if not self.enabled:
            return
        import torch.distributed as dist

        self.backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(self.backend, rank=self.rank, world_size=self.world)

    def wrap(self, model: torch.nn.Module) -> torch.nn.Module:
        """The module the training step calls (DDP-wrapped when distributed)."""
        if not self.enabled:
            return model
        from torch.nn.parallel import DistributedDataParallel

        return DistributedDataParallel(model)

    def barrier(self) -> None:
        if self.enabled:
            import torch.distributed as dist

            dist.barrier()

    def any(self, flag: bool) -> bool:
        """True on every rank when it is true on one (a wall-time budget ran out)."""
        if not self.enabled:
            return bool(flag)
        import torch.distributed as dist

        t = torch.tensor([1.0 if flag else 0.0])
        dist.all_reduce(t, op=dist.ReduceOp.MAX)
        return bool(t.item() > 0)

    def close(self) -> None:
        if self.enabled:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()

    def share(self, batch_size: int) -> slice:
        """This rank's part of a global batch of batch_size (which the world divides)."""
        per = batch_size // self.world
        return slice(self.rank * per, (self.rank + 1) * per)
