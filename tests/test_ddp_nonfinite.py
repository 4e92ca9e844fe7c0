"""Two gloo processes where the training loss of one alone is not finite at a step: both stop at
that step with a one-line FloatingPointError, instead of the finite one waiting in the next
collective for the other until gloo's timeout; and the one all-reduce that tells them (with the
heatmap head's gradients, which DistributedDataParallel does not average)."""
from __future__ import annotations

import datetime

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from clip_fixture import RandomClips, collate
from support import small_config


def _worker(rank: int, world: int, init: str, results, heatmap_weight: float) -> None:
    # A short timeout: a process left waiting fails the test in seconds, not in half an hour.
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world,
                            timeout=datetime.timedelta(seconds=60))
    try:
        torch.set_num_threads(1)
        import fhtp.train.loop as loop
        from fhtp.models.network import FHTP
        from fhtp.train.optim import train_preset

        real_loss = loop.fhtp_loss

        def diverged_on_rank_1(out, batch, cfg):  # the loss of rank 1 alone diverges
            losses = real_loss(out, batch, cfg)
            if rank == 1:
                losses["total"] = losses["total"] * float("nan")
            return losses

        loop.fhtp_loss = diverged_on_rank_1
        cfg = small_config()
        torch.manual_seed(0)
        model = FHTP(cfg)
        ddp = torch.nn.parallel.DistributedDataParallel(model)
        step = loop.TrainStep(model, train_preset("tiny").replace(lr=1e-3, heatmap_weight=heatmap_weight), torch.device("cpu"),
                              forward=ddp)
        clips = RandomClips(cfg, training=True)
        batch = collate([clips[2 * rank], clips[2 * rank + 1]])
        try:
            loop._train_epoch(ddp, step, [(batch, None), (batch, None)], epoch=0)
            results[rank] = "no error"
        except FloatingPointError as e:
            results[rank] = str(e)
    finally:
        dist.destroy_process_group()


@pytest.mark.parametrize("heatmap_weight", [0.0, 0.1], ids=["no-heatmap-head", "heatmap-head"])
def test_a_loss_not_finite_on_one_process_stops_every_process_at_that_step(tmp_path, heatmap_weight):
    results = mp.get_context("spawn").Manager().dict()
    mp.start_processes(_worker, args=(2, f"file://{tmp_path / 'rendezvous'}", results, heatmap_weight), nprocs=2,
                       start_method="spawn", join=True)
    assert results[0] == "the training loss of another process is not finite at epoch 1, step 1; lower --lr"
    assert results[1].startswith("training loss became nan at epoch 1, step 1 ")
    assert "\n" not in results[0] + results[1]


def _reduce_worker(rank: int, world: int, init: str, results) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world,
                            timeout=datetime.timedelta(seconds=60))
    try:
        from fhtp.train.distributed import average_gradients_and_check_finite

        torch.manual_seed(0)
        head = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2))
        for i, p in enumerate(head.parameters()):
            p.grad = torch.full_like(p, float(rank + 1) * (i + 1))
        seen = [average_gradients_and_check_finite(head, finite=True)]
        results[f"grads{rank}"] = [p.grad.unique().tolist() for p in head.parameters()]
        seen.append(average_gradients_and_check_finite(head, finite=rank == 0))
        head[0].bias.grad[0] = float("nan") if rank == 1 else 0.0  # a gradient, not a loss, not finite
        seen.append(average_gradients_and_check_finite(head, finite=True))
        seen.append(average_gradients_and_check_finite(None, finite=rank == 1))  # no head: the flag alone
        # A parameter outside one rank's loss (no gradient there) counts as zero in the mean, and
        # one outside every rank's keeps no gradient; a rank without one still sends its place.
        for p in head.parameters():
            p.grad = torch.ones_like(p) * 4.0 if rank == 0 else None
        head[0].weight.grad = torch.ones_like(head[0].weight) * 2.0
        head[1].bias.grad = None
        seen.append(average_gradients_and_check_finite(head, finite=True))
        results[f"partial{rank}"] = [None if p.grad is None else p.grad.unique().tolist() for p in head.parameters()]
        results[f"seen{rank}"] = seen
    finally:
        dist.destroy_process_group()


def test_the_heatmap_heads_gradients_are_averaged_in_the_all_reduce_that_agrees_on_finiteness(tmp_path):
    results = mp.get_context("spawn").Manager().dict()
    mp.start_processes(_reduce_worker, args=(2, f"file://{tmp_path / 'rendezvous'}", results), nprocs=2,
                       start_method="spawn", join=True)
    # Rank 0 holds i + 1, rank 1 twice that: the mean is 1.5 (i + 1) on both.
    assert results["grads0"] == results["grads1"] == [[1.5 * (i + 1)] for i in range(4)]
    # Both ranks learn the same: all finite; one not; a NaN gradient is no loss's verdict; the flag alone.
    assert results["seen0"] == results["seen1"] == [True, False, True, False, True]
    # Gradients on both ranks (2, 2), on rank 0 alone (4, none), on neither.
    assert results["partial0"] == results["partial1"] == [[2.0], [2.0], [2.0], None]
