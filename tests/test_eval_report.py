"""The evaluation report: per-hand masking, once-per-frame counting, the per-action
breakdown and the files fhtp-eval writes."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from clip_fixture import RandomClips, collate, one_torch_thread  # noqa: F401 (autouse fixture)
from support import small_config

from fhtp.models.checkpoint import Labels
from fhtp.models.network import FHTP
from fhtp.train.evaluate import Predictions, compute_report, predict, report_markdown, write_report


def two_hand_predictions() -> Predictions:
    """Two videos of two frames; the left hand is unannotated in video b, and wildly wrong there."""
    F = 4
    gt = np.zeros((F, 42, 3)) + np.array([0.0, 0.0, 0.4])
    pred = gt.copy()
    pred[:, 21:, 0] += 0.010  # right hand 10 mm off everywhere
    pred[2:, :21, 0] += 1.0  # left hand 1 m off in video b, where it has no annotation
    valid = np.ones((F, 2), dtype=bool)
    valid[2:, 0] = False
    return Predictions(
        num_hands=2, typed_hands=2,
        window_video=["a", "b"], window_action=np.array([0, 1]), window_logits=np.array([[2.0, 0.0], [2.0, 0.0]]),
        frame_video=["a", "a", "b", "b"], frame_index=np.array([0, 2, 0, 2]),
        joints3d_pred_m=pred, joints3d_gt_m=gt, joints_valid=valid,
        object_pred=np.array([0, 0, 1, 0]), object_gt=np.array([0, 0, 1, -1]),
        hand_type_pred=np.array([[1, 2], [1, 2], [3, 3], [3, 4]]), hand_type_gt=np.array([[1, 2], [1, -1], [-1, 3], [-1, 3]]),
    )


LABELS = Labels(actions=["open", "pour"], objects=["bottle", "cup"], hand_types=["t"] * 31)


def test_an_unannotated_hand_is_not_scored():
    report = compute_report(two_hand_predictions(), LABELS)
    assert report.pose["left"].camera.frames == 2
    assert report.pose["left"].camera.epe_mean_mm == pytest.approx(0.0)
    assert report.pose["right"].camera.epe_mean_mm == pytest.approx(10.0)
    assert report.mepe_mm == pytest.approx(5.0)  # the mean over hands
    # Two hands: camera-space PCK over 0-90 mm in 37 steps.
    assert len(report.pose["right"].camera.thresholds_mm) == 37


def test_accuracies_per_hand_and_per_video():
    report = compute_report(two_hand_predictions(), LABELS)
    assert report.hand_type["left"].value == pytest.approx(2 / 2)
    assert report.hand_type["right"].value == pytest.approx(2 / 3)
    assert report.hand_type_accuracy == pytest.approx(4 / 5)
    assert report.object.value == pytest.approx(1.0)
    assert report.action_video.value == pytest.approx(0.5)
    assert report.action_confusion.tolist() == [[1, 0], [1, 0]]


def test_hand_type_confusion_per_hand_gives_recall_and_the_class_taken_instead(tmp_path):
    labels = Labels(actions=LABELS.actions, objects=LABELS.objects, hand_types=[f"type{t}" for t in range(31)])
    report = compute_report(two_hand_predictions(), labels)
    right = report.hand_type_confusion["right"]
    assert right.shape == (31, 31)
    assert (right[2, 2], right[3, 3], right[3, 4], right.sum()) == (1, 1, 1, 3)  # the unknown frame is not counted
    assert np.trace(right) / right.sum() == pytest.approx(report.hand_type["right"].value)
    md = report_markdown(report)
    assert "| type3 | 2 | 50.00 | type4 (100 %) |" in md and "| type2 | 1 | 100.00 | – |" in md
    write_report(report, tmp_path, labels)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["hand_type"]["right"]["confusion"][3][4] == 1 and data["labels"]["hand_types"][3] == "type3"


def test_presence_counts_visible_hands_called_invisible_and_invisible_ones_given_a_type(tmp_path):
    """Type 0 is Invisible. Right hand: frames typed 2 (called 2), -, 3 (called 3), 3 (called 4)
    become 0 -> 0, -, 0 -> 3 (a phantom), 2 -> 0 (a miss); left hand: 1 -> 1, 2 -> 2."""
    labels = Labels(actions=LABELS.actions, objects=LABELS.objects, hand_types=["Invisible"] + [f"type{t}" for t in range(1, 31)])
    preds = two_hand_predictions()
    preds.hand_type_gt[:, 1] = [0, -1, 0, 2]
    preds.hand_type_pred[:, 1] = [0, 2, 3, 0]
    report = compute_report(preds, labels)
    right, left = report.presence()["right"], report.presence()["left"]
    assert (right.visible_frames, right.missed, right.invisible_frames, right.phantom) == (1, 1, 2, 1)
    assert (right.missed_share, right.phantom_share) == (1.0, 0.5)
    assert (left.visible_frames, left.missed, left.invisible_frames, left.phantom_share) == (2, 0, 0, None)
    md = report_markdown(report)
    assert "| right hand in view but called Invisible, per frame (%) | 100.00 |" in md
    assert "| right hand out of view but given a visible type, per frame (%) | 50.00 |" in md
    write_report(report, tmp_path, labels)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["hand_type"]["right"]["presence"]["missed"] == 1 and data["hand_type"]["left"]["presence"]["phantom"] == 0
    # Without an Invisible type there is nothing to split by.
    assert compute_report(two_hand_predictions(), LABELS).presence()["right"] is None
    assert "called Invisible" not in report_markdown(compute_report(two_hand_predictions(), LABELS))


def test_per_action_breakdown_splits_by_ground_truth_action():
    report = compute_report(two_hand_predictions(), LABELS, per_action=True)
    assert set(report.per_action) == {"open", "pour"}
    assert report.per_action["open"]["action_video_acc"] == 1.0
    assert report.per_action["pour"]["action_video_acc"] == 0.0
    assert report.per_action["pour"]["mepe_mm"] == pytest.approx(10.0)  # right hand only: the left is unannotated
    assert "| pour | 1 |" in report_markdown(report)


def test_per_subject_breakdown_where_the_split_holds_more_than_one_subject(tmp_path):
    preds = two_hand_predictions()
    report = compute_report(preds, LABELS, subjects={"a": "Subject_5", "b": "Subject_6"})
    assert list(report.per_subject) == ["Subject_5", "Subject_6"]
    assert report.per_subject["Subject_5"]["action_video_acc"] == 1.0
    assert report.per_subject["Subject_6"]["action_video_acc"] == 0.0
    assert report.per_subject["Subject_6"]["mepe_mm"] == pytest.approx(10.0)  # the unannotated left hand is not scored
    assert report.per_subject["Subject_5"]["mepe_mm"] == pytest.approx(5.0)
    # The right hand is off along x alone: its whole error is the root's, none of it in depth.
    assert report.per_subject["Subject_6"]["root_error_mm"] == pytest.approx(10.0)
    assert report.per_subject["Subject_6"]["root_depth_bias_mm"] == pytest.approx(0.0, abs=1e-6)
    assert "root depth bias (mm) |" in report_markdown(report)
    assert "| Subject_6 | 1 | 0.00 |" in report_markdown(report)
    write_report(report, tmp_path, LABELS)
    assert json.loads((tmp_path / "metrics.json").read_text())["per_subject"]["Subject_5"]["videos"] == 1
    # One subject: nothing to break down.
    alone = compute_report(preds, LABELS, subjects={"a": "Subject_5", "b": "Subject_5"})
    assert alone.per_subject is None and "| subject |" not in report_markdown(alone)


def test_2d_error_is_split_by_where_the_true_joint_lies():
    """One hand, input 100x50 (reported at 480 wide: x4.8): in frame 0 every joint is inside and
    1 px off; in frame 1 the hand has left the view (x = -20) and the guess is 10 px off."""
    gt2d = np.full((2, 21, 2), 25.0)
    gt2d[1, :, 0] = -20.0
    pred2d = gt2d.copy()
    pred2d[0, :, 0] += 1.0
    pred2d[1, 5, 1] += 10.0  # out of frame, only joint 5 wrong
    gt3d = np.zeros((2, 21, 3)) + np.array([0.0, 0.0, 0.4])
    preds = Predictions(
        num_hands=1, typed_hands=1, window_video=["a"], window_action=np.array([0]),
        window_logits=np.array([[1.0, 0.0]]), frame_video=["a", "a"], frame_index=np.array([0, 1]),
        joints3d_pred_m=gt3d, joints3d_gt_m=gt3d, joints_valid=np.ones((2, 1), dtype=bool),
        object_pred=np.array([0, 0]), object_gt=np.array([0, 0]), hand_type_pred=None,
        hand_type_gt=np.full((2, 1), -1), joints2d_pred_px=pred2d, joints2d_gt_px=gt2d,
        input_width=100, input_height=50)
    report = compute_report(preds, LABELS)
    b = report.joints2d["right"]
    assert b.in_frame_share == pytest.approx(0.5)
    assert b.in_frame_px == pytest.approx(4.8)
    assert b.out_of_frame_px == pytest.approx(48.0 / 21)
    assert b.per_joint_px[5] == pytest.approx((4.8 + 48.0) / 2)
    assert b.per_joint_px[0] == pytest.approx(2.4)
    assert report.mean_2d_err_px == pytest.approx((21 * 4.8 + 48.0) / 42)
    md = report_markdown(report)
    assert "| right | 50.00 | 4.80 | 2.29 |" in md
    assert "| 5 index_mcp | 26.4 |" in md


def test_write_report_makes_json_markdown_and_pngs(tmp_path):
    report = compute_report(two_hand_predictions(), LABELS)
    paths = write_report(report, tmp_path, LABELS)
    assert {p.name for p in paths} == {"metrics.json", "metrics.md", "pck_curves.png", "confusion_actions.png"}
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert data["summary"]["mepe_mm"] == pytest.approx(5.0)
    for png in ("pck_curves.png", "confusion_actions.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_frame_covered_by_two_windows_is_evaluated_once():
    cfg = small_config()
    torch.manual_seed(0)
    model = FHTP(cfg)
    data = RandomClips(cfg, sequences=2, frames_per_sequence=cfg.clip_length * cfg.spacing, training=False)
    once = predict(model, [collate([data[0], data[1]])])
    twice = predict(model, [collate([data[0], data[1]]), collate([data[0]])])
    assert len(twice.window_video) == 3
    assert len(twice.frame_video) == len(once.frame_video) == 2 * cfg.clip_length
    report = compute_report(twice, data.labels)
    assert report.videos == 2 and report.windows == 3
