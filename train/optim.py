"""How a model is optimised: the training settings (separate from FHTPConfig, which
describes the model alone), their per-preset defaults, and the optimizer and schedule.

The paper (HTT, FHTP): Adam, lr 3e-5, divided by 10 every 15 epochs, 45 epochs, batch 4,
BatchNorm statistics of the pretrained backbone frozen (FHTPConfig.freeze_backbone_bn).
The tiny preset trains from scratch (no ImageNet weights here), which needs a larger
learning rate and a shorter schedule; its values are below and in the README.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass

import torch

from fhtp.models.config import ConfigError, _coerce


SCHEDULES = ("step", "cosine")
# What runs saved before a setting existed trained with, where its default is now another:
# each process's own BatchNorm statistics (sync_batchnorm came, off, then on by default).
SETTINGS_BEFORE_THEY_EXISTED = {"sync_batchnorm": False}


@dataclass
class TrainConfig:
    epochs: int = 45
    batch_size: int = 4  # clips per step and per process (DDP: global batch = batch_size * world size)
    lr: float = 3e-5
    lr_step_epochs: int = 15  # multiply the learning rate by lr_gamma every lr_step_epochs epochs
    lr_gamma: float = 0.1
    # step: lr * lr_gamma every lr_step_epochs (the paper's). cosine: linear warm-up over
    # warmup_epochs, then a cosine decay to lr * min_lr_ratio at the last step (per step).
    schedule: str = "step"
    warmup_epochs: float = 0.0
    min_lr_ratio: float = 0.01
    ema_decay: float = 0.0  # > 0: validate and ship an exponential moving average of the weights
    # The first frame_epochs of the epochs are a single-frame stage: batches of
    # frame_batch_size independent frames (one pass over the sampled frames per epoch), each
    # through encoder, local transformer and heads alone, with every loss but the action's.
    frame_epochs: int = 0
    frame_batch_size: int = 64
    # > 0: the clip stage keeps single-frame batches in its mix, one after every
    # frame_mix_every clip batches (drawn from the same single-frame view), so that the pose
    # learned on single frames is still trained on batches of many hands; 0 = clips alone.
    frame_mix_every: int = 0
    # > 0: the training-only joint-heatmap head (fhtp.train.heatmap) on the backbone's
    # stride-16 map, its loss weighted by this; never exported.
    heatmap_weight: float = 0.0
    # Share of the training clips whose hands are re-coloured to another of the generator's
    # skin tones (fhtp.train.data.augment; a generated tree only); 0 = off.
    skin_tone_prob: float = 0.0
    weight_decay: float = 0.0
    grad_clip_norm: float = 1.0  # max global L2 norm of the gradients; 0 turns clipping off
    workers: int = 2  # DataLoader worker processes per rank
    seed: int = 0
    amp: bool = False  # autocast: float16 + GradScaler on CUDA, bfloat16 on CPU (AMX-BF16 where present)
    channels_last: bool = False  # the backbone's weights and activations in NHWC (oneDNN's fast convolutions)
    val_every: int = 1  # validate every n-th epoch (and always after the last)
    # Several processes: BatchNorm's batch statistics over every process's share of the batch
    # (fhtp.train.synced_batchnorm), so N processes train as one (per process, two demo runs lost
    # 1.3-2.0 mm of MEPE: README, Results); no effect on one process.
    sync_batchnorm: bool = True

    def validate(self) -> "TrainConfig":
        def need(cond: bool, name: str, why: str) -> None:
            if not cond:
                raise ConfigError(f"training setting {name}={getattr(self, name)!r}: {why}")

        need(self.epochs >= 1, "epochs", "must be at least 1")
        need(self.batch_size >= 1, "batch_size", "must be at least 1")
        need(self.lr > 0, "lr", "must be positive")
        need(self.lr_step_epochs >= 1, "lr_step_epochs", "must be at least 1")
        need(0 < self.lr_gamma <= 1, "lr_gamma", "must be in (0, 1]")
        need(self.weight_decay >= 0, "weight_decay", "must be >= 0")
        need(self.grad_clip_norm >= 0, "grad_clip_norm", "must be >= 0 (0 = off)")
        need(self.workers >= 0, "workers", "must be >= 0")
        need(self.val_every >= 1, "val_every", "must be at least 1")
        need(self.schedule in SCHEDULES, "schedule", f"must be one of {', '.join(SCHEDULES)}")
        need(0 <= self.warmup_epochs < self.epochs or self.warmup_epochs == 0, "warmup_epochs",
             "must be >= 0 and below epochs")
        need(0 <= self.min_lr_ratio <= 1, "min_lr_ratio", "must be in [0, 1]")
        need(0 <= self.ema_decay < 1, "ema_decay", "must be in [0, 1) (0 = off)")
        need(0 <= self.frame_epochs < self.epochs, "frame_epochs", "must be >= 0 and below epochs")
        need(self.frame_batch_size >= 1, "frame_batch_size", "must be at least 1")
        need(self.frame_mix_every >= 0, "frame_mix_every", "must be >= 0 (0 = off)")
        need(self.heatmap_weight >= 0, "heatmap_weight", "must be >= 0 (0 = off)")
        need(0 <= self.skin_tone_prob <= 1, "skin_tone_prob", "must be in [0, 1] (0 = off)")
        return self

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "training settings") -> "TrainConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{source}: unknown training setting(s): {', '.join(unknown)}")
        hints = typing.get_type_hints(cls)
        return cls(**{k: _coerce(k, v, hints[k], source) for k, v in data.items()}).validate()

    @classmethod
    def from_saved(cls, data: dict, source: str) -> "TrainConfig":
        """A run's saved settings (its config.json). A setting added after the run was saved, whose
        default now differs from what training did before it existed, takes that earlier value:
        a resume goes on training the run's own way."""
        return cls.from_dict({**SETTINGS_BEFORE_THEY_EXISTED, **data}, source=source)

    def replace(self, **changes) -> "TrainConfig":
        return TrainConfig.from_dict({**self.to_dict(), **{k: v for k, v in changes.items() if v is not None}})

    def with_epochs(self, epochs: int | None, frame_epochs: int | None = None, **changes) -> "TrainConfig":
        """These settings with `epochs` in total (None: as they are) and the other changes; without
        frame_epochs, a new epoch count keeps this config's share of single-frame epochs."""
        if epochs is not None and frame_epochs is None:
            frame_epochs = int(self.frame_epochs * epochs / self.epochs)
        return self.replace(epochs=epochs, frame_epochs=frame_epochs, **changes)

    def schedule_text(self) -> str:
        """The epochs and the learning-rate schedule in words, for logs and table headers."""
        stages = (f"{self.frame_epochs} single-frame + {self.epochs - self.frame_epochs} clip epochs"
                  if self.frame_epochs else f"{self.epochs} epochs")
        if self.frame_mix_every:
            stages += f" (a single-frame batch after every {self.frame_mix_every} clip batches)"
        if self.schedule == "cosine":
            lr = f"lr {self.lr:g}, {self.warmup_epochs:g}-epoch warm-up, cosine to {self.lr * self.min_lr_ratio:g}"
        else:
            lr = f"lr {self.lr:g}, /{1 / self.lr_gamma:g} every {self.lr_step_epochs} epochs"
        return f"{stages}, {lr}"


