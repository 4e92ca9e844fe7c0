"""Where results go: results.jsonl (flushed per line), summary.json, an annotated video
and a preview window. Output locations are checked before a run starts."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .errors import FhtpError
from .results import Result

RESULTS_NAME = "results.jsonl"
SUMMARY_NAME = "summary.json"
VIDEO_SUFFIXES = (".mp4", ".avi")  # mp4v and MJPG: both in every OpenCV build


class OutputError(FhtpError, OSError):
    """An output location that cannot be written; the message names it."""


def check_writable_dir(folder: str | Path) -> Path:
    """Create the folder if needed and prove a file can be written in it."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder}: exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".fhtp-write-test-"):
            pass
    except OSError as e:
        raise OutputError(f"{folder}: output folder is not writable ({e.strerror or e})") from None
    return folder


def check_writable_file(path: str | Path) -> Path:
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, expected a file name")
    check_writable_dir(path.parent if str(path.parent) else Path("."))
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{path}: exists and is not writable")
    return path


def _cannot_write(path: Path, error: OSError, what: str = "") -> OutputError:
    return OutputError(f"{path}: cannot write{what} ({error.strerror or error})")


class JsonlSink:
    """One strict-JSON object per line, each handed to the OS as it is written (no buffer),
    so an interrupted run keeps every line up to the interruption. A failed write (disk
    full, file too large) is undone to the last whole line and raises OutputError naming
    the file: the lines already written stay valid."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        try:
            self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        except OSError as e:
            raise _cannot_write(self.path, e) from None
        self.lines = 0
        self.bytes = 0

    def write(self, record: dict) -> None:
        if self._fd is None:
            raise OutputError(f"{self.path}: already closed")
        line = (json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n").encode("utf-8")
        data = memoryview(line)
        try:
            while data:
                data = data[os.write(self._fd, data):]
        except OSError as e:
            self._drop_partial_line()
            raise _cannot_write(self.path, e, f" after {self.lines} lines") from None
        except BaseException:  # a second Ctrl-C between two parts of the line: never leave half of it
            self._drop_partial_line()
            raise
        self.bytes += len(line)
        self.lines += 1

    def _drop_partial_line(self) -> None:
        try:
            os.ftruncate(self._fd, self.bytes)
            os.lseek(self._fd, self.bytes, os.SEEK_SET)
        except OSError:  # not a regular file (a device): nothing to undo
            pass

    def write_result(self, result: Result) -> None:
        self.write(result.to_json())

    def close(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            try:
                os.close(fd)
            except OSError:  # every line was already handed over; a late error changes none of them
                pass


def write_summary(path: str | Path, summary: dict) -> Path:
    """summary.json (strict JSON), written whole: a temporary file, then a rename, so the
    file is either the new summary or absent. OutputError naming the file when it cannot
    be written (nothing temporary is left behind)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.partial")
    text = json.dumps(summary, indent=2, allow_nan=False) + "\n"
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as e:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise _cannot_write(path, e) from None
    return path


class VideoSink:
    """An annotated video of the sampled frames: .mp4 (mp4v) or .avi (MJPG)."""

    def __init__(self, path: str | Path, fps: float, size: tuple[int, int]):
        self.path = Path(path)
        fourcc = cv2.VideoWriter_fourcc(*("MJPG" if self.path.suffix.lower() == ".avi" else "mp4v"))
        self._writer = cv2.VideoWriter(str(self.path), fourcc, float(fps), tuple(int(v) for v in size))
        if not self._writer.isOpened():
            raise OutputError(f"{self.path}: cannot write a video here (use .mp4 or .avi)")
        self.frames = 0

    def write(self, image: np.ndarray) -> None:
        self._writer.write(image)
        self.frames += 1

    def close(self) -> None:
        self._writer.release()


def display_available() -> str | None:
    """None if a preview window can open, else why not."""
    if os.name != "nt" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY is not set)"
    try:
        cv2.namedWindow("fhtp", cv2.WINDOW_NORMAL)
    except cv2.error:
        return "this OpenCV has no GUI support (opencv-python-headless); install opencv-python for --show"
    return None


class WindowSink:
    """A preview window; `write` returns False when the user pressed q or Esc."""

    def write(self, image: np.ndarray) -> bool:
        cv2.imshow("fhtp", image)
        return cv2.waitKey(1) & 0xFF not in (ord("q"), 27)

    def close(self) -> None:
        try:
            cv2.destroyAllWindows()
        except cv2.error:
            pass
