"""The key layout of the official HTT and FHTP checkpoints, and its map onto fhtp's FHTP.

Facts from the official code (read through the project's search tool; none of it copied):
  HTT   models/htt.py, models/transformer.py, models/mlp.py, models/utils.py (fylwen/HTT)
  FHTP  models/htt.py and models/htt_fpha.py, models/handtypebranch.py, datasets/*.py,
        eval.py (kuai-lab/functional_hand_type)

  official key (after any DataParallel `module.`)   fhtp key
  meshregnet.base_net.{conv1,bn1,layer1..4}.*       encoder.backbone.*   (timm resnet18 = torchvision keys)
  meshregnet.base_net.fc.*                          -- unused: the official ResNet returns the pooled feature
  transformer_pe.pe  (1, 5000, d)                   -- recomputed; checked to be the same sinusoidal table
  transformer_pose.encoder.{layers.i.*, norm.*}     local_transformer.*
  transformer_action.encoder.{layers.i.*, norm.*}   global_transformer.*
  image_to_hand_pose.mlp.{0,2,4}.*                  pose_head.{0,2,4}.*   (LeakyReLU(0.01) between)
  image_to_olabel_embed.* -> obj_classification.classifier.*   object_embed.* -> object_classifier.*  (no activation)
  hand_pose3d_to_action_input.*                     pose_to_token.*      (on the raw (u, v))
  olabel_to_action_input.*                          object_to_token.*    (on the object softmax)
  concat_to_action_input.*                          fusion.*             ([F_H, pose, object] ...)
  hlabel_concat_to_action_input.*  (models/htt.py)  folded into fusion.* (... then [that, F_T])
  hand_type_classification.classifier.*            hand_type_classifier.*  (on F_I: hand_type_input=image)
  action_token, action_classification.classifier.*  action_token, action_classifier.*
  clip_model.*                                      hand_type_text_table (rebuilt, see clip.py)
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import torch

from fhtp.runtime.errors import FhtpError

from ..config import JOINTS_PER_HAND, ConfigError, FHTPConfig, preset_config
from ..transformer import sinusoidal_encoding

# The label list of the official FHTP code, in index order (models/htt.py, hand_pred_label_txt).
OFFICIAL_HAND_TYPES = (
    "No hand", "large diameter", "medium wrap", "adducted thumb", "prismatic finger", "pinch", "precision disc",
    "tripod", "fixed hook", "index finger", "extension type", "writing tripod", "parallel extension",
    "abduction grip", "lateral tripod", "quadpod", "stick", "pincer", "flattened palm", "thumb in",
    "curl index finger", "spray", "fist", "bend index finger",
)
CLIP_TEXT_DIM = 512  # ViT-B/32's text embedding width

KIND_HTT, KIND_FHTP, KIND_FHTP_FPHA = "htt", "fhtp", "fhtp-fpha"
KIND_DESCRIPTIONS = {
    KIND_HTT: "HTT (models/htt.py of the HTT code: no hand-type prior)",
    KIND_FHTP: "FHTP (models/htt.py of the FHTP code: a second fusion layer hlabel_concat_to_action_input adds the text prior)",
    KIND_FHTP_FPHA: "FHTP, FPHA variant (models/htt_fpha.py of the FHTP code: one fusion layer over [F_H, pose, object, text])",
}
# Fields of the config that the weights do not fix: the official code takes them from its
# command line (--ntokens_pose, --ntokens_action, --spacing, --nheads) or they only matter
# for further training. Everything else is fixed by the layout.
RUNTIME_FIELDS = ("segment_length", "clip_length", "spacing", "num_heads", "dropout", "input_width", "input_height",
                  "lambda_action", "lambda_pose", "lambda_depth", "lambda_object", "lambda_hand_type")

# official prefix -> fhtp prefix, copied tensor for tensor.
RENAMES = (
    ("meshregnet.base_net.", "encoder.backbone."),
    ("transformer_pose.encoder.", "local_transformer."),
    ("transformer_action.encoder.", "global_transformer."),
    ("image_to_hand_pose.mlp.", "pose_head."),
    ("image_to_olabel_embed.", "object_embed."),
    ("obj_classification.classifier.", "object_classifier."),
    ("hand_type_classification.classifier.", "hand_type_classifier."),
    ("hand_pose3d_to_action_input.", "pose_to_token."),
    ("olabel_to_action_input.", "object_to_token."),
    ("action_classification.classifier.", "action_classifier."),
    ("action_token", "action_token"),
)
FUSION = "concat_to_action_input."
PRIOR_FUSION = "hlabel_concat_to_action_input."
PE_KEY = "transformer_pe.pe"
RESNET_FC = "meshregnet.base_net.fc."
CLIP_PREFIX = "clip_model."
REQUIRED = ("action_token", "meshregnet.base_net.conv1.weight", "meshregnet.base_net.layer4.1.conv2.weight",
            "transformer_pose.encoder.layers.0.linear1.weight", "transformer_action.encoder.layers.0.linear1.weight",
            "image_to_hand_pose.mlp.4.weight", "obj_classification.classifier.weight",
            "action_classification.classifier.weight", FUSION + "weight")


class OfficialImportError(FhtpError, ValueError):
    """An official checkpoint cannot be imported exactly; the message names the file and the keys."""


@dataclass(frozen=True)
class OfficialLayout:
    """What the keys and shapes of an official state_dict say about the model that wrote it."""

    kind: str  # htt | fhtp | fhtp-fpha
    d_model: int
    ff_dim: int
    local_layers: int
    global_layers: int
    num_joints: int  # J: 21 or 42
    num_objects: int
    num_actions: int
    num_hand_types: int | None  # T; None for HTT

    @property
    def num_hands(self) -> int:
        return self.num_joints // JOINTS_PER_HAND

    @property
    def description(self) -> str:
        return KIND_DESCRIPTIONS[self.kind]


@dataclass(frozen=True)
class MappedTensor:
    source: str  # official key(s)
    target: str  # fhtp key
    shape: tuple[int, ...]
    how: str = "copied"


@dataclass(frozen=True)
class IgnoredTensors:
    pattern: str
    count: int
    why: str


@dataclass
class MappedState:
    tensors: dict[str, torch.Tensor] = field(default_factory=dict)
    mapped: list[MappedTensor] = field(default_factory=list)
    ignored: list[IgnoredTensors] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def strip_module_prefix(state: dict[str, torch.Tensor], source: str) -> tuple[dict[str, torch.Tensor], bool]:
    """Drop DataParallel's `module.` from every key that has it; (state, whether any had it)."""
    out: dict[str, torch.Tensor] = {}
    stripped = False
    for key, value in state.items():
        bare = key.removeprefix("module.")
        stripped |= bare != key
        if bare in out:
            raise OfficialImportError(f"{source}: holds both {key!r} and {bare!r}; which one is the weight is ambiguous")
        out[bare] = value
    return out, stripped


