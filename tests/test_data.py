"""open_dataset / collate_clips: the clip-batch contract, clip sampling, augmentation,
hand-type labels in both formats, the decode cache."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from data_fixtures import FPHA_ARGS, copy_tree, make_tree, small_cfg

from fhtp.models.checkpoint import Labels
from fhtp.models.taxonomy import load_taxonomy
from fhtp.train.data.augment import AugmentConfig
from fhtp.train.data.dataset import (ClipDataset, DatasetInfo, clip_loader, collate_clips, describe_dataset, open_dataset,
                                     project)
from fhtp.train.data.sequences import DataError, SequenceRecord

KEYS = {"frames": torch.uint8, "valid": torch.bool, "intrinsics": torch.float32, "joints2d": torch.float32,
        "joints3d": torch.float32, "joints_valid": torch.bool, "object": torch.int64, "hand_type": torch.int64,
        "action": torch.int64, "frame_index": torch.int64}


@pytest.mark.parametrize("data,hands", [("fpha", 1), ("h2o", 2)])
def test_items_follow_the_clip_batch_contract(fpha_tree, h2o_tree, data, hands):
    root = fpha_tree if data == "fpha" else h2o_tree
    cfg = small_cfg(num_hands=hands)
    ds = open_dataset("synth", root, "train", cfg, training=True)
    item = ds[0]
    K, (W, H), J = cfg.clip_length, cfg.input_size, 21 * hands
    shapes = {"frames": (K, H, W, 3), "valid": (K,), "intrinsics": (3, 3), "joints2d": (K, J, 2), "joints3d": (K, J, 3),
              "joints_valid": (K, hands), "object": (K,), "hand_type": (K, hands), "action": (), "frame_index": (K,)}
    assert set(item) == set(KEYS) | {"sequence"}
    for k, dtype in KEYS.items():
        assert item[k].dtype == dtype and tuple(item[k].shape) == shapes[k], k
    assert isinstance(item["sequence"], str) and item["sequence"] in ds.sequences
    assert ds.num_hands == hands and isinstance(ds.labels, Labels) and len(ds.labels.hand_types) == 31
    assert set(ds.default_intrinsics) == {"fx", "fy", "cx", "cy", "width", "height"}


def test_collate_stacks_tensors_and_lists_sequences(fpha_tree):
    ds = open_dataset("synth", fpha_tree, "test", small_cfg(), training=False)
    batch = collate_clips([ds[0], ds[1], ds[2]])
    assert batch["frames"].shape[0] == 3 and batch["action"].shape == (3,)
    assert batch["sequence"] == [ds[i]["sequence"] for i in range(3)]


def test_padding_is_only_at_the_end_and_carries_no_labels(fpha_tree):
    ds = open_dataset("synth", fpha_tree, "test", small_cfg(clip_length=32, segment_length=8), training=False)
    item = ds[0]
    valid = item["valid"].numpy()
    n = int(valid.sum())
    assert 0 < n < len(valid) and valid[:n].all()  # these sequences are shorter than one clip
    assert (item["frame_index"][n:] == -1).all() and (item["frame_index"][:n] == 2 * torch.arange(n)).all()
    for k in ("object", "hand_type"):
        assert (item[k][n:] == -1).all()
    assert not item["joints_valid"][n:].any() and not item["frames"][n:].any()


def test_eval_windows_cover_every_sampled_frame_once(fpha_tree):
    cfg = small_cfg(clip_length=8, segment_length=4)
    ds = open_dataset("synth", fpha_tree, "test", cfg, training=False)
    for seq, rec in zip(ds.sequences, ds.records):
        seen = [int(i) for k in range(len(ds)) if ds.windows[k][0] == ds.sequences.index(seq)
                for i in ds[k]["frame_index"] if i >= 0]
        assert seen == list(range(0, rec.num_frames, cfg.spacing))


def test_training_windows_depend_only_on_seed_epoch_and_index(fpha_tree):
    cfg = small_cfg()
    a = open_dataset("synth", fpha_tree, "train", cfg, training=True, seed=5)
    b = open_dataset("synth", fpha_tree, "train", cfg, training=True, seed=5)
    assert torch.equal(a[1]["frames"], b[1]["frames"]) and torch.equal(a[1]["joints2d"], b[1]["joints2d"])
    b.set_epoch(1)
    assert not torch.equal(a[1]["frames"], b[1]["frames"])


def test_eval_items_are_deterministic_and_unaugmented(fpha_tree):
    cfg = small_cfg()
    ds = open_dataset("synth", fpha_tree, "test", cfg, training=False)
    item = ds[0]
    rec = ds.records[0]
    img = cv2.cvtColor(cv2.imread(rec.frame_paths[0]), cv2.COLOR_BGR2RGB)
    expected = cv2.resize(img, cfg.input_size, interpolation=cv2.INTER_AREA)
    assert np.array_equal(item["frames"][0].numpy(), expected)


def test_frames_resize_to_the_input_with_matching_intrinsics(fpha_tree):
    cfg = small_cfg()
    ds = open_dataset("synth", fpha_tree, "test", cfg, training=False)
    item = ds[0]
    rec = ds.records[0]
    sx, sy = cfg.input_width / rec.image_size[0], cfg.input_height / rec.image_size[1]
    assert np.allclose(item["intrinsics"].numpy(), np.diag([sx, sy, 1.0]) @ rec.intrinsics, atol=1e-5)
    native = project(rec.joints3d_m[:1], rec.intrinsics)[0]
    assert np.allclose(item["joints2d"][0].numpy(), native * [sx, sy], atol=1e-3)



@pytest.mark.parametrize("cached", [False, True])
def test_another_aspect_is_cropped_as_the_runtime_crops_it(fpha_tree, tmp_path, cached):
    """A 4:3 input from 16:9 frames: the frames, camera and 2D targets of the runtime's
    centre crop (fhtp.runtime.geometry), not of a stretched frame."""
    from fhtp.runtime.geometry import FrameGeometry, Intrinsics

    cfg = small_cfg(input_width=48, input_height=36)
    cache = tmp_path / "cache" if cached else None
    item = open_dataset("synth", fpha_tree, "test", cfg, training=False, cache_dir=cache)[0]
    ds = open_dataset("synth", fpha_tree, "test", cfg, training=False)
    rec = ds.records[0]
    geometry = FrameGeometry.plan(*rec.image_size, *cfg.input_size)
    assert geometry.crop[0] > 0  # the sides are cut
    expected = geometry.prepare(cv2.imread(rec.frame_paths[0]), np.empty((36, 48, 3), np.uint8), "RGB")
    assert np.array_equal(item["frames"][0].numpy(), expected)
    K = rec.intrinsics
    camera = geometry.intrinsics_to_input(Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], *rec.image_size))
    assert np.allclose(item["intrinsics"].numpy(), camera.matrix(), atol=1e-4)
    native = project(rec.joints3d_m[:1], rec.intrinsics)[0]
    assert np.allclose(item["joints2d"][0].numpy(), geometry.to_input(native), atol=1e-3)



def test_frames_come_in_the_configs_colour_order(fpha_tree):
    rgb = open_dataset("synth", fpha_tree, "test", small_cfg(), training=False)[0]["frames"]
    bgr = open_dataset("synth", fpha_tree, "test", small_cfg(color_order="BGR"), training=False)[0]["frames"]
    assert torch.equal(bgr, rgb.flip(-1)) and not torch.equal(bgr, rgb)


def test_the_exports_generated_clips_come_in_the_configs_colour_order():
    """The export's parity and agreement clips are the data layer's, not turned round again."""
    from fhtp.export.inputs import GeneratedSet, generated_clips

    which = GeneratedSet(actions=1, duration_scale=0.1, seed=0)
    rgb, why = generated_clips(small_cfg(), "test", which)
    bgr, _ = generated_clips(small_cfg(color_order="BGR"), "test", which)
    assert rgb is not None, why
    assert np.array_equal(bgr.frames, rgb.frames[..., ::-1]) and not np.array_equal(bgr.frames, rgb.frames)


def _dot_record(tmp_path: Path) -> tuple[SequenceRecord, np.ndarray]:
    """A sequence of frames with one white dot drawn where its (single) 3D joint projects."""
    W, H, T = 192, 108, 6
    K = np.array([[160.0, 0, 90.0], [0, 150.0, 56.0], [0, 0, 1]])
    j3 = np.zeros((T, 21, 3), np.float32)
    paths = []
    for t in range(T):
        j3[t, :] = [0.03 - 0.01 * t, -0.02 + 0.004 * t, 0.4]
        u, v = project(j3[t, :1], K)[0]
        img = np.zeros((H, W, 3), np.uint8)
        cv2.circle(img, (int(round(u * 16)), int(round(v * 16))), 3 * 16, (255, 255, 255), -1, cv2.LINE_AA, 4)
        p = tmp_path / f"{t}.png"
        cv2.imwrite(str(p), img)
        paths.append(str(p))
    rec = SequenceRecord("dots", "s", paths, np.arange(T), j3, np.ones((T, 1), bool), np.zeros((T, 1), np.int64),
                         np.zeros(T, np.int64), 0, K, (W, H))
    return rec, K


def test_augmentation_moves_image_joints_and_intrinsics_together(tmp_path):
    rec, _ = _dot_record(tmp_path)
    cfg = small_cfg(input_width=192, input_height=108, clip_length=4, segment_length=2, spacing=1)
    info = DatasetInfo("fpha", 1, Labels(["a"], ["o"], load_taxonomy().names), {})
    aug = AugmentConfig(scale=(0.8, 1.25), shift=0.1, blur_prob=0.0, hue_deg=0.0, saturation=0.0001)
    ds = ClipDataset([rec], info, cfg, training=True, augment=aug, seed=3)
    moved = 0
    for epoch in range(4):
        ds.set_epoch(epoch)
        item = ds[0]
        for k in range(4):
            frame = item["frames"][k].numpy().astype(float).sum(-1)
            ys, xs = np.nonzero(frame > frame.max() * 0.5)
            centroid = np.array([xs.mean(), ys.mean()])
            assert np.abs(centroid - item["joints2d"][k, 0].numpy()).max() < 1.0
        moved += not np.allclose(item["intrinsics"].numpy(), np.diag([1, 1, 1.0]) @ rec.intrinsics)
    assert moved >= 3  # the intrinsics really change with the crop/scale


def test_csv_and_plain_hand_type_labels_agree(fpha_tree, h2o_tree):
    for root, hands in ((fpha_tree, 1), (h2o_tree, 2)):
        cfg = small_cfg(num_hands=hands)
        plain = open_dataset("synth", root, "train", cfg, training=False, hand_type_labels=root / "hand_types")
        csv = open_dataset("synth", root, "train", cfg, training=False, hand_type_labels=root / "hand_types_csv")
        for a, b in zip(plain.records, csv.records):
            assert np.array_equal(a.hand_type, b.hand_type)
        assert all((r.hand_type >= 0).all() for r in plain.records)  # the generator labels every frame


def test_unlabelled_frames_are_minus_one_and_names_go_through_the_taxonomy(fpha_tree, tmp_path):
    labels = tmp_path / "labels"
    seq = "Subject_1/pour_milk/1"
    (labels / seq).mkdir(parents=True)
    (labels / seq / "hand_type.txt").write_text("0-2 large diameter\n5-6 No hand\n")  # case-insensitive name, an alias
    ds = open_dataset("synth", fpha_tree, "train", small_cfg(), training=False, hand_type_labels=labels)
    rec = ds.records[ds.sequences.index(seq)]
    tax = load_taxonomy()
    got = rec.hand_type[:8, 0].tolist()
    L, inv = tax.index("Large Diameter"), tax.index("Invisible")
    assert got == [L, L, L, -1, -1, inv, inv, -1]
    others = [r for r in ds.records if r.sequence != seq]
    assert all((r.hand_type == -1).all() for r in others)


@pytest.mark.parametrize("content,message", [
    ("0-3 Juggling Grip\n", r"hand_type.txt:1: unknown hand type 'Juggling Grip'"),
    ("0-3\n", r"hand_type.txt:1: expected 'start-end type name'"),
    ("0-3 Fist\n2-5 Tripod\n", r"hand_type.txt:2: range 2-5 overlaps 0-3"),
])
def test_bad_plain_hand_type_files_name_file_and_line(fpha_tree, tmp_path, content, message):
    d = tmp_path / "labels" / "Subject_1/pour_milk/1"
    d.mkdir(parents=True)
    (d / "hand_type.txt").write_text(content)
    with pytest.raises(DataError, match=message):
        open_dataset("synth", fpha_tree, "train", small_cfg(), training=False, hand_type_labels=tmp_path / "labels")


def test_a_csv_with_type_ids_needs_its_legend(fpha_tree, tmp_path):
    labels = copy_tree(fpha_tree / "hand_types_csv", tmp_path / "csv")
    (labels / "hand_type_names.txt").unlink()
    with pytest.raises(DataError, match=r"Subject_1.csv:2: type id \d+ but .*hand_type_names.txt .* is missing"):
        open_dataset("synth", fpha_tree, "train", small_cfg(), training=False, hand_type_labels=labels)


def test_the_cache_returns_the_decoded_frames(fpha_tree, tmp_path):
    cfg = small_cfg()
    plain = open_dataset("synth", fpha_tree, "test", cfg, training=False)
    cached = open_dataset("synth", fpha_tree, "test", cfg, training=False, cache_dir=tmp_path / "cache")
    for i in (0, len(plain) - 1):
        assert torch.equal(plain[i]["frames"], cached[i]["frames"])
    files = sorted((tmp_path / "cache" / "64x36").glob("*.npy"))
    assert len(files) == 2  # the first and the last sequence, one file each
    stamps = [p.stat().st_mtime_ns for p in files]
    again = open_dataset("synth", fpha_tree, "test", cfg, training=False, cache_dir=tmp_path / "cache")
    again.warm_cache()  # builds the missing ones, keeps the existing
    assert [p.stat().st_mtime_ns for p in files] == stamps
    assert len(list((tmp_path / "cache" / "64x36").glob("*.npy"))) == len(again.records)


def test_warming_the_cache_over_processes_builds_what_one_process_builds(fpha_tree, tmp_path):
    cfg = small_cfg()
    serial = open_dataset("synth", fpha_tree, "train", cfg, training=False, cache_dir=tmp_path / "one")
    forked = open_dataset("synth", fpha_tree, "train", cfg, training=False, cache_dir=tmp_path / "two")
    assert serial.warm_cache() == forked.warm_cache(processes=2) == len(serial.records) > 1
    assert forked.warm_cache(processes=2) == 0  # nothing missing: nothing decoded again
    for a, b in zip(serial.records, forked.records):
        assert np.array_equal(np.load(serial.source.cache_path(a)), np.load(forked.source.cache_path(b)))
    assert not list((tmp_path / "two").rglob("*.tmp.npy"))


def test_reading_from_the_cache_keeps_no_file_open(fpha_tree, tmp_path):
    """Every sequence of a dataset read through the cache, again and again: the open file
    descriptors stay as they were (a memory map per cache file would hold one each, and a
    large dataset would run into the process's limit)."""
    fds = Path("/proc/self/fd")
    if not fds.is_dir():
        pytest.skip("needs /proc/self/fd")
    ds = open_dataset("synth", fpha_tree, "train", small_cfg(), training=True, cache_dir=tmp_path / "cache")
    ds.warm_cache()
    before = len(list(fds.iterdir()))
    for _ in range(2):
        for i in range(len(ds)):
            ds[i]
    assert len(list(fds.iterdir())) == before


def test_a_damaged_cache_file_is_named(fpha_tree, tmp_path):
    cfg = small_cfg()
    ds = open_dataset("synth", fpha_tree, "test", cfg, training=False, cache_dir=tmp_path / "cache")
    ds.warm_cache()
    first = ds.source.cache_path(ds.records[0])
    frames = np.load(first)
    np.save(first, frames[:, :, :-1])  # another input size's width
    fresh = open_dataset("synth", fpha_tree, "test", cfg, training=False, cache_dir=tmp_path / "cache")
    with pytest.raises(DataError, match=rf"{first.name}: cache file has shape .* expected .*; delete it"):
        fresh[0]
    with open(first, "r+b") as f:  # the right header, and only the first frame after it
        np.save(f, frames)
        f.truncate(f.tell() - (len(frames) - 1) * frames[0].nbytes)
    fresh = open_dataset("synth", fpha_tree, "test", cfg, training=False, cache_dir=tmp_path / "cache")
    last_window = max(i for i, (seq, _) in enumerate(fresh.windows) if seq == 0)
    with pytest.raises(DataError, match=rf"{first.name}: cache file ends before frame \d+; delete it"):
        fresh[last_window]


class _OpenCVThreads(torch.utils.data.Dataset):
    def __len__(self):
        return 2

    def __getitem__(self, i):
        return {"threads": torch.tensor(cv2.getNumThreads())}


def test_loader_workers_run_opencv_on_one_thread():
    """A worker's augmentation must not start a thread per core beside the training step's.
    The parent has a running pool of 4 threads first: a forked worker that reconfigured it
    would hang."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(4)
    cv2.resize(np.zeros((1080, 1920, 3), np.uint8), (960, 540))
    try:
        batch = next(iter(clip_loader(_OpenCVThreads(), batch_size=2, workers=1)))
    finally:
        cv2.setNumThreads(before)
    assert batch["threads"].tolist() == [1, 1]


def test_a_config_with_the_wrong_number_of_hands_is_refused(h2o_tree):
    with pytest.raises(DataError, match="has 2 hand\\(s\\) but the config has num_hands=1"):
        open_dataset("synth", h2o_tree, "train", small_cfg(num_hands=1), training=True)


def test_describe_dataset_reads_only_metadata(fpha_tree, h2o_tree):
    a = describe_dataset("synth", fpha_tree)
    b = describe_dataset("synth", h2o_tree)
    assert (a.format, a.num_hands, a.labels.actions) == ("fpha", 1, list(FPHA_ARGS["actions"]))
    assert (b.format, b.num_hands, b.default_intrinsics["width"]) == ("h2o", 2, 1280)


def test_data_synth_needs_a_generated_tree(tmp_path):
    with pytest.raises(DataError, match="synth_summary.json: missing"):
        open_dataset("synth", tmp_path, "train", small_cfg(), training=True)
    with pytest.raises(DataError, match="unknown data source 'coco'"):
        open_dataset("coco", tmp_path, "train", small_cfg(), training=True)


def test_the_real_fpha_reader_reads_a_generated_fpha_tree(fpha_tree):
    ds = open_dataset("fpha", fpha_tree, "test", small_cfg(), training=False)
    assert ds.labels.actions == list(FPHA_ARGS["actions"]) and len(ds) >= 1


def test_a_hand_at_the_camera_plane_carries_no_pose(fpha_tree, tmp_path):
    tree = copy_tree(fpha_tree, tmp_path / "tree")
    seq = "Subject_1/pour_milk/1"
    skeleton = tree / "Hand_pose_annotation_v1" / seq / "skeleton.txt"
    lines = skeleton.read_text().splitlines()
    values = lines[0].split()
    for j in range(21):  # every joint 5 cm in front of the camera
        values[1 + 3 * j + 2] = "50.0"
    skeleton.write_text("\n".join([" ".join(values)] + lines[1:]) + "\n")
    ds = open_dataset("synth", tree, "train", small_cfg(), training=False)
    item = next(ds[i] for i in range(len(ds)) if ds[i]["sequence"] == seq and ds[i]["frame_index"][0] == 0)
    assert not item["joints_valid"][0, 0] and item["joints_valid"][1:, 0][item["valid"][1:]].all()
    assert (item["joints2d"][0] == 0).all()


def test_a_generated_fpha_tree_holds_out_a_validation_subject(tmp_path_factory, fpha_tree):
    from fhtp.train.data.dataset import NoValidationSplit

    root = make_tree(tmp_path_factory, "fpha-3subjects", format="fpha", subjects=3, sequences_per_action=2, seed=0,
                     actions=("pour_milk",), frame_size=(48, 32), duration_scale=0.12)
    cfg = small_cfg()
    subjects = {split: {r.subject for r in open_dataset("synth", root, split, cfg, training=False).records}
                for split in ("train", "val", "test", "trainval")}
    assert subjects == {"train": {"Subject_1"}, "val": {"Subject_2"}, "test": {"Subject_3"},
                        "trainval": {"Subject_1", "Subject_2"}}
    # Read as a real FPHA tree (which has no val list), the split file alone gives FPHA's rule.
    assert {r.subject for r in open_dataset("fpha", root, "trainval", cfg, training=False).records} == subjects["trainval"]
    with pytest.raises(DataError, match="every 10th Training sequence"):
        open_dataset("fpha", root, "val", cfg, training=False)
    # Two subjects leave none for validation: a clear message naming the flag.
    with pytest.raises(NoValidationSplit, match="--subjects 3 or more"):
        open_dataset("synth", fpha_tree, "val", cfg, training=False)
