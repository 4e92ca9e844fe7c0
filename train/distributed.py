"""Multi-process training through torchrun: process-group setup, the DDP wrapper and the
few collectives the loop needs.

torchrun sets RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT; without them the
run is a single process and every helper here is a no-op. The backend is NCCL for CUDA and
gloo for CPU, so the same code trains on one laptop core or many GPUs on many nodes:

    torchrun --nproc_per_node 2 -m fhtp.train.cli ...                    # one node, CPU (gloo)
    torchrun --nnodes 2 --nproc_per_node 8 --rdzv_endpoint HOST:29500 \\
             -m fhtp.train.cli ... --device cuda                         # two nodes of 8 GPUs
"""
from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def launched_by_torchrun() -> bool:
    return "RANK" in os.environ and "WORLD_SIZE" in os.environ


def init_distributed(device: str = "cpu") -> DistContext:
    """Join the torchrun process group (if launched by torchrun) and pick this rank's device."""
    if device not in ("cpu", "cuda"):
        raise ValueError(f"device {device!r}: must be cpu or cuda")
    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda: no CUDA device is available on this machine")
    if not launched_by_torchrun():
        return DistContext(device=torch.device("cuda" if device == "cuda" else "cpu"))
    rank, world_size = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
    local_rank = int(os.environ.get("LOCAL_RANK", 0))
    if device == "cuda":
        torch.cuda.set_device(local_rank)
        target = torch.device("cuda", local_rank)
    else:
        target = torch.device("cpu")
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device == "cuda" else "gloo", rank=rank, world_size=world_size)
    return DistContext(rank=rank, world_size=world_size, local_rank=local_rank, device=target)


def shutdown(ctx: DistContext) -> None:
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(model: torch.nn.Module, ctx: DistContext) -> torch.nn.Module:
    """DistributedDataParallel around the model when there are several ranks."""
    if not ctx.enabled:
        return model
    from torch.nn.parallel import DistributedDataParallel

    ids = [ctx.device.index] if ctx.device.type == "cuda" else None
    # Without find_unused_parameters: every trainable parameter gets a gradient at every step of
    # both stages, for each preset and ablation setting (tests/test_train_gradients.py), and
    # fhtp.train.loop stops a run at the first step of a stage that leaves one without, naming it
    # (DDP would stop it a step later, giving parameter indices unless TORCH_DISTRIBUTED_DEBUG is
    # set). The flag's price was one more walk of the autograd graph per step (README, Results,
    # two processes).
    # Depthwise and 1x1 convolutions produce gradients whose strides differ from DDP's
    # buckets; that costs a copy, nothing else, so the per-step warning is silenced.
    warnings.filterwarnings("ignore", message="Grad strides do not match bucket view strides")
    return DistributedDataParallel(model, device_ids=ids, find_unused_parameters=False)


def sync_batchnorm(*modules: torch.nn.Module | None) -> tuple[int, str]:
    """Make every BatchNorm2d in modules (the model, a training-only head) normalise over all
    ranks' batches (fhtp.train.synced_batchnorm), in place, before DDP wraps the model. Every
    rank calls it at the same point. Returns how many layers that is and the all-reduce they
    use: shared memory when every rank is on this machine (fhtp.train.shared_memory_reduce),
    else the process group's."""
    from .shared_memory_reduce import SharedMemorySum
    from .synced_batchnorm import convert_to_synced_batchnorm, count_synced

    reducer = SharedMemorySum.create()
    present = [m for m in modules if m is not None]
    for module in present:
        convert_to_synced_batchnorm(module, reducer)
    return sum(count_synced(m) for m in present), "shared memory" if reducer else "the process group's all-reduce"


def unwrap_model(model: torch.nn.Module) -> torch.nn.Module:
    return getattr(model, "module", model)


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        dist.barrier()


def all_reduce_mean(values: dict[str, float], ctx: DistContext) -> dict[str, float]:
    """Average scalar values over ranks (the epoch's running losses)."""
    if not ctx.enabled or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=_comm_device(ctx))
    dist.all_reduce(t)
    return {k: float(v) / ctx.world_size for k, v in zip(keys, t.tolist())}


