"""Evaluate a model on one split: run it over the deterministic covering windows, collect
per-window and per-frame predictions, and reduce them to the paper's metrics
(fhtp.train.metrics) as a typed report, a JSON file, a Markdown table and PNG plots.

Frames: each (video, frame_index) is evaluated once (the first window that covers it), on
real (unpadded) frames; a hand's pose counts only where that hand is annotated
(joints_valid), object and hand-type labels only where known (>= 0).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from fhtp.models.checkpoint import Labels
from fhtp.models.taxonomy import INVISIBLE
from fhtp.runtime.skeleton import JOINT_NAMES, JOINTS_PER_HAND, hand_names

from . import metrics as M


# The 2D joint error is reported in pixels of a frame this wide (the paper's input, 480x270),
# whatever the model's own input size, so models of different input sizes compare.
REFERENCE_WIDTH_PX = 480


@dataclass
class Predictions:
    """A model's outputs over one split. W windows, F distinct real frames."""

    num_hands: int
    typed_hands: int  # Hn: hands with a hand-type output (the last Hn hands)
    window_video: list[str]
    window_action: np.ndarray  # (W,) int64, -1 unknown
    window_logits: np.ndarray  # (W, A) float32
    frame_video: list[str]  # (F,)
    frame_index: np.ndarray  # (F,) int64
    joints3d_pred_m: np.ndarray  # (F, J, 3)
    joints3d_gt_m: np.ndarray  # (F, J, 3)
    joints_valid: np.ndarray  # (F, hands) bool
    object_pred: np.ndarray  # (F,)
    object_gt: np.ndarray  # (F,)
    hand_type_pred: np.ndarray | None  # (F, Hn) or None without a hand-type head
    hand_type_gt: np.ndarray  # (F, Hn)
    # 2D joints in model-input pixels, and the input size (the 2D error is reported at the
    # paper's 480-pixel-wide input: HTT's 480x270). Empty when not collected.
    joints2d_pred_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))  # (F, J, 2)
    joints2d_gt_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))  # (F, J, 2)
    input_width: int = REFERENCE_WIDTH_PX
    input_height: int = REFERENCE_WIDTH_PX * 9 // 16


@torch.no_grad()
def predict(model: torch.nn.Module, loader, device: torch.device | str = "cpu", amp: bool = False) -> Predictions:
    """Run the model (eval mode) over a loader of collated clip batches."""
    model.eval()
    device = torch.device(device)
    cfg = model.cfg
    Hn = cfg.num_typed_hands
    rows = PredictionRows()
    seen: set[tuple[str, int]] = set()
    for batch in loader:
        with autocast(device, amp):
            out = model(batch["frames"].to(device), batch["valid"].to(device), batch["intrinsics"].to(device))
        logits = out["action_logits"].float().cpu().numpy()
        pred3d = out["joints3d"].float().cpu().numpy()
        pred2d = out["joints2d"].float().cpu().numpy()
        obj = out["object_logits"].argmax(-1).cpu().numpy()
        types = out["hand_type_logits"].argmax(-1).cpu().numpy() if "hand_type_logits" in out else None
        valid = batch["valid"].numpy()
        findex = batch["frame_index"].numpy()
        for b, video in enumerate(batch["sequence"]):
            rows.add_window(video, int(batch["action"][b]), logits[b])
            for t in np.nonzero(valid[b])[0]:
                key = (video, int(findex[b, t]))
                if key in seen:
                    continue
                seen.add(key)
                rows.add_frame(video, key[1], pred3d[b, t], batch["joints3d"][b, t].numpy(),
                               batch["joints_valid"][b, t].numpy(), pred2d[b, t], batch["joints2d"][b, t].numpy(),
                               obj[b, t], int(batch["object"][b, t]), batch["hand_type"][b, t, -Hn:].numpy(),
                               None if types is None else types[b, t])
    return rows.predictions(num_hands=cfg.num_hands, typed_hands=Hn, num_actions=cfg.num_actions,
                            has_hand_type=cfg.has_hand_type_head, input_size=(cfg.input_width, cfg.input_height))


