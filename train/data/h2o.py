"""H2O (two hands manipulating objects, egocentric cam4): its on-disk format, read and written.

Layout under the dataset root:
    subjectN/<scene>/<seq>/cam4/rgb/NNNNNN.png                 (1280x720 natively)
    subjectN/<scene>/<seq>/cam4/hand_pose/NNNNNN.txt           128 numbers: left valid flag,
        21 x 3 left joints, right valid flag, 21 x 3 right joints, cam4 camera space, metres
    subjectN/<scene>/<seq>/cam4/cam_intrinsics.txt             "fx fy cx cy width height"
    subjectN/<scene>/<seq>/cam4/cam_pose/NNNNNN.txt            4x4 camera -> world (read by nothing here)
    subjectN/<scene>/<seq>/cam4/action_label/NNNNNN.txt        per-frame action id (0 = background)
    action_labels/action_{train,val}.txt   "id path action_label start_act end_act start_frame end_frame"
    action_labels/action_test.txt          "id path start_act end_act start_frame end_frame"
                                           (no label; a trailing label column, as some copies have, is read)
Each row is one action segment; a sample covers its frames start_act..end_act. H2O's joint
order is already fhtp's (wrist, then each finger root to tip); the left hand comes first,
as in fhtp. A hand whose flag is 0 is masked (joints_valid False), never projected.
Action ids 1..36 (0 = background, dropped) become indices 0..35; the object of an action
is the noun of its name. Splits (the dataset's): train = subjects 1-2 and subject3/{h1,h2,k1},
val = subject3/{k2,o1,o2}, test = subject 4; "trainval" = train + val.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .hand_type_labels import HandTypeLabels
from .sequences import DataError, GapLog, SequenceRecord, image_size, scaled_intrinsics

INTRINSICS = {"fx": 636.6593017578125, "fy": 636.251953125, "cx": 635.283881879317, "cy": 366.8740353496978,
              "width": 1280, "height": 720}
OBJECTS = ("book", "espresso", "lotion", "spray", "milk", "cocoa", "chips", "cappuccino")
ACTIONS = ("grab book", "grab espresso", "grab lotion", "grab spray", "grab milk", "grab cocoa", "grab chips",
           "grab cappuccino", "place book", "place espresso", "place lotion", "place spray", "place milk",
           "place cocoa", "place chips", "place cappuccino", "open lotion", "open milk", "open chips",
           "close lotion", "close milk", "close chips", "pour milk", "take out espresso", "take out cocoa",
           "take out chips", "take out cappuccino", "put in espresso", "put in cocoa", "put in cappuccino",
           "apply lotion", "apply spray", "read book", "read espresso", "spray spray", "squeeze lotion")
LABEL_DIR = "action_labels"
SPLIT_FILES = {"train": "action_train.txt", "val": "action_val.txt", "test": "action_test.txt"}
SPLITS = ("train", "val", "test", "trainval")
HANDS = ("left", "right")
POSE_VALUES = 128


@dataclass(frozen=True)
class H2OLabels:
    actions: list[str]  # index = action id - 1
    objects: list[str]
    action_object: list[int]

    @staticmethod
    def official() -> "H2OLabels":
        return H2OLabels(list(ACTIONS), list(OBJECTS), [OBJECTS.index(a.split()[-1]) for a in ACTIONS])


@dataclass(frozen=True)
class Segment:
    id: int
    path: str  # subjectN/<scene>/<seq>
    action: int  # 0-based, -1 unknown
    start: int  # first frame (start_act)
    end: int  # last frame (end_act), inclusive
    last_frame: int  # the recording's last frame (end_frame)
    where: str  # file:line


def cam4(root: Path, path: str) -> Path:
    return root / path / "cam4"


def format_hand_pose(left_valid: bool, left_m: np.ndarray, right_valid: bool, right_m: np.ndarray) -> str:
    """One hand_pose file: 128 numbers (an invalid hand is written as its flag 0 and zeros)."""
    vals = [1.0 if left_valid else 0.0, *(np.asarray(left_m).reshape(-1) if left_valid else np.zeros(63)),
            1.0 if right_valid else 0.0, *(np.asarray(right_m).reshape(-1) if right_valid else np.zeros(63))]
    return " ".join(f"{v:.6f}" for v in vals) + "\n"


def read_segments(root: Path, split: str, labels: H2OLabels, allow_empty: bool = False) -> list[Segment]:
    """The segments of one split; an empty list file is an error unless allow_empty (trainval
    of a generated tree without a validation subject has an empty val list)."""
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r} for H2O; choose one of {', '.join(SPLITS)}")
    if split == "trainval":
        return read_segments(root, "train", labels) + read_segments(root, "val", labels, allow_empty=True)
    path = root / LABEL_DIR / SPLIT_FILES[split]
    if not path.is_file():
        raise DataError(f"{path}: missing (the H2O {split} action labels)")
    test = split == "test"
    out = []
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    for no, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if not parts:
            continue
        where = f"{path}:{no}"
        n_expect = (6, 7) if test else (7,)
        if len(parts) not in n_expect:
            raise DataError(f"{where}: expected {' or '.join(map(str, n_expect))} columns "
                            f"({'id path start_act end_act start_frame end_frame' if test else 'id path action_label start_act end_act start_frame end_frame'}), got {len(parts)}")
        try:
            nums = [int(v) for v in parts[:1] + parts[2:]]
        except ValueError:
            raise DataError(f"{where}: non-integer field in {line.strip()!r}") from None
        ident = nums[0]
        if test:
            start, end, last = nums[1], nums[2], nums[4]
            label = nums[5] if len(parts) == 7 else None
        else:
            label, start, end, last = nums[1], nums[2], nums[3], nums[5]
        if label is not None and not 1 <= label <= len(labels.actions):
            raise DataError(f"{where}: unknown action label {label} (valid: 1..{len(labels.actions)}; 0 = background is not a sample)")
        if end < start:
            raise DataError(f"{where}: end_act {end} before start_act {start}")
        if last < end:
            raise DataError(f"{where}: end_frame {last} before end_act {end}")
        if len(parts[1].split("/")) != 3:
            raise DataError(f"{where}: path {parts[1]!r} is not subjectN/<scene>/<seq>")
        out.append(Segment(ident, parts[1], -1 if label is None else label - 1, start, end, last, where))
    if not out and not allow_empty:
        raise DataError(f"{path}: split {split!r} is empty (no segment lines after the header)")
    return out


def read_intrinsics(folder: Path) -> tuple[np.ndarray, tuple[int, int]]:
    path = folder / "cam_intrinsics.txt"
    if not path.is_file():
        raise DataError(f"{path}: missing camera intrinsics")
    try:
        v = [float(x) for x in path.read_text(encoding="utf-8").split()]
    except ValueError:
        raise DataError(f"{path}:1: expected six numbers 'fx fy cx cy width height'") from None
    if len(v) != 6:
        raise DataError(f"{path}:1: expected six numbers 'fx fy cx cy width height', got {len(v)}")
    return np.array(v[:4]), (int(v[4]), int(v[5]))


def read_hand_pose(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(42, 3) camera metres (left then right) and (2,) valid flags from one pose file."""
    if not path.is_file():
        raise DataError(f"{path}: missing hand pose file")
    try:
        v = np.array([float(x) for x in path.read_text(encoding="utf-8", errors="replace").split()])
    except ValueError:
        raise DataError(f"{path}:1: non-numeric value in the hand pose") from None
    if v.size != POSE_VALUES:
        raise DataError(f"{path}:1: expected {POSE_VALUES} numbers (flag + 63 per hand), got {v.size}")
    flags = v[[0, 64]]
    if not np.isin(flags, (0.0, 1.0)).all():
        raise DataError(f"{path}:1: hand validity flags must be 0 or 1, got {flags.tolist()}")
    joints = np.concatenate([v[1:64], v[65:128]]).reshape(42, 3)
    valid = flags == 1.0
    if not np.isfinite(joints).all():
        raise DataError(f"{path}:1: non-finite coordinate")
    for h in range(2):
        if valid[h] and np.any(joints[21 * h:21 * h + 21, 2] <= 0):
            raise DataError(f"{path}:1: {HANDS[h]} hand is flagged valid but has a joint at depth <= 0")
    joints[np.repeat(~valid, 21)] = 0.0
    return joints, valid


