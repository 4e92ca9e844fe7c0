"""Training throughput with the data loader: train frames/s of fhtp-train's own loop (a
preset's model and training settings, its loader over a real tree, each training stage) per
number of loader workers and of training processes, on this machine.

    python -m fhtp.benchmarks.train_loop_throughput --data synth --root runs/demo-data \\
        --cache-dir runs/demo-data-cache --skin-tone-augment 0.5 --workers 0,1,2 --threads 2
    python -m fhtp.benchmarks.train_loop_throughput ... --workers 0 --ranks 1,2 --threads 1
    python -m fhtp.benchmarks.train_loop_throughput ... --ranks 2 --batchnorm per-process,synced

train_throughput times the step alone on random inputs; here every step waits for its batch
as fit does, so the loader's decoding and augmentation count, and so does their competition
with the training threads for the cores: on a 2-core machine a worker process is a third job
beside two threads, and every one of the small model's ops ends in a barrier that waits for
a descheduled thread. Each row is one (stage, workers) pair: a freshly initialised model (the
preset's, with --set), the training step with the preset's EMA and training-only heads, and the
loader fit builds for that stage (fhtp.train.loop.training_loader), the frame cache built first
as fit builds it. A step's time runs from the
end of the previous step to the end of this one: the wait for the batch and the step.

--ranks N trains as `torchrun --nproc-per-node N fhtp-train` would, on this machine's CPU: N
processes (gloo), each with --threads threads, the model in DistributedDataParallel, the
DistributedSampler's share of the data, and the preset's batches divided among them (a rank
takes batch / N items, as fhtp-train's --batch-size and --frame-batch-size would be set to keep
the recipe's batch), so a row's frames/s is the whole step's: every rank's frames over rank 0's
time (the gradients' all-reduce keeps the ranks in step). --batchnorm synced, the default, measures
those rows with BatchNorm statistics over every rank's batch, as fhtp-train trains by default;
per-process as with its --no-sync-batchnorm.
"""
from __future__ import annotations

import json
import os
import socket
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import click
import numpy as np

from fhtp.runtime.errors import FhtpCommand

from .machine import usable_cores

STAGES = ("frames", "clips")
BATCHNORMS = ("per-process", "synced")


@dataclass(frozen=True)
class LoopRow:
    stage: str  # "frames" (the single-frame stage) or "clips"
    workers: int
    threads: int  # per training process
    batch: str  # items x frames per item, per training process
    step_ms_median: float
    step_ms_p95: float
    train_frames_per_s: float  # frames of the measured steps (every process's) / their total time
    ranks: int = 1  # training processes (DistributedDataParallel over gloo when > 1)
    batchnorm: str = "synced"  # "per-process": fhtp-train --no-sync-batchnorm (ranks > 1 only)


