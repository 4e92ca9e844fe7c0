"""Sources and the decoding thread: what opens, what is refused with which message,
sampling by spacing, and dropping (live) versus waiting (file) when inference is slow."""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from fhtp.runtime.reader import FrameReader
from fhtp.runtime.sources import Source, SourceError, SourceInfo, open_source
from runtime_support import frame_level, write_clip, write_images


def test_video_file_opens_with_its_size_rate_and_frame_count(tmp_path):
    src = open_source(write_clip(tmp_path / "a.avi", frames=12, width=160, height=90, fps=25))
    assert (src.info.kind, src.info.live, src.info.width, src.info.height) == ("video", False, 160, 90)
    assert src.info.fps == pytest.approx(25) and src.info.frame_count == 12


def test_reader_samples_every_spacing_th_frame_in_order(tmp_path):
    src = open_source(write_clip(tmp_path / "a.avi", frames=13))
    reader = FrameReader(src, spacing=3, input_size=(64, 36), color_order="BGR").start()
    got = []
    for slot in reader:
        got.append((slot.frame_index, frame_level(slot.image[0])))
        reader.release(slot)
    assert [i for i, _ in got] == [0, 3, 6, 9, 12]
    assert all(abs(level - (i * 8) % 256) <= 2 for i, level in got)
    assert (reader.frames_read, reader.frames_sampled, reader.frames_dropped) == (13, 5, 0)


class CountingSource(Source):
    """n frames of size 32x24, counting grabs and decodes; `live` like a camera."""

    def __init__(self, n: int, live: bool = False, fps: float | None = 30.0, delay_s: float = 0.0):
        super().__init__()
        self.n, self.i, self.retrieved, self.delay_s = n, 0, 0, delay_s
        self.info = SourceInfo("counting", "camera" if live else "video", live, 32, 24, fps, None if live else n)

    def _grab(self) -> bool:
        if self.i >= self.n:
            return False
        time.sleep(self.delay_s)
        self.i += 1
        return True

    def _retrieve(self) -> np.ndarray:
        self.retrieved += 1
        return np.full((24, 32, 3), self.i - 1, np.uint8)


def test_skipped_frames_are_grabbed_but_not_decoded():
    src = CountingSource(20)
    reader = FrameReader(src, spacing=4, input_size=(32, 18)).start()
    for slot in reader:
        reader.release(slot)
    assert src.frames_grabbed == 20 and src.retrieved == 5


def test_decode_time_of_a_sampled_frame_includes_grabbing_the_skipped_ones():
    src = CountingSource(12, delay_s=0.004)
    reader = FrameReader(src, spacing=3, input_size=(32, 18)).start()
    for slot in reader:
        reader.release(slot)
    # 3 grabs of 4 ms per sampled frame (the first has none skipped before it)
    assert reader.decode_stats.count == 4 and reader.decode_stats.summary()["p50_ms"] >= 11.0


@pytest.mark.parametrize("threads", [1, 3])  # neither is FFmpeg's own choice on a 2-core machine
def test_a_video_files_decoder_runs_the_threads_asked(tmp_path, threads):
    src = open_source(write_clip(tmp_path / "a.mp4", frames=4), decode_threads=threads)
    assert src.decoder_threads == threads


def _consume_slowly(reader: FrameReader, seconds_per_frame: float) -> list[int]:
    seen = []
    for slot in reader:
        assert reader.queued <= reader.queue_size
        seen.append(slot.frame_index)
        time.sleep(seconds_per_frame)
        reader.release(slot)
    return seen


def test_live_source_drops_the_oldest_frames_when_inference_is_behind():
    src = CountingSource(200, live=True, delay_s=0.001)
    reader = FrameReader(src, spacing=1, input_size=(32, 18), queue_size=2).start()
    seen = _consume_slowly(reader, 0.01)
    assert reader.frames_dropped > 0
    assert len(seen) + reader.frames_dropped == reader.frames_sampled == 200
    assert seen == sorted(seen) and seen[-1] == 199  # the newest frames survive


def test_file_source_drops_nothing_however_slow_inference_is():
    src = CountingSource(40, live=False)
    reader = FrameReader(src, spacing=1, input_size=(32, 18), queue_size=2).start()
    seen = _consume_slowly(reader, 0.005)
    assert reader.frames_dropped == 0 and seen == list(range(40))


