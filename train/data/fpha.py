"""FPHA (First-Person Hand Action benchmark): its on-disk format, read and written.

Layout under the dataset root:
    Video_files/Subject_N/<action>/<seq>/color/color_XXXX.jpeg        (1920x1080 natively)
    Hand_pose_annotation_v1/Subject_N/<action>/<seq>/skeleton.txt
        one line per frame: frame index, then 21 x 3 world coordinates in mm, in FPHA's
        joint order (Wrist, TMCP, IMCP, MMCP, RMCP, PMCP, TPIP, TDIP, TTIP, IPIP, IDIP,
        ITIP, MPIP, MDIP, MTIP, RPIP, RDIP, RTIP, PPIP, PDIP, PTIP)
    action_object_info.txt       header, then "action_id action_name object_name object_pose scenario"
    data_split_action_recognition.txt
        "Training N", N lines "Subject_k/<action>/<seq> <label>", "Test M", M lines
World -> colour camera (mm): X_cam = R X_world + t with CAM_EXTR_R, CAM_EXTR_T_MM below;
colour intrinsics at 1920x1080 in INTRINSICS. Conventions after loading: see
fhtp.train.data.sequences. One (right) hand; objects are numbered in order of first
appearance in action_object_info.txt, as HTT does.

Splits: "train" and "test" are the file's Training and Test lists, except that "val"
takes some Training sequences out of "train"; "trainval" is the whole Training list (the
paper's protocol trains on it). FPHA has no validation list of its own, so "val" is either
the Training sequences of given validation subjects (val_subjects: what fhtp-synth's
summary names, a subject held out from both train and test) or, without them (the real
dataset), every VAL_EVERY-th Training sequence of each action (in file order: the 10th,
20th, ...), which shares subjects with "train".
"""
from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .hand_type_labels import HandTypeLabels
from .sequences import DataError, GapLog, SequenceRecord, image_size, scaled_intrinsics

CAM_EXTR_R = np.array([[0.999988496304, -0.00468848412856, 0.000982563360594],
                       [0.00469115935266, 0.999985218048, -0.00273845880292],
                       [-0.000969709653873, 0.00274303671904, 0.99999576807]])
CAM_EXTR_T_MM = np.array([25.7, 1.22, 3.902])
INTRINSICS = {"fx": 1395.749023, "fy": 1395.749268, "cx": 935.732544, "cy": 540.681030, "width": 1920, "height": 1080}
JOINT_NAMES = ("Wrist", "TMCP", "IMCP", "MMCP", "RMCP", "PMCP", "TPIP", "TDIP", "TTIP", "IPIP", "IDIP", "ITIP",
               "MPIP", "MDIP", "MTIP", "RPIP", "RDIP", "RTIP", "PPIP", "PDIP", "PTIP")
# fhtp order <- FPHA order: internal joint i is FPHA joint FROM_FPHA[i].
FROM_FPHA = np.array([0, 1, 6, 7, 8, 2, 9, 10, 11, 3, 12, 13, 14, 4, 15, 16, 17, 5, 18, 19, 20])
TO_FPHA = np.argsort(FROM_FPHA)
SPLIT_FILE = "data_split_action_recognition.txt"
INFO_FILE = "action_object_info.txt"
VIDEO_DIR = "Video_files"
POSE_DIR = "Hand_pose_annotation_v1"
FRAME_RE = re.compile(r"^color_(\d+)\.(jpe?g|png)$", re.IGNORECASE)
SPLITS = ("train", "val", "test", "trainval")
VAL_EVERY = 10


@dataclass(frozen=True)
class ActionInfo:
    actions: list[str]  # index = action_id - 1
    objects: list[str]
    action_object: list[int]  # object index of each action


def world_mm_to_camera_m(world_mm: np.ndarray) -> np.ndarray:
    """(..., 3) FPHA world millimetres -> colour-camera metres."""
    return (world_mm @ CAM_EXTR_R.T + CAM_EXTR_T_MM) / 1000.0


def camera_m_to_world_mm(cam_m: np.ndarray) -> np.ndarray:
    """The inverse of world_mm_to_camera_m."""
    return (cam_m * 1000.0 - CAM_EXTR_T_MM) @ CAM_EXTR_R


def format_skeleton_line(frame: int, joints_world_mm_fpha_order: np.ndarray) -> str:
    """One skeleton.txt line: the frame index, then 63 numbers."""
    vals = " ".join(f"{v:.4f}" for v in np.asarray(joints_world_mm_fpha_order, np.float64).reshape(-1))
    return f"{frame} {vals}"


