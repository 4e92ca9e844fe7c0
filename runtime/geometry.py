"""From source frames to the model's input: centre crop, resize, colour order, and the
camera intrinsics that follow every crop and resize.

Pixel convention: continuous coordinates with pixel i covering [i, i + 1), so a resize
by s maps x to s * x and a crop at x0 maps x to x - x0. The intrinsics transform the
same way (fx, cx scale by s; cx shifts by -x0), which keeps 2D joints and intrinsics
consistent in both directions.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .errors import FhtpError


class IntrinsicsError(FhtpError, ValueError):
    """Intrinsics text or file that does not parse; the message names it."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera at a resolution: focal lengths and principal point in pixels of a
    width x height image."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def scaled_to(self, width: int, height: int) -> "Intrinsics":
        """The same camera at another resolution (each axis scaled on its own)."""
        sx, sy = width / self.width, height / self.height
        return Intrinsics(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, int(width), int(height))

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "Intrinsics":
        return Intrinsics(self.fx, self.fy, self.cx - x0, self.cy - y0, int(width), int(height))

    def square_pixels(self) -> "Intrinsics":
        """The camera as the model uses it: fx for both axes (pose decoding reads fx, cx, cy)."""
        return Intrinsics(self.fx, self.fx, self.cx, self.cy, self.width, self.height)

    def matrix(self) -> np.ndarray:
        """(3, 3) float32 K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float32)

    def to_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}


# Beyond these no real camera lies: a larger value is a typo (or an attempt to overflow).
MAX_FOCAL_PX = 1e6
MAX_PRINCIPAL_PX = 1e6
MAX_SIZE_PX = 100_000


def _check_intrinsics(values: dict, source: str) -> dict:
    for key in ("fx", "fy", "cx", "cy"):
        v = values.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise IntrinsicsError(f"{source}: {key} must be a finite number, got {v!r}")
    if values["fx"] <= 0 or values["fy"] <= 0:
        raise IntrinsicsError(f"{source}: focal lengths must be positive (fx={values['fx']}, fy={values['fy']})")
    for key, limit in (("fx", MAX_FOCAL_PX), ("fy", MAX_FOCAL_PX), ("cx", MAX_PRINCIPAL_PX), ("cy", MAX_PRINCIPAL_PX)):
        if abs(values[key]) > limit:
            raise IntrinsicsError(f"{source}: {key}={values[key]:g} pixels is out of range (at most {limit:g})")
    for key in ("width", "height"):
        v = values.get(key)
        if v is not None and (not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v)
                              or v < 1 or v != int(v) or v > MAX_SIZE_PX):
            raise IntrinsicsError(f"{source}: {key} must be a positive whole number of pixels (at most "
                                  f"{MAX_SIZE_PX}), got {v!r}")
    return values


@dataclass(frozen=True)
class IntrinsicsSpec:
    """Intrinsics given by the user; width/height None means "at the source resolution"."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def at(self, width: int, height: int) -> Intrinsics:
        """The camera at the source resolution width x height."""
        if self.width is None:
            return Intrinsics(self.fx, self.fy, self.cx, self.cy, int(width), int(height))
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height).scaled_to(width, height)


def parse_intrinsics(text: str, source: str = "--intrinsics") -> IntrinsicsSpec:
    """'fx,fy,cx,cy' or 'fx,fy,cx,cy,width,height' (pixels) -> IntrinsicsSpec."""
    parts = [p for p in text.replace(" ", ",").split(",") if p]
    if len(parts) not in (4, 6):
        raise IntrinsicsError(f"{source} {text!r}: expected fx,fy,cx,cy or fx,fy,cx,cy,width,height")
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        raise IntrinsicsError(f"{source} {text!r}: every value must be a number") from None
    values = dict(zip(("fx", "fy", "cx", "cy", "width", "height"), numbers))
    _check_intrinsics(values, f"{source} {text!r}")
    size = (int(values["width"]), int(values["height"])) if len(numbers) == 6 else (None, None)
    return IntrinsicsSpec(values["fx"], values["fy"], values["cx"], values["cy"], *size)