def average_gradients_and_check_finite(module: torch.nn.Module | None, finite: bool) -> bool:
    """Average module's gradients over the ranks of an initialised process group (a training-only
    module that DistributedDataParallel does not wrap; None: no gradients; a parameter without a
    gradient on some ranks counts as zero there, as under DistributedDataParallel, and one
    without a gradient on any rank keeps None) and learn whether every
    rank says `finite` (its loss at this step), in one all-reduce: each of the ranks calls this
    after the same backward, so a rank whose loss is not finite does not leave the others waiting
    in the next collective until gloo's timeout. One process: `finite`, nothing sent."""
    if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
        return finite
    # Every trainable parameter has its place in the flat tensor on every rank, with a zero
    # gradient where this rank has none, and a count of the ranks that have one: the ranks
    # agree on the tensor's length even when a parameter was outside one rank's loss.
    params = [p for p in module.parameters() if p.requires_grad] if module is not None else []
    like = next((p.grad for p in params if p.grad is not None), params[0] if params else None)
    if like is None:
        like = torch.empty(0, device="cuda" if dist.get_backend() == "nccl" else "cpu")
    grads = [p.grad.reshape(-1) if p.grad is not None else torch.zeros(p.numel(), dtype=like.dtype, device=like.device)
             for p in params]
    present = [1.0 if p.grad is not None else 0.0 for p in params]
    flags = torch.tensor(present + [0.0 if finite else 1.0], dtype=like.dtype, device=like.device)
    flat = torch.cat(grads + [flags])  # the flags apart: a NaN gradient leaves them counts
    dist.all_reduce(flat)
    everywhere = float(flat[-1]) == 0.0
    counts = flat[flat.numel() - len(params) - 1:-1].tolist()
    offset, world = 0, dist.get_world_size()
    for p, count in zip(params, counts):
        piece = flat[offset:offset + p.numel()].view_as(p)
        offset += p.numel()
        if count == 0:  # no rank has a gradient: it stays None, and the optimizer leaves it alone
            continue
        if p.grad is None:
            p.grad = piece.div(world)
        else:
            p.grad.copy_(piece).div_(world)
    return everywhere


def gather_json(obj, ctx: DistContext) -> list:
    """Every rank's JSON-able obj, in rank order, on every rank (as UTF-8 bytes, never pickled)."""
    if not ctx.enabled:
        return [obj]
    data = torch.tensor(list(json.dumps(obj).encode("utf-8")), dtype=torch.uint8, device=_comm_device(ctx))
    size = torch.tensor([data.numel()], dtype=torch.int64, device=data.device)
    sizes = [torch.zeros_like(size) for _ in range(ctx.world_size)]
    dist.all_gather(sizes, size)
    longest = int(max(s.item() for s in sizes))
    padded = torch.zeros(longest, dtype=torch.uint8, device=data.device)
    padded[: data.numel()] = data
    chunks = [torch.zeros_like(padded) for _ in range(ctx.world_size)]
    dist.all_gather(chunks, padded)
    return [json.loads(bytes(c[: int(s.item())].cpu().tolist()).decode("utf-8")) for c, s in zip(chunks, sizes)]


def broadcast_json(obj, ctx: DistContext):
    """Rank 0's JSON-able obj on every rank."""
    return gather_json(obj if ctx.is_main else None, ctx)[0]


def sync_buffers(model: torch.nn.Module, ctx: DistContext) -> None:
    """Copy rank 0's buffers (BatchNorm running statistics) to every rank.

    DDP broadcasts buffers at the start of each forward, so after the last step of an epoch
    each rank holds statistics updated by its own batch; this makes the replicas identical.
    """
    if not ctx.enabled:
        return
    for buf in unwrap_model(model).buffers():
        dist.broadcast(buf.data, src=0)


def weights_digest(model: torch.nn.Module) -> str:
    """SHA-256 over every parameter and buffer, in state-dict order: equal iff bit-identical."""
    h = hashlib.sha256()
    for name, value in unwrap_model(model).state_dict().items():
        h.update(name.encode())
        h.update(value.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _comm_device(ctx: DistContext) -> torch.device:
    # NCCL moves only CUDA tensors; gloo only CPU ones.
    return ctx.device if ctx.device.type == "cuda" else torch.device("cpu")
