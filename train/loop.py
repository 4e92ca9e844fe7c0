"""The training loop: epochs of Adam steps on random clips, validation after each epoch,
checkpoints and a resumable state in the run directory.

Run directory:
    config.json              {"model": FHTPConfig, "train": TrainConfig, "data": {...}}
    metrics.jsonl            one JSON line per epoch: train losses, validation summary, lr, times
    last.safetensors         the model after the latest epoch (an fhtp checkpoint)
    last.state.safetensors   optimizer, schedule, scaler, epoch, best score, RNG of every rank
    best.safetensors         the model with the best validation score so far

Resume continues bit-exactly: the state restores everything the next epoch draws from, and
the data order of epoch e depends only on (seed, e) (DistributedSampler.set_epoch; the data
layer's random windows and augmentation depend on (seed, epoch, item) through set_epoch).
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
from torch.utils.data import Dataset, DistributedSampler

from fhtp.models.checkpoint import Labels, load_state_checked, save_checkpoint
from fhtp.models.network import FHTP
from fhtp.models.state import load_state_exactly
from fhtp.models.taxonomy import Taxonomy
from fhtp.runtime.errors import FhtpError
from fhtp.runtime.stats import usable_cores

from . import distributed as D
from .allocator import keep_freed_memory
from .evaluate import autocast, compute_report, predict
from .heatmap import JointHeatmapHead
from .losses import fhtp_loss
from .optim import TrainConfig, build_optimizer, per_step_schedule
from .train_state import TrainState, capture_rng_state, load_train_state, restore_rng_state, save_train_state

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.jsonl"
LAST = "last.safetensors"
LAST_STATE = "last.state.safetensors"
BEST = "best.safetensors"
LOSS_KEYS = ("total", "action", "pose2d", "depth", "object", "hand_type")


class RunError(FhtpError, ValueError):
    """The run directory cannot be started or resumed as asked; the message says why."""


@dataclass
class FitResult:
    run_dir: Path
    epochs: int  # epochs completed
    best: dict  # the best validation summary, with its epoch and elapsed_s
    elapsed_s: float
    history: list[dict] = field(default_factory=list)  # this call's metrics lines


def selection_score(summary: dict, action_trained: bool = True) -> tuple[float, float, float]:
    """Validation ranking: an epoch after the action head has trained (a clip epoch) above one
    before (the single-frame stage trains every head but the action's, whose accuracy is then
    chance), then action accuracy per video, then lower MEPE."""
    acc = summary.get("action_video_acc") if action_trained else None
    mepe = summary.get("mepe_mm")
    return (float(action_trained), -1.0 if acc is None else acc, -math.inf if mepe is None else -mepe)


class NonFiniteElsewhere(FloatingPointError):
    """Another process's loss at this step is not finite (this one's is): every process stops."""


class TrainStep:
    """One optimisation step on a collated clip batch: forward (under bf16/fp16 autocast when
    train_cfg.amp), the HTT loss in float32, backward, gradient clipping, the optimizer step.

    forward: the module to call (a DistributedDataParallel wrapper of model, or model itself).
    Without an optimizer, Adam with the schedule's first learning rate is built (over the
    heatmap head's weights too, one being built when train_cfg.heatmap_weight > 0). scheduler:
    a per-step schedule to advance after each step; ema: a ModelEMA to update; heatmap: the
    training-only JointHeatmapHead, attached to model, whose loss joins the total. Returns the
    losses as floats ("heatmap" among them when there is a head). A total that is not finite
    skips the optimizer step (after the backward, which the other processes' gradient all-reduce
    needs) and is returned; under several processes every process skips it, and one whose own
    total is finite raises NonFiniteElsewhere.
    """

    def __init__(self, model: FHTP, train_cfg: TrainConfig, device: torch.device, *,
                 optimizer: torch.optim.Optimizer | None = None, scaler: torch.amp.GradScaler | None = None,
                 forward: torch.nn.Module | None = None, scheduler=None, ema: "ModelEMA | None" = None,
                 heatmap: JointHeatmapHead | None = None):
        self.model, self.cfg, self.device = model, model.cfg, device
        self.scheduler, self.ema = scheduler, ema
        self.amp = bool(train_cfg.amp)
        self.heatmap_weight = train_cfg.heatmap_weight
        if optimizer is None:
            if train_cfg.channels_last:
                model.encoder.to(memory_format=torch.channels_last)
            if heatmap is None and train_cfg.heatmap_weight > 0:
                heatmap = JointHeatmapHead(model).to(device).attach(model)
            optimizer = build_optimizer(model, train_cfg, extra=heatmap)[0]
        self.heatmap = heatmap if train_cfg.heatmap_weight > 0 else None
        self.optimizer = optimizer
        self.scaler = scaler or torch.amp.GradScaler("cuda", enabled=self.amp and device.type == "cuda")
        self.forward = forward or model
        self.clip_norm = train_cfg.grad_clip_norm
        self.params = [p for p in model.parameters() if p.requires_grad]
        if self.heatmap is not None:
            self.heatmap.train()
            self.params += list(self.heatmap.parameters())

    def __call__(self, batch: dict, segment_length: int | None = None) -> dict[str, float]:
        """segment_length=1: the single-frame stage (items of one frame; no action loss)."""
        batch = {k: v.to(self.device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
        if segment_length == 1:  # a frame is no action clip: its action label carries no loss
            batch["action"] = torch.full_like(batch["action"], -1)
        with autocast(self.device, self.amp):
            out = self.forward(batch["frames"], batch["valid"], batch["intrinsics"], segment_length=segment_length)
        out = {k: v.float() for k, v in out.items()}
        losses = fhtp_loss(out, batch, self.cfg)
        if self.heatmap is not None:
            losses["heatmap"] = self.heatmap.loss(batch)
            losses["total"] = losses["total"] + self.heatmap_weight * losses["heatmap"]
        finite = bool(torch.isfinite(losses["total"]))
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(losses["total"]).backward()  # under DDP every process joins the gradients' all-reduce
        # The heatmap head is outside DistributedDataParallel: its gradients are averaged by hand,
        # in the same all-reduce that tells every process whether all losses are finite.
        if not D.average_gradients_and_check_finite(self.heatmap, finite):  # every process skips the step
            if finite:
                raise NonFiniteElsewhere("the training loss of another process is not finite")
            return {k: float(v.detach()) for k, v in losses.items()}
        if self.clip_norm > 0:
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.params, self.clip_norm)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        if self.scheduler is not None:
            self.scheduler.step()
        if self.ema is not None:
            self.ema.update(self.model)
        return {k: float(v.detach()) for k, v in losses.items()}


class ModelEMA:
    """An exponential moving average of a model's weights and buffers (as timm's ModelEmaV2):
    ema = d * ema + (1 - d) * weights after every step, d ramping up as (1 + n) / (10 + n)
    to `decay`, so the average is not dominated by the random initialisation."""

    def __init__(self, model: FHTP, decay: float):
        import copy

        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay = float(decay)
        self.updates = 0
        # ([EMA floats], [model floats]) and [(EMA, model)] for the other tensors, from the first
        # update on: the optimizer and load_state_dict change the tensors in place, so they stay
        # the model's (an EMA follows one model for its life).
        self._floats: tuple[list[torch.Tensor], list[torch.Tensor]] | None = None
        self._others: list[tuple[torch.Tensor, torch.Tensor]] = []

    @torch.no_grad()
    def update(self, model: FHTP) -> None:
        self.updates += 1
        d = min(self.decay, (1 + self.updates) / (10 + self.updates))
        if self._floats is None:
            avg_sd, now_sd = self.module.state_dict(), model.state_dict()
            floats = [k for k, a in avg_sd.items() if a.dtype.is_floating_point]
            self._floats = [avg_sd[k] for k in floats], [now_sd[k].detach() for k in floats]
            self._others = [(a, now_sd[k]) for k, a in avg_sd.items() if not a.dtype.is_floating_point]
        # One fused lerp over all floating-point tensors: a loop over the ~300 tensors of two
        # state_dict() calls cost 5.6 ms per step for the tiny model, the fused one 0.4 ms.
        torch._foreach_lerp_(self._floats[0], self._floats[1], 1.0 - d)
        for avg, now in self._others:
            avg.copy_(now)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {**{f"ema.{k}": v for k, v in self.module.state_dict().items()},
                "ema_updates": torch.tensor(self.updates, dtype=torch.int64)}

    def load(self, state: dict[str, torch.Tensor], model: FHTP) -> None:
        """Restore from state_dict(); a state without EMA (an older run) starts it from model."""
        weights = {k[len("ema."):]: v for k, v in state.items() if k.startswith("ema.")}
        if not weights:
            self.module.load_state_dict(model.state_dict())
            return
        load_state_checked(self.module, weights, "the training state's EMA weights")
        self.updates = int(state.get("ema_updates", torch.tensor(0)))


def cpu_has_bf16() -> bool:
    """Whether this CPU has bfloat16 instructions (AVX512-BF16 or AMX). Without them torch's
    bfloat16 kernels fall back to slow conversions (a 512x512 bf16 mm ran at about 1 GFLOP/s
    on an AMD EPYC without AVX-512)."""
    cpu = getattr(torch, "cpu", None)
    checks = [getattr(cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(check is not None and check() for check in checks)


def amp_available(device: torch.device, log: Callable[[str], None] = print) -> bool:
    """Whether mixed precision can run on device: CUDA always; a CPU only with bfloat16
    instructions (AVX512-BF16 or AMX), else a one-line notice and float32."""
    if device.type != "cpu" or cpu_has_bf16():
        return True
    log("note: this CPU has no bfloat16 instructions (AVX512-BF16 or AMX); training in float32 instead of --amp")
    return False


def fit(model: FHTP, train_set: Dataset, val_set: Dataset | None, train_cfg: TrainConfig, run_dir: str | Path, *,
        labels: Labels, taxonomy: Taxonomy, run_info: dict | None = None, extra: dict | None = None,
        ctx: D.DistContext = D.DistContext(), resume: bool = False, collate_fn: Callable | None = None,
        log: Callable[[str], None] | None = None, progress: bool = True) -> FitResult:
    """Train `model` (an unwrapped FHTP on the CPU) for train_cfg.epochs epochs.

    run_info: JSON saved in config.json under "data" (dataset kind, root, ...); extra: JSON put
    into every checkpoint's metadata (e.g. default_intrinsics). With resume=True the run
    directory's last checkpoint and state are loaded first and training continues after them.
    Every rank calls fit; rank 0 alone validates and writes files. With train_cfg.ema_decay,
    validation and best.safetensors use the exponential moving average of the weights
    (last.safetensors keeps the raw weights the optimizer continues from).
    """
    train_cfg.validate()
    from .data.dataset import clip_loader

    keep_freed_memory()  # malloc keeps each step's buffers for the next (fhtp.train.allocator)

    cfg = model.cfg
    run_dir = Path(run_dir)
    log = log or (lambda line: print(line, flush=True))
    say = log if ctx.is_main else (lambda line: None)
    device = ctx.device
    amp = amp_available(device, log=say) if train_cfg.amp else False

    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
    D.barrier(ctx)
    if not resume and (run_dir / LAST).exists():
        raise RunError(f"{run_dir}: already holds a run ({LAST}); pass --resume to continue it or choose another --out")

    start_epoch, best, elapsed = 0, {}, 0.0
    state = None
    if resume:
        state, weights = _read_resume(run_dir)
        load_state_checked(model, weights, str(run_dir / LAST))
        start_epoch, best, elapsed = state.epoch, state.best, state.elapsed_s
    model.to(device)
    if train_cfg.channels_last:
        model.encoder.to(memory_format=torch.channels_last)
    loader = training_loader(train_set, "clips", train_cfg, ctx, collate_fn)
    # Validation: None when the data has no validation split; only rank 0 validates.
    has_val = val_set is not None
    val_loader = None
    if has_val and ctx.is_main:
        val_loader = clip_loader(val_set, batch_size=train_cfg.batch_size, workers=train_cfg.workers,
                                 collate_fn=collate_fn)

    # One (stage, loader) per epoch: the single-frame stage's epochs first, then the clips'.
    stages = [("clips", loader)] * train_cfg.epochs
    mix = train_cfg.frame_mix_every
    frame_loader = None
    if train_cfg.frame_epochs or mix:
        if not hasattr(train_set, "single_frames"):
            name = "frame_epochs" if train_cfg.frame_epochs else "frame_mix_every"
            raise RunError(f"{name}={getattr(train_cfg, name)}: this training set has no single-frame view")
        frame_loader = training_loader(train_set, "frames", train_cfg, ctx, collate_fn)
        stages[:train_cfg.frame_epochs] = [("frames", frame_loader)] * train_cfg.frame_epochs

    def steps_of(stage: str, stage_loader) -> int:
        n = len(stage_loader)
        return n + n // mix if stage == "clips" and mix else n

    heatmap = JointHeatmapHead(model).to(device) if train_cfg.heatmap_weight > 0 else None
    optimizer, scheduler = build_optimizer(model, train_cfg, steps_per_epoch=[steps_of(*stage) for stage in stages],
                                           extra=heatmap)
    scaler = torch.amp.GradScaler("cuda", enabled=amp and device.type == "cuda")
    ema = ModelEMA(model, train_cfg.ema_decay) if train_cfg.ema_decay > 0 else None
    if ctx.enabled and train_cfg.sync_batchnorm:  # after the EMA's copy too, which only evaluates
        layers, how = D.sync_batchnorm(model, heatmap)
        say(f"BatchNorm over all {ctx.world_size} processes' batches: {layers} layers ({how})")
    if heatmap is not None:
        heatmap.attach(model)  # after the EMA's copy of the model, which must not capture
    if state is not None:
        if heatmap is not None:
            load_state_exactly(heatmap, {k[len("aux.heatmap."):]: v for k, v in state.aux.items()
                                         if k.startswith("aux.heatmap.")},
                               f"{run_dir / LAST_STATE}: the heatmap head's weights", RunError)
        optimizer.load_state_dict(state.optimizer)
        scheduler.load_state_dict(state.scheduler)
        if state.scaler:
            scaler.load_state_dict(state.scaler)
        if ema is not None:
            ema.load(state.ema, model)
        if len(state.rng) == ctx.world_size:
            restore_rng_state(state.rng[ctx.rank])
        else:
            say(f"note: the run was saved with {len(state.rng)} rank(s) and resumes on {ctx.world_size}: "
                f"random streams restart from the seed, so the continuation is not bit-exact")
            _seed_everything(train_cfg.seed * 1000 + ctx.rank + 7919 * start_epoch)
    else:
        _seed_everything(train_cfg.seed * 1000 + ctx.rank)

    if ctx.is_main:
        (run_dir / CONFIG_FILE).write_text(json.dumps(
            {"model": cfg.to_dict(), "train": train_cfg.to_dict(), "data": run_info or {},
             "world_size": ctx.world_size}, indent=2) + "\n", encoding="utf-8")
        _truncate_metrics(run_dir / METRICS_FILE, start_epoch)
        EpochFiles.remove_left_over(run_dir)

    ddp_model = D.wrap_model(model, ctx)
    train_step = TrainStep(model, train_cfg.replace(amp=amp), device, optimizer=optimizer, scaler=scaler,
                           forward=ddp_model, scheduler=scheduler if per_step_schedule(train_cfg) else None, ema=ema,
                           heatmap=heatmap)
    history: list[dict] = []
    if start_epoch >= train_cfg.epochs:
        say(f"{run_dir}: already trained for {start_epoch} epochs (--epochs {train_cfg.epochs}); nothing to do")

    for epoch in range(start_epoch, train_cfg.epochs):
        t0 = time.perf_counter()
        if epoch == start_epoch:  # inside the epoch's time, as it was when the loader built the cache
            _warm_frame_caches([train_set, val_set], ctx, say)
        stage, stage_loader = stages[epoch]
        mixed = stage == "clips" and mix > 0
        for epoch_loader in (stage_loader, frame_loader) if mixed else (stage_loader,):
            epoch_loader.sampler.set_epoch(epoch)
            if hasattr(epoch_loader.dataset, "set_epoch"):  # the data layer's random windows and augmentation
                epoch_loader.dataset.set_epoch(epoch)
        lr = optimizer.param_groups[0]["lr"]
        bar = _progress(stage_loader, f"epoch {epoch + 1}/{train_cfg.epochs} ({stage})", enabled=progress and ctx.is_main)
        batches = (mix_in_frames(bar, frame_loader, mix) if mixed else
                   ((batch, 1 if stage == "frames" else None) for batch in bar))
        train_losses, steps = _train_epoch(ddp_model, train_step, batches, epoch, bar)
        speed = D.gather_json(machine_speed_gflops(), ctx)
        if not per_step_schedule(train_cfg):
            scheduler.step()
        train_losses = D.all_reduce_mean(train_losses, ctx)

        # lr: the epoch's first step; lr_end: where the schedule stands after its last step (a
        # per-step warm-up or cosine moves it within the epoch).
        line: dict = {"epoch": epoch + 1, "stage": stage, "lr": lr, "lr_end": optimizer.param_groups[0]["lr"],
                      "steps": steps, "train": train_losses, "fp32_matmul_gflops": speed}
        last_epoch = epoch + 1 == train_cfg.epochs
        eval_model = ema.module if ema is not None else model
        if val_loader is not None and ((epoch + 1) % train_cfg.val_every == 0 or last_epoch):
            report = compute_report(predict(eval_model, val_loader, device, amp), labels)
            line["val"] = report.summary()
        epoch_s = time.perf_counter() - t0
        elapsed += epoch_s
        line["epoch_s"], line["elapsed_s"] = round(epoch_s, 3), round(elapsed, 3)

        # Collectives on every rank: all RNG states for the resume file, and a check that
        # DDP kept the replicas bit-identical.
        D.sync_buffers(model, ctx)
        rng_states = D.gather_json(capture_rng_state(), ctx)
        digests = D.gather_json(D.weights_digest(model), ctx)
        line["world_size"] = ctx.world_size
        if ctx.enabled:
            line["weights_sha256"] = digests
            if len(set(digests)) != 1:
                raise RuntimeError(f"epoch {epoch + 1}: the {ctx.world_size} ranks hold different weights ({digests})")
        best, improved = choose_best(best, line, has_val=has_val)
        line["best_epoch"] = best.get("epoch")
        if ctx.is_main:
            with open(run_dir / METRICS_FILE, "a", encoding="utf-8") as f:
                f.write(json.dumps(line) + "\n")
            meta = {**(extra or {}), "epoch": epoch + 1, "val": line.get("val"), "train": train_losses,
                    "weights": "ema" if ema is not None else "raw"}
            # Every file of the epoch is written in full before any is renamed into place: a run
            # stopped while saving keeps a last pair of one epoch. The best checkpoint goes first and
            # the training state last, so a state never names a best epoch that best.safetensors lacks.
            staged = EpochFiles(run_dir)
            if improved:
                save_checkpoint(staged.path(BEST), eval_model, labels, taxonomy, extra=meta)
            save_checkpoint(staged.path(LAST), model, labels, taxonomy, extra={**meta, "weights": "raw"})
            save_train_state(staged.path(LAST_STATE), TrainState(
                epoch=epoch + 1, optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(),
                scaler=scaler.state_dict(), rng=rng_states, best=best, elapsed_s=elapsed,
                ema=ema.state_dict() if ema is not None else {},
                aux={f"aux.heatmap.{k}": v for k, v in heatmap.state_dict().items()} if heatmap is not None else {}))
            staged.rename_into_place()
        history.append(line)
        say(_epoch_text(line, train_cfg.epochs, improved))
        D.barrier(ctx)
    if heatmap is not None:
        heatmap.detach()  # the model leaves fit without the training-only hook
    return FitResult(run_dir=run_dir, epochs=max(start_epoch, train_cfg.epochs), best=best, elapsed_s=elapsed,
                     history=history)


def machine_speed_gflops() -> float:
    """How fast this process's CPU runs now: the float32 GFLOP/s of the fastest of 3 calls of a
    1024 x 1024 torch.mm at the training's thread count (under a second on one thread; within a few
    per cent of the 2048 x 2048 limit of fhtp.benchmarks.train_throughput). Measured on every
    process after each epoch's steps, while the other processes measure too, and kept in
    metrics.jsonl, it shows part of how much of a difference in epoch times is the machine's: the
    records of one two-process run went from 37 to 102 GFLOP/s per process. It measures compute
    alone, not how fast memory is. No random stream is drawn from."""
    from fhtp.benchmarks.timing import TimingPlan
    from fhtp.benchmarks.train_throughput import matmul_limits_gflops

    return round(matmul_limits_gflops(("fp32",), size=1024, plan=TimingPlan(1, 3, 3, 0.0))["fp32"], 1)


def training_loader(train_set: Dataset, stage: str, train_cfg: TrainConfig, ctx: D.DistContext = D.DistContext(),
                    collate_fn: Callable | None = None):
    """The loader fit trains a stage with: "clips" (batch_size clips of train_set) or "frames"
    (frame_batch_size items of its single-frame view), shuffled by a DistributedSampler of the
    run's seed (call its set_epoch, and the dataset's, before each epoch)."""
    from .data.dataset import clip_loader

    dataset = train_set.single_frames() if stage == "frames" else train_set
    batch_size = train_cfg.frame_batch_size if stage == "frames" else train_cfg.batch_size
    sampler = DistributedSampler(dataset, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True,
                                 seed=train_cfg.seed, drop_last=False)
    # No persistent workers: a worker holds its own copy of the dataset, so set_epoch (the
    # epoch's random windows and augmentation) only reaches workers started after it.
    return clip_loader(dataset, batch_size=batch_size, sampler=sampler, workers=train_cfg.workers,
                       collate_fn=collate_fn, drop_last=len(sampler) > batch_size,
                       pin_memory=ctx.device.type == "cuda")


def mix_in_frames(clip_batches, frame_loader, every: int):
    """(batch, segment_length) pairs: the clip batches, and after every `every` of them one
    batch of the single-frame loader (segment_length 1), which starts over when it runs out."""
    frames = iter(())
    for i, batch in enumerate(clip_batches, 1):
        yield batch, None
        if i % every == 0:
            frame_batch = next(frames, None)
            if frame_batch is None:
                frames = iter(frame_loader)
                frame_batch = next(frames)
            yield frame_batch, 1


def _train_epoch(ddp_model: torch.nn.Module, train_step: "TrainStep", batches, epoch: int,
                 bar=None) -> tuple[dict[str, float], int]:
    """One pass over (batch, segment_length) pairs (segment_length 1: a single-frame batch): the
    mean of each loss term and the number of steps. bar: the progress bar to show them on."""
    ddp_model.train()
    sums = {k: 0.0 for k in LOSS_KEYS}
    steps = 0
    checked: set = set()  # the batch kinds (segment_length) whose gradients were checked under DDP
    for batch, segment_length in batches:
        try:
            losses = train_step(batch, segment_length=segment_length)
        except NonFiniteElsewhere as e:
            raise FloatingPointError(f"{e} at epoch {epoch + 1}, step {steps + 1}; lower --lr") from None
        if not math.isfinite(losses["total"]):
            raise FloatingPointError(f"training loss became {losses['total']} at epoch {epoch + 1}, step {steps + 1} "
                                     f"({', '.join(f'{k} {v:.3g}' for k, v in losses.items())}); lower --lr")
        if ddp_model is not train_step.model and segment_length not in checked:  # a mixed epoch has both kinds
            _check_every_parameter_has_gradient(train_step.model, segment_length)
            checked.add(segment_length)
        steps += 1
        for k, v in losses.items():  # LOSS_KEYS, and "heatmap" when the run has the head
            sums[k] = sums.get(k, 0.0) + v
        if hasattr(bar, "set_postfix_str"):
            bar.set_postfix_str(_loss_text({k: v / steps for k, v in sums.items()}), refresh=False)
    return {k: v / max(steps, 1) for k, v in sums.items()}, steps


def _check_every_parameter_has_gradient(model: FHTP, segment_length: int | None) -> None:
    """After an epoch's first step of each batch kind under DistributedDataParallel (which runs
    without find_unused_parameters): a parameter outside the loss would stop the run at the next
    step, with an error that gives parameter indices, not names."""
    missing = [name for name, p in model.named_parameters() if p.requires_grad and p.grad is None]
    if missing:
        stage = "single-frame" if segment_length == 1 else "clip"
        raise RunError(f"{len(missing)} parameters get no gradient in the {stage} stage ({', '.join(missing[:3])}"
                       f"{', ...' if len(missing) > 3 else ''}): several processes need every parameter in the loss; "
                       f"train this configuration in one process")


def choose_best(best: dict, line: dict, *, has_val: bool) -> tuple[dict, bool]:
    """The best-so-far record after an epoch's metrics line, and whether this epoch is it.

    With a validation split, the best validation score (selection_score, the epoch's stage saying
    whether the action head has trained; a record without a stage, from a run before it was
    kept, counts as trained); epochs that were not validated (val_every) never replace it.
    Without a validation split, the latest epoch.
    """
    if has_val:
        if "val" not in line:
            return best, False
        if best and (selection_score(line["val"], line["stage"] != "frames")
                     <= selection_score(best, best.get("stage") != "frames")):
            return best, False
        return {**line["val"], "epoch": line["epoch"], "stage": line["stage"], "elapsed_s": line["elapsed_s"]}, True
    return {"epoch": line["epoch"], "elapsed_s": line["elapsed_s"], "train_total": line["train"]["total"]}, True


# ---------------------------------------------------------------------- helpers
def _warm_frame_caches(datasets: list, ctx: D.DistContext, say: Callable[[str], None]) -> None:
    """Build the datasets' missing frame-cache files on every core before training starts (rank
    0; the others wait at a barrier, whose gloo/nccl default timeout is 30 min): left to the
    loader, the first epoch decodes them in its worker while the training step waits for batches."""
    if ctx.is_main:
        t0, cores = time.perf_counter(), usable_cores()
        built = sum(ds.warm_cache(processes=cores) for ds in datasets if hasattr(ds, "warm_cache"))
        if built:
            say(f"frame cache: decoded {built} sequences in {time.perf_counter() - t0:.0f} s ({cores} processes)")
    D.barrier(ctx)


class EpochFiles:
    """An epoch's checkpoint files, each written in full under a staging name and then renamed
    into place together (in the order they were staged), so that the window in which a stopped
    run leaves last.safetensors and last.state.safetensors of different epochs is a rename
    long, not a whole write. Every start of fit, a resume's too, deletes the staging files a
    stopped run left."""

    SUFFIX = ".staged"

    def __init__(self, run_dir: Path):
        self.run_dir, self.names = run_dir, []

    def path(self, name: str) -> Path:
        self.names.append(name)
        return self.run_dir / (name + self.SUFFIX)

    def rename_into_place(self) -> None:
        for name in self.names:
            (self.run_dir / (name + self.SUFFIX)).replace(self.run_dir / name)

    @classmethod
    def remove_left_over(cls, run_dir: Path) -> None:
        for path in run_dir.glob("*" + cls.SUFFIX):
            path.unlink()


def _read_resume(run_dir: Path) -> tuple[TrainState, dict[str, torch.Tensor]]:
    from safetensors.torch import load_file

    from fhtp.models.checkpoint import read_checkpoint_metadata

    if not (run_dir / LAST).is_file():
        raise RunError(f"{run_dir}: no {LAST} to resume from (start without --resume)")
    meta = read_checkpoint_metadata(run_dir / LAST)
    state = load_train_state(run_dir / LAST_STATE)
    saved_epoch = json.loads(meta.get("extra") or "{}").get("epoch")
    if saved_epoch != state.epoch:
        raise RunError(f"{run_dir}: {LAST} is from epoch {saved_epoch} but {LAST_STATE} from epoch {state.epoch}")
    return state, load_file(str(run_dir / LAST))


def read_run_config(run_dir: str | Path) -> dict:
    """The run directory's config.json (model, train and data sections)."""
    path = Path(run_dir) / CONFIG_FILE
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RunError(f"{path}: not found; --resume needs a run directory made by fhtp-train") from None
    except (OSError, json.JSONDecodeError) as e:
        raise RunError(f"{path}: unreadable ({e})") from None


