"""What every dataset loader produces: one `SequenceRecord` per video, in fhtp's conventions.

Conventions (the one place they are written down; FPHA and H2O convert to these):

* Joint order: fhtp.runtime.skeleton's (HTT's finger-major order: 0 wrist, 1-4 thumb,
  5-8 index, 9-12 middle, 13-16 ring, 17-20 little, each MCP, PIP, DIP, TIP); with two
  hands the left hand's 21 joints come first, J = 21 * num_hands.
* 3D joints: camera space of the colour camera, metres, OpenCV axes (x right, y down,
  z forward). FPHA stores world (depth-sensor) millimetres: camera = R @ world + t with
  the colour camera's extrinsics, then / 1000. H2O stores cam4 camera-space metres.
* 2D joints: the true pinhole projection with both focal lengths,
  u = fx * X / Z + cx, v = fy * Y / Z + cy, in pixels of the image they refer to. (The
  model's 2.5D decoding uses fx for both axes, as HTT does; targets keep the true
  projection, see fhtp.models.pose.)
* Depth: the joint's camera-space Z in metres.
* Intrinsics: 3x3 in pixels of the frame size actually on disk: the datasets' native
  intrinsics (FPHA 1920x1080, H2O 1280x720) scaled by (width / native width,
  height / native height) from the first frame's real size, then scaled again to the
  model input size (and through any crop/scale augmentation) by the clip loader.
* Labels: 0-based indices into the dataset's Labels; -1 = unknown / not annotated
  (ignored by the losses, never read as class 0). A hand whose pose is not annotated
  in a frame has joints_valid False there (H2O's per-hand flag 0, an FPHA frame
  without a skeleton line). The clip loader also masks a hand with any joint less than
  0.1 m in front of the camera (fhtp.train.data.dataset.MIN_POSE_DEPTH_M): its projection is
  meaningless, and a single such frame would dominate an L1 pose loss.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from fhtp.runtime.errors import FhtpError


class DataError(FhtpError, ValueError):
    """A dataset file is missing, malformed or inconsistent; the message names the file
    (and line) and what is wrong."""


class DataGapWarning(UserWarning):
    """A known kind of gap in a dataset (e.g. frames without a pose annotation): the
    frames are kept and masked, and the gap is counted."""


@dataclass
class SequenceRecord:
    """One video with per-frame ground truth in fhtp's conventions (see module doc).

    T frames, H = num_hands:
      frame_paths  list of T image files          frame_ids  (T,) int64 the dataset's frame numbers
      joints3d_m   (T, 21*H, 3) float32 camera m  joints_valid (T, H) bool
      hand_type    (T, H) int64 (-1 unknown)      object (T,) int64 (-1 unknown)
      action       int (-1 unknown)               intrinsics (3, 3) float64 at image_size
      image_size   (width, height) of the frames on disk
    """

    sequence: str
    subject: str
    frame_paths: list[str]
    frame_ids: np.ndarray
    joints3d_m: np.ndarray
    joints_valid: np.ndarray
    hand_type: np.ndarray
    object: np.ndarray
    action: int
    intrinsics: np.ndarray
    image_size: tuple[int, int]
    extra: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.frame_paths)


@dataclass
class GapLog:
    """Counts of masked frames per kind of known gap, with one warning per file."""

    counts: dict = field(default_factory=dict)

    def add(self, kind: str, where: str, frames: int, detail: str = "", warn: bool = True) -> None:
        """Count `frames` masked frames of a kind; warn (once per call) unless the dataset's own
        convention is to leave such frames unannotated (warn=False: counted only)."""
        if frames <= 0:
            return
        self.counts[kind] = self.counts.get(kind, 0) + frames
        if warn:
            warnings.warn(DataGapWarning(f"{where}: {frames} frame(s) {kind}{': ' + detail if detail else ''} (masked)"), stacklevel=3)


def scaled_intrinsics(fx: float, fy: float, cx: float, cy: float, native: tuple[int, int], actual: tuple[int, int]) -> np.ndarray:
    """3x3 intrinsics for frames of size `actual` given native-size values (pixel-centre
    convention kept: a uniform scale of the image plane)."""
    sx, sy = actual[0] / native[0], actual[1] / native[1]
    return np.array([[fx * sx, 0.0, cx * sx], [0.0, fy * sy, cy * sy], [0.0, 0.0, 1.0]])


def image_size(path: str) -> tuple[int, int]:
    """(width, height) of an image file."""
    import cv2

    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{path}: not a readable image")
    return int(img.shape[1]), int(img.shape[0])
