"""fhtp-run end to end: what it writes, and bad input: one line on stderr naming the
thing, exit != 0, no traceback, results so far kept."""
from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from fhtp.runtime import cli
from fhtp.runtime.results import RESULTS_SCHEMA, RESULTS_VERSION
from runtime_support import tiny_bundle, write_clip, write_images


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return tiny_bundle(tmp_path_factory)[0]


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return write_clip(tmp_path_factory.mktemp("clips") / "clip.avi", frames=21, width=160, height=90)


def fhtp_run(*args):
    return CliRunner().invoke(cli.main, [str(a) for a in args])


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def assert_one_line_error(result, needle, code=1):
    assert result.exit_code == code, result.output
    lines = result.stderr.strip().splitlines()
    errors = [line for line in lines if line.startswith("fhtp-run: error:")]
    assert len(errors) == 1 and needle in errors[0], result.stderr
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)  # nothing escaped main()


def test_run_writes_results_summary_and_annotated_video(bundle, clip, tmp_path):
    out = tmp_path / "out"
    r = fhtp_run(clip, "--model", bundle, "--out", out, "--video", out / "annotated.mp4", "--threads", 1)
    assert r.exit_code == 0, r.output
    lines = read_jsonl(out / "results.jsonl")
    header, frames = lines[0], [x for x in lines if x["type"] == "frame"]
    actions = [x for x in lines if x["type"] == "action"]
    assert (header["type"], header["schema"], header["version"]) == ("header", RESULTS_SCHEMA, RESULTS_VERSION)
    assert [f["frame"] for f in frames] == list(range(0, 21, 2))  # spacing 2: 11 sampled frames
    hand = frames[0]["hands"][0]
    assert hand["hand"] == "right" and np.array(hand["joints2d_px"]).shape == (21, 2)
    assert np.array(hand["joints3d_m"]).shape == (21, 3) and len(hand["hand_type"]["top3"]) == 3
    assert set(frames[0]["object"]) == {"name", "prob"}
    assert len(actions) == 3 and len(actions[0]["top5"]) == 5 and "changed" in actions[0]["label"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete"
    assert summary["frames"] == {"read": 21, "sampled": 11, "dropped": 0, "processed": 11, "pose_results": 11,
                                 "action_updates": 3}
    for stage in ("decode", "encoder", "local", "global", "frame_to_pose", "frame_to_action"):
        assert {"p50_ms", "p95_ms", "p99_ms"} <= set(summary["latency_ms"][stage])
    assert summary["memory"]["peak_rss_mb"] > 0 and summary["throughput"]["sampled_fps"] > 0
    video = cv2.VideoCapture(str(out / "annotated.mp4"))
    assert video.get(cv2.CAP_PROP_FRAME_COUNT) == 11 and video.read()[1].shape == (90, 160, 3)


def test_intrinsics_flag_reaches_the_header_and_default_is_logged(bundle, clip, tmp_path):
    r = fhtp_run(clip, "--model", bundle, "--out", tmp_path, "--intrinsics", "150,150,80,45")
    header = read_jsonl(tmp_path / "results.jsonl")[0]
    assert header["intrinsics"]["origin"] == "given"
    assert header["intrinsics"]["source"]["fx"] == 150 and header["intrinsics"]["input"]["width"] == 64
    r = fhtp_run(clip, "--model", bundle, "--out", tmp_path / "default")
    assert "intrinsics: bundle default" in r.stderr


def test_int8_runs_the_int8_graphs(tmp_path_factory, clip, tmp_path):
    bundle = tiny_bundle(tmp_path_factory, int8=True)[0]
    r = fhtp_run(clip, "--model", bundle, "--out", tmp_path, "--precision", "int8", "--pose-mode", "sliding")
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["settings"]["precision"] == "int8" and summary["frames"]["pose_results"] == 11


def test_decode_threads_reach_the_decoder_and_the_summary(bundle, tmp_path):
    mp4 = write_clip(tmp_path / "clip.mp4", frames=9, width=160, height=90)
    # 3: neither the engine's default (1) nor FFmpeg's own choice on a 2-core machine
    r = fhtp_run(mp4, "--model", bundle, "--out", tmp_path / "out", "--decode-threads", "3")
    assert r.exit_code == 0, r.output
    settings = json.loads((tmp_path / "out" / "summary.json").read_text())["settings"]
    assert settings["decode_threads"] == 3 and settings["decoder_threads"] == 3


def test_int8_request_on_an_fp32_bundle_is_refused(bundle, clip, tmp_path):
    assert_one_line_error(fhtp_run(clip, "--model", bundle, "--out", tmp_path, "--precision", "int8"),
                          "has no int8 graphs (it has fp32)")


def _broken_bundle(bundle, tmp_path, how):
    copy = tmp_path / "bundle"
    shutil.copytree(bundle, copy)
    if how == "missing graph":
        (copy / "local.onnx").unlink()
    elif how == "bad manifest":
        (copy / "manifest.json").write_text("{ not json")
    elif how == "hash mismatch":
        data = bytearray((copy / "encoder.onnx").read_bytes())
        data[len(data) // 2] ^= 1
        (copy / "encoder.onnx").write_bytes(bytes(data))
    elif how == "other version":
        m = json.loads((copy / "manifest.json").read_text())
        m["format_version"] = 99
        (copy / "manifest.json").write_text(json.dumps(m))
    elif how == "no manifest":
        (copy / "manifest.json").unlink()
    return copy


@pytest.mark.parametrize("how, needle", [
    ("missing graph", "local.onnx: graph missing from the bundle"),
    ("bad manifest", "manifest.json: unreadable manifest"),
    ("hash mismatch", "encoder.onnx: hash does not match the manifest"),
    ("other version", "bundle format version 99"),
    ("no manifest", "bundle has no manifest"),
])
def test_bundle_problems_are_refused_naming_the_file(bundle, clip, tmp_path, how, needle):
    broken = _broken_bundle(bundle, tmp_path, how)
    assert_one_line_error(fhtp_run(clip, "--model", broken, "--out", tmp_path / "out"), needle)


def test_missing_bundle_folder(clip, tmp_path):
    assert_one_line_error(fhtp_run(clip, "--model", tmp_path / "nope", "--out", tmp_path), "bundle folder not found")


def _text_mp4(p):
    (p / "notes.mp4").write_text("this is not a video\n" * 50)
    return p / "notes.mp4"


def _zero(p):
    (p / "zero.mp4").write_bytes(b"")
    return p / "zero.mp4"


@pytest.mark.parametrize("make, needle", [
    (lambda p: p / "missing.mp4", "missing.mp4: file not found"),
    (_zero, "zero.mp4: file is empty (0 bytes)"),
    (_text_mp4, "notes.mp4: not a video OpenCV can decode"),
    (lambda p: write_clip(p / "none.avi", frames=0), "none.avi: contains no frames"),
    (lambda p: "97", "camera 97: cannot be opened"),
])
def test_bad_sources(bundle, tmp_path, make, needle):
    assert_one_line_error(fhtp_run(make(tmp_path), "--model", bundle, "--out", tmp_path / "out"), needle)


@pytest.mark.parametrize("value, needle", [("500,500,320", "expected fx,fy,cx,cy"),
                                           ("500,abc,320,240", "must be a number"),
                                           ("cam.json", "cam.json: intrinsics file not found")])
def test_bad_intrinsics(bundle, clip, tmp_path, value, needle):
    assert_one_line_error(fhtp_run(clip, "--model", bundle, "--out", tmp_path, "--intrinsics", value), needle, code=2)


def test_unwritable_output_folder_is_refused_before_starting(bundle, clip, tmp_path):
    (tmp_path / "file").write_text("x")
    r = fhtp_run(clip, "--model", bundle, "--out", tmp_path / "file" / "out")
    assert_one_line_error(r, "output folder is not writable")
    r = fhtp_run(clip, "--model", bundle, "--out", tmp_path / "file")
    assert_one_line_error(r, "exists and is not a folder")


def test_truncated_video_keeps_what_decoded_and_exits_3(bundle, tmp_path):
    data = write_clip(tmp_path / "full.avi", frames=40).read_bytes()
    (tmp_path / "cut.avi").write_bytes(data[: len(data) // 2])
    r = fhtp_run(tmp_path / "cut.avi", "--model", bundle, "--out", tmp_path / "out")
    assert_one_line_error(r, "cut.avi: video is truncated: decoded", code=3)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    frames = [x for x in read_jsonl(tmp_path / "out" / "results.jsonl") if x["type"] == "frame"]
    assert summary["status"] == "truncated" and 0 < len(frames) == summary["frames"]["processed"] < 20


@pytest.mark.parametrize("channels", [1, 4])
def test_grayscale_and_four_channel_frames_run_with_a_note(bundle, tmp_path, channels):
    folder = write_images(tmp_path / "imgs", frames=6, channels=channels)
    r = fhtp_run(folder, "--model", bundle, "--out", tmp_path / "out")
    assert r.exit_code == 0 and "converted to 3-channel 8-bit colour" in r.stderr
    assert len([x for x in read_jsonl(tmp_path / "out" / "results.jsonl") if x["type"] == "frame"]) == 3


def test_an_8k_frame_still_works(bundle, tmp_path):
    cv2.imwrite(str(tmp_path / "8k.png"), np.full((4320, 7680, 3), 90, np.uint8))
    r = fhtp_run(tmp_path / "8k.png", "--model", bundle, "--out", tmp_path / "out", "--video", tmp_path / "v.mp4")
    assert r.exit_code == 0, r.output
    header = read_jsonl(tmp_path / "out" / "results.jsonl")[0]
    assert header["source"]["width"] == 7680
    assert cv2.VideoCapture(str(tmp_path / "v.mp4")).read()[1].shape == (720, 1280, 3)  # --video-width 1280


def test_without_a_demo_bundle_the_demo_says_so(monkeypatch, tmp_path):
    monkeypatch.setattr(cli, "DEMO_BUNDLE", tmp_path / "bundle")
    assert_one_line_error(fhtp_run("--out", tmp_path), "no demo model is installed")


def test_demo_runs_its_sample_and_says_it_is_a_demo(monkeypatch, bundle, clip, tmp_path):
    monkeypatch.setattr(cli, "DEMO_BUNDLE", bundle)
    monkeypatch.setattr(cli, "DEMO_SAMPLE", clip)
    r = fhtp_run("--out", tmp_path)
    assert r.exit_code == 0 and "demo model" in r.stderr and "generated" in r.stderr
    assert (tmp_path / "summary.json").is_file()


def test_show_without_a_display_continues_with_a_note(bundle, clip, tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    r = fhtp_run(clip, "--model", bundle, "--out", tmp_path, "--show")
    assert r.exit_code == 0 and "--show: no display" in r.stderr


@pytest.mark.parametrize("args, needle", [
    (["--video", "out.mov"], "--video: out.mov: use a .mp4 or .avi file name"),
    (["--threads", "many"], "'--threads': 'many' is not a valid integer"),
    (["--pose-mode", "both"], "'--pose-mode'"),
])
def test_usage_errors_are_one_line_with_exit_2(bundle, clip, tmp_path, args, needle):
    r = fhtp_run(clip, "--model", bundle, "--out", tmp_path, *args)
    assert_one_line_error(r, needle, code=2)
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_model_without_a_source_is_a_usage_error(bundle, tmp_path):
    assert_one_line_error(fhtp_run("--model", bundle, "--out", tmp_path), "give a SOURCE", code=2)
