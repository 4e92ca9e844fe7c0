"""Where results go: results.jsonl (flushed per line), summary.json, an annotated video
and a preview window. Output locations are checked before a run starts."""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import cv2
import numpy as np

from .results import Result

RESULTS_NAME = "results.jsonl"
SUMMARY_NAME = "summary.json"
VIDEO_SUFFIXES = (".mp4", ".avi")  # mp4v and MJPG: both in every OpenCV build


class OutputError(OSError):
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


class JsonlSink:
    """One JSON object per line, flushed as written, so an interrupted run keeps every
    line up to the interruption."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._file = open(self.path, "w", encoding="utf-8")
        self.lines = 0

    def write(self, record: dict) -> None:
        self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._file.flush()
        self.lines += 1

    def write_result(self, result: Result) -> None:
        self.write(result.to_json())

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()


def write_summary(path: str | Path, summary: dict) -> Path:
    """summary.json, written whole (temporary file, then rename)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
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
