"""Calibration frames for static INT8 quantization: an image folder, or generated frames.

Folder images are prepared as the runtime prepares a source frame: centre-cropped to the
model's aspect ratio, resized to the input size (area interpolation), in the model's
colour order. "synth" uses fhtp.train.data.synth's generated clips (random frames when the
generator is not importable; the manifest says which).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fhtp.models.config import FHTPConfig
from fhtp.runtime.geometry import FrameGeometry

from .errors import ExportError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp", ".tif", ".tiff")


@dataclass(frozen=True)
class CalibrationSource:
    kind: str  # "folder" or "synth"
    cfg: FHTPConfig
    images: tuple[Path, ...] = ()

    @classmethod
    def resolve(cls, calibration: str | Path | None, cfg: FHTPConfig) -> "CalibrationSource":
        """None or "synth": generated frames; anything else must be a folder holding images."""
        if calibration is None or str(calibration) == "synth":
            return cls("synth", cfg)
        folder = Path(calibration)
        if not folder.exists():
            raise ExportError(f"--calib {folder}: calibration folder not found")
        if not folder.is_dir():
            raise ExportError(f"--calib {folder}: not a folder (pass a folder of images, or 'synth')")
        images = tuple(sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()))
        if not images:
            raise ExportError(f"--calib {folder}: calibration folder has no images ({', '.join(IMAGE_SUFFIXES)})")
        return cls("folder", cfg, images)

    def describe(self) -> str:
        return f"{len(self.images)} images from {self.images[0].parent}" if self.kind == "folder" else "generated frames"

    def frames(self, count: int, seed: int) -> tuple[np.ndarray, str]:
        """(up to `count` frames uint8 (n, H, W, 3) in the model's colour order, what they are,
        e.g. "images from DIR")."""
        if self.kind == "folder":
            return self._folder_frames(count, seed)
        from .inputs import generated_frames

        return generated_frames(self.cfg, count, seed)

    def _folder_frames(self, count: int, seed: int) -> tuple[np.ndarray, str]:
        import cv2

        rng = np.random.default_rng(seed)
        order = rng.permutation(len(self.images))[:count] if len(self.images) > count else np.arange(len(self.images))
        frames, unreadable = [], []
        for i in sorted(order):
            image = cv2.imread(str(self.images[i]), cv2.IMREAD_COLOR)
            if image is None:
                unreadable.append(self.images[i].name)
                continue
            frames.append(prepare_frame(image, self.cfg))
        if not frames:
            raise ExportError(f"--calib {self.images[0].parent}: none of its {len(order)} images could be read "
                              f"(e.g. {unreadable[0]})")
        note = f"images from {self.images[0].parent}"
        if unreadable:
            note += f" ({len(unreadable)} unreadable skipped)"
        return np.stack(frames), note


def prepare_frame(bgr: np.ndarray, cfg: FHTPConfig) -> np.ndarray:
    """A BGR image of any size -> (H, W, 3) uint8 at the input size in the config's colour
    order, cropped and resized as the runtime prepares a frame."""
    geometry = FrameGeometry.plan(bgr.shape[1], bgr.shape[0], cfg.input_width, cfg.input_height)
    return geometry.prepare(bgr, np.empty((cfg.input_height, cfg.input_width, 3), np.uint8), cfg.color_order)
