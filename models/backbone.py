"""The per-frame encoder: a timm backbone, then global average pooling and a projection to
d_model when the backbone's width differs (ResNet-18's 512 needs none), or spatial
'flatten' pooling (encoder_pool=flatten)."""
from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from .config import ConfigError, FHTPConfig


class BackboneWeightsError(ConfigError):
    """Pretrained backbone weights were asked for and are not available locally."""


def create_backbone(cfg: FHTPConfig) -> nn.Module:
    """The timm model named by cfg.backbone, without its classifier and head.

    cfg.backbone_pretrained: None (random init), a local weights file, or "cache"
    (timm's local Hugging Face cache, never the network).
    """
    import timm

    if not timm.is_model(cfg.backbone):
        raise ConfigError(f"config backbone={cfg.backbone!r}: not a timm model name")
    source = cfg.backbone_pretrained
    if source == "cache":
        model = _from_cache(cfg)
    else:
        if source is not None and not Path(source).is_file():
            raise BackboneWeightsError(f"config backbone_pretrained={source!r}: file not found")
        model = timm.create_model(cfg.backbone, pretrained=False, num_classes=0)
    if cfg.backbone_output_stride != 32:
        dilate_past(model, cfg.backbone_output_stride, cfg.backbone)
    model = _without_head(model, (cfg.input_height, cfg.input_width))
    if source not in (None, "cache"):
        _load_file(model, Path(source), cfg.backbone)
    return model


def _from_cache(cfg: FHTPConfig) -> nn.Module:
    import timm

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


def _load_file(model: nn.Module, path: Path, name: str) -> None:
    """Load a weights file into the trimmed backbone; the file's classifier and head keys
    (modules the backbone no longer has) are ignored, every other key must fit."""
    from .state import load_state_exactly

    state = without_removed_modules(load_weights_file(path), model)
    load_state_exactly(model, state, f"{path}: weights do not fit {name}", BackboneWeightsError)


def removed_modules(backbone: nn.Module) -> set[str]:
    """Names of the backbone's top-level modules replaced by Identity (classifier, unused head)."""
    return {n for n, m in backbone.named_children() if isinstance(m, nn.Identity)}


def without_removed_modules(state: dict[str, torch.Tensor], backbone: nn.Module,
                            prefix: str = "") -> dict[str, torch.Tensor]:
    """state without the keys of the backbone's removed modules (prefix: the backbone's key
    prefix in state). Weights files carry a classifier; checkpoints written before the unused
    head was removed carry it too."""
    dropped = tuple(f"{prefix}{n}." for n in removed_modules(backbone))
    return {k: v for k, v in state.items() if not k.startswith(dropped)} if dropped else state


_PROBE_SIDE = 256  # a multiple of 32: every stage's input size is an exact fraction of it


