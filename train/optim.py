"""How a model is optimised: the training settings (separate from FHTPConfig, which
describes the model alone), their per-preset defaults, and the optimizer and schedule.

The paper (HTT, FHTP): Adam, lr 3e-5, divided by 10 every 15 epochs, 45 epochs, batch 4,
BatchNorm statistics of the pretrained backbone frozen (FHTPConfig.freeze_backbone_bn).
The tiny preset trains from scratch (no ImageNet weights here), which needs a larger
learning rate and a shorter schedule; its values are below and in the README.
"""
from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass

import torch

from fhtp.models.config import ConfigError, _coerce


@dataclass
class TrainConfig:
    epochs: int = 45
    batch_size: int = 4  # clips per step and per process (DDP: global batch = batch_size * world size)
    lr: float = 3e-5
    lr_step_epochs: int = 15  # multiply the learning rate by lr_gamma every lr_step_epochs epochs
    lr_gamma: float = 0.1
    weight_decay: float = 0.0
    grad_clip_norm: float = 1.0  # max global L2 norm of the gradients; 0 turns clipping off
    workers: int = 2  # DataLoader worker processes per rank
    seed: int = 0
    amp: bool = False  # autocast: float16 + GradScaler on CUDA, bfloat16 on CPU
    val_every: int = 1  # validate every n-th epoch (and always after the last)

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

    def replace(self, **changes) -> "TrainConfig":
        return TrainConfig.from_dict({**self.to_dict(), **{k: v for k, v in changes.items() if v is not None}})


# The tiny preset trains from scratch (no ImageNet weights here) on 2 CPU cores: a larger
# learning rate (3e-5 barely moves a random-init network in the minutes it has), /10 for
# the last epochs, batch 4 (more steps per minute than 8).
TRAIN_PRESETS: dict[str, dict] = {
    "paper-fpha": {},
    "paper-h2o": {},
    "tiny": {"epochs": 8, "batch_size": 4, "lr": 1e-3, "lr_step_epochs": 6},
}


def train_preset(name: str) -> TrainConfig:
    """The training settings that go with a model preset."""
    return TrainConfig.from_dict(TRAIN_PRESETS.get(name, {}), source=f"training preset {name}")


def build_optimizer(model: torch.nn.Module, cfg: TrainConfig) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.StepLR]:
    """Adam over the trainable parameters and the step schedule (stepped once per epoch)."""
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    return optimizer, scheduler
