"""The paper's evaluation metrics, defined as HTT's evaluator defines them (numpy only).

Pose (per hand, 21 joints, millimetres):
  * per joint, the Euclidean distances of every evaluated frame are collected;
  * EPE of a joint is the mean (and median) of its distances; MEPE is the mean over joints
    of the per-joint means;
  * PCK of a joint at threshold t is the fraction of its distances <= t; the PCK curve is the
    mean over joints, over thresholds np.linspace(start, stop, steps);
  * AUC of a joint is the trapezoid area under its PCK curve divided by the area under 1
    over the same thresholds (so 1.0 is perfect); the reported AUC is the mean over joints;
  * root-aligned (MEPE-RA): the wrist (joint 0) is subtracted from prediction and ground
    truth and the remaining 20 joints are evaluated.
Threshold ranges: camera space 0-80 mm in 33 steps (one hand, FPHA) or 0-90 mm in 37 steps
per hand (two hands, H2O); root-aligned 0-50 mm in 21 steps.

Classification: frame accuracy ignores unknown labels (-1). Action accuracy is per video:
the softmax of every window covering the video is summed and the argmax is the video's
prediction; the window-level accuracy (argmax per window) is reported beside it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

ROOT_JOINT = 0
# numpy >= 2 names it trapezoid; 1.x only has trapz.
_trapezoid = getattr(np, "trapezoid", None) or np.trapz


@dataclass(frozen=True)
class PCKRange:
    """Thresholds np.linspace(start_mm, stop_mm, steps)."""

    start_mm: float
    stop_mm: float
    steps: int

    @property
    def thresholds_mm(self) -> np.ndarray:
        return np.linspace(self.start_mm, self.stop_mm, self.steps)


CAMERA_RANGE_ONE_HAND = PCKRange(0.0, 80.0, 33)  # FPHA
CAMERA_RANGE_TWO_HANDS = PCKRange(0.0, 90.0, 37)  # H2O, per hand
ROOT_ALIGNED_RANGE = PCKRange(0.0, 50.0, 21)


def camera_range(num_hands: int) -> PCKRange:
    return CAMERA_RANGE_ONE_HAND if num_hands == 1 else CAMERA_RANGE_TWO_HANDS


@dataclass
class PoseMeasures:
    """Joint-error statistics of one hand in one space (camera or root-aligned)."""

    epe_mean_mm: float | None  # MEPE: mean over joints of the per-joint mean distance
    epe_median_mm: float | None  # mean over joints of the per-joint median distance
    auc: float | None  # normalised area under the PCK curve, in [0, 1]
    thresholds_mm: list[float]
    pck_curve: list[float]  # mean over joints, one value per threshold
    epe_per_joint_mm: list[float | None]
    frames: int  # evaluated frames

    def to_dict(self) -> dict:
        return asdict(self)


def joint_distances(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """pred, gt (N, J, 3) in one unit -> Euclidean distances (N, J) in that unit."""
    return np.sqrt(np.sum(np.square(np.asarray(pred, np.float64) - np.asarray(gt, np.float64)), axis=-1))


def root_align(joints: np.ndarray, root: int = ROOT_JOINT) -> np.ndarray:
    """(N, 21, 3) -> (N, 20, 3): every joint minus the root (wrist), the root itself dropped."""
    joints = np.asarray(joints, np.float64)
    aligned = joints - joints[:, root:root + 1]
    return np.delete(aligned, root, axis=1)


def pose_measures(distances_mm: np.ndarray, pck_range: PCKRange) -> PoseMeasures:
    """distances_mm (N, J): one row per evaluated frame -> PoseMeasures (HTT's definitions)."""
    distances_mm = np.asarray(distances_mm, np.float64)
    thresholds = pck_range.thresholds_mm
    frames, joints = distances_mm.shape if distances_mm.ndim == 2 else (0, 0)
    if frames == 0:
        return PoseMeasures(None, None, None, thresholds.tolist(), [], [], 0)
    norm = _trapezoid(np.ones_like(thresholds), thresholds)
    # (J, steps): fraction of frames within each threshold, per joint.
    pck_per_joint = (distances_mm.T[:, :, None] <= thresholds[None, None, :]).mean(axis=1)
    auc_per_joint = _trapezoid(pck_per_joint, thresholds, axis=1) / norm
    epe_per_joint = distances_mm.mean(axis=0)
    return PoseMeasures(
        epe_mean_mm=float(epe_per_joint.mean()),
        epe_median_mm=float(np.median(distances_mm, axis=0).mean()),
        auc=float(auc_per_joint.mean()),
        thresholds_mm=thresholds.tolist(),
        pck_curve=pck_per_joint.mean(axis=0).tolist(),
        epe_per_joint_mm=epe_per_joint.tolist(),
        frames=frames,
    )


@dataclass
class RootError:
    """Where the root (wrist) is put in camera space, the part of MEPE that MEPE-RA removes:
    its mean 3D distance, split into the depth along the optical axis (mean |dz| and the mean
    signed dz, prediction minus truth: > 0 is too far) and the lateral (x, y) part."""

    error_mm: float | None
    depth_abs_mm: float | None
    depth_bias_mm: float | None
    lateral_mm: float | None

    def to_dict(self) -> dict:
        return asdict(self)


def root_error(pred_mm: np.ndarray, gt_mm: np.ndarray, root: int = ROOT_JOINT) -> RootError:
    """pred_mm, gt_mm (N, J, 3) in millimetres -> the root joint's RootError."""
    if len(pred_mm) == 0:
        return RootError(None, None, None, None)
    d = np.asarray(pred_mm, np.float64)[:, root] - np.asarray(gt_mm, np.float64)[:, root]
    return RootError(error_mm=float(np.linalg.norm(d, axis=-1).mean()), depth_abs_mm=float(np.abs(d[:, 2]).mean()),
                     depth_bias_mm=float(d[:, 2].mean()), lateral_mm=float(np.linalg.norm(d[:, :2], axis=-1).mean()))


@dataclass
class HandPoseMetrics:
    """Camera-space and root-aligned measures of one hand, and its root's error."""

    camera: PoseMeasures
    root_aligned: PoseMeasures
    root: RootError

    def to_dict(self) -> dict:
        return {"camera": self.camera.to_dict(), "root_aligned": self.root_aligned.to_dict(), "root": self.root.to_dict()}


def hand_pose_metrics(pred_m: np.ndarray, gt_m: np.ndarray, num_hands: int) -> HandPoseMetrics:
    """pred_m, gt_m (N, 21, 3) in metres for the frames where this hand is annotated."""
    pred_mm, gt_mm = np.asarray(pred_m, np.float64) * 1000.0, np.asarray(gt_m, np.float64) * 1000.0
    if len(pred_mm) == 0:
        pred_mm = gt_mm = np.zeros((0, 21, 3))
    camera = pose_measures(joint_distances(pred_mm, gt_mm), camera_range(num_hands))
    aligned = pose_measures(joint_distances(root_align(pred_mm), root_align(gt_mm)), ROOT_ALIGNED_RANGE)
    return HandPoseMetrics(camera, aligned, root_error(pred_mm, gt_mm))


@dataclass
class Accuracy:
    correct: int
    total: int

    @property
    def value(self) -> float | None:
        return self.correct / self.total if self.total else None

    def to_dict(self) -> dict:
        return {"accuracy": self.value, "correct": self.correct, "total": self.total}


def frame_accuracy(pred: np.ndarray, target: np.ndarray) -> Accuracy:
    """Class predictions and targets of one shape; targets < 0 (unknown) are ignored."""
    pred, target = np.asarray(pred).ravel(), np.asarray(target).ravel()
    keep = target >= 0
    return Accuracy(int((pred[keep] == target[keep]).sum()), int(keep.sum()))


def confusion_matrix(pred: np.ndarray, target: np.ndarray, num_classes: int) -> np.ndarray:
    """(num_classes, num_classes) counts, rows = ground truth; unknown targets ignored."""
    pred, target = np.asarray(pred).ravel(), np.asarray(target).ravel()
    keep = target >= 0
    matrix = np.zeros((num_classes, num_classes), dtype=np.int64)
    np.add.at(matrix, (target[keep], pred[keep]), 1)
    return matrix


def softmax(logits: np.ndarray, axis: int = -1) -> np.ndarray:
    z = np.asarray(logits, np.float64)
    z = z - z.max(axis=axis, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=axis, keepdims=True)


@dataclass
class VideoActions:
    """Per-video action results: the summed window softmax and its argmax."""

    videos: list[str]
    target: np.ndarray  # (V,) int, -1 unknown
    pred: np.ndarray  # (V,) int
    prob_sum: np.ndarray  # (V, A) the summed softmax of the video's windows
    windows: np.ndarray  # (V,) number of windows per video

    def accuracy(self) -> Accuracy:
        return frame_accuracy(self.pred, self.target)


def video_actions(window_logits: np.ndarray, window_videos: list[str], window_targets: np.ndarray) -> VideoActions:
    """window_logits (W, A), the video id of each window and its action label (W,).

    A video's prediction is argmax of the sum over its windows of softmax(logits), as HTT's
    evaluator does. Videos keep their first-seen order.
    """
    window_logits = np.asarray(window_logits, np.float64)
    probs = softmax(window_logits, axis=1)
    order: dict[str, int] = {}
    for v in window_videos:
        order.setdefault(v, len(order))
    V, A = len(order), window_logits.shape[1] if window_logits.ndim == 2 else 0
    prob_sum = np.zeros((V, A))
    windows = np.zeros(V, dtype=np.int64)
    target = np.full(V, -1, dtype=np.int64)
    index = np.array([order[v] for v in window_videos], dtype=np.int64)
    np.add.at(prob_sum, index, probs)
    np.add.at(windows, index, 1)
    for i, t in zip(index, np.asarray(window_targets).ravel()):
        if target[i] >= 0 and t >= 0 and target[i] != t:
            raise ValueError(f"video {window_videos[int(np.nonzero(index == i)[0][0])]!r} has windows with two action labels ({target[i]}, {t})")
        if t >= 0:
            target[i] = t
    pred = prob_sum.argmax(axis=1) if V else np.zeros(0, dtype=np.int64)
    return VideoActions(list(order), target, pred, prob_sum, windows)