def _action_from_frames(folder: Path, start: int, end: int) -> int:
    """The most frequent non-background per-frame action id over the segment, 0-based, or -1."""
    d = folder / "action_label"
    if not d.is_dir():
        return -1
    ids = []
    for f in range(start, end + 1):
        p = d / f"{f:06d}.txt"
        if p.is_file():
            try:
                ids.append(int(float(p.read_text().split()[0])))
            except (ValueError, IndexError):
                raise DataError(f"{p}:1: expected an action id") from None
    ids = [i for i in ids if i > 0]
    return int(np.bincount(ids).argmax()) - 1 if ids else -1


def load_h2o(root: str | Path, split: str, labels: H2OLabels | None = None, hand_types: HandTypeLabels | None = None,
             gaps: GapLog | None = None) -> tuple[H2OLabels, list[SequenceRecord]]:
    """Read one split of an H2O-format tree into SequenceRecords (fhtp conventions)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: H2O root folder not found")
    labels = labels or H2OLabels.official()
    gaps = gaps if gaps is not None else GapLog()
    records = []
    for seg in read_segments(root, split, labels):
        folder = cam4(root, seg.path)
        if not folder.is_dir():
            raise DataError(f"{seg.where}: {folder} does not exist")
        rgb = folder / "rgb"
        present = set(os.listdir(rgb)) if rgb.is_dir() else set()
        frames = []
        for f in range(seg.start, seg.end + 1):
            name = f"{f:06d}.png"
            if name not in present:
                raise DataError(f"{rgb / name}: missing frame (segment {seg.where} covers {seg.start}-{seg.end})")
            frames.append(str(rgb / name))
        T = len(frames)
        joints = np.zeros((T, 42, 3), np.float32)
        valid = np.zeros((T, 2), bool)
        for i, f in enumerate(range(seg.start, seg.end + 1)):
            joints[i], valid[i] = read_hand_pose(folder / "hand_pose" / f"{f:06d}.txt")
        # H2O flags hands it did not annotate: masked and counted, no warning (its own convention).
        gaps.add("with a hand flagged not annotated", str(folder / "hand_pose"), int((~valid).any(axis=1).sum()), warn=False)
        native, native_size = read_intrinsics(folder)
        size = image_size(frames[0])
        K = scaled_intrinsics(*native, native_size, size)
        action = seg.action if seg.action >= 0 else _action_from_frames(folder, seg.start, seg.end)
        obj = labels.action_object[action] if action >= 0 else -1
        ids = np.arange(seg.start, seg.end + 1, dtype=np.int64)
        types = (hand_types.lookup(seg.path, T, HANDS, ids, seg.last_frame) if hand_types is not None else np.full((T, 2), -1, np.int64))
        records.append(SequenceRecord(
            sequence=f"{seg.path}:{seg.start}-{seg.end}", subject=seg.path.split("/")[0], frame_paths=frames, frame_ids=ids,
            joints3d_m=joints, joints_valid=valid, hand_type=types, object=np.full(T, obj, np.int64), action=action,
            intrinsics=K, image_size=size, extra={"segment_id": seg.id}))
    return labels, records
