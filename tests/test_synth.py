"""fhtp-synth: determinism, the kinematic hand, the hand-type templates, the summary and the CLI."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from data_fixtures import FPHA_ARGS, H2O_ARGS, make_tree

from fhtp.models.taxonomy import load_taxonomy
from fhtp.train.data.synth.actions import ACTIONS
from fhtp.train.data.synth.cli import main as synth_main
from fhtp.train.data.synth.generate import (Job, SynthConfig, generate, intrinsics_matrix, simulate, skin_tone_for,
                                               subject_for)
from fhtp.train.data.synth.hand import POSE_LIMITS, HandShape, clip_pose, forward_kinematics
from fhtp.train.data.synth.poses import SPEC_BY_NAME, TIP, fit_grip, spec
from fhtp.train.data.synth.scene import SKIN_TONES
from fhtp.runtime.skeleton import PARENTS


def _files(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def fpha_tree(tmp_path_factory):
    return make_tree(tmp_path_factory, "fpha", **FPHA_ARGS)


def test_same_seed_gives_identical_bytes_whatever_the_number_of_workers(fpha_tree, tmp_path):
    again = tmp_path / "again"
    generate(SynthConfig(out=str(again), workers=2, **FPHA_ARGS))
    a, b = _files(fpha_tree), _files(again)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_extra_training_subjects_leave_the_benchmark_subjects_byte_identical(fpha_tree, tmp_path):
    more = tmp_path / "more"
    summary = generate(SynthConfig(out=str(more), extra_train_subjects=1, **FPHA_ARGS))
    n = FPHA_ARGS["subjects"]
    a, b = _files(fpha_tree), _files(more)
    per_subject = [k for k in a if k.startswith(("Video_files/", "Hand_pose_annotation_v1/"))]
    assert per_subject and [k for k in per_subject if a[k] != b.get(k)] == []
    assert summary["extra_train_subjects"] == [n + 1]
    assert summary["test_subjects"] == json.loads(a["synth_summary.json"])["test_subjects"]
    split = (more / "data_split_action_recognition.txt").read_text().split("Test")
    assert f"Subject_{n + 1}/" in split[0] and f"Subject_{n + 1}/" not in split[1]


def test_a_skin_tone_override_changes_that_subjects_frames_and_nothing_else(fpha_tree, tmp_path):
    darkest = len(SKIN_TONES) - 1
    assert skin_tone_for(FPHA_ARGS["seed"], 1) != darkest  # so the override changes something
    probe = tmp_path / "probe"
    summary = generate(SynthConfig(out=str(probe), skin_tones=((1, darkest),), **FPHA_ARGS))
    a, b = _files(fpha_tree), _files(probe)
    assert a.keys() == b.keys()
    changed = {k for k in a if a[k] != b[k]}
    assert changed and all(k.startswith("Video_files/Subject_1/") or k.startswith("synth_summary.") for k in changed)
    assert summary["skin_tones"] == {"1": darkest}
    assert json.loads(a["synth_summary.json"])["skin_tones"] == {}


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_every_six_subjects_have_every_skin_tone(seed):
    """Subjects 1-6 and 7-12 each cover the palette, so the default benchmark's 9 training
    subjects (1-3 and 7-12) have every tone; an overridden tone changes the skin alone."""
    tones = [skin_tone_for(seed, i) for i in range(1, 13)]
    assert sorted(tones[:6]) == sorted(tones[6:]) == list(range(len(SKIN_TONES))), tones
    subjects = [subject_for(seed, i) for i in range(1, 13)]
    for s, t in zip(subjects, tones):  # each skin is its tone with a small jitter (sd 8 per channel)
        assert np.abs(np.subtract(s.skin, SKIN_TONES[t])).max() < 40
    darkest = subject_for(seed, 1, skin_tone=len(SKIN_TONES) - 1)
    first = subjects[0]
    assert np.abs(np.subtract(darkest.skin, SKIN_TONES[-1])).max() < 40
    assert (darkest.sleeve, darkest.speed) == (first.sleeve, first.speed)
    assert np.array_equal(darkest.style, first.style) and np.array_equal(darkest.shape.radii(), first.shape.radii())


def test_different_seeds_give_different_data(fpha_tree, tmp_path):
    other = tmp_path / "other"
    generate(SynthConfig(out=str(other), **{**FPHA_ARGS, "seed": 1}))
    a, b = _files(fpha_tree), _files(other)
    frame = "Video_files/Subject_1/pour_milk/1/color/color_0000.jpeg"
    skel = "Hand_pose_annotation_v1/Subject_1/pour_milk/1/skeleton.txt"
    assert a[frame] != b[frame] and a[skel] != b[skel]


def test_every_taxonomy_type_has_a_template_and_dynamic_types_move():
    taxonomy = load_taxonomy()
    assert sorted(SPEC_BY_NAME) == sorted(taxonomy.names)
    for t in taxonomy.types:
        assert spec(t.name).dynamic == t.dynamic, t.name
        if t.dynamic:
            assert np.abs(spec(t.name).osc).sum() > 0 or spec(t.name).wrist_push > 0, t.name


def test_forward_kinematics_keeps_each_subjects_bone_lengths_for_any_pose():
    rng = np.random.default_rng(0)
    shape = HandShape.sample(rng)
    poses = clip_pose(rng.uniform(POSE_LIMITS[:, 0], POSE_LIMITS[:, 1], size=(50, POSE_LIMITS.shape[0])))
    joints = forward_kinematics(poses, shape)
    lengths = np.linalg.norm(joints[:, 1:] - joints[:, list(PARENTS[1:])], axis=-1)  # (50, 20)
    assert np.allclose(lengths, lengths[0], atol=1e-9)  # pose-independent
    bigger = forward_kinematics(poses[:1], HandShape(scale=shape.scale * 1.1, bone_factors=shape.bone_factors,
                                                     base_factors=shape.base_factors))
    assert np.allclose(np.linalg.norm(bigger[0, 8] - bigger[0, 0]), 1.1 * np.linalg.norm(joints[0, 8] - joints[0, 0]))


def test_joint_limits_clamp_every_angle():
    wild = np.full(POSE_LIMITS.shape[0], 10.0)
    assert np.allclose(clip_pose(wild), POSE_LIMITS[:, 1])
    assert np.allclose(clip_pose(-wild), POSE_LIMITS[:, 0])


@pytest.mark.parametrize("name,width", [("Tip Pinch", 0.02), ("Tripod", 0.035), ("Tip Pinch", 0.05)])
def test_tip_grips_open_to_the_objects_width(name, width):
    shape = HandShape()
    grip = fit_grip(spec(name), shape, width)
    j = forward_kinematics(grip.pose, shape)
    others = j[[TIP["index"]] if name == "Tip Pinch" else [TIP["index"], TIP["middle"]]].mean(0)
    pad = 2 * shape.radii()[1, 2]
    assert np.linalg.norm(j[TIP["thumb"]] - others) == pytest.approx(width + pad, abs=1e-3)


@pytest.mark.parametrize("radius", [0.025, 0.04])
def test_wrap_grips_lay_the_fingertips_on_the_cylinder(radius):
    shape = HandShape()
    grip = fit_grip(spec("Large Diameter"), shape, radius)
    j = forward_kinematics(grip.pose, shape)
    # The object's axis runs along the hand's x axis through the anchor.
    for tip in (TIP["index"], TIP["middle"], TIP["ring"]):
        d = np.linalg.norm((j[tip] - grip.anchor)[1:])
        assert d == pytest.approx(radius + shape.radii()[1, 1], rel=0.3)


def test_a_hand_that_leaves_the_view_is_labelled_invisible():
    cfg = SynthConfig(seed=0)
    K = intrinsics_matrix(cfg.native, (1920, 1080))
    drink = [a.name for a in ACTIONS].index("drink_soda_can")
    from fhtp.train.data.synth.generate import final_types, visibility
    seen_invisible = False
    for i in range(3):
        sim, _ = simulate(cfg, Job(1, drink, i))
        types = final_types(sim, visibility(sim, K, (1920, 1080)))["right"]
        pc = sim.camera.to_camera(sim.hands[1].joints_w)
        u = K[0, 0] * pc[..., 0] / pc[..., 2] + K[0, 2]
        v = K[1, 1] * pc[..., 1] / pc[..., 2] + K[1, 2]
        in_view = ((pc[..., 2] > 0.05) & (u >= 0) & (u < 1920) & (v >= 0) & (v < 1080)).sum(1)
        for f, t in enumerate(types):
            if t != "Invisible":
                assert in_view[f] >= 4
            elif in_view[f] == 0:
                seen_invisible = True
    assert seen_invisible  # drinking takes the hand out of the view


def test_summary_counts_match_the_written_labels(fpha_tree):
    s = json.loads((fpha_tree / "synth_summary.json").read_text())
    assert s["format"] == "fpha" and s["test_subjects"] == [2]
    assert s["clips_per_action"]["pour_milk"] == {"train": 2, "val": 0, "test": 2} and s["val_subjects"] == []
    counted = {}
    for f in (fpha_tree / "hand_types").rglob("hand_type.txt"):
        for line in f.read_text().splitlines():
            rng, name = line.split(" ", 1)
            a, b = map(int, rng.split("-"))
            counted[name] = counted.get(name, 0) + b - a + 1
    assert {k: v["right"] for k, v in s["frames_per_hand_type"].items() if v["right"]} == counted
    assert sum(counted.values()) == s["frames"]
    assert "| pour_milk | milk_carton | 2 | 0 | 2 |" in (fpha_tree / "synth_summary.md").read_text()


def test_frames_are_written_at_the_requested_size(fpha_tree):
    import cv2

    img = cv2.imread(str(next((fpha_tree / "Video_files").rglob("color_0000.jpeg"))))
    assert img.shape == (54, 96, 3)


def test_h2o_layout_has_the_cam4_files_and_label_lists(tmp_path_factory):
    root = make_tree(tmp_path_factory, "h2o", **H2O_ARGS)
    rec = next(root.glob("subject1/*/0/cam4"))
    assert {p.name for p in rec.iterdir()} >= {"rgb", "hand_pose", "cam_intrinsics.txt", "cam_pose", "action_label"}
    pose = (rec / "hand_pose" / "000000.txt").read_text().split()
    assert len(pose) == 128
    header = (root / "action_labels" / "action_test.txt").read_text().splitlines()[0]
    assert header == "id path start_act end_act start_frame end_frame"
    assert all(line.startswith(tuple("0123456789")) and "subject4/" in line
               for line in (root / "action_labels" / "action_test.txt").read_text().splitlines()[1:])


def test_cli_writes_a_tree_and_reports_throughput(tmp_path):
    out = tmp_path / "cli"
    r = CliRunner().invoke(synth_main, ["--format", "fpha", "--out", str(out), "--subjects", "2", "--sequences-per-action", "1",
                                        "--frame-size", "64x36", "--actions", "pour_milk", "--duration-scale", "0.15", "--quiet"])
    assert r.exit_code == 0, r.output
    assert (out / "data_split_action_recognition.txt").is_file() and not (tmp_path / "cli.partial").exists()


@pytest.mark.parametrize("args,message", [
    (["--frame-size", "big"], "expected WIDTHxHEIGHT"),
    (["--subjects", "1"], "need at least 2"),
    (["--actions", "juggle"], "unknown action 'juggle'"),
    (["--subjects", "3", "--val-subjects", "2"], "--val-subjects 2: must be between 0 and"),
    (["--extra-train-subjects", "-1"], "--extra-train-subjects -1: must be 0 or more"),
    (["--skin-tone", "5"], "expected SUBJECT=TONE"),
    (["--skin-tone", "7=2"], "--skin-tone 7=2: subject 7 is not one of 1..6"),
    (["--skin-tone", "2=6"], "--skin-tone 2=6: tone must be 0 (lightest) .. 5 (darkest)"),
    (["--skin-tone", "2=1", "--skin-tone", "2=3"], "a subject is given more than once"),
])
def test_cli_rejects_bad_options_with_one_line(tmp_path, args, message):
    r = CliRunner().invoke(synth_main, ["--format", "fpha", "--out", str(tmp_path / "x"), *args])
    assert r.exit_code != 0
    assert message in r.output and "Traceback" not in r.output


def test_cli_refuses_to_overwrite_a_non_empty_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("mine")
    r = CliRunner().invoke(synth_main, ["--format", "fpha", "--out", str(tmp_path), "--subjects", "2"])
    assert r.exit_code != 0 and "not empty" in r.output
    assert (tmp_path / "keep.txt").read_text() == "mine"


class _Cut(Exception):
    """Stands for a session's end in the middle of a generation."""