# The tiny preset trains from scratch (no ImageNet weights here) on 2 CPU cores: first a
# single-frame stage (batches of 64 independent frames: BatchNorm and the pose head see
# many hands per step instead of 4 clips' worth), then clips; a larger learning rate (3e-5
# barely moves a random-init network in the time it has) with a short warm-up and one
# cosine decay over both stages, an EMA of the weights, the training-only heatmap head
# (fhtp.train.heatmap), batch 4 clips, one loader worker (0 workers trains the same weights; on
# 2 cores it was 1.5x faster on single frames of a tree whose 10 GB frame cache fits in memory,
# and slower in one measurement on the demo tree, whose 25 GB do not beside 24 GB:
# fhtp.benchmarks.train_loop_throughput, README). 14 epochs, the first 8 on single
# frames: the pose is learned there (the clip stage at a high learning rate gives part of it
# back), the action in the clip stage; with the allocator settings (fhtp.train.allocator) 14
# epochs fit the budget that 10 filled before.
# lr 2e-3, not 1e-3 or 3e-3; the 256x144 input (tiny.json), not 192x108; float32, because
# MobileNetV3-small's depthwise convolutions gain nothing from bf16 (nor from channels-last);
# validation every second epoch (a pass costs about 19 s). The runs behind each
# choice and their figures: README, "Results on the generated benchmark" and the
# train-throughput table. The paper presets' ResNet-18 is dense convolutions, which
# channels-last + bf16 autocast runs more than twice as fast as float32 where the CPU has bf16
# (the same table).
TRAIN_PRESETS: dict[str, dict] = {
    "paper-fpha": {"channels_last": True, "amp": True},
    "paper-h2o": {"channels_last": True, "amp": True},
    "tiny": {"epochs": 14, "frame_epochs": 8, "batch_size": 4, "workers": 1, "lr": 2e-3, "schedule": "cosine",
             "warmup_epochs": 0.25, "ema_decay": 0.998, "heatmap_weight": 0.1, "val_every": 2},
}


def train_preset(name: str) -> TrainConfig:
    """The training settings that go with a model preset."""
    return TrainConfig.from_dict(TRAIN_PRESETS.get(name, {}), source=f"training preset {name}")


def per_step_schedule(cfg: TrainConfig) -> bool:
    """Whether the schedule advances after every optimizer step (cosine) or every epoch (step)."""
    return cfg.schedule == "cosine"


def lr_factor(cfg: TrainConfig, step: int, total_steps: int, warmup_steps: int) -> float:
    """The cosine schedule's multiplier of cfg.lr after `step` optimizer steps of total_steps."""
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return cfg.min_lr_ratio + (1.0 - cfg.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_optimizer(model: torch.nn.Module, cfg: TrainConfig, steps_per_epoch: list[int] | None = None,
                    extra: torch.nn.Module | None = None):
    """Adam over the trainable parameters (the model's, then those of `extra`, a training-only
    head) and the schedule: StepLR stepped once per epoch (schedule=step), or warm-up + cosine
    stepped after every optimizer step (schedule=cosine; steps_per_epoch, one count per epoch,
    sizes it; warm-up counts the first epoch's steps)."""
    modules = [model] + ([extra] if extra is not None else [])
    params = [p for m in modules for p in m.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    if cfg.schedule == "cosine":
        steps = steps_per_epoch or [1] * cfg.epochs
        total, warmup = sum(steps), int(round(cfg.warmup_epochs * steps[0]))
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_factor(cfg, step, total, warmup))
    else:
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    return optimizer, scheduler