def read_metrics(run_dir: str | Path) -> list[dict]:
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]


def _truncate_metrics(path: Path, epochs_done: int) -> None:
    """Drop lines of epochs after the resumed state (written before an interruption)."""
    if not path.is_file():
        return
    keep = [line for line in path.read_text(encoding="utf-8").splitlines()
            if line.strip() and json.loads(line).get("epoch", 0) <= epochs_done]
    path.write_text("".join(line + "\n" for line in keep), encoding="utf-8")


def _seed_everything(seed: int) -> None:
    import random

    import numpy as np

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def _progress(loader, desc: str, enabled: bool):
    if not enabled:
        return loader
    from tqdm import tqdm

    # On a terminal the bar redraws in place; in a log file it writes a line every 30 s.
    tty = sys.stderr.isatty()
    return tqdm(loader, desc=desc, leave=False, dynamic_ncols=True, mininterval=0.5 if tty else 30.0)


def _loss_text(means: dict[str, float]) -> str:
    short = {"total": "loss", "action": "act", "pose2d": "2d", "depth": "z", "object": "obj", "hand_type": "type",
             "heatmap": "hm"}
    return " ".join(f"{short[k]} {means[k]:.3f}" for k in (*LOSS_KEYS, "heatmap") if k in means)


def _epoch_text(line: dict, epochs: int, improved: bool) -> str:
    lr = f"{line['lr']:.2g}"
    if f"{line.get('lr_end', line['lr']):.2g}" != lr:
        lr += f"->{line['lr_end']:.2g}"
    text = f"epoch {line['epoch']}/{epochs} ({line.get('stage', 'clips')})  {_loss_text(line['train'])}  lr {lr}  {line['epoch_s']:.0f} s"
    speed = line.get("fp32_matmul_gflops")
    if speed:
        text += f" (fp32 matmul {'/'.join(f'{v:.0f}' for v in speed)} GFLOP/s)"
    val = line.get("val")
    if val:
        def pct(x):
            return "n/a" if x is None else f"{100 * x:.1f}%"

        def mm(x):
            return "n/a" if x is None else f"{x:.1f} mm"

        def px(x):
            return "n/a" if x is None else f"{x:.1f} px"

        text += (f"  | val action {pct(val['action_video_acc'])} (window {pct(val['action_window_acc'])})"
                 f"  hand type {pct(val['hand_type_acc'])}  object {pct(val['object_acc'])}  MEPE {mm(val['mepe_mm'])}"
                 f" (RA {mm(val.get('mepe_ra_mm'))})  2D {px(val.get('mean_2d_err_px'))}")
    return text + ("  *best*" if improved else "")