def _cut_after(n: int):
    def progress(done, total):
        if done == n:
            raise _Cut
    return progress


def _fpha_cli_args(out: Path) -> list[str]:
    a = FPHA_ARGS
    return ["--format", "fpha", "--out", str(out), "--subjects", str(a["subjects"]), "--test-subjects", str(a["test_subjects"]),
            "--sequences-per-action", str(a["sequences_per_action"]), "--seed", str(a["seed"]),
            "--actions", ",".join(a["actions"]), "--frame-size", "96x54", "--duration-scale", str(a["duration_scale"])]


def test_a_generation_cut_short_resumes_from_its_finished_sequences_to_the_same_bytes(fpha_tree, tmp_path):
    out = tmp_path / "cut"
    with pytest.raises(_Cut):  # two workers: the pool is torn down in the middle of sequences
        generate(SynthConfig(out=str(out), workers=2, **FPHA_ARGS), progress=_cut_after(5))
    assert not out.exists() and (tmp_path / "cut.partial").is_dir()
    r = CliRunner().invoke(synth_main, _fpha_cli_args(out) + ["--resume"])
    assert r.exit_code == 0, r.output
    assert "resuming: 5 sequences" in r.output and "(7 sequences," in r.output
    a, b = _files(fpha_tree), _files(out)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
    assert not (tmp_path / "cut.partial").exists()


