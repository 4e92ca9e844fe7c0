"""The clip-batch contract: `open_dataset` and `collate_clips`.

    ds = open_dataset("fpha" | "h2o" | "synth", root, "train" | "val" | "test" | "trainval", cfg,
                      training=True, cache_dir=None, seed=0, taxonomy=None, hand_type_labels=None)
    loader = clip_loader(ds, batch_size=4, workers=2, shuffle=True)  # a DataLoader with collate_clips
    for epoch in ...: ds.set_epoch(epoch); for batch in loader: ...
    records, gaps, meta = load_split(data, root, split, taxonomy)  # the sequences alone (no clips)

`ds[i]` is one clip of K = cfg.clip_length frames taken every cfg.spacing-th frame:
    frames        uint8 (K, H, W, 3) in cfg.color_order at the config's input size (H, W),
                  centre-cropped to its aspect ratio and resized as the runtime does
    valid         bool (K,)                      padding only at the end
    intrinsics    float32 (3, 3) at the input size, after any crop/scale augmentation
    joints2d      float32 (K, J, 2) input pixels (true projection with fx and fy)
    joints3d      float32 (K, J, 3) camera space, metres
    joints_valid  bool (K, num_hands)
    object        int64 (K,)            hand_type int64 (K, num_hands)     action int64 ()
                  (-1 = unknown / not annotated; padding frames are -1 too)
    frame_index   int64 (K,) the dataset's frame numbers (-1 for padding)
    sequence      str, the video id
J = 21 * num_hands, left hand first; conventions in fhtp.train.data.sequences.
training=True: one item per covering window, each drawing a random window of its
sequence and a random augmentation (seeded by seed, the epoch set with set_epoch, and
the item index); training=False: the deterministic covering windows of every sequence,
one item per window, no augmentation.

Data sources: fpha and h2o read the real datasets' layouts (fhtp.train.data.fpha, .h2o);
synth reads a tree written by fhtp-synth (its synth_summary.json says which layout and
gives the label names, and which subjects are held out for validation: FPHA's layout has
no validation list, see fhtp.train.data.fpha). Hand-type labels: hand_type_labels is a folder in either format
(fhtp.train.data.hand_type_labels); None uses `<root>/hand_types` when it exists, otherwise
every frame's hand type is -1.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from fhtp.models.checkpoint import Labels
from fhtp.models.config import FHTPConfig
from fhtp.models.taxonomy import Taxonomy, load_taxonomy
from fhtp.runtime.geometry import FrameGeometry

from . import fpha, h2o
from .augment import (AugmentConfig, SkinColour, augment_frames, augment_intrinsics, hand_masks, project,  # noqa: F401 (project: this module's API too)
                      sample_augment, sample_skin_gain)
from .cache import FrameSource
from .clips import clip_positions, covering_starts, random_start
from .hand_type_labels import read_hand_type_labels
from .sequences import DataError, GapLog, SequenceRecord

DATA_SOURCES = ("fpha", "h2o", "synth")
MIN_POSE_DEPTH_M = 0.1  # hands with a joint nearer the camera plane are masked (see __getitem__)
SYNTH_SUMMARY = "synth_summary.json"
DEFAULT_HAND_TYPES = "hand_types"


class NoValidationSplit(DataError):
    """The tree has no validation split by design (a generated tree without a validation
    subject); training goes on without validation, evaluation on "val" is an error."""


@dataclass(frozen=True)
class DatasetInfo:
    """What a dataset is, read from its metadata files alone (no sequences loaded)."""

    format: str  # fpha | h2o
    num_hands: int
    labels: Labels
    default_intrinsics: dict  # fx, fy, cx, cy, width, height at the native size


def _synth_meta(root: Path) -> dict:
    path = root / SYNTH_SUMMARY
    if not path.is_file():
        raise DataError(f"{path}: missing; data=synth needs a tree written by fhtp-synth (use data=fpha or h2o for a real dataset)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
        fmt = meta["format"]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise DataError(f"{path}: not a valid fhtp-synth summary ({e})") from None
    if fmt not in ("fpha", "h2o"):
        raise DataError(f"{path}: unknown format {fmt!r}")
    return meta


def _h2o_labels(meta: dict | None) -> h2o.H2OLabels:
    if meta is None:
        return h2o.H2OLabels.official()
    objects = list(meta["objects"])
    return h2o.H2OLabels(list(meta["actions"]), objects, [objects.index(o) for o in meta["action_objects"]])


def describe_dataset(data: str, root: str | Path, taxonomy: Taxonomy | None = None) -> DatasetInfo:
    """Number of hands, label names and default intrinsics of a dataset, cheaply (to build a config)."""
    if data not in DATA_SOURCES:
        raise DataError(f"unknown data source {data!r}; choose one of {', '.join(DATA_SOURCES)}")
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: dataset root folder not found")
    taxonomy = taxonomy or load_taxonomy()
    meta = _synth_meta(root) if data == "synth" else None
    fmt = meta["format"] if meta else data
    if fmt == "fpha":
        info = fpha.read_action_info(root)
        return DatasetInfo("fpha", 1, Labels(info.actions, info.objects, taxonomy.names), dict(fpha.INTRINSICS))
    lab = _h2o_labels(meta)
    return DatasetInfo("h2o", 2, Labels(lab.actions, lab.objects, taxonomy.names), dict(h2o.INTRINSICS))


class ClipDataset(Dataset):
    """Clips of SequenceRecords at a config's input size (see the module doc for items)."""

    def __init__(self, records: list[SequenceRecord], info: DatasetInfo, cfg: FHTPConfig, *, training: bool,
                 cache_dir: str | Path | None = None, seed: int = 0, augment: AugmentConfig | None = None,
                 eval_stride: int | None = None, gaps: GapLog | None = None,
                 skin: dict[str, SkinColour] | None = None, skin_tones: tuple = ()):
        self.records = records
        self.info = info
        self.labels = info.labels
        self.num_hands = info.num_hands
        self.default_intrinsics = dict(info.default_intrinsics)
        self.sequences = [r.sequence for r in records]
        self.cfg = cfg
        self.training = training
        self.seed = int(seed)
        self.epoch = 0
        self.augment = (augment or AugmentConfig()) if training else None
        # Per subject, for the skin re-colouring (a generated tree's; {} elsewhere), and the
        # tones it re-colours to.
        self.skin = dict(skin or {})
        self.skin_tones = tuple(skin_tones)
        if self.augment is not None and self.augment.skin_tone_prob > 0 and not (self.skin and self.skin_tones):
            raise DataError("skin re-colouring (fhtp-train --skin-tone-augment, skin_tone_prob) needs the subjects' "
                            "skin colours, which only a tree written by fhtp-synth records (--data synth); drop it for "
                            "this data")
        self.source = FrameSource(cfg.input_size, cache_dir)
        self.cache_dir = cache_dir
        self.gaps = gaps or GapLog()
        K, sp = cfg.clip_length, cfg.spacing
        self.windows = [(si, s) for si, r in enumerate(records) for s in covering_starts(r.num_frames, K, sp, eval_stride)]

    def single_frames(self) -> "ClipDataset":
        """The same training records as one-frame items (clip_length 1): every sampled frame
        once per epoch, augmented on its own; the single-frame training stage's dataset."""
        cfg = self.cfg.replace(clip_length=1, segment_length=1)
        return ClipDataset(self.records, self.info, cfg, training=True, cache_dir=self.cache_dir, seed=self.seed,
                           augment=self.augment, gaps=self.gaps, eval_stride=self.cfg.spacing,
                           skin=self.skin, skin_tones=self.skin_tones)

    def set_epoch(self, epoch: int) -> None:
        """Training windows and augmentation depend on the epoch: call before each epoch."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.windows)

    def warm_cache(self, processes: int = 1) -> int:
        """Decode every sequence missing from the cache now, over `processes` processes;
        returns how many were decoded (0 without a cache_dir)."""
        return self.source.ensure_all(self.records, processes)

    def __getitem__(self, i: int) -> dict:
        cfg = self.cfg
        K, sp = cfg.clip_length, cfg.spacing
        si, start = self.windows[i]
        rec = self.records[si]
        rng = np.random.default_rng([self.seed, self.epoch, i]) if self.training else None
        if rng is not None:
            start = random_start(rec.num_frames, K, sp, rng)
        pos, valid = clip_positions(start, rec.num_frames, K, sp)
        n = int(valid.sum())
        W, H = cfg.input_size
        frames = np.zeros((K, H, W, 3), np.uint8)
        frames[:n] = self.source.frames(rec, pos[:n])
        Kin = input_intrinsics(rec, W, H)
        aug = None
        if rng is not None:
            aug = sample_augment(rng, self.augment, W, H)
            skin = self.skin.get(rec.subject)
            gain = sample_skin_gain(rng, self.augment, skin, self.skin_tones)
            if gain is not None:
                aug = replace(aug, skin_gain=gain, skin_rgb=skin.rgb)
            Kin = augment_intrinsics(Kin, aug)
        J = 21 * self.num_hands
        j3 = np.zeros((K, J, 3), np.float32)
        jv = np.zeros((K, self.num_hands), bool)
        ht = np.full((K, self.num_hands), -1, np.int64)
        obj = np.full(K, -1, np.int64)
        fid = np.full(K, -1, np.int64)
        p = pos[:n]
        j3[:n] = rec.joints3d_m[p]
        jv[:n] = rec.joints_valid[p]
        jv = pose_annotated(j3, jv)
        ht[:n] = rec.hand_type[p]
        obj[:n] = rec.object[p]
        fid[:n] = rec.frame_ids[p]
        j2 = project(j3, Kin)
        if aug is not None:
            masks = None
            if aug.skin_gain is not None:
                masks = hand_masks(j2, j3, jv, Kin, n, H, W, self.skin[rec.subject].joint_radii_m)
            frames = augment_frames(frames, aug, n, masks)
        mask = np.repeat(jv, 21, axis=1)
        j2[~mask] = 0.0
        j3[~mask] = 0.0
        if cfg.color_order == "BGR":  # the frames are RGB until here: the skin re-colouring works in RGB
            frames = np.ascontiguousarray(frames[..., ::-1])
        return {
            "frames": torch.from_numpy(frames),
            "valid": torch.from_numpy(valid),
            "intrinsics": torch.from_numpy(Kin.astype(np.float32)),
            "joints2d": torch.from_numpy(j2),
            "joints3d": torch.from_numpy(j3),
            "joints_valid": torch.from_numpy(jv),
            "object": torch.from_numpy(obj),
            "hand_type": torch.from_numpy(ht),
            "action": torch.tensor(rec.action, dtype=torch.int64),
            "frame_index": torch.from_numpy(fid),
            "sequence": rec.sequence,
        }


def open_dataset(data: str, root: str | Path, split: str, cfg: FHTPConfig, *, training: bool,
                 cache_dir: str | Path | None = None, seed: int = 0, taxonomy: Taxonomy | None = None,
                 hand_type_labels: str | Path | None = None, augment: AugmentConfig | None = None,
                 eval_stride: int | None = None, sample_videos: int | None = None) -> ClipDataset:
    """One split of a dataset as clips for cfg (see the module doc); sample_videos: see
    load_split. Errors: DataError."""
    root = Path(root)
    taxonomy = taxonomy or load_taxonomy(cfg.taxonomy)
    info = describe_dataset(data, root, taxonomy)
    if cfg.num_hands != info.num_hands:
        raise DataError(f"{root}: the {info.format.upper()} data has {info.num_hands} hand(s) but the config has "
                        f"num_hands={cfg.num_hands}; set num_hands={info.num_hands}")
    records, gaps, meta = load_split(data, root, split, taxonomy, hand_type_labels, info, sample_videos)
    # Only training re-colours: evaluation splits carry no skin colours.
    skin, tones = synth_skin_colours(meta, records) if meta is not None and training else ({}, ())
    return ClipDataset(records, info, cfg, training=training, cache_dir=cache_dir, seed=seed, augment=augment,
                       eval_stride=eval_stride, gaps=gaps, skin=skin, skin_tones=tones)


def load_split(data: str, root: str | Path, split: str, taxonomy: Taxonomy, hand_type_labels: str | Path | None = None,
               info: DatasetInfo | None = None,
               sample_videos: int | None = None) -> tuple[list[SequenceRecord], GapLog, dict | None]:
    """The sequences of one split with their ground truth, the gaps masked while reading them,
    and a generated tree's synth_summary.json (None for the real datasets). sample_videos: keep
    that many sequences alone, drawn at random with a fixed seed and kept in the split's order (a
    sample of a large split, such as the training split when the question is how well a model
    fits it; a stride would alias with the split's subject/action/sequence order). Errors: DataError."""
    root = Path(root)
    info = info or describe_dataset(data, root, taxonomy)
    if hand_type_labels is None and (root / DEFAULT_HAND_TYPES).is_dir():
        hand_type_labels = root / DEFAULT_HAND_TYPES
    types = read_hand_type_labels(hand_type_labels, taxonomy) if hand_type_labels is not None else None
    gaps = GapLog()
    meta = _synth_meta(root) if data == "synth" else None
    if meta is not None and split == "val" and meta.get("val_subjects") == []:
        raise NoValidationSplit(no_validation_message(root, meta))
    if info.format == "fpha":
        # A generated tree names its validation subjects (trees from before it did, and the
        # real dataset, take FPHA's every-10th rule).
        held = meta.get("val_subjects") if meta is not None else None
        val_subjects = [f"Subject_{k}" for k in held] if held is not None else None
        _, records = fpha.load_fpha(root, split, types, gaps, val_subjects)
    else:
        _, records = h2o.load_h2o(root, split, _h2o_labels(meta), types, gaps)
    if sample_videos is not None and sample_videos < len(records):
        keep = np.random.default_rng(0).choice(len(records), size=sample_videos, replace=False)
        records = [records[i] for i in sorted(keep)]
    return records, gaps, meta