def test_realtime_file_is_paced_and_drops_like_a_live_source(tmp_path):
    src = open_source(write_clip(tmp_path / "a.avi", frames=30, fps=100))
    reader = FrameReader(src, spacing=1, input_size=(64, 36), realtime=True, queue_size=1).start()
    t0 = time.perf_counter()
    seen = _consume_slowly(reader, 0.03)
    assert time.perf_counter() - t0 >= 0.25  # 30 frames at 100 fps take 0.3 s to arrive
    assert reader.live and reader.frames_dropped > 0
    assert len(seen) + reader.frames_dropped == 30


def test_image_folder_in_natural_order(tmp_path):
    folder = write_images(tmp_path / "imgs", frames=12)
    src = open_source(folder)
    assert (src.info.kind, src.info.frame_count) == ("images", 12)
    reader = FrameReader(src, spacing=1, input_size=(64, 36), color_order="BGR").start()
    levels = []
    for slot in reader:
        levels.append(frame_level(slot.image[0]))
        reader.release(slot)
    assert levels == [(i * 8) % 256 for i in range(12)]  # frame_10 after frame_9, not after frame_1


def test_glob_pattern(tmp_path):
    write_images(tmp_path, frames=3, name="a_{i}.png")
    write_images(tmp_path, frames=2, name="b_{i}.png")
    assert open_source(str(tmp_path / "b_*.png")).info.frame_count == 2


@pytest.mark.parametrize("channels, word", [(1, "grayscale"), (4, "4-channel")])
def test_grayscale_and_four_channel_images_become_colour_with_one_warning(tmp_path, channels, word):
    warnings = []
    src = open_source(write_images(tmp_path, frames=3, channels=channels), warn=warnings.append)
    frames = []
    while src.grab():
        frames.append(src.retrieve())
    assert all(f.shape == (48, 64, 3) and f.dtype == np.uint8 for f in frames)
    assert len(warnings) == 1 and word in warnings[0]


def test_very_large_frames_still_work(tmp_path):
    cv2.imwrite(str(tmp_path / "8k.png"), np.zeros((4320, 7680, 3), np.uint8))
    src = open_source(tmp_path / "8k.png")
    reader = FrameReader(src, spacing=1, input_size=(192, 108)).start()
    slots = list(reader)
    assert len(slots) == 1 and slots[0].image.shape == (1, 108, 192, 3)


def _file(name: str, content: bytes):
    def make(folder):
        (folder / name).write_bytes(content)
        return folder / name
    return make


def _folder(folder):
    (folder / "empty").mkdir()
    return folder / "empty"


@pytest.mark.parametrize("make, needle", [
    (lambda p: p / "missing.mp4", "file not found"),
    (_file("empty.mp4", b""), "empty \\(0 bytes\\)"),
    (_file("notes.mp4", b"not a video\n" * 20), "not a video"),
    (lambda p: write_clip(p / "none.avi", frames=0), "contains no frames"),
    (_folder, "no images found"),
    (_file("bad.png", b"x"), "not a readable image"),
])
def test_bad_sources_are_refused_with_one_line_naming_them(tmp_path, make, needle):
    path = make(tmp_path)
    with pytest.raises(SourceError, match=needle) as e:
        open_source(str(path))
    message = str(e.value)
    assert str(path) in message and "\n" not in message


def test_truncated_video_yields_what_decodes_then_reports_it(tmp_path):
    data = write_clip(tmp_path / "full.avi", frames=60).read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    reader = FrameReader(open_source(cut), spacing=1, input_size=(64, 36)).start()
    n = sum(1 for slot in reader if reader.release(slot) is None)
    assert 0 < n < 60
    assert reader.problem == f"{cut}: video is truncated: decoded {n} of 60 frames"


@pytest.mark.parametrize("spec, needle", [("97", "camera 97: cannot be opened"),
                                          ("/dev/video97", "camera /dev/video97: no such device")])
def test_unopenable_camera(spec, needle):
    with pytest.raises(SourceError, match=needle):
        open_source(spec)


def test_network_stream_over_loopback_http(tmp_path):
    """A URL opens as a live stream (drops rather than queues); served here on 127.0.0.1."""
    import functools
    import http.server
    import threading

    write_clip(tmp_path / "clip.avi", frames=10)
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    handler.log_message = lambda *a: None
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        src = open_source(f"http://127.0.0.1:{server.server_address[1]}/clip.avi")
        assert (src.info.kind, src.info.live) == ("stream", True)
        reader = FrameReader(src, spacing=1, input_size=(64, 36), queue_size=16).start()
        n = sum(1 for slot in reader if reader.release(slot) is None)
        assert n + reader.frames_dropped == 10
    finally:
        server.shutdown()
        server.server_close()