def test_an_h2o_generation_cut_short_resumes_to_the_same_bytes(tmp_path_factory, tmp_path):
    reference = make_tree(tmp_path_factory, "h2o", **H2O_ARGS)
    cfg = SynthConfig(out=str(tmp_path / "cut"), **H2O_ARGS)
    with pytest.raises(_Cut):
        generate(cfg, progress=_cut_after(7))
    generate(cfg, resume=True)
    a, b = _files(reference), _files(tmp_path / "cut")
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_an_unfinished_generation_is_neither_lost_nor_continued_with_other_settings(tmp_path):
    out = tmp_path / "cut"
    with pytest.raises(_Cut):
        generate(SynthConfig(out=str(out), **FPHA_ARGS), progress=_cut_after(2))
    partial = sorted((tmp_path / "cut.partial").rglob("*"))
    r = CliRunner().invoke(synth_main, _fpha_cli_args(out))  # neither --resume nor --overwrite
    assert r.exit_code != 0 and "holds an unfinished generation; --resume continues it" in r.output
    r = CliRunner().invoke(synth_main, _fpha_cli_args(out)[:-2] + ["--duration-scale", "0.3", "--resume"])
    assert r.exit_code != 0 and "has duration_scale=0.2, this command 0.3" in r.output and "Traceback" not in r.output
    assert sorted((tmp_path / "cut.partial").rglob("*")) == partial
    r = CliRunner().invoke(synth_main, _fpha_cli_args(out) + ["--resume", "--overwrite"])
    assert r.exit_code != 0 and "give one" in r.output
    r = CliRunner().invoke(synth_main, _fpha_cli_args(tmp_path / "never") + ["--resume"])
    assert r.exit_code != 0 and "never.partial: no unfinished generation to continue" in r.output