def _int_list(text: str, option: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or min(values) < 0:
        raise click.BadParameter(f"{text!r}: expected comma-separated integers >= 0", param_hint=option)
    return values


def rank_batches(train_cfg, ranks: int):
    """The training settings of one of `ranks` processes: the preset's batches divided among them."""
    return train_cfg.replace(batch_size=max(1, train_cfg.batch_size // ranks),
                             frame_batch_size=max(1, train_cfg.frame_batch_size // ranks))


def measure_stage(prepared, train_cfg, stage: str, workers: int, threads: int, steps: int, warmup: int,
                  seed: int = 0, ctx=None) -> LoopRow:
    """Time `steps` steps of one stage (after `warmup` steps) with its loader on `workers` workers,
    as rank ctx.rank of ctx.world_size training processes (train_cfg: that rank's batches, and
    whether BatchNorm is synchronised over the ranks)."""
    import torch

    from fhtp.train import distributed as D
    from fhtp.train.experiment import build_model
    from fhtp.train.loop import ModelEMA, TrainStep, training_loader

    ctx = ctx or D.DistContext()
    train_cfg = train_cfg.replace(workers=workers, seed=seed)
    model = build_model(prepared.cfg, prepared.taxonomy, seed=seed)
    loader = training_loader(prepared.train_set, stage, train_cfg, ctx)
    ema = ModelEMA(model, train_cfg.ema_decay) if train_cfg.ema_decay > 0 else None
    synced = ctx.enabled and train_cfg.sync_batchnorm
    if synced:  # as fit does: after the EMA's copy, before DDP wraps the model
        D.sync_batchnorm(model)
    step = TrainStep(model, train_cfg, torch.device("cpu"), ema=ema, forward=D.wrap_model(model, ctx))
    if synced:
        D.sync_batchnorm(step.heatmap)  # built by the step; outside DDP
    model.train()
    segment_length = 1 if stage == "frames" else None
    times, frames, epoch = [], 0, 0
    D.barrier(ctx)
    while len(times) < warmup + steps:
        loader.sampler.set_epoch(epoch)  # a small tree runs out of batches: the next epoch's draws
        loader.dataset.set_epoch(epoch)
        epoch += 1
        t = time.perf_counter()
        for batch in loader:
            step(batch, segment_length=segment_length)
            now = time.perf_counter()
            times.append(now - t)
            t = now
            if len(times) > warmup:
                frames += int(batch["valid"].numel())
            if len(times) == warmup + steps:
                break
    measured = np.asarray(times[warmup:])
    K = 1 if stage == "frames" else prepared.cfg.clip_length
    return LoopRow(stage, workers, threads, f"{loader.batch_size}x{K}", round(1e3 * float(np.median(measured)), 1),
                   round(1e3 * float(np.percentile(measured, 95)), 1),
                   round(ctx.world_size * frames / float(measured.sum()), 1), ctx.world_size,
                   BATCHNORMS[int(synced)])


def _rank_main(rank: int, ranks: int, port: int, setup: dict, stage: str, workers: int, threads: int, steps: int,
               warmup: int, batchnorm: str, results) -> None:
    """One training process of a --ranks row (started by torch.multiprocessing's spawn), joining
    the process group as a torchrun rank would: from the environment torchrun sets."""
    import torch

    from fhtp.train import distributed as D

    torch.set_num_threads(threads)
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(ranks), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    ctx = D.init_distributed("cpu")
    try:
        prepared, train_cfg = _prepare(**setup)
        rank_cfg = rank_batches(train_cfg, ranks).replace(sync_batchnorm=batchnorm == "synced")
        row = measure_stage(prepared, rank_cfg, stage, workers, threads, steps, warmup, ctx=ctx)
        if ctx.is_main:
            results.put(asdict(row))
    finally:
        D.shutdown(ctx)


def measure_ranks(setup: dict, stage: str, workers: int, threads: int, steps: int, warmup: int, ranks: int,
                  batchnorm: str = "synced") -> LoopRow:
    """measure_stage over `ranks` training processes, each opening the data as `setup` says."""
    import torch.multiprocessing as mp

    with socket.socket() as s:  # a free port for the process group
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    results = mp.get_context("spawn").SimpleQueue()
    mp.start_processes(_rank_main, args=(ranks, port, setup, stage, workers, threads, steps, warmup, batchnorm,
                                         results), nprocs=ranks, start_method="spawn")
    return LoopRow(**results.get())


def _prepare(data_kind: str, root: str, cache_dir: str | None, preset: str, overrides: list[str],
             skin_tone_prob: float):
    """The tree's training split at the preset's (and --set's) config, and the preset's training settings."""
    from fhtp.models.config import preset_config
    from fhtp.train.allocator import keep_freed_memory
    from fhtp.train.experiment import DataSpec, prepare_data
    from fhtp.train.optim import train_preset

    keep_freed_memory()  # as fit does
    cfg = preset_config(preset).with_overrides(list(overrides))
    train_cfg = train_preset(preset).replace(skin_tone_prob=skin_tone_prob)
    spec = DataSpec(data=data_kind, root=root, cache_dir=cache_dir)
    prepared = prepare_data(spec, cfg, list(overrides), seed=0, with_val=False, skin_tone_prob=skin_tone_prob)
    return prepared, train_cfg


def markdown(rows: list[LoopRow], header: str) -> str:
    lines = [header, "", "| stage | loader workers | training processes | BatchNorm | threads each | batch each "
             "| step median / p95 | train frames/s |", "|---|---:|---:|---|---:|---|---:|---:|"]
    for r in rows:
        batchnorm = r.batchnorm if r.ranks > 1 else "—"
        lines.append(f"| {r.stage} | {r.workers} | {r.ranks} | {batchnorm} | {r.threads} | {r.batch} | "
                     f"{r.step_ms_median:.0f} / {r.step_ms_p95:.0f} ms | {r.train_frames_per_s:.0f} |")
    return "\n".join(lines)


@click.command("train_loop_throughput", cls=FhtpCommand)
@click.option("--data", "data_kind", type=click.Choice(["fpha", "h2o", "synth"]), default="synth", show_default=True)
@click.option("--root", required=True, type=click.Path(exists=True, file_okay=False), help="The tree to load from.")
@click.option("--cache-dir", type=click.Path(file_okay=False), help="The data layer's frame cache (as fhtp-train's).")
@click.option("--preset", default="tiny", show_default=True, help="Model and training preset.")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help="Model config override (repeatable).")
@click.option("--stages", default=",".join(STAGES), show_default=True, help=f"Comma-separated, of {', '.join(STAGES)}.")
@click.option("--workers", "workers_list", default="0,1", show_default=True,
              help="Comma-separated loader worker counts (per training process), one row each.")
@click.option("--ranks", "ranks_list", default="1", show_default=True,
              help="Comma-separated counts of training processes (DistributedDataParallel over gloo, the preset's "
                   "batches divided among them), one row each.")
@click.option("--batchnorm", "batchnorm_list", default="synced", show_default=True,
              help=f"Comma-separated, of {', '.join(BATCHNORMS)}: each row of several processes once per value "
                   "(per-process = fhtp-train --no-sync-batchnorm).")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="torch threads per training process (default: all cores).")
@click.option("--skin-tone-augment", "skin_tone_prob", type=click.FloatRange(min=0, max=1), default=0.0,
              show_default=True, help="As fhtp-train's (the demo recipe: 0.5).")
@click.option("--steps", type=click.IntRange(min=1), default=40, show_default=True, help="Measured steps per row.")
@click.option("--warmup", type=click.IntRange(min=0), default=6, show_default=True, help="Unmeasured steps first.")
@click.option("--out", type=click.Path(dir_okay=False), help="Also write the rows as JSON here.")
def main(data_kind, root, cache_dir, preset, overrides, stages, workers_list, ranks_list, batchnorm_list, threads,
         skin_tone_prob, steps, warmup, out):
    """Train frames/s of fhtp-train's loop with its loader, per stage, number of loader workers and of
    training processes."""
    import torch

    wanted = [s.strip() for s in stages.split(",") if s.strip()]
    bad = [s for s in wanted if s not in STAGES]
    if bad or not wanted:
        raise click.BadParameter(f"{stages!r}: expected some of {', '.join(STAGES)}", param_hint="--stages")
    workers = _int_list(workers_list, "--workers")
    ranks = _int_list(ranks_list, "--ranks")
    if min(ranks) < 1:
        raise click.BadParameter(f"{ranks_list!r}: a row needs at least one training process", param_hint="--ranks")
    batchnorms = [b.strip() for b in batchnorm_list.split(",") if b.strip()]
    if not batchnorms or any(b not in BATCHNORMS for b in batchnorms):
        raise click.BadParameter(f"{batchnorm_list!r}: expected some of {', '.join(BATCHNORMS)}",
                                 param_hint="--batchnorm")
    threads = threads or usable_cores()
    torch.set_num_threads(threads)
    setup = dict(data_kind=data_kind, root=root, cache_dir=cache_dir, preset=preset, overrides=list(overrides),
                 skin_tone_prob=skin_tone_prob)
    prepared, train_cfg = _prepare(**setup)
    built = prepared.train_set.warm_cache(processes=usable_cores())  # before any rank starts, as fit does
    if built:
        click.echo(f"frame cache: decoded {built} sequences", err=True)
    rows = []
    for stage in wanted:
        for n in ranks:
            for w in workers:
                for batchnorm in batchnorms if n > 1 else batchnorms[:1]:
                    if n == 1:
                        row = measure_stage(prepared, train_cfg, stage, w, threads, steps, warmup)
                    else:
                        row = measure_ranks(setup, stage, w, threads, steps, warmup, n, batchnorm)
                    bn = f", {batchnorm} BatchNorm" if n > 1 else ""
                    click.echo(f"{stage}, {n} process(es){bn}, {w} worker(s) each: "
                               f"{row.train_frames_per_s:.0f} train frames/s", err=True)
                    rows.append(row)
    header = (f"fhtp-train's loop with its loader on `{root}` ({data_kind}), preset `{preset}`"
              f"{' with ' + ' '.join(overrides) if overrides else ''}, skin re-colouring {skin_tone_prob:g}, "
              f"{threads} thread(s) per training process; median and p95 of {steps} steps after {warmup}")
    click.echo(markdown(rows, header))
    if out:
        Path(out).write_text(json.dumps({"header": header, "threads": threads, "rows": [asdict(r) for r in rows]},
                                        indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    sys.exit(main())