class PredictionRows:
    """Predictions gathered window by window and frame by frame (a checkpoint's loader here, a
    bundle's stream in fhtp.train.evaluate_bundle), then stacked into a Predictions."""

    def __init__(self):
        self.windows: dict[str, list] = {"video": [], "action": [], "logits": []}
        self.frames: dict[str, list] = {k: [] for k in ("video", "index", "pred", "gt", "jvalid", "pred2d", "gt2d",
                                                         "opred", "ogt", "tgt", "tpred")}

    def add_window(self, video: str, action: int, logits: np.ndarray) -> None:
        self.windows["video"].append(video)
        self.windows["action"].append(action)
        self.windows["logits"].append(logits)

    def add_frame(self, video: str, index: int, pred3d, gt3d, joints_valid, pred2d, gt2d, object_pred: int,
                  object_gt: int, hand_type_gt, hand_type_pred=None) -> None:
        """One real frame: 3D joints (J, 3) m, 2D joints (J, 2) input pixels, joints_valid
        (hands,), the typed hands' hand types (Hn,) (hand_type_pred None without a head)."""
        values = {"video": video, "index": index, "pred": pred3d, "gt": gt3d, "jvalid": joints_valid, "pred2d": pred2d,
                  "gt2d": gt2d, "opred": object_pred, "ogt": object_gt, "tgt": hand_type_gt}
        for key, value in values.items():
            self.frames[key].append(value)
        if hand_type_pred is not None:
            self.frames["tpred"].append(hand_type_pred)

    def predictions(self, *, num_hands: int, typed_hands: int, num_actions: int, has_hand_type: bool,
                    input_size: tuple[int, int]) -> Predictions:
        f, J = self.frames, JOINTS_PER_HAND * num_hands

        def stack(key, shape, dtype):
            return np.asarray(f[key], dtype=dtype).reshape((-1, *shape))

        return Predictions(
            num_hands=num_hands, typed_hands=typed_hands,
            window_video=self.windows["video"], window_action=np.asarray(self.windows["action"], dtype=np.int64),
            window_logits=np.asarray(self.windows["logits"], dtype=np.float32).reshape(-1, num_actions),
            frame_video=f["video"], frame_index=np.asarray(f["index"], dtype=np.int64),
            joints3d_pred_m=stack("pred", (J, 3), np.float64), joints3d_gt_m=stack("gt", (J, 3), np.float64),
            joints_valid=stack("jvalid", (num_hands,), bool),
            object_pred=np.asarray(f["opred"], dtype=np.int64), object_gt=np.asarray(f["ogt"], dtype=np.int64),
            hand_type_pred=stack("tpred", (typed_hands,), np.int64) if has_hand_type else None,
            hand_type_gt=stack("tgt", (typed_hands,), np.int64),
            joints2d_pred_px=stack("pred2d", (J, 2), np.float64), joints2d_gt_px=stack("gt2d", (J, 2), np.float64),
            input_width=int(input_size[0]), input_height=int(input_size[1]),
        )


def autocast(device: torch.device, enabled: bool):
    """Mixed precision: float16 on CUDA, bfloat16 on CPU (a no-op when disabled)."""
    dtype = torch.float16 if device.type == "cuda" else torch.bfloat16
    return torch.autocast(device_type=device.type, dtype=dtype, enabled=enabled)