def _shape(state: dict[str, torch.Tensor], key: str) -> tuple[int, ...]:
    return tuple(state[key].shape)


def _layer_count(state: dict[str, torch.Tensor], prefix: str) -> int:
    found = {int(m.group(1)) for k in state if (m := re.match(re.escape(prefix) + r"(\d+)\.", k))}
    return max(found) + 1 if found else 0


def detect_layout(state: dict[str, torch.Tensor], source: str) -> OfficialLayout:
    """HTT vs FHTP (models/htt.py) vs FHTP (models/htt_fpha.py), and the sizes, from keys and shapes alone."""
    missing = [k for k in REQUIRED if k not in state]
    if missing:
        sample = ", ".join(sorted(state)[:3]) or "none"
        raise OfficialImportError(f"{source}: not a state_dict of the official HTT/FHTP code: missing {', '.join(missing[:4])}"
                                  f"{' ...' if len(missing) > 4 else ''} (its keys start: {sample})")
    if any(".conv3." in k for k in state if k.startswith("meshregnet.base_net.")) or \
            "meshregnet.base_net.layer1.2.conv1.weight" in state:
        raise OfficialImportError(f"{source}: the backbone is not the ResNet-18 the official code uses (a deeper "
                                  f"ResNet layout); fhtp-import maps ResNet-18 only")
    token = _shape(state, "action_token")
    if len(token) != 3 or token[:2] != (1, 1):
        raise OfficialImportError(f"{source}: action_token has shape {token}, the official code makes it (1, 1, d_model)")
    d = token[2]
    width = _shape(state, "meshregnet.base_net.layer4.1.conv2.weight")[0]
    if d != width:
        raise OfficialImportError(f"{source}: action_token is {d} wide but the ResNet-18 feature is {width}: the official "
                                  f"model feeds that feature straight into the transformer, so they must agree")
    pose_out = _shape(state, "image_to_hand_pose.mlp.4.weight")[0]
    if pose_out not in (3 * JOINTS_PER_HAND, 6 * JOINTS_PER_HAND):
        raise OfficialImportError(f"{source}: image_to_hand_pose.mlp.4.weight has {pose_out} rows; the official pose head "
                                  f"gives J*3 with J = 21 (one hand) or 42 (two hands)")
    has_type = "hand_type_classification.classifier.weight" in state
    has_prior = PRIOR_FUSION + "weight" in state
    has_clip = any(k.startswith(CLIP_PREFIX) for k in state)
    fusion_in = _shape(state, FUSION + "weight")[-1]
    if not has_type:
        if has_prior or has_clip:
            raise OfficialImportError(f"{source}: has {'hlabel_concat_to_action_input' if has_prior else 'clip_model.*'} but "
                                      f"no hand_type_classification: neither the HTT nor an FHTP layout")
        kind, want = KIND_HTT, 3 * d
    elif has_prior:
        kind, want = KIND_FHTP, 3 * d
    else:
        kind, want = KIND_FHTP_FPHA, 3 * d + CLIP_TEXT_DIM
    if fusion_in != want:
        raise OfficialImportError(f"{source}: concat_to_action_input.weight takes {fusion_in} inputs; the "
                                  f"{KIND_DESCRIPTIONS[kind].split(' (')[0]} layout these keys describe takes {want}")
    return OfficialLayout(
        kind=kind, d_model=d, ff_dim=_shape(state, "transformer_pose.encoder.layers.0.linear1.weight")[0],
        local_layers=_layer_count(state, "transformer_pose.encoder.layers."),
        global_layers=_layer_count(state, "transformer_action.encoder.layers."),
        num_joints=pose_out // 3, num_objects=_shape(state, "obj_classification.classifier.weight")[0],
        num_actions=_shape(state, "action_classification.classifier.weight")[0],
        num_hand_types=_shape(state, "hand_type_classification.classifier.weight")[0] if has_type else None,
    )