def dilate_past(model: nn.Module, output_stride: int, name: str) -> None:
    """Make the backbone's final map output_stride instead of 32, in place.

    One probe forward records the stride at each convolution's input. A convolution that
    would take the map past output_stride keeps its dilation and loses its stride; every
    convolution after it (input stride s > output_stride) dilates by s / output_stride, so its
    receptive field stays what it was. Weights are unchanged (a pretrained backbone keeps them).
    """
    probe = torch.zeros(1, 3, _PROBE_SIDE, _PROBE_SIDE)
    input_stride: dict[nn.Module, int] = {}  # each convolution's, in forward order
    pools_past: list[str] = []  # pooling layers that would reduce past output_stride

    def record(name: str, module: nn.Module, inputs: tuple) -> None:
        s = _PROBE_SIDE // inputs[0].shape[-1]
        if isinstance(module, nn.Conv2d):
            input_stride.setdefault(module, s)
        elif s * _stride_of(module) > output_stride:
            pools_past.append(name)

    hooks = [m.register_forward_pre_hook(lambda mod, inputs, name=n: record(name, mod, inputs))
             for n, m in model.named_modules() if isinstance(m, (nn.Conv2d, nn.MaxPool2d, nn.AvgPool2d))]
    was_training = model.training
    try:
        with torch.no_grad():
            model.eval().forward_features(probe)
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    if pools_past:
        raise ConfigError(f"config backbone_output_stride={output_stride}: backbone {name} downsamples by pooling "
                          f"past stride {output_stride} ({pools_past[0]}); use 32")
    for conv, s in input_stride.items():
        own = conv.stride[0]
        if s >= output_stride and own > 1:
            conv.stride = (1, 1)
        if s > output_stride:
            conv.dilation = tuple(d * s // output_stride for d in conv.dilation)
        if type(conv) is nn.Conv2d and not isinstance(conv.padding, str) and (own > 1 or s > output_stride):
            conv.padding = tuple(d * (k - 1) // 2 for d, k in zip(conv.dilation, conv.kernel_size))
    for info in getattr(model, "feature_info", []):
        info["reduction"] = min(info["reduction"], output_stride)
    with torch.no_grad():
        got = _PROBE_SIDE // model.eval().forward_features(probe).shape[-1]
    model.train(was_training)
    if got != output_stride:
        raise ConfigError(f"config backbone_output_stride={output_stride}: backbone {name} still reduces by {got} "
                          "after dilation; use 32")


def _stride_of(pool: nn.Module) -> int:
    s = pool.stride
    return s[0] if isinstance(s, tuple) else s


def _without_head(model: nn.Module, input_hw: tuple[int, int]) -> nn.Module:
    """Replace the top-level modules that forward_features never runs (e.g. MobileNetV3's
    conv_head) by Identity: dead parameters would otherwise sit in every checkpoint and
    leave DistributedDataParallel with gradients it never averages."""
    ran: set[str] = set()
    hooks = [child.register_forward_hook(lambda *_, name=name: ran.add(name))
             for name, child in model.named_children()]
    was_training = model.training
    try:
        with torch.no_grad():
            model.eval().forward_features(torch.zeros(1, 3, *input_hw))
    finally:
        for h in hooks:
            h.remove()
        model.train(was_training)
    for name, child in list(model.named_children()):
        if name not in ran and any(True for _ in child.parameters()):
            setattr(model, name, nn.Identity())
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


def stage_at_stride(backbone: nn.Module, stride: int) -> tuple[int, dict] | None:
    """(index in feature_info, its entry) of the backbone's last stage at `stride`, or None."""
    stages = [(i, info) for i, info in enumerate(getattr(backbone, "feature_info", [])) if info["reduction"] == stride]
    return stages[-1] if stages else None


ATTENTION_STRIDE = 16


class FrameEncoder(nn.Module):
    """Normalised frames (N, 3, H, W) -> F_I (N, d_model).

    encoder_pool=avg: mean over the final map, then a projection when its width differs
    from d_model. encoder_pool=flatten: 1x1 conv to a few channels (`reduce`), flatten the
    (c, h, w) map, project to d_model: the vector keeps the layout of the frame.
    encoder_attention_maps=M > 0 adds attention pooling on the stride-16 map: M spatial
    softmax maps (`attention_logits`) each pool a feature vector (`attention_values`), and
    their projection is added to F_I.
    """

    def __init__(self, cfg: FHTPConfig):
        super().__init__()
        self.backbone = create_backbone(cfg)
        width = self.backbone.num_features
        if cfg.encoder_pool == "flatten":
            with torch.no_grad():
                was_training = self.backbone.training
                fmap = self.backbone.eval().forward_features(torch.zeros(1, 3, cfg.input_height, cfg.input_width))
                self.backbone.train(was_training)
            c = cfg.encoder_flatten_channels
            self.reduce = nn.Sequential(nn.Conv2d(width, c, 1), nn.ReLU())
            self.proj = nn.Linear(c * fmap.shape[2] * fmap.shape[3], cfg.d_model)
        else:
            self.reduce = None
            self.proj = nn.Identity() if width == cfg.d_model else nn.Linear(width, cfg.d_model)
        self.attention_stage = None
        if cfg.encoder_attention_maps:
            stage = stage_at_stride(self.backbone, ATTENTION_STRIDE)
            if stage is None or not hasattr(self.backbone, "forward_intermediates"):
                raise ConfigError(f"config encoder_attention_maps={cfg.encoder_attention_maps}: backbone {cfg.backbone} "
                                  f"has no stage at stride {ATTENTION_STRIDE} to pool from; set it to 0")
            self.attention_stage, info = stage
            m, v = cfg.encoder_attention_maps, cfg.encoder_attention_channels
            self.attention_logits = nn.Conv2d(info["num_chs"], m, 3, padding=1)
            self.attention_values = nn.Sequential(nn.Conv2d(info["num_chs"], v, 1), nn.ReLU())
            self.attention_proj = nn.Linear(m * v, cfg.d_model)
        self.freeze_bn = cfg.freeze_backbone_bn

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if self.attention_stage is None:
            fmap = self.backbone.forward_features(images)  # (N, C, h, w)
        else:
            fmap, (mid,) = self.backbone.forward_intermediates(images, indices=[self.attention_stage])
        if self.reduce is not None:
            pooled = self.proj(self.reduce(fmap).flatten(1))  # (N, c*h*w) -> (N, D)
        else:
            pooled = self.proj(fmap.mean(dim=(2, 3)))
        if self.attention_stage is None:
            return pooled
        weights = self.attention_logits(mid).flatten(2).softmax(dim=-1)  # (N, M, h16*w16), each row sums to 1
        values = self.attention_values(mid).flatten(2)  # (N, V, h16*w16)
        attended = weights @ values.transpose(1, 2)  # (N, M, V)
        return pooled + self.attention_proj(attended.flatten(1))

    def train(self, mode: bool = True) -> "FrameEncoder":
        super().train(mode)
        if mode and self.freeze_bn:
            # HTT freezes the backbone's BatchNorm statistics; the affine terms still learn.
            for m in self.backbone.modules():
                if isinstance(m, nn.modules.batchnorm._BatchNorm):
                    m.eval()
        return self