# ---------------------------------------------------------------------- the report
@dataclass
class EvalReport:
    """Every figure fhtp-eval reports. Accuracies are fractions; distances in mm."""

    num_hands: int
    videos: int
    windows: int
    frames: int
    action_video: M.Accuracy
    action_window: M.Accuracy
    object: M.Accuracy
    hand_type: dict[str, M.Accuracy]  # per typed hand (right / left)
    pose: dict[str, M.HandPoseMetrics]  # per hand
    joints2d_err_px: dict[str, float | None]  # per hand: mean 2D joint error, px of a 480-wide frame (REFERENCE_WIDTH_PX)
    joints2d: dict[str, "Joint2DBreakdown"]  # per hand: where that 2D error comes from
    action_confusion: np.ndarray = field(repr=False)  # (A, A) per video, rows = ground truth
    # per typed hand: (T, T) per frame over the known hand types, rows = ground truth
    hand_type_confusion: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    hand_type_names: list[str] = field(default_factory=list, repr=False)  # the confusion's classes
    per_action: dict[str, dict] | None = None
    per_subject: dict[str, dict] | None = None  # where the split holds more than one subject

    # ---- summaries over hands (the mean of the per-hand figures)
    def _mean(self, pick) -> float | None:
        values = [pick(m) for m in self.pose.values()]
        values = [v for v in values if v is not None]
        return float(np.mean(values)) if values else None

    @property
    def mepe_mm(self) -> float | None:
        return self._mean(lambda m: m.camera.epe_mean_mm)

    @property
    def mepe_ra_mm(self) -> float | None:
        return self._mean(lambda m: m.root_aligned.epe_mean_mm)

    @property
    def root_error_mm(self) -> float | None:
        return self._mean(lambda m: m.root.error_mm)

    @property
    def root_depth_bias_mm(self) -> float | None:
        return self._mean(lambda m: m.root.depth_bias_mm)

    @property
    def mean_2d_err_px(self) -> float | None:
        """The mean 2D joint error over hands, in pixels of a 480-wide frame."""
        values = [v for v in self.joints2d_err_px.values() if v is not None]
        return float(np.mean(values)) if values else None

    @property
    def auc_camera(self) -> float | None:
        return self._mean(lambda m: m.camera.auc)

    @property
    def auc_root_aligned(self) -> float | None:
        return self._mean(lambda m: m.root_aligned.auc)

    @property
    def hand_type_accuracy(self) -> float | None:
        """Over all typed hands' known frames together."""
        correct = sum(a.correct for a in self.hand_type.values())
        total = sum(a.total for a in self.hand_type.values())
        return correct / total if total else None

    def presence(self) -> dict[str, "HandPresence | None"]:
        """Per typed hand, whether it was seen where it is (from the hand-type confusion)."""
        return {hand: hand_presence(matrix, self.hand_type_names) for hand, matrix in self.hand_type_confusion.items()}

    def summary(self) -> dict[str, float | None]:
        """The headline numbers (validation logs, the ablation)."""
        return {
            "action_video_acc": self.action_video.value,
            "action_window_acc": self.action_window.value,
            "object_acc": self.object.value,
            "hand_type_acc": self.hand_type_accuracy,
            "mepe_mm": self.mepe_mm,
            "mepe_ra_mm": self.mepe_ra_mm,
            "mean_2d_err_px": self.mean_2d_err_px,
            "auc_camera": self.auc_camera,
            "auc_root_aligned": self.auc_root_aligned,
        }

    def to_dict(self) -> dict:
        presence = {h: (None if p is None else p.to_dict()) for h, p in self.presence().items()}
        return {
            "summary": self.summary(),
            "counts": {"videos": self.videos, "windows": self.windows, "frames": self.frames},
            "action": {"video": self.action_video.to_dict(), "window": self.action_window.to_dict(),
                       "confusion_video": self.action_confusion.tolist()},
            "object": self.object.to_dict(),
            "hand_type": {h: {**a.to_dict(), "confusion": self.hand_type_confusion[h].tolist(),
                              "presence": presence[h]}
                          for h, a in self.hand_type.items()},
            "pose": {h: m.to_dict() for h, m in self.pose.items()},
            "joints2d_err_px": self.joints2d_err_px,
            "joints2d_breakdown": {h: b.to_dict() for h, b in self.joints2d.items()},
            "per_action": self.per_action,
            "per_subject": self.per_subject,
        }


