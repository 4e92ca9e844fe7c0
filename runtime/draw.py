"""Annotating a frame: hand skeletons, the hand-type label at each wrist, the object, an
action banner with its confidence, and the processing rate. Draws in place on BGR uint8."""
from __future__ import annotations

import cv2
import numpy as np

from .results import ActionResult, FrameResult
from .skeleton import BONES, FINGERS

# BGR, one colour a finger; the wrist takes the palm colour.
FINGER_COLOURS = ((0, 140, 255), (0, 220, 0), (255, 160, 0), (220, 0, 220), (0, 220, 220))
PALM_COLOUR = (200, 200, 200)
TEXT_COLOUR = (255, 255, 255)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _bone_colour(child: int) -> tuple[int, int, int]:
    return FINGER_COLOURS[(child - 1) // 4 % len(FINGERS)]


def _label(image: np.ndarray, text: str, org: tuple[int, int], scale: float, colour=TEXT_COLOUR) -> None:
    """Text with a dark box behind it, kept inside the image."""
    thickness = max(1, int(round(scale * 2)))
    (w, h), base = cv2.getTextSize(text, FONT, scale, thickness)
    x = int(min(max(org[0], 0), max(0, image.shape[1] - w - 2)))
    y = int(min(max(org[1], h + 2), image.shape[0] - base - 2))
    cv2.rectangle(image, (x - 2, y - h - 2), (x + w + 2, y + base + 1), (0, 0, 0), cv2.FILLED)
    cv2.putText(image, text, (x, y), FONT, scale, colour, thickness, cv2.LINE_AA)


def draw_results(image: np.ndarray, frame: FrameResult | None, action: ActionResult | None,
                 source_size: tuple[int, int], fps: float | None = None) -> np.ndarray:
    """Draw on `image` (h, w, 3) BGR, a view of the source frame scaled from source_size
    (width, height). Returns image."""
    h, w = image.shape[:2]
    sx, sy = w / source_size[0], h / source_size[1]
    scale = max(0.4, min(1.2, w / 900))
    radius = max(2, int(round(w / 300)))
    if frame is not None:
        for hand in frame.hands:
            pts = np.round(hand.joints2d_px * (sx, sy)).astype(np.int32)
            for parent, child in BONES:
                cv2.line(image, tuple(pts[parent]), tuple(pts[child]), _bone_colour(child), max(1, radius // 2 + 1),
                         cv2.LINE_AA)
            for j, p in enumerate(pts):
                cv2.circle(image, tuple(p), radius, PALM_COLOUR if j == 0 else _bone_colour(j), cv2.FILLED, cv2.LINE_AA)
            if hand.hand_type is not None:
                text = f"{hand.hand}: {hand.hand_type.name} {hand.hand_type.prob:.2f}"
            else:
                text = hand.hand
            _label(image, text, (int(pts[0][0]) + radius * 2, int(pts[0][1]) + radius * 4), scale * 0.6)
        _label(image, f"object: {frame.object.name} {frame.object.prob:.2f}", (6, int(60 * scale) + 8), scale * 0.6)
    if action is not None:
        banner_h = int(34 * scale) + 6
        cv2.rectangle(image, (0, 0), (w, banner_h), (40, 40, 40), cv2.FILLED)
        bar = int(w * min(1.0, max(0.0, action.label.prob)))
        cv2.rectangle(image, (0, banner_h - 4), (bar, banner_h), (0, 200, 0), cv2.FILLED)
        cv2.putText(image, f"{action.label.name}  {action.label.prob:.0%}", (8, banner_h - 12), FONT, scale * 0.8,
                    TEXT_COLOUR, max(1, int(round(scale * 2))), cv2.LINE_AA)
    if fps is not None:
        _label(image, f"{fps:.1f} fps", (w, h - 6), scale * 0.5)  # clamped to the right edge
    return image