def read_action_info(root: Path) -> ActionInfo:
    path = root / INFO_FILE
    if not path.is_file():
        raise DataError(f"{path}: missing (the FPHA action list); is {root} an FPHA root?")
    actions: list[str] = []
    objects: list[str] = []
    action_object: list[int] = []
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    for no, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 3:
            raise DataError(f"{path}:{no}: expected 'action_id action_name object_name ...', got {line.strip()!r}")
        try:
            aid = int(parts[0])
        except ValueError:
            raise DataError(f"{path}:{no}: action id {parts[0]!r} is not an integer") from None
        if aid != len(actions) + 1:
            raise DataError(f"{path}:{no}: action id {aid} out of order (expected {len(actions) + 1})")
        actions.append(parts[1])
        if parts[2] not in objects:
            objects.append(parts[2])
        action_object.append(objects.index(parts[2]))
    if not actions:
        raise DataError(f"{path}: lists no actions")
    return ActionInfo(actions, objects, action_object)


def read_split(root: Path, info: ActionInfo) -> dict[str, list[tuple[str, int]]]:
    """{"Training": [(seq path, label)], "Test": [...]} from the split file, checked."""
    path = root / SPLIT_FILE
    if not path.is_file():
        raise DataError(f"{path}: missing (the FPHA split file)")
    sections: dict[str, list[tuple[str, int]]] = {}
    current, expected = None, 0
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    for no, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts:
            continue
        if parts[0] in ("Training", "Test") and len(parts) == 2 and "/" not in parts[0]:
            if current is not None and len(sections[current]) != expected:
                raise DataError(f"{path}:{no}: section {current} announces {expected} sequences but lists {len(sections[current])}")
            current = parts[0]
            try:
                expected = int(parts[1])
            except ValueError:
                raise DataError(f"{path}:{no}: {parts[0]} count {parts[1]!r} is not an integer") from None
            sections[current] = []
            continue
        if current is None:
            raise DataError(f"{path}:{no}: expected a 'Training N' header, got {line.strip()!r}")
        if len(parts) != 2:
            raise DataError(f"{path}:{no}: expected 'Subject_k/<action>/<seq> <label>', got {line.strip()!r}")
        seq, lab = parts
        try:
            label = int(lab)
        except ValueError:
            raise DataError(f"{path}:{no}: label {lab!r} is not an integer") from None
        if not 0 <= label < len(info.actions):
            raise DataError(f"{path}:{no}: unknown label {label} (action_object_info.txt lists {len(info.actions)} actions)")
        pieces = seq.split("/")
        if len(pieces) != 3:
            raise DataError(f"{path}:{no}: sequence {seq!r} is not Subject_k/<action>/<seq>")
        if pieces[1] != info.actions[label]:
            raise DataError(f"{path}:{no}: label {label} is {info.actions[label]!r} but the path says {pieces[1]!r}")
        sections[current].append((seq, label))
    if current is not None and len(sections[current]) != expected:
        raise DataError(f"{path}: section {current} announces {expected} sequences but lists {len(sections[current])}")
    return sections


def select_split(sections: dict[str, list[tuple[str, int]]], split: str, path: Path,
                 val_subjects: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """The (sequence, label) pairs of one split; val_subjects: see the module doc."""
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r} for FPHA; choose one of {', '.join(SPLITS)}")
    training = sections.get("Training", [])
    if split == "test":
        chosen = sections.get("Test", [])
    elif split == "trainval":
        chosen = training
    elif val_subjects is not None:
        held = set(val_subjects)
        chosen = [(seq, label) for seq, label in training if (seq.split("/")[0] in held) == (split == "val")]
    else:
        per_action: dict[int, int] = {}
        val, train = [], []
        for seq, label in training:
            k = per_action.get(label, 0)
            per_action[label] = k + 1
            (val if k % VAL_EVERY == VAL_EVERY - 1 else train).append((seq, label))
        chosen = val if split == "val" else train
    if not chosen:
        section = "Test" if split == "test" else "Training"
        why = f"the {section} section lists no sequences for it"
        if split == "val" and val_subjects is None:
            why = f"val takes every {VAL_EVERY}th Training sequence of an action, and no action has {VAL_EVERY}"
        elif split == "val":
            why = f"the Training section lists no sequences of the validation subjects {', '.join(val_subjects) or '(none)'}"
        raise DataError(f"{path}: split {split!r} is empty ({why})")
    return chosen