@dataclass(frozen=True)
class HandPresence:
    """A typed hand's frames split by whether the hand is in view, and how many of each the
    hand-type head got the wrong way round: a missed hand is drawn as absent, a phantom one
    is drawn where there is none. None where the taxonomy has no Invisible type."""

    visible_frames: int
    missed: int  # in view, called Invisible
    invisible_frames: int
    phantom: int  # not in view, given a visible type

    @property
    def missed_share(self) -> float | None:
        return self.missed / self.visible_frames if self.visible_frames else None

    @property
    def phantom_share(self) -> float | None:
        return self.phantom / self.invisible_frames if self.invisible_frames else None

    def to_dict(self) -> dict:
        return {**asdict(self), "missed_share": self.missed_share, "phantom_share": self.phantom_share}


def hand_presence(confusion: np.ndarray, names: list[str]) -> HandPresence | None:
    """HandPresence from a (T, T) per-frame hand-type confusion (rows = ground truth)."""
    if INVISIBLE not in names:
        return None
    i = names.index(INVISIBLE)
    invisible_frames = int(confusion[i].sum())
    return HandPresence(visible_frames=int(confusion.sum()) - invisible_frames,
                        missed=int(confusion[:, i].sum() - confusion[i, i]),
                        invisible_frames=invisible_frames, phantom=invisible_frames - int(confusion[i, i]))


def compute_report(preds: Predictions, labels: Labels, per_action: bool = False,
                   subjects: dict[str, str] | None = None) -> EvalReport:
    """Reduce predictions to the metrics. per_action adds a breakdown by ground-truth action;
    subjects (video id -> subject) one by subject where the videos come from more than one: a
    test split of two subjects can move by several points with one of them alone."""
    report = _report(preds, len(labels.actions), labels.hand_types)
    if per_action:
        report.per_action = {}
        video_action = dict(zip(*_video_targets(preds)))
        for a, name in enumerate(labels.actions):
            videos = {v for v, t in video_action.items() if t == a}
            if videos:
                report.per_action[name] = _breakdown_row(preds, videos, labels)
    if subjects is not None:
        groups: dict[str, set[str]] = {}
        for video in dict.fromkeys(preds.window_video):
            groups.setdefault(subjects[video], set()).add(video)
        if len(groups) > 1:
            report.per_subject = {name: _breakdown_row(preds, groups[name], labels) for name in sorted(groups)}
    return report


def _breakdown_row(preds: Predictions, videos: set[str], labels: Labels) -> dict:
    sub = _report(_subset(preds, videos), len(labels.actions), labels.hand_types)
    return {"videos": sub.videos, **sub.summary(), "root_error_mm": sub.root_error_mm,
            "root_depth_bias_mm": sub.root_depth_bias_mm}


def _video_targets(preds: Predictions) -> tuple[list[str], list[int]]:
    va = M.video_actions(preds.window_logits, preds.window_video, preds.window_action)
    return va.videos, va.target.tolist()


def _report(preds: Predictions, num_actions: int, hand_types: list[str]) -> EvalReport:
    names = hand_names(preds.num_hands)
    va = M.video_actions(preds.window_logits, preds.window_video, preds.window_action)
    window_pred = preds.window_logits.argmax(axis=1) if len(preds.window_logits) else np.zeros(0, np.int64)
    pose, err2d, breakdown = {}, {}, {}
    for h, name in enumerate(names):
        sl = slice(h * JOINTS_PER_HAND, (h + 1) * JOINTS_PER_HAND)
        keep = preds.joints_valid[:, h]
        pose[name] = M.hand_pose_metrics(preds.joints3d_pred_m[keep, sl], preds.joints3d_gt_m[keep, sl], preds.num_hands)
        errors = _joint_errors_px(preds, keep, sl)
        err2d[name] = None if errors is None else float(errors.mean())
        breakdown[name] = _joint2d_breakdown(errors, preds, keep, sl)
    hand_type, hand_type_confusion = {}, {}
    if preds.hand_type_pred is not None:
        for i, name in enumerate(names[-preds.typed_hands:]):
            hand_type[name] = M.frame_accuracy(preds.hand_type_pred[:, i], preds.hand_type_gt[:, i])
            hand_type_confusion[name] = M.confusion_matrix(preds.hand_type_pred[:, i], preds.hand_type_gt[:, i],
                                                           len(hand_types))
    return EvalReport(
        num_hands=preds.num_hands, videos=len(va.videos), windows=len(preds.window_video),
        frames=len(preds.frame_video),
        action_video=va.accuracy(), action_window=M.frame_accuracy(window_pred, preds.window_action),
        object=M.frame_accuracy(preds.object_pred, preds.object_gt), hand_type=hand_type, pose=pose,
        joints2d_err_px=err2d, joints2d=breakdown, action_confusion=M.confusion_matrix(va.pred, va.target, num_actions),
        hand_type_confusion=hand_type_confusion, hand_type_names=list(hand_types),
    )