def official_config(layout: OfficialLayout, dataset: str, official_eval: bool = False,
                    overrides: tuple[str, ...] | list[str] = (), source: str = "checkpoint") -> FHTPConfig:
    """The fhtp config that computes what the official forward computes, for fpha or h2o.

    official_eval: FHTP (models/htt.py) as its evaluation script runs it: forward(train=False)
    skips hlabel_concat_to_action_input, so the hand type is an auxiliary head only
    (hand_type_feature=aux, the fusion is concat_to_action_input alone).
    overrides: `key=value` for RUNTIME_FIELDS only (the official command-line settings).
    """
    want_hands = {"fpha": 1, "h2o": 2}
    if dataset not in want_hands:
        raise OfficialImportError(f"--dataset {dataset!r}: must be fpha or h2o")
    if layout.num_hands != want_hands[dataset]:
        raise OfficialImportError(
            f"{source}: predicts {layout.num_joints} joints ({layout.num_hands} hand{'s' if layout.num_hands > 1 else ''}) but "
            f"{dataset.upper()} has {want_hands[dataset]} (the official code builds 21 joints for FPHA, 42 for H2O); "
            f"use --dataset {'h2o' if layout.num_hands == 2 else 'fpha'}")
    if layout.kind == KIND_FHTP_FPHA and layout.num_hands == 2:
        raise OfficialImportError(f"{source}: an htt_fpha-layout checkpoint with two hands: the official htt_fpha code trains "
                                  f"on FPHA's single hand, so which hand its hand type describes is unknown")
    fields: dict = dict(
        # HTT's preprocessing and decoding, which these weights expect (datasets/seqset_htt.py, models/utils.py).
        input_width=480, input_height=270, color_order="RGB", input_mean=[0.5, 0.5, 0.5], input_std=[1.0, 1.0, 1.0],
        pose_scale_px=100.0, depth_scale=1e-4, depth_offset_m=0.4,
        backbone="resnet18", backbone_pretrained=None, freeze_backbone_bn=True,
        d_model=layout.d_model, num_heads=8, ff_dim=layout.ff_dim, local_layers=layout.local_layers,
        global_layers=layout.global_layers, dropout=0.0,  # the official transformers are built with dropout 0.0
        segment_length=16, clip_length=128, spacing=2,
        num_hands=layout.num_hands, num_objects=layout.num_objects, num_actions=layout.num_actions,
        global_cues=["hand_feature", "pose", "object"],
    )
    if layout.kind == KIND_HTT:
        fields.update(hand_type_feature="none")
    else:
        T = layout.num_hand_types
        if T > len(OFFICIAL_HAND_TYPES):
            raise OfficialImportError(f"{source}: hand_type_classification has {T} outputs but the official code embeds only "
                                      f"{len(OFFICIAL_HAND_TYPES)} hand-type names (its lookup would fail past them)")
        prior_off = official_eval and layout.kind == KIND_FHTP
        fields.update(
            hand_type_feature="aux" if prior_off else "text", hand_type_input="image", num_hand_types=T,
            # The official H2O model classifies the right hand only (predict_handtype_h2o).
            hand_type_right_only=layout.num_hands == 2,
            text_encoder="clip", text_model="ViT-B-32-quickgelu", text_pretrained="openai", text_prompt="{name}",
            text_dim=CLIP_TEXT_DIM,
        )
    try:
        cfg = preset_config("paper-fpha" if dataset == "fpha" else "paper-h2o", **fields)
    except ConfigError as e:
        raise OfficialImportError(f"{source}: {e}") from None
    if overrides:
        keys = [o.partition("=")[0].strip() for o in overrides]
        fixed = [k for k in keys if k not in RUNTIME_FIELDS]
        if fixed:
            raise OfficialImportError(f"--set {fixed[0]}: fixed by the official weights or layout; settable: "
                                      f"{', '.join(RUNTIME_FIELDS)}")
        try:
            cfg = cfg.with_overrides(overrides)
        except ConfigError as e:
            raise OfficialImportError(str(e)) from None
    return cfg


