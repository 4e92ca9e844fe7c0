"""A sum over the processes of one machine through shared memory: the all-reduce of
SyncedBatchNorm2d's few hundred bytes per layer and pass, where gloo's costs milliseconds on
this project's 2-core machine (README, the train-throughput section).

Each rank writes its vector into its slot of a shared buffer, then publishes a call counter;
every rank waits until all counters reach the call, then sums the slots in rank order (so every
rank holds the same bits). Two sets of slots alternate between calls: a rank can start call
k + 2, and overwrite call k's slots, only after every other rank has started call k + 1, that
is after it finished reading call k. Waiting yields the core (sched_yield), so a loader worker
can run meanwhile. Stores become visible to the other processes in program order on x86-64
(total store order), which this relies on; elsewhere, and for ranks on several machines, the
process group's own all-reduce is used instead (SharedMemorySum.create says which).
"""
from __future__ import annotations

import mmap
import os
import secrets
import socket
import time

import numpy as np
import torch
import torch.distributed as dist

# Values per rank and call: SyncedBatchNorm2d sends 2 * channels + 1 (the tiny preset's widest
# BatchNorm has 288 channels, ResNet-18's 512).
CAPACITY = 4096
_LINE = 64  # bytes between two ranks' counters (one cache line each)
TIMEOUT_S = 1800.0  # a rank that does not arrive in this long is taken for dead (as gloo's default)


def _buffer_bytes(world_size: int) -> int:
    """The counters (a cache line per rank), then two sets of world_size slots of CAPACITY float64."""
    return world_size * _LINE + 2 * world_size * CAPACITY * 8


class SharedMemorySum:
    """sum(tensor) over the ranks of the default process group, in place, for float64 1-D
    tensors of at most CAPACITY values; longer ones go through dist.all_reduce."""

    def __init__(self, path: str, rank: int, world_size: int):
        self.rank, self.world_size, self.calls = rank, world_size, 0
        with open(path, "r+b") as f:
            self._map = mmap.mmap(f.fileno(), _buffer_bytes(world_size))
        counters = np.frombuffer(self._map, dtype=np.int64, count=world_size * _LINE // 8)
        self._counters = counters[:: _LINE // 8]  # one int64 per rank, a cache line apart
        self._slots = np.frombuffer(self._map, dtype=np.float64, offset=world_size * _LINE,
                                    count=2 * world_size * CAPACITY).reshape(2, world_size, CAPACITY)

    @classmethod
    def create(cls) -> "SharedMemorySum | None":
        """Every rank calls this at the same point. None when the process group is not gloo's
        (CPU tensors), the ranks are not all on this machine, it is not x86-64, or there is no
        shared-memory folder: use dist.all_reduce."""
        from .distributed import DistContext, gather_json

        if dist.get_backend() != "gloo":
            return None
        rank, world_size = dist.get_rank(), dist.get_world_size()
        ctx = DistContext(rank=rank, world_size=world_size)
        folder = "/dev/shm"
        here = {"host": socket.gethostname(), "boot": _boot_id(), "x86": os.uname().machine in ("x86_64", "AMD64"),
                "shm": os.path.isdir(folder) and os.access(folder, os.W_OK)}
        everyone = gather_json(here, ctx)
        if not all(e == everyone[0] and e["x86"] and e["shm"] for e in everyone):
            return None
        path = os.path.join(folder, f"fhtp-batchnorm-{secrets.token_hex(8)}") if rank == 0 else None
        path = gather_json(path, ctx)[0]
        if rank == 0:  # a new file (never one that exists, or a link), readable by this user alone
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
            try:
                os.ftruncate(fd, _buffer_bytes(world_size))  # zeros: every counter at 0
            finally:
                os.close(fd)
        dist.barrier()
        try:
            reducer = cls(path, rank, world_size)
        finally:
            dist.barrier()  # every rank has mapped it: the name can go, the mapping stays
            if rank == 0:
                os.unlink(path)
        return reducer

    def __call__(self, tensor: torch.Tensor) -> torch.Tensor:
        if tensor.numel() > CAPACITY or tensor.dtype != torch.float64 or tensor.device.type != "cpu":
            dist.all_reduce(tensor)
            return tensor
        values = tensor.numpy()
        n = values.size
        call = self.calls
        self.calls += 1
        slots = self._slots[call % 2]
        slots[self.rank, :n] = values
        self._counters[self.rank] = call + 1  # published after the values (program order)
        started = None
        for other in range(self.world_size):
            while self._counters[other] <= call:
                os.sched_yield()
                started = started or time.monotonic()
                if time.monotonic() - started > TIMEOUT_S:
                    raise RuntimeError(f"SharedMemorySum: rank {other} did not reach call {call + 1} "
                                       f"within {TIMEOUT_S:.0f} s")
        values[:] = slots[:, :n].sum(axis=0)  # numpy's pairwise sum over the rank axis, same on every rank
        return tensor


def _boot_id() -> str:
    try:
        with open("/proc/sys/kernel/random/boot_id", encoding="ascii") as f:
            return f.read().strip()
    except OSError:
        return ""
