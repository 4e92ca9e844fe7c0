"""SyncedBatchNorm2d: two gloo processes, each with half a batch, normalise as one process does
over the whole batch (outputs, input and parameter gradients, running statistics), one DDP step
of two processes equals one process's step over the whole batch (through the process group's
all-reduce and through shared memory), the shared-memory sum adds every rank's vectors call after
call, and outside a process group the layer is the BatchNorm2d it replaced."""
from __future__ import annotations

from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import pytest
from timm.layers import BatchNormAct2d
from torch import nn

from fhtp.train.shared_memory_reduce import CAPACITY, SharedMemorySum
from fhtp.train.synced_batchnorm import convert_to_synced_batchnorm, count_synced

BATCH = 6


def _net(seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    net = nn.Sequential(nn.Conv2d(3, 8, 3, padding=1), nn.BatchNorm2d(8), nn.ReLU(),
                        nn.Conv2d(8, 4, 3, padding=1), BatchNormAct2d(4, act_layer=nn.Hardswish))
    with torch.no_grad():  # affine terms away from their 1 / 0 start, so their gradients matter
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.5, 0.5)
    return net


def _batch() -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return torch.randn(BATCH, 3, 10, 12, generator=g) * 2 + 1, torch.randn(BATCH, 4, 10, 12, generator=g)


def _reference() -> dict[str, torch.Tensor]:
    """One process, the whole batch: forward, backward of a mean-squared loss, one SGD step."""
    net = _net()
    x, target = _batch()
    x.requires_grad_(True)
    loss = ((net(x) - target) ** 2).mean()
    loss.backward()
    out = {"y": net(x.detach()).detach(), "x.grad": x.grad}  # second forward: after the first's statistics
    out.update({f"grad.{k}": p.grad.clone() for k, p in net.named_parameters()})
    torch.optim.SGD(net.parameters(), lr=0.5).step()
    out.update({f"after.{k}": v.clone() for k, v in net.state_dict().items()})
    out["bf16"] = _bf16_step(net, x.detach(), target)
    return out


def _bf16_step(net: nn.Module, x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The input gradient of a step under bf16 autocast (bf16 activations into the BatchNorms)."""
    x = x.clone().requires_grad_(True)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = net(x)
    ((y.float() - target) ** 2).mean().backward()
    return x.grad


def _worker(rank: int, world: int, init: str, how: str, results) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    try:
        torch.set_num_threads(1)
        reducer = SharedMemorySum.create() if how == "shared-memory" else None
        assert (reducer is None) == (how == "process-group")
        net = convert_to_synced_batchnorm(_net(), reducer)
        ddp = nn.parallel.DistributedDataParallel(net)
        x, target = _batch()
        share = slice(rank * BATCH // world, (rank + 1) * BATCH // world)
        x = x[share].clone().requires_grad_(True)
        loss = ((ddp(x) - target[share]) ** 2).mean()
        loss.backward()
        out = {"y": ddp(x.detach()).detach(), "x.grad": x.grad}
        # DDP averages the parameter gradients; x.grad is this rank's share of d(mean loss)/dx
        # with the loss averaged over ranks, so world times the whole batch's.
        out["x.grad"] = out["x.grad"] / world
        out.update({f"grad.{k}": p.grad.clone() for k, p in net.named_parameters()})
        torch.optim.SGD(net.parameters(), lr=0.5).step()
        out.update({f"after.{k}": v.clone() for k, v in net.state_dict().items()})
        out["bf16"] = _bf16_step(ddp, x.detach(), target[share]) / world
        results[rank] = {k: v.detach().clone() for k, v in out.items()}
    finally:
        dist.destroy_process_group()


@pytest.mark.parametrize("how", ["process-group", "shared-memory"])
def test_two_processes_normalise_and_step_as_one_process_over_the_whole_batch(tmp_path, how):
    world = 2
    manager = mp.get_context("spawn").Manager()
    results = manager.dict()
    mp.start_processes(_worker, args=(world, f"file://{tmp_path / 'rendezvous'}", how, results), nprocs=world,
                       start_method="spawn", join=True)
    want = _reference()
    got = {rank: results[rank] for rank in range(world)}
    for rank in range(world):
        share = slice(rank * BATCH // world, (rank + 1) * BATCH // world)
        for key, value in want.items():
            expected = value[share] if key in ("y", "x.grad", "bf16") else value
            tol = dict(rtol=0.05, atol=2e-3) if key == "bf16" else dict(rtol=1e-4, atol=1e-6)
            assert torch.allclose(got[rank][key].float(), expected.float(), **tol), (rank, key)
    # The running statistics moved (two forwards) and agree on both ranks without a broadcast.
    assert not torch.equal(want["after.1.running_var"], torch.ones(8))
    assert torch.equal(got[0]["after.4.running_mean"], got[1]["after.4.running_mean"])


def test_outside_a_process_group_the_layer_is_the_batchnorm_it_replaced():
    assert not dist.is_initialized()
    plain, synced = _net(), convert_to_synced_batchnorm(_net())
    assert count_synced(synced) == 2 and count_synced(plain) == 0
    assert synced.state_dict().keys() == plain.state_dict().keys()
    assert isinstance(synced[4].act, nn.Hardswish)
    x = _batch()[0]
    for mode in (True, False):
        plain.train(mode)
        synced.train(mode)
        assert torch.equal(plain(x), synced(x))
    assert all(torch.equal(a, b) for a, b in zip(plain.state_dict().values(), synced.state_dict().values()))


def test_the_replacement_shares_the_tensors_the_optimizer_holds():
    net = _net()
    params = list(net.parameters())
    running = net[1].running_mean
    convert_to_synced_batchnorm(net)
    assert [id(p) for p in net.parameters()] == [id(p) for p in params]
    assert net[1].running_mean is running
    assert convert_to_synced_batchnorm(net) is net and count_synced(net) == 2  # a second call changes nothing


def _sum_worker(rank: int, world: int, init: str, results) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    try:
        reducer = SharedMemorySum.create()
        sums = []
        for call in range(300):  # many calls: the two sets of slots alternate and are reused
            n = CAPACITY + 5 if call == 7 else 1 + (call * 37) % 700  # one beyond the capacity: gloo's
            g = torch.Generator().manual_seed(1000 * call + rank)
            sums.append(reducer(torch.randn(n, generator=g, dtype=torch.float64)).clone())
        results[rank] = sums
    finally:
        dist.destroy_process_group()


def test_the_shared_memory_sum_adds_every_ranks_vector_at_every_call(tmp_path):
    world = 2
    results = mp.get_context("spawn").Manager().dict()
    mp.start_processes(_sum_worker, args=(world, f"file://{tmp_path / 'rendezvous'}", results), nprocs=world,
                       start_method="spawn", join=True)
    for call, (a, b) in enumerate(zip(results[0], results[1])):
        n = a.numel()
        want = sum(torch.randn(n, generator=torch.Generator().manual_seed(1000 * call + r), dtype=torch.float64)
                   for r in range(world))
        assert torch.equal(a, b) and torch.allclose(a, want, rtol=0, atol=1e-12), call
    assert not any(p.name.startswith("fhtp-batchnorm-") for p in Path("/dev/shm").iterdir())  # unlinked