def input_intrinsics(rec: SequenceRecord, width: int, height: int) -> np.ndarray:
    """(3, 3) float64 intrinsics of rec's frames at the model input (width, height), after the
    runtime's centre crop and resize (fhtp.runtime.geometry.FrameGeometry)."""
    return FrameGeometry.plan(*rec.image_size, width, height).affine() @ rec.intrinsics


def pose_annotated(joints3d_m: np.ndarray, joints_valid: np.ndarray) -> np.ndarray:
    """joints_valid (..., hands) without the hands that reach the camera plane (a joint nearer
    than MIN_POSE_DEPTH_M): they cannot be projected (targets explode as z -> 0), so they carry
    no pose loss and no pose metric, like an unannotated hand. joints3d_m (..., 21*hands, 3)."""
    near = (joints3d_m[..., 2] < MIN_POSE_DEPTH_M).reshape(*joints_valid.shape, 21).any(axis=-1)
    return joints_valid & ~near


def synth_skin_colours(meta: dict, records: list[SequenceRecord]) -> tuple[dict[str, SkinColour], tuple]:
    """({subject name: its skin colour and hand radii}, the generator's skin tones) of a
    generated tree, from the generator's own subjects (its seed and any --skin-tone overrides
    in the summary)."""
    from .synth.generate import skin_tone_for, subject_for
    from .synth.render import joint_radii
    from .synth.scene import SKIN_TONES

    seed = int(meta["seed"])
    overrides = {int(k): int(v) for k, v in (meta.get("skin_tones") or {}).items()}
    out = {}
    for name in sorted({r.subject for r in records}):
        index = int(re.search(r"(\d+)$", name).group(1))
        tone = overrides.get(index, skin_tone_for(seed, index))
        subject = subject_for(seed, index, tone)
        out[name] = SkinColour(tuple(subject.skin), tone, tuple(float(r) for r in joint_radii(subject.shape.radii())))
    return out, SKIN_TONES


