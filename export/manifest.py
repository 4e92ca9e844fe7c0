"""The manifest facts of a model: everything a consumer needs besides the graphs.

`model_manifest` fills every field that follows from the model, its labels and the
checkpoint's extra dict; export adds files, parity, quantization and precisions.
"""
from __future__ import annotations

import datetime as _dt
import platform
from importlib import metadata as _metadata

from fhtp.models.checkpoint import Labels
from fhtp.models.network import FHTP
from fhtp.models.taxonomy import Taxonomy
from fhtp.runtime.bundle import TEXT_TABLE_INITIALIZER, HandsSpec, InputSpec, LabelSpec, Manifest, StreamSpec
from fhtp.runtime.skeleton import BONES, JOINT_NAMES, JOINTS_PER_HAND, hand_names

from .errors import ExportError

# FPHA's colour camera (the dataset's published intrinsics at 1920x1080): the default when a
# checkpoint does not say which camera its training data came from.
FPHA_INTRINSICS = {"fx": 1395.749023, "fy": 1395.749268, "cx": 935.732544, "cy": 540.681030,
                   "width": 1920, "height": 1080}
INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height")
VERSIONED_PACKAGES = ("fhtp", "torch", "timm", "onnx", "onnxscript", "onnxruntime", "numpy")


def default_intrinsics(extra: dict | None) -> dict:
    """The checkpoint's {fx, fy, cx, cy, width, height} (extra["default_intrinsics"]) or FPHA's."""
    given = (extra or {}).get("default_intrinsics")
    if given is None:
        return dict(FPHA_INTRINSICS)
    try:
        values = {key: float(given[key]) for key in INTRINSICS_KEYS}
    except (KeyError, TypeError, ValueError):
        raise ExportError(f"checkpoint extra default_intrinsics={given!r}: needs numbers for "
                          f"{', '.join(INTRINSICS_KEYS)}") from None
    if min(values.values()) <= 0:
        raise ExportError(f"checkpoint extra default_intrinsics={given!r}: every value must be positive")
    values["width"], values["height"] = int(values["width"]), int(values["height"])
    return values


def intrinsics_at_input(intrinsics: dict, width: int, height: int) -> list[list[float]]:
    """The 3x3 matrix of `intrinsics` scaled from its own resolution to width x height
    (a plain resize, as the runtime does once the aspect ratio matches)."""
    sx, sy = width / intrinsics["width"], height / intrinsics["height"]
    return [[intrinsics["fx"] * sx, 0.0, intrinsics["cx"] * sx],
            [0.0, intrinsics["fy"] * sy, intrinsics["cy"] * sy],
            [0.0, 0.0, 1.0]]


def package_versions() -> dict:
    versions = {"python": platform.python_version()}
    for name in VERSIONED_PACKAGES:
        try:
            versions[name] = _metadata.version(name)
        except _metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def model_manifest(model: FHTP, labels: Labels, taxonomy: Taxonomy, extra: dict | None = None) -> Manifest:
    """The manifest of `model` before export: config, labels, taxonomy, input, stream, hands,
    default intrinsics, text table, graph widths, versions and creation time."""
    cfg = model.cfg
    try:
        labels.check(cfg)
    except ValueError as e:
        raise ExportError(f"labels: {e}") from None
    typed = hand_names(cfg.num_hands)[-cfg.num_typed_hands:]
    if cfg.hand_type_feature == "text":
        table = model.hand_type_text_table
        text_table = {"source": model.text_table_source, "rows": int(table.shape[0]), "dim": int(table.shape[1]),
                      "prompt": cfg.text_prompt, "encoder": cfg.text_encoder, "initializer": TEXT_TABLE_INITIALIZER}
    else:
        text_table = {"source": None, "rows": 0, "dim": 0, "prompt": cfg.text_prompt, "encoder": None,
                      "initializer": None}
    return Manifest(
        config=cfg.to_dict(),
        labels=LabelSpec(tuple(labels.actions), tuple(labels.objects), tuple(labels.hand_types)),
        taxonomy=taxonomy.to_dict(),
        input=InputSpec(cfg.input_width, cfg.input_height, cfg.color_order, "NHWC", "uint8", tuple(cfg.input_mean),
                        tuple(cfg.input_std), "in graph: (pixel / 255 - mean) / std"),
        stream=StreamSpec(cfg.spacing, cfg.segment_length, cfg.clip_length),
        hands=HandsSpec(cfg.num_hands, hand_names(cfg.num_hands), typed, JOINTS_PER_HAND, JOINT_NAMES, BONES),
        default_intrinsics=default_intrinsics(extra),
        text_table=text_table,
        feature_width=cfg.d_model,  # the encoder projects F_I to d_model, and the local graph's tokens are d_model wide
        token_width=cfg.d_model,
        versions=package_versions(),
        created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    )
