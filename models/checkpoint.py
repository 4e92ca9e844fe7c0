"""fhtp checkpoints: one safetensors file holding the weights (the text table included)
and, as metadata, the config, the label names, the taxonomy and where the table came from.

A checkpoint is never a pickle: loading one reads tensors and JSON only. Official
HTT/FHTP pickles go through `fhtp-import`, which has the one restricted unpickler.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import torch

from fhtp.runtime.errors import FhtpError

from .backbone import without_removed_modules
from .config import ConfigError, FHTPConfig
from .network import FHTP
from .safe_unpickle import checkpoint_head
from .state import load_state_exactly
from .taxonomy import Taxonomy, load_taxonomy

CHECKPOINT_FORMAT = "fhtp-checkpoint"
CHECKPOINT_VERSION = 1
BEST_CHECKPOINT = "best.safetensors"  # what a run folder holds for export and evaluation


class CheckpointError(FhtpError, ValueError):
    """A checkpoint is missing, unreadable, not safetensors, or does not fit its config."""


@dataclass
class Labels:
    """Class names, index-aligned with the model's outputs."""

    actions: list[str]
    objects: list[str]
    hand_types: list[str]

    def check(self, cfg: FHTPConfig) -> "Labels":
        for what, names, n in (("actions", self.actions, cfg.num_actions), ("objects", self.objects, cfg.num_objects),
                               ("hand_types", self.hand_types, cfg.num_hand_types)):
            if len(names) != n:
                raise ConfigError(f"{len(names)} {what} names for a model with {n} {what}")
        return self

    @classmethod
    def generic(cls, cfg: FHTPConfig, taxonomy: Taxonomy | None = None) -> "Labels":
        """Generic names for a random-init model: action_00.., object_00.. and the taxonomy's types."""
        taxonomy = taxonomy or load_taxonomy(cfg.taxonomy)
        return cls([f"action_{i:02d}" for i in range(cfg.num_actions)],
                   [f"object_{i:02d}" for i in range(cfg.num_objects)], taxonomy.names[: cfg.num_hand_types])


@dataclass
class Checkpoint:
    model: FHTP
    labels: Labels
    taxonomy: Taxonomy
    extra: dict = field(default_factory=dict)  # epoch, metrics, ... (JSON)

    @property
    def config(self) -> FHTPConfig:
        return self.model.cfg


def save_checkpoint(path: str | Path, model: FHTP, labels: Labels, taxonomy: Taxonomy, extra: dict | None = None) -> Path:
    """Write atomically (temporary file, then rename)."""
    from safetensors.torch import save_file

    path = Path(path)
    labels.check(model.cfg)
    metadata = {
        "format": CHECKPOINT_FORMAT,
        "format_version": str(CHECKPOINT_VERSION),
        "config": model.cfg.to_json(),
        "labels": json.dumps(asdict(labels)),
        "taxonomy": json.dumps(taxonomy.to_dict()),
        "text_table_source": model.text_table_source or "",
        "extra": json.dumps(extra or {}),
    }
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=metadata)
    tmp.replace(path)
    return path


def resolve_checkpoint(path: str | Path, log: Callable[[str], None] | None = None) -> Path:
    """The checkpoint file `path` names: itself, or for a run folder (fhtp-train's --out,
    fhtp-import's --out) the BEST_CHECKPOINT inside it, which `log` is told."""
    path = Path(path)
    if not path.is_dir():
        return path
    best = path / BEST_CHECKPOINT
    if not best.is_file():
        raise CheckpointError(f"{path}: is a folder without {BEST_CHECKPOINT}; pass a .safetensors checkpoint or a run "
                              f"folder of fhtp-train or fhtp-import")
    if log is not None:
        log(f"{path} is a run folder: using its {BEST_CHECKPOINT}")
    return best


def read_checkpoint_metadata(path: str | Path) -> dict[str, str]:
    """The metadata strings of an fhtp checkpoint, with a one-line error for anything else."""
    path = Path(path)
    head = checkpoint_head(path, CheckpointError,
                           f"is a folder; pass the .safetensors checkpoint inside it (e.g. {path / 'best.safetensors'})")
    # A safetensors file opens with its 8-byte header length and then the JSON header's "{";
    # only without that may a leading 0x80 / "PK" mean a pickle (a header length can start so).
    if head[8:9] != b"{" and (head[:1] == b"\x80" or head[:2] == b"PK"):
        raise CheckpointError(f"{path}: is a pickled PyTorch file, not an fhtp safetensors checkpoint; fhtp never unpickles "
                              f"checkpoints (convert official HTT/FHTP checkpoints with fhtp-import)")
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = f.metadata() or {}
    except Exception as e:  # safetensors raises its own error types for malformed headers
        raise CheckpointError(f"{path}: not a safetensors file ({type(e).__name__}: {str(e).splitlines()[0][:120]})") from None
    if metadata.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: a safetensors file without fhtp checkpoint metadata (no 'format: {CHECKPOINT_FORMAT}')")
    if metadata.get("format_version") != str(CHECKPOINT_VERSION):
        raise CheckpointError(f"{path}: checkpoint format version {metadata.get('format_version')!r}, this fhtp reads {CHECKPOINT_VERSION}")
    return metadata


def load_checkpoint(path: str | Path, map_location: str = "cpu") -> Checkpoint:
    """Rebuild the model from the config in the file and load its weights, checking every key and shape."""
    from safetensors.torch import load_file

    path = Path(path)
    metadata = read_checkpoint_metadata(path)
    try:
        cfg = FHTPConfig.from_json(metadata["config"], source=f"{path} config")
        labels = Labels(**json.loads(metadata["labels"]))
        taxonomy = Taxonomy.from_dict(json.loads(metadata["taxonomy"]), source=f"{path} taxonomy")
        extra = json.loads(metadata.get("extra") or "{}")
    except (KeyError, TypeError, json.JSONDecodeError, ConfigError) as e:
        raise CheckpointError(f"{path}: malformed checkpoint metadata ({e})") from None
    state = load_file(str(path), device=map_location)
    model = FHTP(cfg, text_table_source=metadata.get("text_table_source") or None)
    load_state_checked(model, state, str(path))
    try:
        labels.check(cfg)
    except ConfigError as e:
        raise CheckpointError(f"{path}: {e}") from None
    return Checkpoint(model=model, labels=labels, taxonomy=taxonomy, extra=extra)


def random_init_checkpoint(cfg: FHTPConfig, seed: int = 0) -> Checkpoint:
    """A seeded random-init model of `cfg` in eval mode, with generic labels: what fhtp-export
    --random-init, fhtp-bench --preset and the PyTorch reference use where no checkpoint is
    given (latency does not depend on weight values). Pretrained-weight sources are switched
    off, so nothing loads from disk or network."""
    cfg = cfg.replace(backbone_pretrained=None)
    taxonomy = load_taxonomy(cfg.taxonomy)
    torch.manual_seed(seed)
    model = FHTP(cfg).eval()
    return Checkpoint(model=model, labels=Labels.generic(cfg, taxonomy), taxonomy=taxonomy,
                      extra={"random_init": True, "seed": seed})


def load_state_checked(model: FHTP, state: dict[str, torch.Tensor], source: str) -> None:
    """Load state into an FHTP model strictly, naming every mismatch in one CheckpointError.
    Keys of backbone modules the model no longer has (an unused head, in checkpoints written
    before it was removed) are dropped first."""
    state = without_removed_modules(state, model.encoder.backbone, "encoder.backbone.")
    load_state_exactly(model, state, f"{source}: weights do not fit the model its config describes", CheckpointError)