def load_intrinsics(path: str | Path) -> IntrinsicsSpec:
    """An intrinsics file: JSON {"fx", "fy", "cx", "cy"[, "width", "height"]} or
    {"K": [[...], [...], [...]][, "width", "height"]}, or text with the 4 or 6 numbers."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise IntrinsicsError(f"{path}: intrinsics file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise IntrinsicsError(f"{path}: unreadable intrinsics file ({e})") from None
    if not text.startswith("{"):
        return parse_intrinsics(text, source=str(path))
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise IntrinsicsError(f"{path}: not valid JSON ({e})") from None
    if "K" in data:
        try:
            k = np.asarray(data["K"], dtype=np.float64).reshape(3, 3)
        except (ValueError, TypeError):
            raise IntrinsicsError(f"{path}: K must be a 3x3 matrix") from None
        data = {**data, "fx": float(k[0, 0]), "fy": float(k[1, 1]), "cx": float(k[0, 2]), "cy": float(k[1, 2])}
    _check_intrinsics(data, str(path))
    w, h = data.get("width"), data.get("height")
    if (w is None) != (h is None):
        raise IntrinsicsError(f"{path}: give both width and height or neither")
    return IntrinsicsSpec(float(data["fx"]), float(data["fy"]), float(data["cx"]), float(data["cy"]),
                          None if w is None else int(w), None if h is None else int(h))


def intrinsics_from_dict(d: dict, source: str) -> Intrinsics:
    """A manifest's default_intrinsics {fx, fy, cx, cy, width, height}."""
    _check_intrinsics(dict(d), source)
    if d.get("width") is None or d.get("height") is None:
        raise IntrinsicsError(f"{source}: default intrinsics need the width and height they belong to")
    return Intrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]), int(d["height"]))


@dataclass(frozen=True)
class FrameGeometry:
    """How one source resolution becomes the model input: a centre crop to the input's
    aspect ratio, then a resize. All sizes (width, height) in pixels."""

    source_size: tuple[int, int]
    crop: tuple[int, int, int, int]  # x0, y0, width, height in source pixels
    input_size: tuple[int, int]

    @classmethod
    def plan(cls, source_width: int, source_height: int, input_width: int, input_height: int) -> "FrameGeometry":
        """Centre crop of the largest region with the input's aspect ratio (portrait or 4:3
        sources lose their top/bottom or sides, never get stretched)."""
        target = input_width / input_height
        if source_width / source_height > target:  # too wide: crop the sides
            w, h = max(1, round(source_height * target)), source_height
        else:  # too tall (portrait, 4:3): crop top and bottom
            w, h = source_width, max(1, round(source_width / target))
        x0, y0 = (source_width - w) // 2, (source_height - h) // 2
        return cls((int(source_width), int(source_height)), (x0, y0, int(w), int(h)),
                   (int(input_width), int(input_height)))

    @property
    def scale(self) -> tuple[float, float]:
        """Input pixels per source pixel, (sx, sy)."""
        return self.input_size[0] / self.crop[2], self.input_size[1] / self.crop[3]

    def affine(self) -> np.ndarray:
        """(3, 3) float64 map of homogeneous source pixels to input pixels: the crop, then the
        resize. Left-multiplied onto a camera matrix at the source size, it gives the input's."""
        sx, sy = self.scale
        x0, y0 = self.crop[0], self.crop[1]
        return np.array([[sx, 0.0, -x0 * sx], [0.0, sy, -y0 * sy], [0.0, 0.0, 1.0]])

    def intrinsics_to_input(self, source: Intrinsics) -> Intrinsics:
        """Source-resolution intrinsics -> intrinsics of the model input."""
        if (source.width, source.height) != self.source_size:
            source = source.scaled_to(*self.source_size)
        x0, y0, w, h = self.crop
        return source.cropped(x0, y0, w, h).scaled_to(*self.input_size)

    def to_source(self, points_input: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(..., 2) input pixels -> source pixels."""
        sx, sy = self.scale
        x0, y0 = self.crop[0], self.crop[1]
        out = np.empty_like(points_input) if out is None else out
        out[..., 0] = points_input[..., 0] / sx + x0
        out[..., 1] = points_input[..., 1] / sy + y0
        return out

    def to_input(self, points_source: np.ndarray) -> np.ndarray:
        """(..., 2) source pixels -> input pixels."""
        sx, sy = self.scale
        out = np.empty_like(points_source, dtype=np.float64)
        out[..., 0] = (points_source[..., 0] - self.crop[0]) * sx
        out[..., 1] = (points_source[..., 1] - self.crop[1]) * sy
        return out

    def prepare(self, frame_bgr: np.ndarray, out: np.ndarray, color_order: str = "RGB") -> np.ndarray:
        """Crop, resize and reorder channels of a BGR uint8 frame (h, w, 3) into `out`
        (H, W, 3) uint8 at the input size, without allocating a new frame."""
        x0, y0, w, h = self.crop
        region = frame_bgr[y0:y0 + h, x0:x0 + w]
        # INTER_AREA when shrinking (anti-aliased), linear when enlarging.
        shrinking = w >= self.input_size[0] and h >= self.input_size[1]
        cv2.resize(region, self.input_size, dst=out, interpolation=cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR)
        if color_order == "RGB":
            cv2.cvtColor(out, cv2.COLOR_BGR2RGB, dst=out)
        return out


def display_size(source_width: int, source_height: int, max_width: int) -> tuple[int, int]:
    """Size of the annotated frame: the source size, shrunk to at most max_width wide."""
    if source_width <= max_width:
        return int(source_width), int(source_height)
    s = max_width / source_width
    return int(max_width), max(2, int(round(source_height * s / 2) * 2))

