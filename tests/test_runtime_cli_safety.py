"""fhtp-run keeps what it wrote and reports only what is true: outputs that never destroy
anything, write failures as one line with every written line whole, honest timestamps,
statuses and exit codes, and signals that keep the results. Runs the shipped demo bundle
(k=8, spacing 2), so nothing is exported here."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fhtp.runtime import cli
from fhtp.runtime.engine import Engine, EngineError, EngineOptions
from fhtp.runtime.results import HandResult
from fhtp.runtime.sources import Source, SourceInfo
from runtime_support import DEMO_BUNDLE, clip_frame, write_clip, write_images

K = 8  # the demo bundle's segment length


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    return write_clip(tmp_path_factory.mktemp("clips") / "clip.avi", frames=40, width=160, height=90, fps=30)


@pytest.fixture(scope="module")
def engine():
    return Engine.load(DEMO_BUNDLE, EngineOptions(intra_op_threads=1))


def fhtp_run(*args):
    return CliRunner().invoke(cli.main, ["--model", str(DEMO_BUNDLE), "--threads", "1", *[str(a) for a in args]])


def read_jsonl(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def one_error_line(result, needle, code):
    assert result.exit_code == code, result.output
    errors = [line for line in result.stderr.splitlines() if line.startswith("fhtp-run: error:")]
    assert len(errors) == 1 and needle in errors[0], result.stderr
    assert "Traceback" not in result.output
    return errors[0]


def _default_sigint():
    # A background job of a non-interactive shell starts with SIGINT ignored, and a child
    # inherits that: restore the default so that the test exercises the program, not its caller.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def spawn(args, *, code: str | None = None, preexec=None, **kwargs) -> subprocess.Popen:
    """`python -m fhtp.runtime ARGS` (or python -c CODE with ARGS as sys.argv[1:]) in a child
    whose SIGINT is the default one."""
    def setup():
        _default_sigint()
        if preexec is not None:
            preexec()
    command = [sys.executable, "-m", "fhtp.runtime"] if code is None else [sys.executable, "-c", code]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    return subprocess.Popen(command + [str(a) for a in args], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True, env=env, preexec_fn=setup, **kwargs)


def wait_for_lines(path: Path, n: int, timeout_s: float = 60) -> None:
    deadline = time.time() + timeout_s
    while time.time() < deadline and (not path.exists() or len(path.read_text().splitlines()) < n):
        time.sleep(0.05)


# ------------------------------------------------------------------ outputs never destroy anything
def test_a_video_output_that_is_the_source_is_refused_and_the_source_kept(clip, tmp_path):
    before = clip.read_bytes()
    copy = tmp_path / "clip.avi"
    copy.write_bytes(before)
    one_error_line(fhtp_run(copy, "--out", tmp_path / "o", "--video", copy), "is the SOURCE", code=1)
    assert copy.read_bytes() == before


def test_a_source_inside_the_folder_overwrite_would_replace_is_refused(clip, tmp_path):
    out = tmp_path / "o"
    assert fhtp_run(clip, "--out", out).exit_code == 0
    inside = out / "clip.avi"
    inside.write_bytes(clip.read_bytes())
    one_error_line(fhtp_run(inside, "--out", out, "--overwrite"), "fhtp-run does not write (clip.avi)", code=1)
    (out / "summary.json").write_text(json.dumps({"outputs": {"video": str(inside)}}))  # as if a run wrote it
    one_error_line(fhtp_run(inside, "--out", out, "--overwrite"), "holds the SOURCE", code=1)
    assert inside.read_bytes() == clip.read_bytes()


def test_an_earlier_run_is_kept_unless_overwrite_and_then_replaced_whole(clip, tmp_path):
    out = tmp_path / "o"
    assert fhtp_run(clip, "--out", out, "--video", out / "first.mp4").exit_code == 0
    first = (out / "results.jsonl").read_text()
    one_error_line(fhtp_run(clip, "--out", out, "--max-frames", "10"), "pass --overwrite", code=1)
    assert (out / "results.jsonl").read_text() == first
    r = fhtp_run(clip, "--out", out, "--max-frames", "10", "--overwrite")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == ["results.jsonl", "summary.json"]  # nothing of the first run
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"]["read"] == 10 and summary["outputs"]["results"] == str(out / "results.jsonl")
    assert summary["outputs"]["lines"] == len(read_jsonl(out / "results.jsonl"))
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no hidden leftovers
    assert f"wrote {out / 'results.jsonl'}, {out / 'summary.json'}" in r.stderr  # where they are now


def test_overwrite_never_replaces_a_folder_of_other_files(clip, tmp_path):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"not mine")
    one_error_line(fhtp_run(clip, "--out", out, "--overwrite"), "refusing to replace it even with --overwrite", code=1)
    assert [p.name for p in out.iterdir()] == ["holiday.jpg"]


def test_an_existing_video_is_replaced_only_with_overwrite(clip, tmp_path):
    video = tmp_path / "annotated.mp4"
    video.write_bytes(b"an earlier video")
    one_error_line(fhtp_run(clip, "--out", tmp_path / "a", "--video", video), "--video", code=1)
    assert video.read_bytes() == b"an earlier video"
    assert fhtp_run(clip, "--out", tmp_path / "b", "--video", video, "--overwrite").exit_code == 0
    assert video.stat().st_size > 1000 and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_replacing_run_that_is_killed_leaves_the_earlier_run_whole(tmp_path):
    long_clip = write_clip(tmp_path / "long.avi", frames=300, fps=30)
    out = tmp_path / "o"
    assert fhtp_run(long_clip, "--out", out, "--max-frames", "30").exit_code == 0
    first = {name: (out / name).read_bytes() for name in ("results.jsonl", "summary.json")}
    proc = spawn([long_clip, "--model", DEMO_BUNDLE, "--out", out, "--overwrite", "--realtime", "--threads", 1])
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".o.fhtp-run-*/results.jsonl")):
        time.sleep(0.05)
    wait_for_lines(next(iter(tmp_path.glob(".o.fhtp-run-*/results.jsonl"))), 3)
    proc.kill()
    proc.communicate(timeout=30)
    assert {name: (out / name).read_bytes() for name in ("results.jsonl", "summary.json")} == first


# ------------------------------------------------------------------ write failures: one line, whole lines
def test_a_full_disk_ends_in_one_line_whole_lines_and_a_summary(clip, tmp_path):
    import resource

    out = tmp_path / "o"
    limit = 6000  # bytes per file: the header and a few frames fit, the summary (about 3.5 kB) too

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = spawn([clip, "--model", DEMO_BUNDLE, "--out", out, "--threads", 1], preexec=small_files)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 1, stderr
    errors = [line for line in stderr.splitlines() if "error" in line]
    assert len(errors) == 1 and f"{out / 'results.jsonl'}: cannot write after" in errors[0], stderr
    assert "Traceback" not in stderr
    text = (out / "results.jsonl").read_text()
    assert text.endswith("\n") and len(text) <= limit
    lines = read_jsonl(out / "results.jsonl")  # every line whole
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "error" and "results.jsonl" in summary["problem"]
    assert summary["outputs"]["lines"] == len(lines) >= 2
    assert sorted(p.name for p in out.iterdir()) == ["results.jsonl", "summary.json"]  # no temporary file left


def test_a_summary_that_cannot_be_written_is_one_line_and_leaves_no_temporary(clip, tmp_path, monkeypatch):
    import fhtp.runtime.sinks as sinks

    def no_space(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sinks.os, "replace", no_space)
    out = tmp_path / "o"
    one_error_line(fhtp_run(clip, "--out", out), f"{out / 'summary.json'}: cannot write (No space left on device)",
                   code=1)
    assert [p.name for p in out.iterdir()] == ["results.jsonl"]
    assert read_jsonl(out / "results.jsonl")[-1]["type"] == "action"


def test_a_results_file_that_is_a_folder_is_refused_before_starting(clip, tmp_path):
    (tmp_path / "o" / "results.jsonl").mkdir(parents=True)
    one_error_line(fhtp_run(clip, "--out", tmp_path / "o", "--overwrite"), "fhtp-run does not write (results.jsonl)",
                   code=1)


# ------------------------------------------------------------------ what it reports is true
def test_fps_is_refused_for_a_video_file_whose_timestamps_come_from_the_file(clip, tmp_path):
    one_error_line(fhtp_run(clip, "--out", tmp_path / "a", "--fps", "60"), "--fps", code=2)
    assert fhtp_run(clip, "--out", tmp_path / "b").exit_code == 0
    frames = [x for x in read_jsonl(tmp_path / "b" / "results.jsonl") if x["type"] == "frame"]
    assert [f["t"] for f in frames[:3]] == [0.0, round(2 / 30, 4), round(4 / 30, 4)]


def test_fps_only_paces_a_realtime_video_file_whose_timestamps_stay_its_own(clip, tmp_path):
    r = fhtp_run(clip, "--out", tmp_path / "o", "--realtime", "--fps", "60", "--video", tmp_path / "v.avi")
    assert r.exit_code == 0, r.output
    lines = read_jsonl(tmp_path / "o" / "results.jsonl")
    frames = {x["frame"]: x["t"] for x in lines if x["type"] == "frame"}
    assert frames[20] == round(20 / 30, 4) and lines[0]["source"]["fps"] == 30
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["source"]["pace_fps"] == 60
    import cv2

    assert cv2.VideoCapture(str(tmp_path / "v.avi")).get(cv2.CAP_PROP_FPS) == 15  # 30 fps, every 2nd frame


def test_fps_sets_the_rate_of_an_image_sequence(tmp_path):
    folder = write_images(tmp_path / "imgs", frames=6)
    assert fhtp_run(folder, "--out", tmp_path / "o", "--fps", "10").exit_code == 0
    lines = read_jsonl(tmp_path / "o" / "results.jsonl")
    assert lines[0]["source"]["fps"] == 10 and [x["t"] for x in lines if x["type"] == "frame"] == [0.0, 0.2, 0.4]


@pytest.mark.parametrize("args, needle", [
    (["--fps", "nan"], "'nan' is not a finite number"),
    (["--fps", "inf"], "--fps"),
    (["--stall-timeout", "nan"], "'nan' is not a finite number"),
    (["--intrinsics", "1e300,1e300,320,180"], "fx=1e+300 pixels is out of range"),
    (["--intrinsics", "500,500,320,180,1e9,1e9"], "width must be a positive whole number of pixels (at most 100000)"),
])
def test_non_finite_and_absurd_numbers_are_refused_when_parsed(clip, tmp_path, args, needle):
    one_error_line(fhtp_run(clip, "--out", tmp_path / "o", *args), needle, code=2)
    assert not (tmp_path / "o").exists()


def test_results_are_strict_json_with_the_documented_precision(clip, tmp_path):
    assert fhtp_run(clip, "--out", tmp_path / "o").exit_code == 0
    text = (tmp_path / "o" / "results.jsonl").read_text().splitlines()

    def no_constants(name):
        raise AssertionError(f"{name} in results.jsonl")

    lines = [json.loads(line, parse_constant=no_constants) for line in text]
    frame = next(x for x in lines if x["type"] == "frame")
    hand = frame["hands"][0]
    decimals = lambda v: len(repr(v).split(".")[1]) if "." in repr(v) else 0  # noqa: E731
    assert max(decimals(v) for xy in hand["joints2d_px"] for v in xy) <= 2
    assert max(decimals(v) for xyz in hand["joints3d_m"] for v in xyz) <= 4
    assert decimals(frame["object"]["prob"]) <= 4 and decimals(hand["hand_type"]["prob"]) <= 4
    assert not any(re.search(r"\d\.\d{5,}", line) for line in text[1:])  # no float32 noise anywhere


def test_a_non_finite_value_is_written_as_null():
    joints = np.zeros((21, 3), np.float32)
    joints[0, 2] = np.nan
    record = HandResult("right", np.zeros((21, 2), np.float32), joints).to_json()
    assert record["joints3d_m"][0] == [0.0, 0.0, None]
    json.dumps(record, allow_nan=False)


def test_the_header_reports_the_intrinsics_the_model_uses(tmp_path):
    portrait = write_clip(tmp_path / "portrait.avi", frames=4, width=90, height=160)
    assert fhtp_run(portrait, "--out", tmp_path / "o").exit_code == 0
    intrinsics = read_jsonl(tmp_path / "o" / "results.jsonl")[0]["intrinsics"]
    for where in ("source", "input"):
        assert intrinsics[where]["fy"] == intrinsics[where]["fx"], intrinsics  # pose decoding reads fx only
    assert intrinsics["source"]["fx"] == pytest.approx(1395.749023 * 90 / 1920)


class StallingStream(Source):
    """A network stream that sends `frames` frames, then nothing (until released)."""

    def __init__(self, frames: int):
        super().__init__()
        self.info = SourceInfo("rtsp://camera.invalid/live", "stream", True, 160, 90, 30.0, None)
        self.left = frames
        self.released = threading.Event()

    def _grab(self) -> bool:
        if self.left == 0:
            self.released.wait(10)
            return False
        self.left -= 1
        return True

    def _retrieve(self):
        return clip_frame(self.left, 160, 90)


def test_a_stalled_stream_is_a_problem_with_exit_3(tmp_path, monkeypatch):
    stream = StallingStream(frames=12)
    monkeypatch.setattr(cli, "open_source", lambda *a, **k: stream)
    try:
        r = fhtp_run("rtsp://camera.invalid/live", "--out", tmp_path / "o", "--stall-timeout", "0.3")
    finally:
        stream.released.set()
    one_error_line(r, "rtsp://camera.invalid/live: no frame for 0.3 s; the source stalled", code=3)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["status"] == "stalled" and "stalled" in summary["problem"]
    assert summary["frames"]["processed"] == summary["frames"]["pose_results"] > 0


def test_stop_processes_the_frames_already_sampled_including_the_partial_segment(engine, clip):
    results = []
    with engine.run(str(clip)) as run:
        for result in run:
            results.append(result)
            if len([r for r in results if hasattr(r, "hands")]) == K + 3:
                run.stop()
    frames = [r for r in results if hasattr(r, "hands")]
    assert run.status == "interrupted"
    assert len(frames) == run.stream.frames_processed == run.stream.pose_results > K + 3 - 1
    # The partial segment ran: the last result is an action update, made at the last frame.
    assert not hasattr(results[-1], "hands") and results[-1].frame_index == frames[-1].frame_index


def test_a_finished_run_cannot_be_iterated_again(engine, clip):
    run = engine.run(str(clip), max_frames=4)
    with run:
        assert len(list(run)) > 0
    with pytest.raises(EngineError, match="already been iterated"):
        iter(run)


# ------------------------------------------------------------------ small ones
def test_threads_are_capped_at_the_machines_cores(clip, tmp_path):
    cores = os.cpu_count() or 1
    r = CliRunner().invoke(cli.main, [str(clip), "--model", str(DEMO_BUNDLE), "--out", str(tmp_path / "o"),
                                      "--threads", str(cores + 100)])
    assert r.exit_code == 0, r.output
    assert f"--threads {cores + 100}: this machine has {cores} cores; using {cores}" in r.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["settings"]["intra_op_threads"] == cores


def test_a_digit_source_that_names_a_file_is_the_file(clip, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("7").write_bytes(clip.read_bytes())
    r = fhtp_run("7", "--out", "o")
    assert r.exit_code == 0, r.output
    assert "7: a file or folder of that name exists: reading it, not camera 7" in r.stderr
    assert read_jsonl(tmp_path / "o" / "results.jsonl")[0]["source"]["kind"] == "video"


_INTERRUPT_DURING_IMPORT = """
import builtins, os, signal, sys
real_import = builtins.__import__

