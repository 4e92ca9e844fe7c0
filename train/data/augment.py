"""Training augmentation of a clip: one random draw per clip, the same for all its frames.

Geometry: a scale about the image centre and a shift (a similarity without rotation, so
the camera stays a pinhole): applied to the image with warpAffine and to the intrinsics
(K' = A K), hence to the 2D joints, which are projected with K'. Skin: on a
generated tree, whose subjects' skin colours are known, a share of the clips get the hand
re-coloured to another of the generator's skin tones (a per-channel gain inside a mask
drawn from the joints), so every subject's hands and motions are seen in every tone.
Photometry: brightness, contrast, saturation, a small hue shift, and sometimes a Gaussian
blur.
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
    # Share of the clips whose hands are re-coloured to another skin tone (needs the
    # subjects' skin colours: a generated tree); 0 = off.
    skin_tone_prob: float = 0.0


@dataclass(frozen=True)
class ClipAugment:
    affine: np.ndarray  # (2, 3) image pixels -> augmented pixels
    brightness: float
    contrast: float
    saturation: float
    hue_deg: float
    blur_sigma: float  # 0: none
    skin_gain: tuple[float, float, float] | None = None  # RGB gain inside the hand masks; None: none
    skin_rgb: tuple[int, int, int] = (0, 0, 0)  # the skin's albedo before the gain (its chromaticity gates it)


def project(joints3d_m: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) camera metres -> (..., 2) pixels with fx and fy; points at z <= 0 give 0."""
    z = joints3d_m[..., 2:3]
    safe = np.where(z > 1e-6, z, 1.0)
    uv = joints3d_m[..., :2] / safe
    out = np.stack([uv[..., 0] * K[0, 0] + K[0, 2], uv[..., 1] * K[1, 1] + K[1, 2]], axis=-1)
    return np.where(z > 1e-6, out, 0.0).astype(np.float32)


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


