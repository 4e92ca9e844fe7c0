"""Generated clips as ordinary video files (the demo's sample clip)."""
import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from fhtp.train.clip_check import check_clip
from fhtp.train.clip_check import main as check_main

from fhtp.train.data.synth.generate import SynthError
from fhtp.train.data.synth.video import main, write_sample_video


def test_a_generated_clip_reads_back_as_a_video(tmp_path):
    out = tmp_path / "clip.mp4"
    n = write_sample_video(out, ("pour_milk", "tap_phone"), size=(96, 54), duration_scale=0.1)
    cap = cv2.VideoCapture(str(out))
    frames = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        assert frame.shape == (54, 96, 3)
        frames += 1
    assert frames == n > 0
    assert abs(cap.get(cv2.CAP_PROP_FPS) - 30.0) < 1e-3


def test_bad_arguments_are_one_line_errors(tmp_path):
    with pytest.raises(SynthError, match="must be .mp4 or .avi"):
        write_sample_video(tmp_path / "clip.txt", ("pour_milk",))
    result = CliRunner().invoke(main, [str(tmp_path / "c.mp4"), "--actions", "juggle"])
    assert result.exit_code == 1 and "unknown action 'juggle'" in result.output and "Traceback" not in result.output
    result = CliRunner().invoke(main, [str(tmp_path / "c.mp4"), "--skin-tone", "6"])
    assert result.exit_code == 1 and "skin tone 6: must be 0-5" in result.output
    result = CliRunner().invoke(main, [str(tmp_path / "c.mp4"), "--size", "big"])
    assert result.exit_code == 2 and "WIDTHxHEIGHT" in result.output


def _truth_clip(tmp_path):
    truth = tmp_path / "truth.json"
    n = write_sample_video(tmp_path / "clip.mp4", ("pour_milk", "tap_phone"), size=(96, 54), duration_scale=0.1,
                           truth=truth)
    return n, json.loads(truth.read_text())


def test_the_truth_file_has_every_frame_with_its_action_visibility_and_joints(tmp_path):
    n, truth = _truth_clip(tmp_path)
    frames = truth["frames"]
    assert truth["size"] == [96, 54] and [r["frame"] for r in frames] == list(range(n))
    assert [r["action"] for r in frames] == sorted(r["action"] for r in frames)  # pour_milk, then tap_phone
    assert {r["action"] for r in frames} == {"pour_milk", "tap_phone"}
    for r in frames:
        hand = r["right"]
        assert hand["in_view"] == (hand["hand_type"] != "Invisible") and len(hand["joints2d_px"]) == 21
    # An in-view hand's joints lie mostly inside the frame (the generator's rule is decided the same way).
    inside = [np.mean([(0 <= u < 96) and (0 <= v < 54) for u, v in r["right"]["joints2d_px"]])
              for r in frames if r["right"]["in_view"]]
    assert inside and min(inside) > 0.3


def _results(truth: dict, every: int = 2, shift_px: float = 0.0, invisible: set[int] = frozenset(),
             actions: dict[int, str] | None = None) -> str:
    """fhtp-run-like results.jsonl lines for every `every`-th frame of the truth."""
    lines = [{"type": "header"}]
    for r in truth["frames"][::every]:
        f = r["frame"]
        if actions and f in actions:
            lines.append({"type": "action", "frame": f, "label": {"name": actions[f], "changed": True}})
        called = "Invisible" if f in invisible else ("Open Hand" if r["right"]["in_view"] else "Invisible")
        joints = (np.asarray(r["right"]["joints2d_px"]) + [shift_px, 0.0]).tolist()
        lines.append({"type": "frame", "frame": f, "hands": [{"hand": "right", "joints2d_px": joints,
                                                               "hand_type": {"name": called}}]})
    return "\n".join(json.dumps(x) for x in lines) + "\n"


def test_clip_check_counts_misses_the_2d_error_and_the_action_label(tmp_path):
    n, truth = _truth_clip(tmp_path)
    results = tmp_path / "results.jsonl"
    results.write_text(_results(truth, actions={0: truth["frames"][0]["action"]}))
    perfect = check_clip(results, tmp_path / "truth.json")
    sampled = truth["frames"][::2]
    assert perfect.frames == len(sampled) and perfect.in_view + perfect.out_of_view == perfect.frames
    assert (perfect.missed, perfect.phantom, perfect.label_changes) == (0, 0, 0)
    assert perfect.err2d_mean_px == pytest.approx(0.0)
    # The one label is the first action's: right on its frames, wrong on the second action's.
    assert perfect.action_correct == sum(r["action"] == truth["frames"][0]["action"] for r in sampled)
    assert perfect.action_frames == perfect.frames
    # It follows the first action at once and never the second.
    assert (perfect.actions, perfect.actions_followed, perfect.label_lag_frames) == (2, 1, (0, None))

    seen = [r["frame"] for r in sampled if r["right"]["in_view"]]
    second = next(r["frame"] for r in sampled if r["action"] != truth["frames"][0]["action"])
    results.write_text(_results(truth, shift_px=2.0, invisible={seen[0]},
                                actions={second: "tap_phone", sampled[-1]["frame"]: "tap_phone"}))
    check = check_clip(results, tmp_path / "truth.json")
    assert check.missed == 1 and check.label_changes == 0
    assert check.action_frames == check.frames - sampled.index(next(r for r in sampled if r["frame"] == second))
    assert check.action_correct == check.action_frames  # from its first label on, every frame is tap_phone's
    assert (check.actions_followed, check.label_lag_frames) == (1, (None, 0))  # no label during the first action
    # 2 px at 96 wide is 10 px at 480; the missed frame's joints are shifted too.
    assert check.err2d_median_px == pytest.approx(10.0)


def test_clip_check_errors_name_the_file(tmp_path):
    _truth_clip(tmp_path)
    (tmp_path / "bad.jsonl").write_text('{"type": "frame"\n')
    runner = CliRunner()
    for args, message in (([str(tmp_path / "none.jsonl"), str(tmp_path / "truth.json")], "none.jsonl: cannot read"),
                          ([str(tmp_path / "bad.jsonl"), str(tmp_path / "truth.json")], "bad.jsonl:1: not a JSON line"),
                          ([str(tmp_path / "bad.jsonl"), str(tmp_path / "bad.jsonl")], "bad.jsonl: not JSON")):
        result = runner.invoke(check_main, args)
        assert result.exit_code == 1 and message in result.output and "Traceback" not in result.output
    (tmp_path / "other.jsonl").write_text(json.dumps({"type": "frame", "frame": 10**6, "hands": []}) + "\n")
    result = runner.invoke(check_main, [str(tmp_path / "other.jsonl"), str(tmp_path / "truth.json")])
    assert result.exit_code == 1 and "no frame result matches" in result.output