def no_validation_message(root: Path, meta: dict) -> str:
    """Why a generated tree has no val split, and the fhtp-synth flag that gives it one."""
    subjects, tests = int(meta["subjects"]), len(meta["test_subjects"])
    fix = "--val-subjects 1" if subjects - tests >= 2 else f"--subjects {tests + 2} or more"
    return (f"{root}: no validation split: this fhtp-synth tree has {subjects} subjects, {tests} held out for test and "
            f"none for validation (regenerate with {fix} for a validation subject)")


def collate_clips(items: list[dict]) -> dict:
    """Stack a list of clips into a batch: tensors gain a leading B axis, sequence becomes a list."""
    if not items:
        raise ValueError("collate_clips needs at least one clip")
    out = {}
    for key in items[0]:
        if key == "sequence":
            out[key] = [it[key] for it in items]
        else:
            out[key] = torch.stack([it[key] for it in items])
    return out


def clip_loader(dataset: Dataset, *, batch_size: int, workers: int, shuffle: bool = False, sampler=None,
                drop_last: bool = False, collate_fn=None, pin_memory: bool = False) -> DataLoader:
    """A DataLoader of clip batches (collate_clips unless collate_fn): every loader of the
    project is built here. It sets OpenCV to one thread in this process, which its worker
    processes inherit: with OpenCV's default (a thread per core) the augmentation spent a
    third more CPU for the same frames, taken from the training step's threads on a small
    machine. The setting is made here, not in the forked workers: a forked child that
    reconfigures a thread pool its parent had started waits forever for threads it does
    not have."""
    import cv2

    cv2.setNumThreads(1)
    return DataLoader(dataset, batch_size=batch_size, shuffle=shuffle, sampler=sampler, num_workers=workers,
                      collate_fn=collate_fn or collate_clips, drop_last=drop_last, pin_memory=pin_memory,
                      worker_init_fn=_opencv_on_one_thread if workers else None)


def _opencv_on_one_thread(worker_id: int) -> None:
    """For workers that start fresh (spawn) rather than forked with the setting."""
    import cv2

    if cv2.getNumThreads() != 1:
        cv2.setNumThreads(1)
