"""Generated clips as ordinary video files (the demo's sample clip)."""
import cv2
import pytest
from click.testing import CliRunner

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
    result = CliRunner().invoke(main, [str(tmp_path / "c.mp4"), "--size", "big"])
    assert result.exit_code == 2 and "WIDTHxHEIGHT" in result.output
