"""Training augmentation of a clip: one random draw per clip, the same for all its frames.

Geometry: a scale about the image centre and a shift (a similarity without rotation, so
the camera stays a pinhole): applied to the image with warpAffine and to the intrinsics
(K' = A K), hence to the 2D joints, which are projected with K'. Photometry: brightness,
contrast, saturation, a small hue shift, and sometimes a Gaussian blur.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class AugmentConfig:
    scale: tuple[float, float] = (0.85, 1.2)  # zoom factor range (>1 zooms in)
    shift: float = 0.12  # max centre shift, fraction of the width / height
    brightness: float = 0.25  # multiplicative, +-
    contrast: float = 0.25
    saturation: float = 0.3
    hue_deg: float = 8.0
    blur_prob: float = 0.25
    blur_sigma: tuple[float, float] = (0.4, 1.3)  # pixels at the input size


@dataclass(frozen=True)
class ClipAugment:
    affine: np.ndarray  # (2, 3) image pixels -> augmented pixels
    brightness: float
    contrast: float
    saturation: float
    hue_deg: float
    blur_sigma: float  # 0: none


def sample_augment(rng: np.random.Generator, cfg: AugmentConfig, width: int, height: int) -> ClipAugment:
    s = float(rng.uniform(*cfg.scale))
    dx, dy = rng.uniform(-cfg.shift, cfg.shift, 2) * (width, height)
    cx, cy = width / 2.0, height / 2.0
    A = np.array([[s, 0.0, cx - s * cx + dx], [0.0, s, cy - s * cy + dy]])
    blur = float(rng.uniform(*cfg.blur_sigma)) if rng.random() < cfg.blur_prob else 0.0
    return ClipAugment(A, float(rng.uniform(1 - cfg.brightness, 1 + cfg.brightness)),
                       float(rng.uniform(1 - cfg.contrast, 1 + cfg.contrast)),
                       float(rng.uniform(1 - cfg.saturation, 1 + cfg.saturation)),
                       float(rng.uniform(-cfg.hue_deg, cfg.hue_deg)), blur)


def augment_intrinsics(K: np.ndarray, aug: ClipAugment) -> np.ndarray:
    A3 = np.vstack([aug.affine, [0.0, 0.0, 1.0]])
    return A3 @ K


def augment_frames(frames: np.ndarray, aug: ClipAugment, num_valid: int) -> np.ndarray:
    """frames (K, H, W, 3) uint8 RGB -> augmented copy; padding frames (after num_valid) stay zero.

    All in uint8 with look-up tables: hue and saturation in HSV, then brightness and
    contrast (about the clip's mean) in RGB.
    """
    out = np.zeros_like(frames)
    if num_valid == 0:
        return out
    K, H, W, _ = frames.shape
    for i in range(num_valid):
        # Uncovered borders stay black: a reflected border would mirror the hand into a second, unlabelled one.
        cv2.warpAffine(frames[i], aug.affine, (W, H), dst=out[i], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    tall = out[:num_valid].reshape(num_valid * H, W, 3)  # one image for the colour ops
    if aug.hue_deg or aug.saturation != 1.0:
        hsv = cv2.cvtColor(tall, cv2.COLOR_RGB2HSV)  # uint8: H in 0..179 (2 degrees per step)
        v = np.arange(256, dtype=np.float32)
        lut = np.stack([(v + aug.hue_deg / 2.0) % 180.0, np.clip(v * aug.saturation, 0, 255), v], axis=-1)
        cv2.LUT(hsv, np.round(lut).astype(np.uint8)[None], dst=hsv)
        cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB, dst=tall)
    mean = float(tall[::4, ::4].mean())
    lut = np.clip(((np.arange(256, dtype=np.float32) - mean) * aug.contrast + mean) * aug.brightness, 0, 255)
    cv2.LUT(tall, np.round(lut).astype(np.uint8), dst=tall)
    if aug.blur_sigma > 0:
        for i in range(num_valid):
            cv2.GaussianBlur(out[i], (0, 0), aug.blur_sigma, dst=out[i])
    return out
