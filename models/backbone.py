"""The per-frame encoder: a timm backbone, global average pooling, and a projection to
d_model when the backbone's width differs (ResNet-18's 512 needs none)."""
from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from .config import ConfigError, FHTPConfig


class BackboneWeightsError(ConfigError):
    """Pretrained backbone weights were asked for and are not available locally."""


def create_backbone(cfg: FHTPConfig) -> nn.Module:
    """The timm model named by cfg.backbone, without its classifier.

    cfg.backbone_pretrained: None (random init), a local weights file, or "cache"
    (timm's local Hugging Face cache, never the network).
    """
    import timm

    if not timm.is_model(cfg.backbone):
        raise ConfigError(f"config backbone={cfg.backbone!r}: not a timm model name")
    source = cfg.backbone_pretrained
    if source is None:
        return timm.create_model(cfg.backbone, pretrained=False, num_classes=0)
    if source == "cache":
        # Offline: timm looks in the local cache and fails rather than downloading.
        old = os.environ.get("HF_HUB_OFFLINE")
        os.environ["HF_HUB_OFFLINE"] = "1"
        try:
            return timm.create_model(cfg.backbone, pretrained=True, num_classes=0)
        except Exception as e:  # timm raises several types for a missing cache entry
            raise BackboneWeightsError(
                f"config backbone_pretrained=cache: no local copy of {cfg.backbone} weights in the "
                f"timm/Hugging Face cache ({type(e).__name__}); pass backbone_pretrained=/path/to/weights instead"
            ) from None
        finally:
            if old is None:
                os.environ.pop("HF_HUB_OFFLINE", None)
            else:
                os.environ["HF_HUB_OFFLINE"] = old
    path = Path(source)
    if not path.is_file():
        raise BackboneWeightsError(f"config backbone_pretrained={source!r}: file not found")
    model = timm.create_model(cfg.backbone, pretrained=False, num_classes=0)
    state = load_weights_file(path)
    state = {k: v for k, v in state.items() if not k.startswith(("fc.", "classifier.", "head.fc."))}
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise BackboneWeightsError(
            f"{path}: weights do not fit {cfg.backbone}: missing {sorted(missing)[:5]}, unexpected {sorted(unexpected)[:5]}"
        )
    return model


def load_weights_file(path: Path) -> dict[str, torch.Tensor]:
    """A state dict from a safetensors file or a torch file of plain tensors (weights_only)."""
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return load_file(str(path))
    try:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:
        raise BackboneWeightsError(f"{path}: not a weights file of plain tensors ({type(e).__name__}: {e})") from None
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise BackboneWeightsError(f"{path}: expected a state dict of tensors")
    return state


class FrameEncoder(nn.Module):
    """Normalised frames (N, 3, H, W) -> F_I (N, d_model)."""

    def __init__(self, cfg: FHTPConfig):
        super().__init__()
        self.backbone = create_backbone(cfg)
        width = self.backbone.num_features
        self.proj = nn.Identity() if width == cfg.d_model else nn.Linear(width, cfg.d_model)
        self.freeze_bn = cfg.freeze_backbone_bn

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        fmap = self.backbone.forward_features(images)  # (N, C, h, w)
        return self.proj(fmap.mean(dim=(2, 3)))

    def train(self, mode: bool = True) -> "FrameEncoder":
        super().train(mode)
        if mode and self.freeze_bn:
            # HTT freezes the backbone's BatchNorm statistics; the affine terms still learn.
            for m in self.backbone.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self
