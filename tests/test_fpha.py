"""The FPHA loader on trees fhtp-synth wrote in FPHA's layout: round trips and bad files."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from data_fixtures import FPHA_ARGS, NATIVE_ARGS, copy_tree, make_tree

from fhtp.train.data import fpha
from fhtp.train.data.dataset import project
from fhtp.train.data.sequences import DataError, DataGapWarning
from fhtp.train.data.synth.generate import Job, SynthConfig, intrinsics_matrix, simulate
from fhtp.train.data.synth.render import SequenceRenderer


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return make_tree(tmp_path_factory, "fpha", **FPHA_ARGS)


@pytest.fixture
def bad_tree(tree, tmp_path):
    """A private copy to corrupt."""
    return copy_tree(tree, tmp_path / "fpha")


def test_skeleton_projects_onto_the_rendered_joints_at_native_size(tmp_path_factory):
    root = make_tree(tmp_path_factory, "fpha-native", **NATIVE_ARGS)
    _, records = fpha.load_fpha(root, "trainval")
    rec = records[0]
    assert rec.image_size == (1920, 1080) and rec.sequence == "Subject_1/pour_juice_bottle/1"
    cfg = SynthConfig(**NATIVE_ARGS)
    sim, rng = simulate(cfg, Job(1, 0, 0))
    renderer = SequenceRenderer(sim, intrinsics_matrix(cfg.native, (1920, 1080)), 1920, 1080, rng)
    uv = project(rec.joints3d_m, rec.intrinsics)  # world mm -> camera -> pixels, as the loader does
    checked = 0
    for f in range(0, rec.num_frames, 3):
        drawn = renderer.project(renderer.to_cam(f, sim.hands[1].joints_w[f]))
        assert np.abs(uv[f] - drawn).max() < 1.0
        hands = renderer.render(f, hands_only=True)
        for u, v in uv[f]:
            if 0 <= u < 1920 and 0 <= v < 1080:
                assert hands[int(v), int(u)].any(), (f, u, v)  # the joint lies on the drawn hand
                checked += 1
    assert checked > 50


def test_labels_objects_and_splits_round_trip(tree):
    info, train = fpha.load_fpha(tree, "trainval")
    _, test = fpha.load_fpha(tree, "test")
    assert info.actions == list(FPHA_ARGS["actions"])
    assert info.objects == ["juice_bottle", "milk_carton", "soda_can"]
    assert {r.subject for r in train} == {"Subject_1"} and {r.subject for r in test} == {"Subject_2"}
    for r in train + test:
        action = r.sequence.split("/")[1]
        assert r.action == info.actions.index(action)
        assert (r.object == info.action_object[r.action]).all()
        assert r.joints_valid.all() and r.joints3d_m.shape == (r.num_frames, 21, 3)


def test_intrinsics_follow_the_frames_actual_size(tree):
    _, records = fpha.load_fpha(tree, "test")
    K = records[0].intrinsics
    n = fpha.INTRINSICS
    assert records[0].image_size == (96, 54)
    assert np.allclose(K[[0, 0, 1, 1], [0, 2, 1, 2]], [n["fx"] * 0.05, n["cx"] * 0.05, n["fy"] * 0.05, n["cy"] * 0.05])


def test_joint_order_converts_fpha_to_finger_major():
    names = [fpha.JOINT_NAMES[i] for i in fpha.FROM_FPHA]
    assert names[:5] == ["Wrist", "TMCP", "TPIP", "TDIP", "TTIP"] and names[17:] == ["PMCP", "PPIP", "PDIP", "PTIP"]
    assert (fpha.FROM_FPHA[fpha.TO_FPHA] == np.arange(21)).all()


def test_val_takes_every_tenth_training_sequence_of_each_action_out_of_train():
    info = fpha.ActionInfo(["a", "b"], ["o"], [0, 0])
    training = [(f"Subject_1/{'ab'[i % 2]}/{i}", i % 2) for i in range(40)]
    sections = {"Training": training, "Test": [("Subject_2/a/1", 0)]}
    val = fpha.select_split(sections, "val", "split")
    train = fpha.select_split(sections, "train", "split")
    assert len(val) == 4 and not set(val) & set(train) and len(val) + len(train) == 40
    assert fpha.select_split(sections, "trainval", "split") == training
    del info


def _skeleton(root):
    return root / fpha.POSE_DIR / "Subject_1/pour_milk/1/skeleton.txt"


def test_a_short_skeleton_line_names_the_file_and_line(bad_tree):
    path = _skeleton(bad_tree)
    lines = path.read_text().splitlines()
    lines[3] = " ".join(lines[3].split()[:-2])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"skeleton.txt:4: expected a frame index and 63 numbers, got 62"):
        fpha.load_fpha(bad_tree, "trainval")


def test_a_malformed_skeleton_value_names_the_file_and_line(bad_tree):
    path = _skeleton(bad_tree)
    lines = path.read_text().splitlines()
    parts = lines[5].split()
    parts[7] = "1.2.3"
    lines[5] = " ".join(parts)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"skeleton.txt:6: '1.2.3' is not a number"):
        fpha.load_fpha(bad_tree, "trainval")


def test_a_missing_frame_is_an_error_naming_it(bad_tree):
    (bad_tree / fpha.VIDEO_DIR / "Subject_1/pour_milk/1/color/color_0004.jpeg").unlink()
    with pytest.raises(DataError, match=r"color_0004.jpeg: missing frame"):
        fpha.load_fpha(bad_tree, "trainval")


def test_a_skeleton_line_past_the_last_frame_is_a_missing_frame(bad_tree):
    color = bad_tree / fpha.VIDEO_DIR / "Subject_1/pour_milk/1/color"
    last = sorted(color.glob("*.jpeg"))[-1]
    last.unlink()
    with pytest.raises(DataError, match=r"skeleton.txt:\d+: annotates frame \d+, but the video has only \d+ frames"):
        fpha.load_fpha(bad_tree, "trainval")


def test_a_skeleton_shorter_than_the_video_is_a_counted_masked_gap(bad_tree):
    path = _skeleton(bad_tree)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-3]) + "\n")
    with pytest.warns(DataGapWarning, match=r"3 frame\(s\) without a skeleton line"):
        _, records = fpha.load_fpha(bad_tree, "trainval")
    rec = next(r for r in records if r.sequence == "Subject_1/pour_milk/1")
    assert rec.joints_valid[:-3].all() and not rec.joints_valid[-3:].any()
    assert not rec.joints3d_m[-3:].any()


def test_an_unknown_label_in_the_split_file_names_the_line(bad_tree):
    path = bad_tree / fpha.SPLIT_FILE
    lines = path.read_text().splitlines()
    lines[1] = lines[1].rsplit(" ", 1)[0] + " 9"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"data_split_action_recognition.txt:2: unknown label 9"):
        fpha.load_fpha(bad_tree, "train")


def test_a_label_that_contradicts_the_path_names_the_line(bad_tree):
    path = bad_tree / fpha.SPLIT_FILE
    lines = path.read_text().splitlines()
    seq, label = lines[1].rsplit(" ", 1)
    lines[1] = f"{seq} {(int(label) + 1) % 3}"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r":2: label \d is '\w+' but the path says"):
        fpha.load_fpha(bad_tree, "train")


def test_an_empty_split_is_an_error_naming_the_split_file(bad_tree):
    (bad_tree / fpha.SPLIT_FILE).write_text("Training 0\nTest 0\n")
    with pytest.raises(DataError, match=r"data_split_action_recognition.txt: split 'test' is empty"):
        fpha.load_fpha(bad_tree, "test")


def test_a_missing_action_list_says_so(bad_tree):
    (bad_tree / fpha.INFO_FILE).unlink()
    with pytest.raises(DataError, match=r"action_object_info.txt: missing"):
        fpha.load_fpha(bad_tree, "test")


def test_a_good_tree_loads_without_warnings(tree):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fpha.load_fpha(tree, "trainval")


def test_val_subjects_hold_whole_subjects_out_of_train():
    # fhtp-synth's trees name a validation subject: val is subject-disjoint from train.
    training = [(f"Subject_{s}/a/{i}", 0) for s in (1, 2, 3) for i in range(4)]
    sections = {"Training": training, "Test": [("Subject_4/a/1", 0)]}
    val = fpha.select_split(sections, "val", "split", ["Subject_3"])
    train = fpha.select_split(sections, "train", "split", ["Subject_3"])
    assert {s.split("/")[0] for s, _ in val} == {"Subject_3"}
    assert {s.split("/")[0] for s, _ in train} == {"Subject_1", "Subject_2"}
    assert fpha.select_split(sections, "trainval", "split", ["Subject_3"]) == training
    # The real dataset's rule (no val list) is unchanged, and an empty val names the reason.
    with pytest.raises(DataError, match="every 10th Training sequence"):
        fpha.select_split({"Training": training[:9], "Test": sections["Test"]}, "val", "split")
