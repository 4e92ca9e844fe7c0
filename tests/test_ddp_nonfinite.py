"""Two gloo processes where the training loss of one alone is not finite at a step: both stop at
that step with a one-line FloatingPointError, instead of the finite one waiting in the next
collective for the other until gloo's timeout."""
from __future__ import annotations

import datetime

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from clip_fixture import RandomClips, collate
from support import small_config


def _worker(rank: int, world: int, init: str, results) -> None:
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
        step = loop.TrainStep(model, train_preset("tiny").replace(lr=1e-3, heatmap_weight=0.0), torch.device("cpu"),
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


def test_a_loss_not_finite_on_one_process_stops_every_process_at_that_step(tmp_path):
    results = mp.get_context("spawn").Manager().dict()
    mp.start_processes(_worker, args=(2, f"file://{tmp_path / 'rendezvous'}", results), nprocs=2,
                       start_method="spawn", join=True)
    assert results[0] == "the training loss of another process is not finite at epoch 1, step 1; lower --lr"
    assert results[1].startswith("training loss became nan at epoch 1, step 1 ")
    assert "\n" not in results[0] + results[1]