def map_state(state: dict[str, torch.Tensor], layout: OfficialLayout, cfg: FHTPConfig,
              target_shapes: dict[str, tuple[int, ...]], source: str) -> MappedState:
    """Every official key (clip_model.* excluded: see clip.py) to fhtp tensors, with a shape check each.

    target_shapes: the fhtp model's state-dict shapes. Problems (unmapped, mismatched and
    missing keys) are collected, not raised, so the caller can list them all at once.
    """
    out = MappedState()
    fold = layout.kind == KIND_FHTP and cfg.hand_type_feature == "text"
    drop_prior = layout.kind == KIND_FHTP and cfg.hand_type_feature != "text"
    renames = RENAMES + (() if fold else ((FUSION, "fusion."),))
    fc_keys, leftovers = [], []
    for key in sorted(state):
        if key.startswith(CLIP_PREFIX):
            continue
        value = state[key]
        if key == PE_KEY:
            _check_positional_table(value, cfg, out, source)
            continue
        if key.startswith(RESNET_FC):
            fc_keys.append(key)
            continue
        if key in (PRIOR_FUSION + "weight", PRIOR_FUSION + "bias") and (fold or drop_prior):
            continue  # folded below, or dropped as the official evaluation does
        if key in (FUSION + "weight", FUSION + "bias") and fold:
            continue
        target = next((new + key[len(old):] for old, new in renames if key.startswith(old)), None)
        if target is None or target not in target_shapes:
            leftovers.append(key)
            continue
        if tuple(value.shape) != target_shapes[target]:
            out.problems.append(f"mismatched {key} {tuple(value.shape)} vs {target} {target_shapes[target]}")
            continue
        out.tensors[target] = value if target.endswith("num_batches_tracked") else value.float()
        out.mapped.append(MappedTensor(key, target, tuple(value.shape)))
    out.problems.extend(f"unmapped {k}" for k in leftovers)
    if PE_KEY in state:
        out.ignored.append(IgnoredTensors(PE_KEY, 1, "the sinusoidal table fhtp recomputes (checked equal over the positions a clip uses)"))
    if fc_keys:
        fc = state.get(RESNET_FC + "weight")
        if fc is None or fc.dim() != 2 or fc.shape[1] != layout.d_model:
            out.problems.append(f"mismatched {RESNET_FC}weight {tuple(fc.shape) if fc is not None else 'absent'}: "
                                f"expected (classes, {layout.d_model})")
        out.ignored.append(IgnoredTensors(RESNET_FC + "*", len(fc_keys),
                                          "ResNet-18's ImageNet classifier, unused (the official ResNet returns the pooled feature)"))
    if drop_prior:
        n = sum(k in (PRIOR_FUSION + "weight", PRIOR_FUSION + "bias") for k in state)
        _fusion_shapes_ok(state, layout.d_model, out)
        out.ignored.append(IgnoredTensors(PRIOR_FUSION + "*", n,
                                          "not used by the official evaluation forward (train=False), see --official-eval"))
    if fold:
        _fold_fusion(state, layout, target_shapes, out)
    if cfg.hand_type_feature == "text":
        _identity_text_projection(cfg, target_shapes, out)
    produced = set(out.tensors) | {"hand_type_text_table"}
    out.problems.extend(f"missing {k} (no official key gives it)" for k in sorted(set(target_shapes) - produced))
    return out


