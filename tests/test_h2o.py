"""The H2O loader on trees fhtp-synth wrote in H2O's layout: two hands, flags, splits, bad files."""
from __future__ import annotations

import json

import numpy as np
import pytest

from data_fixtures import H2O_ARGS, copy_tree, make_tree

from fhtp.train.data import h2o
from fhtp.train.data.sequences import DataError, GapLog


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    return make_tree(tmp_path_factory, "h2o", **H2O_ARGS)


@pytest.fixture(scope="module")
def labels(tree):
    meta = json.loads((tree / "synth_summary.json").read_text())
    return h2o.H2OLabels(meta["actions"], meta["objects"], [meta["objects"].index(o) for o in meta["action_objects"]])


@pytest.fixture
def bad_tree(tree, tmp_path):
    return copy_tree(tree, tmp_path / "h2o")


def _first_train(root, labels):
    return h2o.read_segments(root, "train", labels)[0]


def test_two_hands_load_left_first_in_camera_metres(tree, labels):
    _, records = h2o.load_h2o(tree, "train", labels)
    rec = records[0]
    seg = _first_train(tree, labels)
    raw = np.array((tree / seg.path / "cam4/hand_pose" / f"{seg.start:06d}.txt").read_text().split(), float)
    assert rec.joints3d_m.shape == (rec.num_frames, 42, 3) and rec.joints_valid.shape == (rec.num_frames, 2)
    if raw[0] == 1:
        assert np.allclose(rec.joints3d_m[0, :21], raw[1:64].reshape(21, 3), atol=1e-6)
    if raw[64] == 1:
        assert np.allclose(rec.joints3d_m[0, 21:], raw[65:].reshape(21, 3), atol=1e-6)
    assert list(rec.frame_ids) == list(range(seg.start, seg.end + 1))


def test_a_hand_flagged_not_annotated_is_masked(bad_tree, labels):
    seg = _first_train(bad_tree, labels)
    path = bad_tree / seg.path / "cam4/hand_pose" / f"{seg.start + 1:06d}.txt"
    vals = path.read_text().split()
    vals[0] = "0"  # the left hand is not annotated in this frame
    path.write_text(" ".join(vals) + "\n")
    gaps = GapLog()
    _, records = h2o.load_h2o(bad_tree, "train", labels, gaps=gaps)
    assert gaps.counts["with a hand flagged not annotated"] >= 1
    rec = records[0]
    assert not rec.joints_valid[1, 0] and rec.joints_valid[1, 1]
    assert not rec.joints3d_m[1, :21].any()


def test_generated_splits_are_subject_disjoint(tree, labels):
    # fhtp-synth holds out whole subjects: test the last, val the one before it, train the rest.
    _, train = h2o.load_h2o(tree, "train", labels)
    _, val = h2o.load_h2o(tree, "val", labels)
    _, test = h2o.load_h2o(tree, "test", labels)
    assert {r.subject for r in test} == {"subject4"}
    assert {r.subject for r in val} == {"subject3"}
    assert {r.subject for r in train} == {"subject1", "subject2"}
    _, both = h2o.load_h2o(tree, "trainval", labels)
    assert len(both) == len(train) + len(val)


def test_test_labels_come_from_the_per_frame_action_labels(tree, labels, bad_tree):
    _, test = h2o.load_h2o(tree, "test", labels)
    header = (tree / "action_labels/action_test.txt").read_text().splitlines()[0]
    assert "action_label" not in header
    names = [labels.actions[r.action] for r in test]
    assert all(n in H2O_ARGS["actions"] for n in names)
    for d in bad_tree.glob("subject4/*/*/cam4/action_label"):
        for f in d.iterdir():
            f.unlink()
        d.rmdir()
    _, unlabelled = h2o.load_h2o(bad_tree, "test", labels)
    assert all(r.action == -1 and (r.object == -1).all() for r in unlabelled)


def test_intrinsics_come_from_cam_intrinsics_scaled_to_the_frames(tree, labels):
    _, records = h2o.load_h2o(tree, "test", labels)
    K = records[0].intrinsics
    n = h2o.INTRINSICS
    assert records[0].image_size == (64, 36)
    assert np.allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], [n["fx"] * 0.05, n["fy"] * 0.05, n["cx"] * 0.05, n["cy"] * 0.05])


def test_official_labels_drop_background_and_name_objects():
    lab = h2o.H2OLabels.official()
    assert len(lab.actions) == 36 and len(lab.objects) == 8
    assert lab.objects[lab.action_object[lab.actions.index("take out espresso")]] == "espresso"


def test_a_pose_file_with_the_wrong_count_names_the_file(bad_tree, labels):
    seg = _first_train(bad_tree, labels)
    path = bad_tree / seg.path / "cam4/hand_pose" / f"{seg.start:06d}.txt"
    path.write_text(" ".join(path.read_text().split()[:-1]) + "\n")
    with pytest.raises(DataError, match=rf"{seg.start:06d}.txt:1: expected 128 numbers .* got 127"):
        h2o.load_h2o(bad_tree, "train", labels)


def test_a_missing_rgb_frame_names_the_file(bad_tree, labels):
    seg = _first_train(bad_tree, labels)
    (bad_tree / seg.path / "cam4/rgb" / f"{seg.start + 2:06d}.png").unlink()
    with pytest.raises(DataError, match=rf"rgb/{seg.start + 2:06d}.png: missing frame"):
        h2o.load_h2o(bad_tree, "train", labels)


def test_an_unknown_action_label_names_the_line(bad_tree, labels):
    path = bad_tree / "action_labels/action_train.txt"
    lines = path.read_text().splitlines()
    parts = lines[1].split()
    parts[2] = "99"
    lines[1] = " ".join(parts)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match=r"action_train.txt:2: unknown action label 99"):
        h2o.load_h2o(bad_tree, "train", labels)


def test_an_empty_split_names_the_file(bad_tree, labels):
    path = bad_tree / "action_labels/action_val.txt"
    path.write_text(path.read_text().splitlines()[0] + "\n")
    with pytest.raises(DataError, match=r"action_val.txt: split 'val' is empty"):
        h2o.load_h2o(bad_tree, "val", labels)



def test_a_generated_hand_behind_the_camera_is_flagged_not_annotated(tmp_path_factory):
    # This seed moves a hand behind the camera plane; the writer must flag it 0 rather than
    # write a pose that H2O's loader (rightly) refuses.
    from fhtp.models.config import preset_config
    from fhtp.train.data.dataset import open_dataset
    from fhtp.train.data.synth.actions import ACTIONS

    root = make_tree(tmp_path_factory, "h2o-behind", format="h2o", subjects=2, sequences_per_action=1,
                     frame_size=(64, 48), duration_scale=0.35, seed=11, actions=tuple(a.name for a in ACTIONS[:9]))
    cfg = preset_config("tiny", num_hands=2, input_width=64, input_height=36, segment_length=4, clip_length=8,
                        text_encoder="onehot", text_dim=31)
    for split in ("train", "trainval", "test"):  # two subjects: no validation subject
        assert len(open_dataset("synth", root, split, cfg, training=False)) > 0