def _joint_errors_px(preds: Predictions, keep: np.ndarray, joints: slice) -> np.ndarray | None:
    """(frames, joints) Euclidean 2D errors of one hand over its annotated frames, in pixels
    of a REFERENCE_WIDTH_PX-wide frame; None without 2D predictions or annotated frames."""
    if len(preds.joints2d_pred_px) != len(preds.joints_valid) or not keep.any():
        return None
    d = np.linalg.norm(preds.joints2d_pred_px[keep, joints] - preds.joints2d_gt_px[keep, joints], axis=-1)
    return d * (REFERENCE_WIDTH_PX / preds.input_width)


@dataclass
class Joint2DBreakdown:
    """Where one hand's mean 2D error comes from: joints whose true position lies inside the
    model's input frame against those outside it (an annotated hand can leave the view, and
    its joints then have to be guessed), and the mean error of each of the 21 joints."""

    in_frame_share: float | None  # fraction of the annotated joints inside the frame
    in_frame_px: float | None  # mean 2D error of those joints
    out_of_frame_px: float | None  # and of the others
    per_joint_px: list[float] | None  # (21,) in the skeleton's joint order

    def to_dict(self) -> dict:
        return asdict(self)


def _joint2d_breakdown(d: np.ndarray | None, preds: Predictions, keep: np.ndarray, joints: slice) -> Joint2DBreakdown:
    """d: the hand's (frames, joints) errors from _joint_errors_px(preds, keep, joints)."""
    if d is None:
        return Joint2DBreakdown(None, None, None, None)
    gt = preds.joints2d_gt_px[keep, joints]
    inside = (gt[..., 0] >= 0) & (gt[..., 0] < preds.input_width) & (gt[..., 1] >= 0) & (gt[..., 1] < preds.input_height)

    def mean(values: np.ndarray) -> float | None:
        return float(values.mean()) if values.size else None

    return Joint2DBreakdown(float(inside.mean()), mean(d[inside]), mean(d[~inside]),
                            [float(v) for v in d.mean(axis=0)])


def _subset(preds: Predictions, videos: set[str]) -> Predictions:
    w = np.array([v in videos for v in preds.window_video], dtype=bool)
    f = np.array([v in videos for v in preds.frame_video], dtype=bool)

    def pick(values, mask):
        return [v for v, m in zip(values, mask) if m]

    return Predictions(
        num_hands=preds.num_hands, typed_hands=preds.typed_hands,
        window_video=pick(preds.window_video, w), window_action=preds.window_action[w],
        window_logits=preds.window_logits[w], frame_video=pick(preds.frame_video, f),
        frame_index=preds.frame_index[f], joints3d_pred_m=preds.joints3d_pred_m[f],
        joints3d_gt_m=preds.joints3d_gt_m[f], joints_valid=preds.joints_valid[f],
        object_pred=preds.object_pred[f], object_gt=preds.object_gt[f],
        hand_type_pred=None if preds.hand_type_pred is None else preds.hand_type_pred[f],
        hand_type_gt=preds.hand_type_gt[f],
        joints2d_pred_px=preds.joints2d_pred_px[f] if len(preds.joints2d_pred_px) else preds.joints2d_pred_px,
        joints2d_gt_px=preds.joints2d_gt_px[f] if len(preds.joints2d_gt_px) else preds.joints2d_gt_px,
        input_width=preds.input_width, input_height=preds.input_height,
    )


# ---------------------------------------------------------------------- output
def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100.0 * x:.2f}"


