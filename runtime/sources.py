"""Frame sources: video files, webcams (index or device path), image folders or globs,
and network streams, behind one small interface.

A source hands out BGR uint8 frames (h, w, 3) in decode order. `grab()` advances one
frame without converting it to an array (the cheap path for frames the sampler skips);
`retrieve()` turns the grabbed frame into an array. Grayscale, 4-channel and 16-bit
images become 3-channel 8-bit frames (said once on the log).
"""
from __future__ import annotations

import glob as globlib
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .errors import FhtpError

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
STREAM_SCHEMES = ("rtsp://", "rtsps://", "rtmp://", "http://", "https://", "udp://", "tcp://", "srt://")
DEFAULT_FPS = 30.0


class SourceError(FhtpError, RuntimeError):
    """A source that cannot be opened or read; the message names it and says what is wrong."""


@dataclass(frozen=True)
class SourceInfo:
    """What a source is. fps None: unknown (the reader falls back to DEFAULT_FPS);
    frame_count None: unknown or endless."""

    name: str
    kind: str  # "video" | "camera" | "images" | "stream"
    live: bool  # frames arrive in real time (camera, stream): drop rather than queue
    width: int
    height: int
    fps: float | None
    frame_count: int | None


def to_bgr8(frame: np.ndarray, name: str, warn: Callable[[str], None] | None = None) -> np.ndarray:
    """Any decoded image -> (h, w, 3) uint8 BGR. Grayscale is replicated, alpha dropped,
    16-bit scaled to 8."""
    converted = []
    if frame.dtype == np.uint16:
        frame = (frame >> 8).astype(np.uint8)
        converted.append("16-bit")
    elif frame.dtype != np.uint8:
        raise SourceError(f"{name}: unsupported pixel type {frame.dtype}")
    if frame.ndim == 2 or (frame.ndim == 3 and frame.shape[2] == 1):
        frame = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        converted.append("grayscale")
    elif frame.ndim == 3 and frame.shape[2] == 4:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2BGR)
        converted.append("4-channel")
    elif frame.ndim != 3 or frame.shape[2] != 3:
        raise SourceError(f"{name}: unsupported frame shape {frame.shape}")
    if converted and warn is not None:
        warn(f"{name}: {' '.join(converted)} frames, converted to 3-channel 8-bit colour")
    return frame


