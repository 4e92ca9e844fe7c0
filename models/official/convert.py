"""Official HTT/FHTP checkpoint -> fhtp checkpoint: read safely, detect, map, check, write.

    ckpt = import_official("checkpoint_45.pth", "fpha", actions, objects)
    write_run_dir(ckpt, "runs/htt-fpha")      # best.safetensors, config.json, taxonomy.json, import_report.json

Nothing loads partially: every official key is mapped with a shape check or ignored for
a stated reason, every fhtp tensor is produced, or the import fails listing the keys.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from ..checkpoint import CheckpointError, Labels, load_state_checked, save_checkpoint
from ..network import FHTP
from ..safe_unpickle import OptimizerPlaceholder, PickledCheckpointError, load_pickled_checkpoint
from ..taxonomy import Taxonomy, TaxonomyError, load_taxonomy
from .clip import CLIP_ARCH, ClipWeights, check_clip_state, clip_table_from_state, split_clip_state
from .layout import (KIND_FHTP, KIND_FHTP_FPHA, KIND_HTT, OFFICIAL_HAND_TYPES, IgnoredTensors, MappedTensor,
                     OfficialImportError, OfficialLayout, detect_layout, map_state, official_config,
                     strip_module_prefix)

CHECKPOINT_NAME = "best.safetensors"


@dataclass
class ImportReport:
    """What the import found, mapped, ignored and decided; printed by fhtp-import, saved as JSON."""

    checkpoint: str
    dataset: str
    kind: str
    description: str
    epoch: int | None
    network: str | None
    module_prefix_stripped: bool
    official_eval: bool
    optimizer_state: str  # what the file carried besides the weights
    mapped: list[MappedTensor] = field(default_factory=list)
    ignored: list[IgnoredTensors] = field(default_factory=list)
    clip: ClipWeights | None = None
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)

    def summary_lines(self) -> list[str]:
        """A short human summary: mapped tensors grouped by fhtp module, what was ignored, the notes."""
        lines = [f"{self.checkpoint}: {self.description}"
                 + (f", epoch {self.epoch}" if self.epoch is not None else "")
                 + (", DataParallel 'module.' prefix stripped" if self.module_prefix_stripped else "")]
        groups: dict[str, list[MappedTensor]] = {}
        for m in self.mapped:
            groups.setdefault(_group(m.target), []).append(m)
        total = sum(_numel(m.shape) for m in self.mapped)
        lines.append(f"  mapped {len(self.mapped)} tensors ({total / 1e6:.2f}M values), every shape checked "
                     f"(official -> fhtp, tensors):")
        for target, items in groups.items():
            sources = sorted({_group(m.source, official=True) for m in items})
            hows = sorted({m.how for m in items if m.how != "copied"})
            lines.append(f"    {' + '.join(sources):38s} -> {target:22s} {len(items):4d}"
                         + (f"  ({'; '.join(hows)})" if hows else ""))
        if self.clip is not None:
            lines.append(f"  checked clip_model.* ({self.clip.num_tensors} tensors, {self.clip.num_float16} float16) against "
                         f"open_clip {CLIP_ARCH}, key for key")
        for ign in self.ignored:
            lines.append(f"  ignored {ign.pattern} ({ign.count}): {ign.why}")
        lines.append(f"  ignored optimizer/scheduler: {self.optimizer_state}")
        lines.extend(f"  note: {n}" for n in self.notes)
        return lines


@dataclass
class ImportResult:
    model: FHTP
    labels: Labels
    taxonomy: Taxonomy
    report: ImportReport


def _group(key: str, official: bool = False) -> str:
    """The module a key belongs to, for the summary (`encoder.backbone.layer1.0.bn1.weight` -> `encoder.backbone.*`)."""
    if " + " in key:
        return " + ".join(_group(k, official) for k in key.split(" + "))
    if key.startswith("(") or " " in key:
        return key.split(" (")[0] if not key.startswith("(") else key
    parts = key.split(".")
    depth = 2 if parts[0] in ("encoder", "meshregnet") or (official and parts[0].startswith("transformer_")) else 1
    if parts[0] in ("image_to_hand_pose", "obj_classification", "hand_type_classification", "action_classification"):
        depth = 2
    return ".".join(parts[:depth]) + (".*" if len(parts) > depth else "")


def _numel(shape: tuple[int, ...]) -> int:
    n = 1
    for s in shape:
        n *= s
    return n


def read_official_state(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """(state_dict, facts) of an official checkpoint, read with the restricted unpickler.

    Takes the training script's dict (epoch, network, state_dict, optimizer, scheduler) or a
    bare state_dict. facts: epoch, network, and a description of the optimizer state.
    """
    path = Path(path)
    try:
        obj = load_pickled_checkpoint(path)
    except PickledCheckpointError as e:
        raise OfficialImportError(str(e)) from None
    if isinstance(obj, Mapping) and "state_dict" in obj:
        state, rest = obj["state_dict"], {k: v for k, v in obj.items() if k != "state_dict"}
    elif isinstance(obj, Mapping) and obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
        state, rest = obj, {}
    else:
        raise OfficialImportError(f"{path}: neither an official training checkpoint (a dict with 'state_dict') nor a "
                                  f"state_dict of tensors (got {type(obj).__name__})")
    if not isinstance(state, Mapping):
        raise OfficialImportError(f"{path}: 'state_dict' is a {type(state).__name__}, not a dict of tensors")
    bad = [k for k, v in state.items() if not isinstance(k, str) or not isinstance(v, torch.Tensor)]
    if bad:
        raise OfficialImportError(f"{path}: state_dict entry {bad[0]!r} is not a named tensor")
    carried = []
    if isinstance(rest.get("optimizer"), Mapping):
        carried.append("the optimizer's state_dict")
    if isinstance(rest.get("scheduler"), OptimizerPlaceholder):
        carried.append(f"a pickled {rest['scheduler'].pickled_global} (read as an inert placeholder)")
    facts = {
        "epoch": rest.get("epoch") if isinstance(rest.get("epoch"), int) else None,
        "network": rest.get("network") if isinstance(rest.get("network"), str) else None,
        "optimizer_state": ", ".join(carried) if carried else "none in the file",
    }
    return dict(state), facts


def official_taxonomy(names: list[str]) -> Taxonomy:
    """The official label list as a taxonomy, each type placed in fhtp's hierarchy where fhtp's
    reconstructed taxonomy knows it (by name or alias); the names stay the official ones
    because they are what the text table embeds."""
    ours = load_taxonomy()
    types, used = [], set()
    for name in names:
        entry = {"name": name, "path": [], "description": "", "dynamic": False, "aliases": []}
        try:
            known = ours.get(name)
        except TaxonomyError:
            known = None
        if known is not None:
            entry.update(path=list(known.path), description=known.description, dynamic=known.dynamic)
            if known.name.lower() != name.lower() and known.name.lower() not in used:
                entry["aliases"] = [known.name]
                used.add(known.name.lower())
        types.append(entry)
    return Taxonomy.from_dict({
        "name": "official-fhtp-hand-types",
        "note": "The hand-type label list of the official FHTP code, in its index order, placed in fhtp's reconstructed "
                "hierarchy where fhtp knows the type (aliases name fhtp's type).",
        "hierarchy": ours.hierarchy, "types": types}, source="official FHTP label list")


def import_official(path: str | Path, dataset: str, actions: list[str], objects: list[str], *,
                    official_eval: bool = False, overrides: list[str] | tuple[str, ...] = (),
                    labels_source: str = "labels") -> ImportResult:
    """Convert an official HTT/FHTP checkpoint into an fhtp model, labels and taxonomy.

    dataset: fpha | h2o. actions/objects: names in the official index order.
    official_eval: import FHTP (models/htt.py) as its evaluation script runs it (prior off).
    overrides: `key=value` for the fields the weights do not fix (layout.RUNTIME_FIELDS).
    Raises OfficialImportError (one line, naming the file and the keys) on anything that
    does not map exactly.
    """
    path = Path(path)
    state, facts = read_official_state(path)
    return convert_official_state(state, dataset, actions, objects, official_eval=official_eval, overrides=overrides,
                                  labels_source=labels_source, source=str(path), facts=facts)


def convert_official_state(state: dict[str, torch.Tensor], dataset: str, actions: list[str], objects: list[str], *,
                           official_eval: bool = False, overrides: list[str] | tuple[str, ...] = (),
                           labels_source: str = "labels", source: str = "state_dict",
                           facts: dict | None = None) -> ImportResult:
    """import_official on a state_dict already in memory (source names it in messages)."""
    facts = facts or {"epoch": None, "network": None, "optimizer_state": "none given"}
    state, stripped = strip_module_prefix(state, source)
    layout = detect_layout(state, source)
    clip_state, state = split_clip_state(state)
    cfg = official_config(layout, dataset, official_eval, overrides, source)
    labels = _labels(layout, cfg, actions, objects, labels_source)
    taxonomy = official_taxonomy(labels.hand_types) if layout.kind != KIND_HTT else load_taxonomy()

    notes = _notes(layout, cfg, official_eval)
    if layout.kind != KIND_HTT and not clip_state:
        raise OfficialImportError(
            f"{source}: an FHTP checkpoint without its clip_model.* weights, from which the hand-type text table is "
            f"rebuilt" + ("" if cfg.hand_type_feature != "text" or layout.kind != KIND_FHTP
                          else "; import with --official-eval (prior off) or restore them"))

    # The key map first (cheap), so a checkpoint that does not fit is refused before CLIP runs.
    model = FHTP(cfg)  # its placeholder table is replaced by the rebuilt one below
    target_shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    mapped = map_state(state, layout, cfg, target_shapes, source)
    if mapped.problems:
        n = len(mapped.problems)
        raise OfficialImportError(f"{source}: does not map exactly onto fhtp's FHTP ({n} problem{'s' if n > 1 else ''}, "
                                  f"nothing written): {'; '.join(mapped.problems[:8])}{' ...' if n > 8 else ''}")

    clip_weights = None
    if layout.kind != KIND_HTT:
        if cfg.hand_type_feature == "text":
            table, clip_weights = clip_table_from_state(clip_state, labels.hand_types, Path(source).name)
            mapped.tensors["hand_type_text_table"] = table.tensor
            model.text_table_source = table.source
            mapped.mapped.append(MappedTensor("clip_model.* (text tower)", "hand_type_text_table",
                                              tuple(table.embeddings.shape),
                                              f"rebuilt: open_clip {CLIP_ARCH} encode_text of the official label "
                                              f"names, L2-normalised"))
        else:
            _, clip_weights = check_clip_state(clip_state, source)
        if clip_weights.extras:
            notes.append(f"clip_model.{{{', '.join(clip_weights.extras)}}}: scripted-model extras, not weights; ignored")
        if clip_weights.num_tensors - clip_weights.num_text:
            notes.append("clip_model.visual.* and logit_scale: checked, then left out (the image tower plays no part "
                         "in the FHTP forward)")
    try:
        load_state_checked(model, mapped.tensors, source)
    except CheckpointError as e:
        raise OfficialImportError(str(e)) from None
    model.eval()
    report = ImportReport(checkpoint=source, dataset=dataset, kind=layout.kind, description=layout.description,
                          epoch=facts["epoch"], network=facts["network"], module_prefix_stripped=stripped,
                          official_eval=official_eval, optimizer_state=facts["optimizer_state"],
                          mapped=mapped.mapped, ignored=mapped.ignored, clip=clip_weights, notes=notes)
    return ImportResult(model=model, labels=labels, taxonomy=taxonomy, report=report)


def _labels(layout: OfficialLayout, cfg, actions: list[str], objects: list[str], source: str) -> Labels:
    for what, names, n in (("action", actions, layout.num_actions), ("object", objects, layout.num_objects)):
        if len(names) != n:
            raise OfficialImportError(f"{source}: {len(names)} {what} names for a checkpoint with {n} {what}s")
        if len(set(names)) != len(names):
            dup = next(x for x in names if names.count(x) > 1)
            raise OfficialImportError(f"{source}: the {what} name {dup!r} appears twice")
    if layout.kind == KIND_HTT:
        hand_types = load_taxonomy().names[: cfg.num_hand_types]
    else:
        hand_types = list(OFFICIAL_HAND_TYPES[: cfg.num_hand_types])
    return Labels(list(actions), list(objects), hand_types)


def _notes(layout: OfficialLayout, cfg, official_eval: bool) -> list[str]:
    size = f"{cfg.input_width}x{cfg.input_height}" + ("" if cfg.input_size == (480, 270) else
                                                        " (set with --set; the official weights were trained at 480x270)")
    notes = [f"preprocessing and decoding are HTT's, as these weights expect: RGB {size}, x/255 - 0.5; "
             "2D = 100 (u, v) + image centre, z = fx s 1e-4 + 0.4 m, X and Y through fx",
             f"num_heads={cfg.num_heads}: not recorded in the weights; the official default (--nheads 8) is assumed "
             f"(fhtp-import --set num_heads=N if the model was trained otherwise)"]
    if layout.kind == KIND_HTT:
        if official_eval:
            notes.append("--official-eval changes nothing for HTT: it has no hand-type prior")
        return notes
    notes.append("hand type from the per-frame ResNet feature F_I (hand_type_input=image), as the official code does; "
                 f"labels: the official list of {cfg.num_hand_types} names; text table prompts are the names themselves")
    if cfg.hand_type_right_only:
        notes.append("H2O: the official FHTP model types the right hand only (predict_handtype_h2o trains on the right "
                     "hand's label): imported with hand_type_right_only=True, so hand_type_logits has one hand (the "
                     "right) and the text prior carries the right hand's predicted type; the left hand gets no type")
    if layout.kind == KIND_FHTP and cfg.hand_type_feature == "text":
        notes.append("prior as trained (the paper's model): the two stacked fusion layers fold exactly into one; the "
                     "official evaluation script instead runs forward(train=False), which skips "
                     "hlabel_concat_to_action_input; --official-eval imports that behaviour")
    if layout.kind == KIND_FHTP and cfg.hand_type_feature == "aux":
        notes.append("--official-eval: hand_type_feature=aux, as the official evaluation (eval.py, forward(train=False)) "
                     "runs the model: the hand type is predicted as an auxiliary output only, the frame token is "
                     "concat_to_action_input alone (the fusion's text columns dropped), no text table is stored; the "
                     "global transformer then sees tokens the second fusion layer never produced in training")
    if layout.kind == KIND_FHTP_FPHA and official_eval:
        notes.append("--official-eval changes nothing for the htt_fpha layout: its forward uses the text prior in "
                     "evaluation too")
    return notes


def write_run_dir(result: ImportResult, out: str | Path, force: bool = False) -> Path:
    """Write RUN_DIR/{best.safetensors, config.json, taxonomy.json, import_report.json}; the checkpoint path.

    Written to a temporary folder beside RUN_DIR and renamed into place, so an interrupted
    import leaves nothing that looks complete. An existing non-empty RUN_DIR is refused
    unless force (then it is replaced).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OfficialImportError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise OfficialImportError(f"--out {out}: exists and is not empty; pass --force to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    final = out.resolve()
    model = result.model
    if model.cfg.has_hand_type_head and result.report.kind != KIND_HTT:
        # The config names the taxonomy file written beside it, so fine-tuning finds the same types.
        model.cfg = model.cfg.replace(taxonomy=str(final / "taxonomy.json"))
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; the run directory gets the usual permissions
    try:
        extra = {"imported_from": result.report.checkpoint, "official_layout": result.report.kind,
                 "epoch": result.report.epoch, "official_eval": result.report.official_eval}
        save_checkpoint(tmp / CHECKPOINT_NAME, model, result.labels, result.taxonomy, extra=extra)
        (tmp / "config.json").write_text(model.cfg.to_json() + "\n", encoding="utf-8")
        (tmp / "taxonomy.json").write_text(json.dumps(result.taxonomy.to_dict(), indent=2) + "\n", encoding="utf-8")
        (tmp / "import_report.json").write_text(json.dumps(result.report.to_dict(), indent=2, default=list) + "\n",
                                                encoding="utf-8")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out / CHECKPOINT_NAME