def _num(x: float | None, digits: int = 2) -> str:
    return "n/a" if x is None else f"{x:.{digits}f}"


def report_markdown(report: EvalReport, title: str = "fhtp-eval") -> str:
    """The report as Markdown: a summary table, a per-hand pose table, the 2D error's breakdown,
    per hand-type recall and the per-action breakdown."""
    s = report.summary()
    lines = [f"## {title}", "",
             f"{report.videos} videos, {report.windows} windows, {report.frames} frames.", "",
             "| metric | value |", "|---|---|",
             f"| action accuracy, per video (%) | {_pct(s['action_video_acc'])} |",
             f"| action accuracy, per window (%) | {_pct(s['action_window_acc'])} |",
             f"| object accuracy, per frame (%) | {_pct(s['object_acc'])} |"]
    for hand, acc in report.hand_type.items():
        lines.append(f"| hand-type accuracy, {hand} hand, per frame (%) | {_pct(acc.value)} |")
    for hand, seen in report.presence().items():
        if seen is not None:
            lines += [f"| {hand} hand in view but called {INVISIBLE}, per frame (%) | {_pct(seen.missed_share)} |",
                      f"| {hand} hand out of view but given a visible type, per frame (%) | {_pct(seen.phantom_share)} |"]
    lines += [f"| MEPE (mm) | {_num(s['mepe_mm'])} |", f"| MEPE-RA (mm) | {_num(s['mepe_ra_mm'])} |",
              f"| mean 2D joint error (px at {REFERENCE_WIDTH_PX} wide) | {_num(s['mean_2d_err_px'])} |", ""]
    cam = M.camera_range(report.num_hands)
    ra = M.ROOT_ALIGNED_RANGE
    lines += [f"| hand | frames | MEPE (mm) | AUC {cam.start_mm:g}-{cam.stop_mm:g} mm | MEPE-RA (mm) | "
              f"AUC-RA {ra.start_mm:g}-{ra.stop_mm:g} mm | root error (mm) | of it: depth, lateral (mm) | "
              "root depth bias (mm, > 0 too far) |", "|---|---|---|---|---|---|---|---|---|"]
    for hand, m in report.pose.items():
        lines.append(f"| {hand} | {m.camera.frames} | {_num(m.camera.epe_mean_mm)} | {_num(m.camera.auc, 3)} | "
                     f"{_num(m.root_aligned.epe_mean_mm)} | {_num(m.root_aligned.auc, 3)} | {_num(m.root.error_mm)} | "
                     f"{_num(m.root.depth_abs_mm)}, {_num(m.root.lateral_mm)} | {_num(m.root.depth_bias_mm)} |")
    lines += _breakdown_markdown(report.joints2d)
    lines += _hand_type_markdown(report.hand_type_confusion, report.hand_type_names)
    if report.per_subject:
        lines += ["", "| subject | videos | action, per video (%) | object (%) | hand type (%) | MEPE (mm) | "
                  "MEPE-RA (mm) | 2D (px at 480 wide) | root depth bias (mm) |", "|---|---|---|---|---|---|---|---|---|"]
        for name, row in report.per_subject.items():
            lines.append(f"| {name} | {row['videos']} | {_pct(row['action_video_acc'])} | {_pct(row['object_acc'])} | "
                         f"{_pct(row['hand_type_acc'])} | {_num(row['mepe_mm'])} | {_num(row['mepe_ra_mm'])} | "
                         f"{_num(row['mean_2d_err_px'])} | {_num(row['root_depth_bias_mm'])} |")
    if report.per_action:
        lines += ["", "| action | videos | video acc (%) | window acc (%) | hand-type acc (%) | MEPE (mm) |",
                  "|---|---|---|---|---|---|"]
        for name, row in report.per_action.items():
            lines.append(f"| {name} | {row['videos']} | {_pct(row['action_video_acc'])} | {_pct(row['action_window_acc'])} | "
                         f"{_pct(row['hand_type_acc'])} | {_num(row['mepe_mm'])} |")
    return "\n".join(lines) + "\n"