class Source:
    """Base class. Subclasses implement _grab/_retrieve; the base warns once about
    converted pixel formats and counts frames."""

    info: SourceInfo
    decoder_threads: int | None = None  # the threads a video decoder reports it runs (None: no video decoder)

    def __init__(self, warn: Callable[[str], None] | None = None):
        self._warn = warn
        self._warned = False
        self.frames_grabbed = 0

    def grab(self) -> bool:
        ok = self._grab()
        if ok:
            self.frames_grabbed += 1
        return ok

    def retrieve(self) -> np.ndarray:
        """The last grabbed frame as (h, w, 3) uint8 BGR."""
        frame = self._retrieve()
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
            frame = to_bgr8(frame, self.info.name, None if self._warned else self._warn)
            self._warned = True
        return frame

    def end_problem(self) -> str | None:
        """After the last frame: a message when the source ended early (truncated), else None."""
        return None

    def close(self) -> None:
        pass

    def _grab(self) -> bool:
        raise NotImplementedError

    def _retrieve(self) -> np.ndarray:
        raise NotImplementedError

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class CaptureSource(Source):
    """cv2.VideoCapture: files, cameras and streams. The first frame is read when opening,
    so a source that opens but yields nothing fails at once, naming itself."""

    def __init__(self, target: str | int, name: str, kind: str, live: bool, warn=None,
                 read_timeout_s: float | None = None, decode_threads: int = 0):
        """decode_threads: FFmpeg's decoder threads for files and streams (0: its own choice,
        one per core, which on a small machine competes with inference for the cores)."""
        super().__init__(warn)
        if kind == "camera":
            self._cap = cv2.VideoCapture(target)
        else:
            params = []
            if read_timeout_s is not None:  # FFmpeg's own read timeout, so that a stalled stream returns
                params += [cv2.CAP_PROP_READ_TIMEOUT_MSEC, max(1, int(read_timeout_s * 1000))]
            if decode_threads > 0:
                params += [cv2.CAP_PROP_N_THREADS, int(decode_threads)]
            self._cap = cv2.VideoCapture(target, cv2.CAP_FFMPEG, params)
        if not self._cap.isOpened():
            self._cap.release()
            raise SourceError(_unopenable(name, kind))
        if not self._cap.grab():
            self._cap.release()
            raise SourceError(f"{name}: contains no frames" if kind == "video" else f"{name}: opened but delivers no frames")
        self._first = self._cap.retrieve()[1]
        if self._first is None:
            self._cap.release()
            raise SourceError(f"{name}: its first frame cannot be decoded")
        self._pending_first = True
        self._buffer: np.ndarray | None = None
        # 0 where the backend does not say
        self.decoder_threads = max(0, int(self._cap.get(cv2.CAP_PROP_N_THREADS)))
        fps = self._cap.get(cv2.CAP_PROP_FPS)
        count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT)) if kind == "video" else 0
        h, w = self._first.shape[:2]
        self.info = SourceInfo(name, kind, live, int(w), int(h), float(fps) if 0 < fps < 1000 else None,
                               count if count > 0 else None)

    def _grab(self) -> bool:
        if self._pending_first:
            self._pending_first = False
            return True
        self._first = None
        return self._cap.grab()

    def _retrieve(self) -> np.ndarray:
        if self._first is not None:
            return self._first
        # Decoding into the previous frame's array avoids one allocation per frame.
        ok, frame = self._cap.retrieve(self._buffer)
        if not ok or frame is None:
            raise SourceError(f"{self.info.name}: frame {self.frames_grabbed - 1} cannot be decoded")
        self._buffer = frame
        return frame

    def end_problem(self) -> str | None:
        expected = self.info.frame_count
        got = self.frames_grabbed
        # Container frame counts can be estimates; a missing frame or two is not truncation.
        if self.info.kind == "video" and expected and expected - got > max(2, expected // 100):
            return f"{self.info.name}: video is truncated: decoded {got} of {expected} frames"
        return None

    def close(self) -> None:
        self._cap.release()


def _unopenable(name: str, kind: str) -> str:
    if kind == "camera":
        return f"camera {name}: cannot be opened (no such device, no permission, or busy)"
    if kind == "stream":
        return f"{name}: stream cannot be opened"
    return f"{name}: not a video OpenCV can decode (unknown format, or truncated before its index)"


def _natural_key(path: str) -> list:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", os.path.basename(path))]


class ImageSequenceSource(Source):
    """Images of a folder or a glob pattern, in natural name order (frame_2 before frame_10), or
    in the order given (natural_order=False: a dataset's own frame list)."""

    def __init__(self, paths: list[str], name: str, fps: float | None = None, warn=None, natural_order: bool = True):
        super().__init__(warn)
        if not paths:
            raise SourceError(f"{name}: no images found (looked for {', '.join(IMAGE_EXTENSIONS)})")
        self._paths = sorted(paths, key=_natural_key) if natural_order else list(paths)
        self._next = 0
        first = self._read(0)
        h, w = first.shape[:2]
        self.info = SourceInfo(name, "images", False, int(w), int(h), fps, len(self._paths))

    def _read(self, i: int) -> np.ndarray:
        frame = cv2.imread(self._paths[i], cv2.IMREAD_UNCHANGED)
        if frame is None:
            raise SourceError(f"{self._paths[i]}: not a readable image")
        return frame

    def _grab(self) -> bool:
        if self._next >= len(self._paths):
            return False
        self._next += 1
        return True

    def _retrieve(self) -> np.ndarray:
        return self._read(self._next - 1)


def open_source(spec: str | int, *, fps: float | None = None, warn: Callable[[str], None] | None = None,
                stall_timeout_s: float | None = None, decode_threads: int = 0) -> Source:
    """Open what the user named: a camera index ("0") or device path (/dev/video0), a
    stream URL (rtsp://, http://, ...), an image folder, a glob ("frames/*.png"), an
    image file, or a video file. A digit string that names an existing file or folder is
    that path, not a camera (said on `warn`). fps overrides the frame rate of image
    sequences (and of sources that do not report one). stall_timeout_s: how long a
    stream's read may wait for data. decode_threads: see CaptureSource. Raises SourceError
    with a one-line message."""
    text = str(spec)
    if text.isdigit():
        if not os.path.exists(text):
            return CaptureSource(int(text), text, "camera", True, warn)
        if warn is not None:
            warn(f"{text}: a file or folder of that name exists: reading it, not camera {text} "
                 f"(for the camera, pass /dev/video{text})")
    if text.startswith("/dev/video"):
        if not os.path.exists(text):
            raise SourceError(f"camera {text}: no such device")
        return CaptureSource(text, text, "camera", True, warn)
    if text.lower().startswith(STREAM_SCHEMES):
        return CaptureSource(text, text, "stream", True, warn, read_timeout_s=stall_timeout_s,
                             decode_threads=decode_threads)
    path = Path(text)
    if path.is_dir():
        paths = [str(p) for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()]
        return ImageSequenceSource(paths, text, fps, warn)
    if any(c in text for c in "*?[") and not path.exists():
        paths = [p for p in globlib.glob(text) if Path(p).suffix.lower() in IMAGE_EXTENSIONS]
        return ImageSequenceSource(paths, text, fps, warn)
    if not path.exists():
        raise SourceError(f"{text}: file not found")
    if not path.is_file():
        raise SourceError(f"{text}: not a regular file")
    if path.stat().st_size == 0:
        raise SourceError(f"{text}: file is empty (0 bytes)")
    if not os.access(path, os.R_OK):
        raise SourceError(f"{text}: file is not readable (permission denied)")
    if path.suffix.lower() in IMAGE_EXTENSIONS:
        return ImageSequenceSource([text], text, fps, warn)
    return CaptureSource(text, text, "video", False, warn, decode_threads=decode_threads)


def quiet_opencv() -> None:
    """Silence OpenCV's and FFmpeg's own console messages (a CLI's errors are one line of
    its own). Takes effect for captures opened afterwards."""
    os.environ["OPENCV_FFMPEG_LOGLEVEL"] = "-8"  # AV_LOG_QUIET
    os.environ.setdefault("OPENCV_LOG_LEVEL", "OFF")
    try:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # builds without the logging module
        pass
