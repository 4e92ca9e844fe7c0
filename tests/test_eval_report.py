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


def test_per_action_breakdown_splits_by_ground_truth_action():
    report = compute_report(two_hand_predictions(), LABELS, per_action=True)
    assert set(report.per_action) == {"open", "pour"}
    assert report.per_action["open"]["action_video_acc"] == 1.0
    assert report.per_action["pour"]["action_video_acc"] == 0.0
    assert report.per_action["pour"]["mepe_mm"] == pytest.approx(10.0)  # right hand only: the left is unannotated
    assert "| pour | 1 |" in report_markdown(report)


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