def interrupting_import(name, *args, **kwargs):
    if name == "cv2":  # Ctrl-C while the heavy modules load
        builtins.__import__ = real_import
        os.kill(os.getpid(), signal.SIGINT)
    return real_import(name, *args, **kwargs)

builtins.__import__ = interrupting_import
from fhtp.runtime.launch import main
sys.argv[0] = "fhtp-run"
main()
"""

_INTERRUPT_AS_THE_RUN_ENDS = """
import os, signal, sys
import fhtp.runtime.cli as cli
write_summary = cli.write_summary

def write_then_interrupt(path, summary):
    written = write_summary(path, summary)
    os.kill(os.getpid(), signal.SIGINT)
    return written

cli.write_summary = write_then_interrupt
from fhtp.runtime.launch import main
sys.argv[0] = "fhtp-run"
main()
"""


def test_ctrl_c_while_starting_is_one_line_and_exit_130(clip, tmp_path):
    proc = spawn([clip, "--model", DEMO_BUNDLE, "--out", tmp_path / "o"], code=_INTERRUPT_DURING_IMPORT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and stderr.strip().splitlines() == ["fhtp-run: interrupted while starting; "
                                                                      "nothing written"], stderr


def test_ctrl_c_as_the_run_ends_is_one_line_exit_130_and_a_whole_summary(clip, tmp_path):
    out = tmp_path / "o"
    proc = spawn([clip, "--model", DEMO_BUNDLE, "--out", out, "--threads", 1, "-q"], code=_INTERRUPT_AS_THE_RUN_ENDS)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert len(stderr.strip().splitlines()) == 1 and "interrupted" in stderr and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["outputs"]["lines"] == len(read_jsonl(out / "results.jsonl"))


def test_ctrl_c_keeps_results_writes_the_summary_and_exits_130(tmp_path):
    """Every sampled frame gets its results (the partial segment too), whether or not the
    caller (`make test &`) ignores SIGINT: the child restores the default action."""
    long_clip = write_clip(tmp_path / "long.avi", frames=300, fps=30)
    out = tmp_path / "o"
    caller = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as in `make test &`
    try:
        proc = spawn([long_clip, "--model", DEMO_BUNDLE, "--out", out, "--realtime", "--threads", 1])
    finally:
        signal.signal(signal.SIGINT, caller)
    wait_for_lines(out / "results.jsonl", K + 5)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted" in stderr
    summary = json.loads((out / "summary.json").read_text())
    lines = read_jsonl(out / "results.jsonl")
    frames = [x for x in lines if x["type"] == "frame"]
    assert summary["status"] == "interrupted" and summary["outputs"]["lines"] == len(lines)
    assert len(frames) == summary["frames"]["processed"] == summary["frames"]["sampled"] - summary["frames"]["dropped"]
    assert lines[-1]["type"] == "action" and lines[-1]["window"]["last_frame"] == frames[-1]["frame"]