def augment_frames(frames: np.ndarray, aug: ClipAugment, num_valid: int,
                   skin_masks: np.ndarray | None = None) -> np.ndarray:
    """frames (K, H, W, 3) uint8 RGB -> augmented copy; padding frames (after num_valid) stay zero.

    After the warp, the skin re-colouring (aug.skin_gain inside skin_masks, (num_valid, H, W)
    in the warped frames, from hand_masks); then all in uint8 with look-up tables: hue and
    saturation in HSV, then brightness and contrast (about the clip's mean) in RGB.
    """
    out = np.zeros_like(frames)
    if num_valid == 0:
        return out
    K, H, W, _ = frames.shape
    for i in range(num_valid):
        # Uncovered borders stay black: a reflected border would mirror the hand into a second, unlabelled one.
        cv2.warpAffine(frames[i], aug.affine, (W, H), dst=out[i], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if aug.skin_gain is not None and skin_masks is not None:
        recolour_skin(out, skin_masks, aug.skin_gain, aug.skin_rgb)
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


@dataclass(frozen=True)
class SkinColour:
    """What the skin re-colouring needs of a subject: its rendered skin albedo (RGB), the
    palette tone it was drawn from (an index into the generator's tones) and the capsule
    radius of its hand at each of the 21 joints (metres), as the generator draws it."""

    rgb: tuple[int, int, int]
    tone: int
    joint_radii_m: tuple[float, ...]


_PALM = [0, 1, 2, 5, 9, 13, 17]
_FOREARM_M = 0.07  # skin from the wrist to the cuff of the sleeve
_MASK_GROW = 1.25  # the renderer's dark outline lies outside the capsule radius
# L1 distance of chromaticity (rgb / sum) from the skin's up to which a pixel is fully skin
# (half of it) and beyond which it is not skin (all of it): shading moves the skin's by a
# few hundredths; a grey background is about 0.13 away from the lightest tone.
_CHROMA_TOL = 0.09
_HIGHLIGHT_MIX = 0.35  # how far toward grey a highlight's chromaticity may go and count as skin


def sample_skin_gain(rng: np.random.Generator, cfg: AugmentConfig, skin: SkinColour | None,
                     tones: tuple[tuple[int, int, int], ...]) -> tuple[float, float, float] | None:
    """With probability cfg.skin_tone_prob: the RGB gain that takes skin.rgb to another of
    `tones` (uniformly, never its own, skin.tone); otherwise None. Draws nothing when
    the share is 0, so runs without it keep their random streams."""
    if skin is None or cfg.skin_tone_prob <= 0:
        return None
    apply, pick = rng.random(), rng.random()
    if apply >= cfg.skin_tone_prob:
        return None
    src = np.asarray(skin.rgb, np.float64).clip(1, 255)
    others = [t for i, t in enumerate(tones) if i != skin.tone]
    target = np.asarray(others[min(int(pick * len(others)), len(others) - 1)], np.float64)
    return tuple(float(g) for g in target / src)


def hand_masks(joints2d: np.ndarray, joints3d_m: np.ndarray, joints_valid: np.ndarray, K: np.ndarray,
               num_valid: int, height: int, width: int, joint_radii_m) -> np.ndarray:
    """(num_valid, H, W) float32 in [0, 1]: where each frame's hands are, drawn from the
    joints as the generator draws them (capsules along the bones, the palm polygon, the
    forearm's skin to the cuff), slightly grown and softened at the edges.

    joints2d (K, J, 2) input pixels, joints3d_m (K, J, 3), joints_valid (K, num_hands), K the
    (3, 3) input intrinsics, joint_radii_m (21,); J = 21 * num_hands."""
    masks = np.zeros((num_valid, height, width), np.float32)
    radii_m = np.asarray(joint_radii_m, np.float64) * _MASK_GROW
    for f in range(num_valid):
        m = masks[f]
        for h in np.flatnonzero(joints_valid[f]):
            uv = joints2d[f, 21 * h:21 * (h + 1)]
            xyz = joints3d_m[f, 21 * h:21 * (h + 1)]
            r_px = K[0, 0] * radii_m / np.maximum(xyz[:, 2], 1e-3)
            P = np.round(uv).astype(np.int32)
            cv2.fillPoly(m, [P[_PALM].reshape(-1, 1, 2)], 1.0)
            for finger in range(5):
                chain = [0] + [1 + 4 * finger + k for k in range(4)]
                for a, b in zip(chain[:-1], chain[1:]):
                    thick = max(1, int(round(r_px[a] + r_px[b])))
                    cv2.line(m, tuple(int(v) for v in P[a]), tuple(int(v) for v in P[b]), 1.0, thick)
            # The forearm: along the hand's axis (middle knuckle -> wrist) to the sleeve.
            axis = xyz[0] - xyz[9]
            n = float(np.linalg.norm(axis))
            if n > 1e-6:
                end = xyz[0] + axis / n * _FOREARM_M
                if end[2] > 0.03:
                    e = np.round(project(end, K))
                    thick = max(1, int(round(2 * r_px[0])))
                    cv2.line(m, tuple(int(v) for v in P[0]), (int(e[0]), int(e[1])), 1.0, thick)
        ys, xs = np.nonzero(m.any(axis=1))[0], np.nonzero(m.any(axis=0))[0]
        if len(ys):  # blur the hands' box alone (grown past the kernel's reach): the same values, less work
            y0, y1, x0, x1 = max(0, ys[0] - 4), min(height, ys[-1] + 5), max(0, xs[0] - 4), min(width, xs[-1] + 5)
            box = m[y0:y1, x0:x1]
            cv2.GaussianBlur(box, (0, 0), 0.8, dst=box)
    return masks


def recolour_skin(frames: np.ndarray, masks: np.ndarray, gain: tuple[float, float, float],
                  skin_rgb: tuple[int, int, int]) -> None:
    """In place: frames[:n] (n, H, W, 3) uint8 RGB times `gain` where masks (n, H, W) is 1 and
    the pixel's chromaticity is the skin's (so the object in the hand's grip and the
    background between the fingers keep their colours), blended in between. The skin's
    chromaticity under the clip's light: the median over the masks' cores of the pixels
    near the albedo's."""
    n = len(masks)
    touched = masks > 0.01
    rows, cols = np.nonzero(touched.any(axis=(0, 2)))[0], np.nonzero(touched.any(axis=(0, 1)))[0]
    if not len(rows):
        return
    box = (slice(None), slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))  # the masks' box, all frames
    view, where = frames[:n][box], touched[box]
    w = masks[box][where]
    px = view[where].astype(np.float32)  # (P, 3) only the pixels the masks touch
    chroma = px / (px.sum(axis=-1, keepdims=True) + 1.0)
    albedo = np.asarray(skin_rgb, np.float32) / max(float(sum(skin_rgb)), 1.0)
    core = (w > 0.99) & (np.abs(chroma - albedo).sum(axis=-1) < _CHROMA_TOL)
    ref = np.median(chroma[core], axis=0) if core.sum() >= 8 else albedo
    # Highlights mix the skin with white: measured from the nearest point of the first part
    # of the line from the skin's chromaticity to grey's.
    to_grey = np.float32(1 / 3) - ref
    t = np.clip((chroma - ref) @ to_grey / float(to_grey @ to_grey + 1e-9), 0.0, _HIGHLIGHT_MIX)
    dist = np.abs(chroma - ref - t[:, None] * to_grey).sum(axis=-1)
    near = np.clip((_CHROMA_TOL - dist) / (_CHROMA_TOL / 2), 0.0, 1.0)
    px *= 1.0 + (w * near)[:, None] * (np.asarray(gain, np.float32) - 1.0)
    np.clip(px, 0, 255, out=px)
    view[where] = np.round(px).astype(np.uint8)
