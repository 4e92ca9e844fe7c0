"""Models and bundles for the export and quantization tests (helpers only, no tests): small, seeded."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from fhtp.models.checkpoint import Labels
from fhtp.models.network import FHTP
from fhtp.models.taxonomy import load_taxonomy
from fhtp.runtime.bundle import Manifest
from support import small_config


@dataclass
class ExportedModel:
    model: FHTP  # eval mode, the weights the bundle was made from
    labels: Labels
    folder: Path
    manifest: Manifest
    log: list[str]


def padded_random_batch(cfg, batch: int, seed: int) -> dict[str, torch.Tensor]:
    """The benchmark's random clip batch (the clip-batch contract's keys, in-range targets) with
    the last clip's final half-segment padded, so training steps see padding too."""
    from fhtp.benchmarks.train_throughput import random_batch

    out = random_batch(cfg, batch, seed)
    out["valid"][-1, cfg.clip_length - cfg.segment_length // 2:] = False
    return out


def briefly_trained(cfg, steps: int = 4, seed: int = 0) -> FHTP:
    """A model after a few Adam steps on random labelled clips: weights and BatchNorm statistics
    away from their initial values (so parity is not checked on an untouched init only)."""
    from fhtp.train.losses import fhtp_loss

    torch.manual_seed(seed)
    model = FHTP(cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    for step in range(steps):
        batch = padded_random_batch(cfg, 2, seed + step)
        out = model(batch["frames"], batch["valid"], batch["intrinsics"])
        loss = fhtp_loss(out, batch, cfg)["total"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return model.eval()


def random_model(cfg, seed: int = 0) -> FHTP:
    torch.manual_seed(seed)
    return FHTP(cfg).eval()


def export_model(model: FHTP, folder: Path, **kwargs) -> ExportedModel:
    from fhtp.export import export_bundle

    labels = Labels.generic(model.cfg)
    log: list[str] = []
    manifest = export_bundle(model, labels, load_taxonomy(), folder, log=log.append, **kwargs)
    return ExportedModel(model, labels, Path(folder), manifest, log)


def export_config(num_hands: int = 1, **overrides):
    """support.small_config with dropout so train/eval differ (export must use eval)."""
    return small_config(num_hands=num_hands, **{"dropout": 0.1, **overrides})
