"""Process-group set-up and a step-indexed sampler that makes DDP runs equal single-process ones.

Under ``torchrun`` the environment carries RANK / WORLD_SIZE / LOCAL_RANK; we use gloo on CPU
and NCCL on CUDA. Without it everything degrades to a single process (rank 0 of 1).
"""

from __future__ import annotations

import atexit
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist

from hoflow.utils.device import resolve_device


@dataclass
class DistInfo:
    """This process's rank, world size and device."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        """True on rank 0 (the rank that logs and writes)."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        """True when running with more than one process."""
        return self.world_size > 1


def setup_distributed(device: str | None = "auto") -> DistInfo:
    """Initialise the default process group if launched by torchrun, else return rank 0 of 1."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo(device=resolve_device(device))
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", "0"))
    dev = resolve_device(device)
    if dev.type == "cuda":
        dev = torch.device("cuda", local)
        torch.cuda.set_device(dev)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if dev.type == "cuda" else "gloo")
        # A process that exits with the group alive can die in C++ ("terminate called without
        # an active exception", SIGABRT) while gloo's threads are torn down: destroy it first.
        atexit.register(teardown_distributed)
    return DistInfo(rank=rank, world_size=world, local_rank=local, device=dev)


def teardown_distributed() -> None:
    """Destroy the default process group if one was created (idempotent; also run at exit)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier(info: DistInfo) -> None:
    """Wait for every rank (no-op in a single process): ranks then leave a run together."""
    if info.enabled and dist.is_initialized():
        dist.barrier()


class GlobalBatchSampler:
    """Indices for training step ``s`` as a pure function of (seed, s): resumable exactly.

    Each epoch is a seeded permutation of ``range(n)``; the global batch of step ``s`` is the
    next ``global_batch`` entries of the epoch stream (wrapping into the next epoch). Rank ``r``
    of ``W`` takes the entries ``r, r+W, r+2W, ...`` of that global batch, so the union over
    ranks of one step is exactly the batch a single process with the same global batch sees —
    and DDP's gradient averaging (equal per-rank batches) reproduces its mean loss.
    """

    def __init__(self, n: int, global_batch: int, rank: int = 0, world_size: int = 1,
                 seed: int = 0):
        if global_batch % world_size:
            raise ValueError(f"global batch {global_batch} must be divisible by world size "
                             f"{world_size}")
        if n <= 0:
            raise ValueError("empty dataset")
        self.n, self.global_batch, self.rank, self.world = n, global_batch, rank, world_size
        self.seed = seed
        self._perm_cache: dict[int, np.ndarray] = {}

    def _perm(self, epoch: int) -> np.ndarray:
        if epoch not in self._perm_cache:
            if len(self._perm_cache) > 4:
                self._perm_cache.clear()
            rng = np.random.default_rng([self.seed, epoch])
            self._perm_cache[epoch] = rng.permutation(self.n)
        return self._perm_cache[epoch]

    def global_indices(self, step: int) -> np.ndarray:
        """All ranks' indices of ``step`` (the single-process batch)."""
        start = step * self.global_batch
        out = []
        while len(out) < self.global_batch:
            epoch, off = divmod(start + len(out), self.n)
            take = min(self.global_batch - len(out), self.n - off)
            out.extend(self._perm(epoch)[off:off + take].tolist())
        return np.asarray(out, dtype=np.int64)

    def indices(self, step: int) -> np.ndarray:
        """This rank's indices for ``step`` (``global_batch // world_size`` of them)."""
        return self.global_indices(step)[self.rank::self.world]

    def epoch_of(self, step: int) -> float:
        """Fractional epoch reached after ``step`` steps."""
        return step * self.global_batch / self.n