def read_skeleton(path: Path, num_frames: int, gaps: GapLog) -> tuple[np.ndarray, np.ndarray]:
    """(num_frames, 21, 3) world mm in fhtp order and (num_frames,) valid flags.

    A malformed line is an error naming the line; frames after the file's last line (the
    file is shorter than the video, which FPHA has) and all-zero lines are counted gaps,
    masked. A line for a frame that has no image is a missing frame, an error.
    """
    if not path.is_file():
        raise DataError(f"{path}: missing skeleton file")
    joints = np.zeros((num_frames, 21, 3))
    valid = np.zeros(num_frames, bool)
    zero_lines = 0
    last = -1
    with open(path, encoding="utf-8", errors="replace") as fh:
        for no, line in enumerate(fh, start=1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) != 64:
                raise DataError(f"{path}:{no}: expected a frame index and 63 numbers, got {len(parts)} values")
            try:
                vals = np.array([float(v) for v in parts], np.float64)
            except ValueError:
                bad = next(v for v in parts if not _is_float(v))
                raise DataError(f"{path}:{no}: {bad!r} is not a number") from None
            if not np.isfinite(vals).all():
                raise DataError(f"{path}:{no}: non-finite coordinate")
            frame = int(vals[0])
            if frame != vals[0] or frame != last + 1:
                raise DataError(f"{path}:{no}: frame index {parts[0]} out of order (expected {last + 1})")
            last = frame
            if frame >= num_frames:
                raise DataError(f"{path}:{no}: annotates frame {frame}, but the video has only {num_frames} frames "
                                f"(missing frame color_{frame:04d}.jpeg)")
            xyz = vals[1:].reshape(21, 3)
            if not np.any(xyz):
                zero_lines += 1
                continue
            joints[frame] = xyz[FROM_FPHA]
            valid[frame] = True
    gaps.add("without a skeleton line", str(path), num_frames - (last + 1))
    gaps.add("with an all-zero skeleton line", str(path), zero_lines)
    return joints, valid


def _is_float(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def list_frames(color_dir: Path) -> list[str]:
    """The video's frame files in order; a gap in the numbering is a missing-frame error."""
    if not color_dir.is_dir():
        raise DataError(f"{color_dir}: missing video folder")
    found = {}
    for name in os.listdir(color_dir):
        m = FRAME_RE.match(name)
        if m:
            found[int(m.group(1))] = name
    if not found:
        raise DataError(f"{color_dir}: no color_XXXX.jpeg frames")
    n = max(found) + 1
    if len(found) != n:
        missing = next(i for i in range(n) if i not in found)
        raise DataError(f"{color_dir / f'color_{missing:04d}.jpeg'}: missing frame (the video has frames up to {n - 1})")
    return [str(color_dir / found[i]) for i in range(n)]


def load_fpha(root: str | Path, split: str, hand_types: HandTypeLabels | None = None,
              gaps: GapLog | None = None, val_subjects: Sequence[str] | None = None) -> tuple[ActionInfo, list[SequenceRecord]]:
    """Read one split of an FPHA-format tree into SequenceRecords (fhtp conventions).
    val_subjects ("Subject_k" names): the validation subjects; None: FPHA's own rule (module doc)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: FPHA root folder not found")
    gaps = gaps if gaps is not None else GapLog()
    info = read_action_info(root)
    chosen = select_split(read_split(root, info), split, root / SPLIT_FILE, val_subjects)
    records = []
    for seq, label in chosen:
        frames = list_frames(root / VIDEO_DIR / seq / "color")
        T = len(frames)
        world, valid = read_skeleton(root / POSE_DIR / seq / "skeleton.txt", T, gaps)
        cam = world_mm_to_camera_m(world).astype(np.float32)
        cam[~valid] = 0.0
        size = image_size(frames[0])
        K = scaled_intrinsics(INTRINSICS["fx"], INTRINSICS["fy"], INTRINSICS["cx"], INTRINSICS["cy"],
                              (INTRINSICS["width"], INTRINSICS["height"]), size)
        subject, action, name = seq.split("/")
        types = (hand_types.lookup(seq, T, ("right",)) if hand_types is not None
                 else np.full((T, 1), -1, np.int64))
        records.append(SequenceRecord(
            sequence=seq, subject=subject, frame_paths=frames, frame_ids=np.arange(T, dtype=np.int64),
            joints3d_m=cam, joints_valid=valid[:, None], hand_type=types,
            object=np.full(T, info.action_object[label], np.int64), action=label, intrinsics=K, image_size=size))
    return info, records