def _check_positional_table(pe: torch.Tensor, cfg: FHTPConfig, out: MappedState, source: str) -> None:
    """The file's table must be the one fhtp recomputes, over every position a clip uses (action token + K)."""
    need = max(cfg.segment_length, cfg.clip_length + 1)
    if pe.dim() != 3 or pe.shape[0] != 1 or pe.shape[2] != cfg.d_model or pe.shape[1] < need:
        out.problems.append(f"mismatched {PE_KEY} {tuple(pe.shape)}: expected (1, >= {need}, {cfg.d_model})")
        return
    # Only the positions a clip uses: far out (p ~ 5000) float32 rounding of p * 10000^(-2i/d)
    # alone moves the table by ~1e-3.
    ours = sinusoidal_encoding(need, cfg.d_model)
    diff = (pe[0, :need].float() - ours).abs().max().item()
    if diff > 1e-4:
        out.problems.append(f"mismatched {PE_KEY}: not the sinusoidal table fhtp computes (max difference {diff:.3g} "
                            f"over the first {need} positions)")


_FUSION_KEYS = (FUSION + "weight", FUSION + "bias", PRIOR_FUSION + "weight", PRIOR_FUSION + "bias")


def _fusion_shapes_ok(state, d: int, out: MappedState) -> bool:
    """The two fusion layers of models/htt.py: (d, 3d) over [F_H, P, O], then (d, d + 512) over [that, F_T]."""
    absent = [k for k in _FUSION_KEYS if k not in state]
    if absent:
        out.problems.append(f"missing {', '.join(absent)} (the two fusion layers of the FHTP layout)")
        return False
    expect = dict(zip(_FUSION_KEYS, [(d, 3 * d), (d,), (d, d + CLIP_TEXT_DIM), (d,)]))
    bad = [f"mismatched {k} {tuple(state[k].shape)} vs {v}" for k, v in expect.items() if tuple(state[k].shape) != v]
    out.problems.extend(bad)
    return not bad


def _fold_fusion(state, layout: OfficialLayout, target_shapes, out: MappedState) -> None:
    """models/htt.py: token = W2 [W1 [F_H, P, O] + b1, F_T] + b2, no non-linearity between, so
    token = [W2a W1 | W2b] [F_H, P, O, F_T] + (W2a b1 + b2) with W2 = [W2a | W2b]. Exact; done in float64."""
    d = layout.d_model
    if not _fusion_shapes_ok(state, d, out):
        return
    keys = _FUSION_KEYS
    w1, b1, w2, b2 = (state[k].double() for k in keys)
    w2a, w2b = w2[:, :d], w2[:, d:]
    weight = torch.cat([w2a @ w1, w2b], dim=1).float()
    bias = (w2a @ b1 + b2).float()
    for name, value in (("fusion.weight", weight), ("fusion.bias", bias)):
        if target_shapes.get(name) != tuple(value.shape):
            out.problems.append(f"mismatched folded {name} {tuple(value.shape)} vs {target_shapes.get(name)}")
            return
        out.tensors[name] = value
    how = "folded exactly: [W2[:, :d] W1 | W2[:, d:]], bias W2[:, :d] b1 + b2"
    out.mapped.append(MappedTensor(f"{keys[0]} + {keys[2]}", "fusion.weight", tuple(weight.shape), how))
    out.mapped.append(MappedTensor(f"{keys[1]} + {keys[3]}", "fusion.bias", tuple(bias.shape), how))


def _identity_text_projection(cfg: FHTPConfig, target_shapes, out: MappedState) -> None:
    """The official code feeds the normalised CLIP embedding itself into the fusion: fhtp's
    per-cue text projection becomes the identity."""
    shape = target_shapes.get("hand_type_to_token.weight")
    if shape != (cfg.d_model, cfg.text_dim) or cfg.d_model != cfg.text_dim:
        out.problems.append(f"mismatched hand_type_to_token.weight {shape}: an identity needs d_model = text_dim "
                            f"({cfg.d_model} vs {cfg.text_dim})")
        return
    out.tensors["hand_type_to_token.weight"] = torch.eye(cfg.d_model)
    out.tensors["hand_type_to_token.bias"] = torch.zeros(cfg.d_model)
    how = "identity: F_T enters the fusion as is"
    out.mapped.append(MappedTensor("(new)", "hand_type_to_token.weight", shape, how))
    out.mapped.append(MappedTensor("(new)", "hand_type_to_token.bias", (cfg.d_model,), how))
