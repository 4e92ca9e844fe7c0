"""From a preset and a dataset to a model ready to train, and to a trained run directory.

Shared by fhtp-train and the ablation benchmark, so both build models the same way:
the label spaces come from the data, the text table is built once at the start and
travels inside the model (and so inside every checkpoint).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from fhtp.models.config import ConfigError, FHTPConfig
from fhtp.models.network import FHTP
from fhtp.models.taxonomy import Taxonomy, load_taxonomy
from fhtp.models.text_table import build_text_table

# Config fields the dataset decides (a user's --set may repeat them, not contradict them).
DATA_FIELDS = ("num_hands", "num_actions", "num_objects", "num_hand_types")


@dataclass(frozen=True)
class DataSpec:
    """Which dataset, where, and how to read it."""

    data: str  # fpha | h2o | synth
    root: str
    cache_dir: str | None = None  # decoded-frame cache of the data layer
    hand_type_labels: str | None = None  # a hand-type label file or folder (FHTP's CSV or plain)

    def to_dict(self) -> dict:
        return asdict(self)


def open_split(spec: DataSpec, split: str, cfg: FHTPConfig, taxonomy: Taxonomy, *, training: bool, seed: int = 0,
               augment=None, sample_videos: int | None = None):
    """The data layer's dataset for one split (see the clip-batch contract); augment: an
    AugmentConfig for a training split (None: the default); sample_videos: load_split's."""
    from .data.dataset import open_dataset

    return open_dataset(spec.data, spec.root, split, cfg, training=training, cache_dir=spec.cache_dir, seed=seed,
                        taxonomy=taxonomy, hand_type_labels=spec.hand_type_labels, augment=augment,
                        sample_videos=sample_videos)


def data_facts(dataset, taxonomy: Taxonomy) -> dict[str, int]:
    """The label-space sizes a dataset (or the data layer's DatasetInfo) implies."""
    return {"num_hands": int(dataset.num_hands), "num_actions": len(dataset.labels.actions),
            "num_objects": len(dataset.labels.objects), "num_hand_types": len(taxonomy)}


def data_misfit(config: dict, labels, info, taxonomy: Taxonomy, root, what: str = "model") -> str | None:
    """Why a trained model (its config as a dict, its Labels) does not fit a dataset (the data
    layer's DatasetInfo of root), in a phrase; None when it fits. what: "model" or "bundle"."""
    facts = data_facts(info, taxonomy)
    wrong = [f"{k}={config.get(k)} but the data has {facts[k]}" for k in facts if config.get(k) != facts[k]]
    if wrong:
        return f"the {what} does not fit {root} ({'; '.join(wrong)})"
    if info.labels.actions != labels.actions or info.labels.objects != labels.objects:
        return f"the {what}'s action/object names differ from those of {root}"
    return None


def fit_config_to_data(cfg: FHTPConfig, facts: dict[str, int], user_set: dict[str, object], source: str) -> FHTPConfig:
    """cfg with the dataset's label-space sizes; a user override that says otherwise is an error."""
    for key in DATA_FIELDS:
        if key in user_set and getattr(cfg, key) != facts[key]:
            raise ConfigError(f"--set {key}={user_set[key]} contradicts the data: {source} has {key}={facts[key]}")
    return cfg.replace(**facts)


def user_set_keys(overrides: list[str]) -> dict[str, str]:
    """{key: raw value} of --set key=value strings (after FHTPConfig.with_overrides has checked them)."""
    return {k.strip(): v for k, _, v in (o.partition("=") for o in overrides)}


@dataclass
class Prepared:
    cfg: FHTPConfig
    taxonomy: Taxonomy
    train_set: object
    val_set: object | None
    default_intrinsics: dict
    val_note: str | None = None  # why there is no validation split (a tree without one), for the log


def prepare_data(spec: DataSpec, cfg: FHTPConfig, overrides: list[str], seed: int = 0, with_val: bool = True,
                 skin_tone_prob: float = 0.0) -> Prepared:
    """Fit the config's label spaces to the dataset, then open its train (and val) split
    (skin_tone_prob: the training split's skin re-colouring, TrainConfig.skin_tone_prob).
    A tree without a validation split (fhtp-synth with no subject to spare) trains without
    one: val_set None and val_note says why."""
    from .data.augment import AugmentConfig
    from .data.dataset import NoValidationSplit, describe_dataset

    taxonomy = load_taxonomy(cfg.taxonomy)
    info = describe_dataset(spec.data, spec.root, taxonomy)
    fitted = fit_config_to_data(cfg, data_facts(info, taxonomy), user_set_keys(overrides), spec.root)
    train_set = open_split(spec, "train", fitted, taxonomy, training=True, seed=seed,
                           augment=AugmentConfig(skin_tone_prob=skin_tone_prob))
    val_set, val_note = None, None
    if with_val:
        try:
            val_set = open_split(spec, "val", fitted, taxonomy, training=False, seed=seed)
        except NoValidationSplit as e:
            val_note = f"{e}; training without validation (best.safetensors is the last epoch's model)"
    return Prepared(fitted, taxonomy, train_set, val_set, dict(info.default_intrinsics), val_note)


def build_model(cfg: FHTPConfig, taxonomy: Taxonomy, text_cache_dir: str | None = None, seed: int = 0) -> FHTP:
    """A freshly initialised FHTP (seeded), with the hand-type text table built once when it uses one."""
    table, source = None, "random"
    if cfg.hand_type_feature == "text":
        built = build_text_table(cfg, taxonomy, cache_dir=text_cache_dir)
        cfg = cfg.replace(text_dim=int(built.embeddings.shape[1]))
        table, source = built.tensor, built.source
    torch.manual_seed(seed)
    return FHTP(cfg, text_table=table, text_table_source=source)


def checkpoint_extra(prepared: Prepared, spec: DataSpec) -> dict:
    """The JSON every checkpoint of a run carries: the exporter reads default_intrinsics."""
    return {"default_intrinsics": prepared.default_intrinsics, "data": {"kind": spec.data, "root": str(Path(spec.root))}}
