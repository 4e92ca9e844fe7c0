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


def random_batch(cfg, batch: int, seed: int) -> dict[str, torch.Tensor]:
    """A labelled clip batch of random frames and random (in-range) targets, the clip-batch contract's keys."""
    g = torch.Generator().manual_seed(seed)
    B, K, J, hands = batch, cfg.clip_length, cfg.num_joints, cfg.num_hands
    fx = float(cfg.input_width)
    intrinsics = torch.tensor([[fx, 0, cfg.input_width / 2], [0, fx, cfg.input_height / 2], [0, 0, 1.0]]).repeat(B, 1, 1)
    joints2d = torch.rand(B, K, J, 2, generator=g) * torch.tensor([cfg.input_width, cfg.input_height])
    depth = 0.3 + 0.3 * torch.rand(B, K, J, generator=g)
    joints3d = torch.stack([(joints2d[..., 0] - cfg.input_width / 2) * depth / fx,
                            (joints2d[..., 1] - cfg.input_height / 2) * depth / fx, depth], dim=-1)
    valid = torch.ones(B, K, dtype=torch.bool)
    valid[-1, K - cfg.segment_length // 2:] = False
    return {
        "frames": torch.randint(0, 256, (B, K, cfg.input_height, cfg.input_width, 3), generator=g, dtype=torch.uint8),
        "valid": valid, "intrinsics": intrinsics, "joints2d": joints2d, "joints3d": joints3d,
        "joints_valid": torch.ones(B, K, hands, dtype=torch.bool),
        "object": torch.randint(0, cfg.num_objects, (B, K), generator=g),
        "hand_type": torch.randint(0, cfg.num_hand_types, (B, K, hands), generator=g),
        "action": torch.randint(0, cfg.num_actions, (B,), generator=g),
    }


def briefly_trained(cfg, steps: int = 4, seed: int = 0) -> FHTP:
    """A model after a few Adam steps on random labelled clips: weights and BatchNorm statistics
    away from their initial values (so parity is not checked on an untouched init only)."""
    from fhtp.train.losses import fhtp_loss

    torch.manual_seed(seed)
    model = FHTP(cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    model.train()
    for step in range(steps):
        batch = random_batch(cfg, 2, seed + step)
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