@pytest.mark.parametrize("sigma", [1.6, 1.8, 2.2, 2.75, 3.4, 4.4])
def test_large_frame_defocus_blurs_by_the_requested_sigma(sigma):
    # At 1080p a sequence's defocus sigma reaches 4.4 px and goes through a stack blur: its
    # width must be the requested one (a blurred step edge's derivative is the kernel).
    from fhtp.train.data.synth.render import defocus

    img = np.zeros((1080, 1920, 3), np.uint8)
    img[:, 960:] = 200
    defocus(img, sigma)
    d = np.diff(img[540, :, 1].astype(np.float64))
    x = np.arange(d.size) + 0.5
    mean = (d * x).sum() / d.sum()
    measured = np.sqrt((d * (x - mean) ** 2).sum() / d.sum())
    assert measured == pytest.approx(sigma, rel=0.15)


def test_small_frame_defocus_is_opencvs_gaussian():
    # 480x270 frames (sigma <= 1.1 px) keep their bytes: the same Gaussian blur as before.
    import cv2

    from fhtp.train.data.synth.render import defocus

    img = np.random.default_rng(0).integers(0, 256, (270, 480, 3), dtype=np.uint8)
    out = img.copy()
    defocus(out, 0.9)
    assert np.array_equal(out, cv2.GaussianBlur(img, (0, 0), 0.9))


def test_every_taxonomy_type_occurs_in_a_default_tree():
    # What `fhtp-synth --format fpha` writes by default, simulated without rendering: every
    # hand type the model's head learns must label some frames (after the visibility check).
    from fhtp.train.data.synth.generate import final_types, visibility

    cfg = SynthConfig()
    nat = cfg.native
    K = intrinsics_matrix(nat, (nat["width"], nat["height"]))
    missing = set(load_taxonomy().names)
    for s in range(1, cfg.subjects + 1):
        for a in range(len(cfg.action_specs)):
            for i in range(cfg.sequences_per_action):
                sim, _ = simulate(cfg, Job(s, a, i))
                missing -= set(final_types(sim, visibility(sim, K, (nat["width"], nat["height"])))["right"])
            if not missing:
                return
    assert not missing, f"hand types with no frames in a default tree: {sorted(missing)}"


@pytest.mark.parametrize("fmt,subjects,test,val", [("fpha", 6, [5, 6], [4]), ("fpha", 3, [3], [2]), ("fpha", 2, [2], []),
                                                   ("h2o", 4, [4], [3]), ("h2o", 2, [2], [])])
def test_default_splits_hold_out_a_validation_subject_when_one_can_be_spared(fmt, subjects, test, val):
    from fhtp.train.data.synth.generate import split_of

    cfg = SynthConfig(format=fmt, subjects=subjects).validate()
    splits = {k: split_of(cfg, k) for k in range(1, subjects + 1)}
    assert [k for k, v in splits.items() if v == "test"] == test
    assert [k for k, v in splits.items() if v == "val"] == val == cfg.val_subject_ids
    assert [k for k, v in splits.items() if v == "train"] == list(range(1, subjects + 1 - len(test) - len(val)))