def _hand_type_markdown(confusion: dict[str, np.ndarray], names: list[str]) -> list[str]:
    """Per typed hand and hand type that occurs: its frames, recall and the class most often
    predicted instead (rows of the per-frame confusion)."""
    lines = []
    for hand, matrix in confusion.items():
        lines += ["", f"Hand types, {hand} hand (per frame; recall = share of the type's frames predicted as it):", "",
                  "| hand type | frames | recall (%) | most often taken for (share of its misses) |", "|---|---|---|---|"]
        for t in np.nonzero(matrix.sum(axis=1))[0]:
            row = matrix[t]
            misses = row.copy()
            misses[t] = 0
            instead = (f"{names[misses.argmax()]} ({100.0 * misses.max() / misses.sum():.0f} %)" if misses.sum() else "–")
            lines.append(f"| {names[t]} | {row.sum()} | {_pct(row[t] / row.sum())} | {instead} |")
    return lines


def _breakdown_markdown(joints2d: dict[str, Joint2DBreakdown]) -> list[str]:
    """The 2D error split by where the true joint lies, and per joint (a column per hand)."""
    hands = [h for h, b in joints2d.items() if b.per_joint_px is not None]
    if not hands:
        return []
    lines = ["", f"2D joint error (px at {REFERENCE_WIDTH_PX} wide) by where the true joint lies:", "",
             "| hand | joints in frame (%) | error in frame | error out of frame |", "|---|---|---|---|"]
    for h in hands:
        b = joints2d[h]
        lines.append(f"| {h} | {_pct(b.in_frame_share)} | {_num(b.in_frame_px)} | {_num(b.out_of_frame_px)} |")
    lines += ["", "| joint | " + " | ".join(hands) + " |", "|---|" + "---|" * len(hands)]
    for j, name in enumerate(JOINT_NAMES):
        lines.append(f"| {j} {name} | " + " | ".join(_num(joints2d[h].per_joint_px[j], 1) for h in hands) + " |")
    return lines


def write_report(report: EvalReport, out_dir: str | Path, labels: Labels, extra: dict | None = None) -> list[Path]:
    """metrics.json, metrics.md, pck_curves.png and confusion_actions.png in out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = report.to_dict()
    data["labels"] = {"actions": labels.actions, "hand_types": labels.hand_types}
    if extra:
        data["source"] = extra
    paths = [out / "metrics.json", out / "metrics.md", out / "pck_curves.png", out / "confusion_actions.png"]
    paths[0].write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    paths[1].write_text(report_markdown(report), encoding="utf-8")
    plot_pck_curves(report, paths[2])
    plot_confusion(report.action_confusion, labels.actions, paths[3])
    return paths


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_pck_curves(report: EvalReport, path: str | Path) -> None:
    """Two panels: camera-space and root-aligned 3D PCK against the threshold (mm), one line per hand."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, space, title in ((axes[0], "camera", "3D PCK, camera space"), (axes[1], "root_aligned", "3D PCK, root-aligned")):
        for hand, m in report.pose.items():
            pm = getattr(m, space)
            if pm.pck_curve:
                ax.plot(pm.thresholds_mm, pm.pck_curve, label=f"{hand} (AUC {pm.auc:.3f})")
        ax.set_title(title)
        ax.set_xlabel("threshold (mm)")
        ax.set_ylabel("PCK")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_confusion(matrix: np.ndarray, names: list[str], path: str | Path) -> None:
    """Row-normalised confusion matrix of the per-video action predictions."""
    plt = _pyplot()
    rows = matrix.sum(axis=1, keepdims=True)
    norm = matrix / np.where(rows == 0, 1, rows)
    n = len(names)
    size = max(5.0, 0.28 * n + 2)
    fig, ax = plt.subplots(figsize=(size, size))
    im = ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    fontsize = 8 if n <= 20 else 5
    ax.set_xticklabels(names, rotation=90, fontsize=fontsize)
    ax.set_yticklabels(names, fontsize=fontsize)
    ax.set_xlabel("predicted")
    ax.set_ylabel("ground truth")
    ax.set_title("action confusion (per video, row-normalised)")
    fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
