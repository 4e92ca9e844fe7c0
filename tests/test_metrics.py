"""The evaluation metrics against values computed by hand on constructed predictions."""
from __future__ import annotations

import numpy as np
import pytest

from fhtp.train import metrics as M


def hand(seed: int = 0) -> np.ndarray:
    """(1, 21, 3) plausible joints in mm, 40 cm in front of the camera."""
    rng = np.random.default_rng(seed)
    return rng.uniform(-50, 50, size=(1, 21, 3)) + np.array([0.0, 0.0, 400.0])


def test_pck_auc_and_mepe_follow_htts_definitions():
    # Joint 0 is off by 0, 10, 20, 40 mm in four frames; joint 1 by 5 mm in every frame.
    gt = np.zeros((4, 2, 3))
    pred = gt.copy()
    pred[:, 0, 0] = [0.0, 10.0, 20.0, 40.0]
    pred[:, 1, 1] = 5.0
    m = M.pose_measures(M.joint_distances(pred, gt), M.PCKRange(0.0, 40.0, 5))
    # PCK (<= threshold) at 0, 10, 20, 30, 40 mm: joint 0 [1/4, 2/4, 3/4, 3/4, 1], joint 1 [0, 1, 1, 1, 1].
    assert m.pck_curve == pytest.approx([0.125, 0.75, 0.875, 0.875, 1.0])
    # Trapezoids / 40 mm: joint 0 26.25 / 40, joint 1 35 / 40.
    assert m.auc == pytest.approx((26.25 / 40 + 35 / 40) / 2)
    assert m.epe_mean_mm == pytest.approx((17.5 + 5.0) / 2)
    assert m.epe_median_mm == pytest.approx((15.0 + 5.0) / 2)
    assert m.epe_per_joint_mm == pytest.approx([17.5, 5.0])
    assert m.frames == 4


def test_a_translated_hand_has_camera_error_but_no_root_aligned_error():
    gt = hand()
    pred = gt + np.array([30.0, 0.0, 0.0])
    result = M.hand_pose_metrics(pred / 1000.0, gt / 1000.0, num_hands=1)
    assert result.camera.epe_mean_mm == pytest.approx(30.0)
    assert result.root_aligned.epe_mean_mm == pytest.approx(0.0, abs=1e-9)
    assert result.root_aligned.auc == pytest.approx(1.0)
    # Thresholds every 2.5 mm: PCK is 0 below 30 mm and 1 from 30 mm on; the trapezoids give
    # 1.25 (27.5 -> 30 mm) + 50 (30 -> 80 mm) over 80 mm.
    expected_pck = (np.linspace(0, 80, 33) >= 30.0).astype(float)
    assert result.camera.pck_curve == pytest.approx(expected_pck.tolist())
    assert result.camera.auc == pytest.approx(51.25 / 80.0)
    assert (result.root.error_mm, result.root.lateral_mm, result.root.depth_abs_mm) == pytest.approx((30.0, 30.0, 0.0))


def test_the_root_error_splits_into_depth_with_its_sign_and_lateral():
    gt = np.concatenate([hand(), hand() + np.array([0.0, 0.0, 100.0])])  # two frames
    pred = gt + np.array([[[3.0, 4.0, 12.0]], [[0.0, 0.0, -4.0]]])
    root = M.hand_pose_metrics(pred / 1000.0, gt / 1000.0, num_hands=1).root
    assert root.error_mm == pytest.approx((13.0 + 4.0) / 2)
    assert root.depth_abs_mm == pytest.approx((12.0 + 4.0) / 2)
    assert root.depth_bias_mm == pytest.approx((12.0 - 4.0) / 2)
    assert root.lateral_mm == pytest.approx(5.0 / 2)
    assert M.hand_pose_metrics(np.zeros((0, 21, 3)), np.zeros((0, 21, 3)), num_hands=1).root.error_mm is None


def test_root_alignment_subtracts_the_wrist_and_drops_it():
    gt = hand(1)
    wrist_off = gt.copy()
    wrist_off[:, 0] += np.array([0.0, 12.0, 0.0])  # only the wrist is wrong
    r = M.hand_pose_metrics(wrist_off / 1000.0, gt / 1000.0, num_hands=1)
    assert r.camera.epe_mean_mm == pytest.approx(12.0 / 21)
    # Relative to the wrist every other joint is now 12 mm off; the wrist itself is not scored.
    assert r.root_aligned.epe_mean_mm == pytest.approx(12.0)
    assert len(r.root_aligned.epe_per_joint_mm) == 20

    one_joint = gt.copy()
    one_joint[:, 5] += np.array([0.0, 0.0, 20.0])
    r = M.hand_pose_metrics(one_joint / 1000.0, gt / 1000.0, num_hands=1)
    assert r.root_aligned.epe_mean_mm == pytest.approx(20.0 / 20)


def test_threshold_ranges_are_the_papers():
    assert M.camera_range(1).thresholds_mm.tolist() == pytest.approx(np.linspace(0, 80, 33).tolist())
    assert M.camera_range(2).thresholds_mm.tolist() == pytest.approx(np.linspace(0, 90, 37).tolist())
    assert M.ROOT_ALIGNED_RANGE.thresholds_mm.tolist() == pytest.approx(np.linspace(0, 50, 21).tolist())


def test_frame_accuracy_ignores_unknown_labels():
    acc = M.frame_accuracy(np.array([0, 1, 2, 2]), np.array([0, -1, 2, 1]))
    assert (acc.correct, acc.total) == (2, 3)
    assert acc.value == pytest.approx(2 / 3)
    assert M.frame_accuracy(np.array([1]), np.array([-1])).value is None


def test_video_action_is_the_argmax_of_summed_window_softmax():
    logits = np.array([
        [10.0, 0.0, 0.0], [0.0, 4.0, 0.0], [0.0, 4.0, 0.0],  # video a: softmax sum -> 1 (summed logits would say 0)
        [5.0, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.5, 0.0],  # video c: softmax sum -> 0 (a window vote would say 1)
    ])
    videos = ["a", "a", "a", "c", "c", "c"]
    targets = np.array([1, 1, 1, 0, 0, 0])
    va = M.video_actions(logits, videos, targets)
    assert va.videos == ["a", "c"]
    assert va.pred.tolist() == [1, 0]
    assert va.windows.tolist() == [3, 3]
    assert va.accuracy().value == 1.0
    window = M.frame_accuracy(logits.argmax(1), targets)
    assert window.value == pytest.approx(3 / 6)


def test_confusion_matrix_rows_are_ground_truth():
    m = M.confusion_matrix(np.array([0, 1, 1, 2]), np.array([0, 0, 1, -1]), 3)
    assert m.tolist() == [[1, 1, 0], [0, 1, 0], [0, 0, 0]]
