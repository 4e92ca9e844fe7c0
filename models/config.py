"""FHTPConfig: one typed description of a model, saved as JSON with every checkpoint.

Presets are data (`presets/*.json` beside this file): each holds only the fields that
differ from the dataclass defaults, which are the paper's (HTT's) FPHA settings.
"""
from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from pathlib import Path

from fhtp.runtime.errors import FhtpError

PRESET_DIR = Path(__file__).with_name("presets")
JOINTS_PER_HAND = 21
HAND_TYPE_FEATURES = ("none", "aux", "probs", "text")
HAND_TYPE_INPUTS = ("local", "image")
ENCODER_POOLS = ("avg", "flatten")
OUTPUT_STRIDES = (8, 16, 32)
CUES = ("hand_feature", "pose", "object")  # F_H, F_P, F_O
# Cue names of older configs and checkpoints, read as today's: "image" was F_H (not the
# image feature F_I that hand_type_input="image" means).
RENAMED_CUES = {"image": "hand_feature"}
TEXT_ENCODERS = ("clip", "minilm", "onehot")


class ConfigError(FhtpError, ValueError):
    """A config value, override or preset is invalid; the message names the field."""


@dataclass
class FHTPConfig:
    # --- input: what the encoder graph receives and how it normalises it ---
    input_width: int = 480
    input_height: int = 270
    color_order: str = "RGB"
    # normalised = (pixel / 255 - input_mean) / input_std, per channel in color_order.
    # HTT's x/255 - 0.5 is mean 0.5, std 1.
    input_mean: tuple[float, float, float] = (0.5, 0.5, 0.5)
    input_std: tuple[float, float, float] = (1.0, 1.0, 1.0)

    # --- per-frame encoder ---
    backbone: str = "resnet18"  # a timm model name
    # None: random init. A path: a local weights file. "cache": timm's local cache only.
    backbone_pretrained: str | None = None
    # HTT keeps the backbone's BatchNorm statistics frozen; that needs pretrained
    # statistics, so presets trained from scratch turn it off.
    freeze_backbone_bn: bool = True
    # The final map's stride: 32 (the backbone as built) or 16 or 8, where the stages past it
    # keep their resolution and dilate their convolutions instead (DeepLab's atrous
    # convolution), so each layer sees as far as before and the pooled map is finer.
    backbone_output_stride: int = 32
    # How the final feature map becomes one vector. avg: global average pooling (HTT).
    # flatten: a 1x1 convolution to encoder_flatten_channels, then the map is flattened and
    # projected, keeping where things are in the frame: a backbone trained from scratch
    # (no ImageNet weights here) learns hand position far faster that way.
    encoder_pool: str = "avg"
    encoder_flatten_channels: int = 32
    # Attention pooling at the backbone's stride-16 stage, added to the pooled vector: each of
    # encoder_attention_maps learned maps (a spatial softmax) pools encoder_attention_channels
    # features where it looks, a soft crop at twice the final map's resolution. The hand types
    # of one object differ by a finger, which the stride-32 map blurs away. 0: off.
    encoder_attention_maps: int = 0
    encoder_attention_channels: int = 32

    # --- transformers (local: short-term pose/object/hand type; global: action) ---
    d_model: int = 512
    num_heads: int = 8
    local_layers: int = 2
    global_layers: int = 2
    ff_dim: int = 2048
    dropout: float = 0.1
    segment_length: int = 16  # k: frames per local segment
    clip_length: int = 128  # K: frames per global window
    spacing: int = 2  # take every spacing-th video frame

    # --- label spaces ---
    num_hands: int = 1  # 1 (right hand, FPHA) or 2 (left then right, H2O)
    num_objects: int = 26
    num_actions: int = 45
    num_hand_types: int = 31
    taxonomy: str | None = None  # path to a taxonomy file; None = the bundled one

    # --- the functional hand-type prior and the global cues (paper, Table 3) ---
    # none: HTT (no hand-type head); aux: auxiliary loss only; probs: the probability
    # vector joins the global input; text: the text embedding of the argmax type joins it.
    hand_type_feature: str = "text"
    # local: classify hand type from the local transformer output F_H (the paper);
    # image: from the per-frame encoder feature F_I (the official FHTP code).
    hand_type_input: str = "local"
    global_cues: tuple[str, ...] = CUES  # which of F_H, F_P, F_O enter F_agg
    # Two hands with a hand type for the right hand only (the official H2O FHTP model).
    hand_type_right_only: bool = False

    # --- the text-embedding table of the hand-type names ---
    text_encoder: str = "clip"  # clip | minilm | onehot
    text_model: str = "ViT-B-32"  # open_clip architecture (clip only)
    text_pretrained: str = "openai"  # open_clip tag (from the local cache) or a weights file
    text_prompt: str = "{name}"  # may use {name} and {description}
    text_dim: int = 512  # E; set from the encoder when the table is built

    # --- 2.5D pose decoding (HTT) ---
    pose_scale_px: float = 100.0  # 2D = pose_scale_px * (u, v) + image centre
    depth_scale: float = 1e-4  # z = fx * s * depth_scale + depth_offset_m
    depth_offset_m: float = 0.4
    # > 0: the offset is depth_offset_m where fx = depth_offset_fx_ratio * input_width (the focal
    # length as a multiple of the width, so it follows the input size) and scales with fx,
    # z = fx * (s * depth_scale + depth_offset_m / (depth_offset_fx_ratio * input_width)): s is then a
    # function of the image alone (z / fx, the hand's inverse apparent size), so a zoomed image or
    # another camera decodes to its own depth; 0: HTT's constant offset in metres.
    depth_offset_fx_ratio: float = 0.0

    # --- loss weights (paper eq. 1, 2, 4, 5) ---
    lambda_action: float = 1.0
    lambda_pose: float = 1.0
    lambda_depth: float = 1.0
    lambda_object: float = 1.0
    lambda_hand_type: float = 1.0

    preset: str = field(default="paper-fpha", compare=False)

    # ---------------------------------------------------------------- derived facts
    @property
    def num_joints(self) -> int:
        """J: joints over all hands (21 or 42)."""
        return JOINTS_PER_HAND * self.num_hands

    @property
    def segments_per_clip(self) -> int:
        return self.clip_length // self.segment_length

    @property
    def num_typed_hands(self) -> int:
        """Hn: hands that get a hand type (the last, right, hand alone when right-only)."""
        return 1 if self.hand_type_right_only else self.num_hands

    @property
    def has_hand_type_head(self) -> bool:
        return self.hand_type_feature != "none"

    @property
    def hand_type_cue(self) -> bool:
        return self.hand_type_feature in ("probs", "text")

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) of the frames the encoder takes."""
        return (self.input_width, self.input_height)

    # ---------------------------------------------------------------- checks
    def validate(self) -> "FHTPConfig":
        def need(cond: bool, name: str, why: str) -> None:
            if not cond:
                raise ConfigError(f"config {name}={getattr(self, name)!r}: {why}")

        need(self.input_width >= 32 and self.input_height >= 32, "input_width", "input must be at least 32x32")
        need(self.color_order in ("RGB", "BGR"), "color_order", "must be RGB or BGR")
        need(len(self.input_mean) == 3 and len(self.input_std) == 3, "input_mean", "mean and std need 3 values")
        need(all(s > 0 for s in self.input_std), "input_std", "must be positive")
        need(self.backbone_output_stride in OUTPUT_STRIDES, "backbone_output_stride",
             f"must be one of {', '.join(map(str, OUTPUT_STRIDES))}")
        need(self.encoder_pool in ENCODER_POOLS, "encoder_pool", f"must be one of {', '.join(ENCODER_POOLS)}")
        need(self.encoder_flatten_channels >= 1, "encoder_flatten_channels", "must be positive")
        need(self.encoder_attention_maps >= 0, "encoder_attention_maps", "must be 0 (off) or positive")
        need(self.encoder_attention_channels >= 1, "encoder_attention_channels", "must be positive")
        need(self.d_model > 0 and self.d_model % self.num_heads == 0, "d_model", "must be a positive multiple of num_heads")
        need(self.local_layers >= 1 and self.global_layers >= 1, "local_layers", "each transformer needs at least one layer")
        need(0.0 <= self.dropout < 1.0, "dropout", "must be in [0, 1)")
        need(self.segment_length >= 1, "segment_length", "must be at least 1")
        need(self.clip_length % self.segment_length == 0, "clip_length", f"must be a multiple of segment_length ({self.segment_length})")
        need(self.spacing >= 1, "spacing", "must be at least 1")
        need(self.num_hands in (1, 2), "num_hands", "must be 1 or 2")
        need(self.num_objects >= 1 and self.num_actions >= 1, "num_actions", "need at least one action and one object")
        need(self.num_hand_types >= 1, "num_hand_types", "must be at least 1")
        need(self.hand_type_feature in HAND_TYPE_FEATURES, "hand_type_feature", f"must be one of {', '.join(HAND_TYPE_FEATURES)}")
        need(self.hand_type_input in HAND_TYPE_INPUTS, "hand_type_input", f"must be one of {', '.join(HAND_TYPE_INPUTS)}")
        need(all(c in CUES for c in self.global_cues), "global_cues", f"each cue must be one of {', '.join(CUES)}")
        need(len(set(self.global_cues)) == len(self.global_cues), "global_cues", "lists a cue twice")
        need(bool(self.global_cues) or self.hand_type_cue, "global_cues", "the global input needs at least one cue")
        need(self.text_encoder in TEXT_ENCODERS, "text_encoder", f"must be one of {', '.join(TEXT_ENCODERS)}")
        need(self.text_dim >= 1, "text_dim", "must be positive")
        need(self.pose_scale_px > 0 and self.depth_scale > 0, "pose_scale_px", "pose scales must be positive")
        need(self.depth_offset_fx_ratio >= 0, "depth_offset_fx_ratio", "must be >= 0 (0: a constant offset)")
        return self

    # ---------------------------------------------------------------- (de)serialisation
    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "FHTPConfig":
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(f"{source}: unknown config field(s): {', '.join(unknown)}")
        hints = typing.get_type_hints(cls)
        if isinstance(data.get("global_cues"), (list, tuple)):
            data = {**data, "global_cues": [RENAMED_CUES.get(c, c) for c in data["global_cues"]]}
        values = {k: _coerce(k, v, hints[k], source) for k, v in data.items()}
        return cls(**values).validate()

    @classmethod
    def from_json(cls, text: str, source: str = "config") -> "FHTPConfig":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ConfigError(f"{source}: not valid JSON ({e})") from None
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: a config must be a JSON object")
        return cls.from_dict(data, source)

    def replace(self, **changes) -> "FHTPConfig":
        return FHTPConfig.from_dict({**self.to_dict(), **changes})

    def with_overrides(self, overrides: typing.Iterable[str]) -> "FHTPConfig":
        """Apply `key=value` strings (the CLI's --set); values parse as JSON, else as text."""
        changes: dict = {}
        for item in overrides:
            key, sep, raw = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise ConfigError(f"--set {item!r}: expected key=value")
            try:
                value = json.loads(raw)
            except json.JSONDecodeError:
                value = raw
            if isinstance(value, str) and "," in value and key in ("input_mean", "input_std", "global_cues"):
                value = [v.strip() for v in value.split(",") if v.strip()]
            changes[key] = value
        return FHTPConfig.from_dict({**self.to_dict(), **changes}, source="--set")


def available_presets() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.json"))


def preset_config(name: str, **overrides) -> FHTPConfig:
    """The named preset (paper-fpha, paper-h2o, tiny), with optional field overrides."""
    path = PRESET_DIR / f"{name}.json"
    if not path.is_file():
        raise ConfigError(f"unknown preset {name!r}; choose one of: {', '.join(available_presets())}")
    data = json.loads(path.read_text(encoding="utf-8"))
    data.pop("description", None)
    return FHTPConfig.from_dict({**data, "preset": name, **overrides}, source=f"preset {name}")


def _coerce(name: str, value, hint, source: str):
    """Turn a JSON value into the field's type, with an error that names the field."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    try:
        if hint is bool:
            if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
                return value.lower() in ("true", "1", "yes")
            if not isinstance(value, bool):
                raise TypeError
            return value
        if hint is int:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise TypeError
            return int(value)
        if hint is float:
            if isinstance(value, bool):
                raise TypeError
            return float(value)
        if hint is str:
            if not isinstance(value, str):
                raise TypeError
            return value
        if origin is tuple:
            if isinstance(value, str):
                value = [v for v in value.split(",") if v]
            item = args[0]
            return tuple(float(v) if item is float else str(v) for v in value)
        if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)) and type(None) in args:
            if value is None or (isinstance(value, str) and value.lower() in ("none", "null", "")):
                return None
            inner = next(a for a in args if a is not type(None))
            return _coerce(name, value, inner, source)
    except (TypeError, ValueError):
        pass
    else:
        return value
    raise ConfigError(f"{source}: field {name} expects {getattr(hint, '__name__', str(hint))}, got {value!r}")
