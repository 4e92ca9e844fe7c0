"""What the engine emits, and its JSON Lines form (results.jsonl).

Schema "fhtp-results", version RESULTS_VERSION. One JSON object per line, in the order
produced; every line has "type":

  {"type": "header", "schema": "fhtp-results", "version": 1,
   "model": {...}, "source": {...}, "stream": {"spacing", "segment_length", "clip_length", "pose_mode"},
   "intrinsics": {"source": {fx, fy, cx, cy, width, height}, "input": {...}, "origin": "given" or how the
                  bundle default was scaled}: the camera the model decodes with, so fy = fx (square pixels),
   "joint_names": [21 names], "hands": ["right"] or ["left", "right"],
   "labels": {"actions": [...], "objects": [...], "hand_types": [...]}}

  {"type": "frame", "frame": source frame index, "t": seconds into the source,
   "latency_ms": frame-in -> result,
   "object": {"name", "prob"},
   "hands": [{"hand": "left"|"right",
              "joints2d_px": [[x, y] x 21] in source pixels,
              "joints3d_m": [[X, Y, Z] x 21] camera space, metres,
              "hand_type": {"name", "prob", "top3": [{"name", "prob"} x 3]} or null (no hand-type head,
                           or the untyped left hand of a right-only model)}]}

  {"type": "action", "frame": newest source frame in the window, "t": its time,
   "latency_ms": newest frame-in -> result,
   "window": {"first_frame", "last_frame", "frames": real (valid) frames in it},
   "top5": [{"name", "prob"} x min(5, A)],
   "label": {"name", "prob", "changed"}: the smoothed label (hysteresis), "prob" smoothed}

A frame line is written for every sampled frame that was processed; an action line after
every local step (every k sampled frames, and once for a final partial segment).

Precision: pixels (joints2d_px) to 0.01 px, metres (joints3d_m) to 0.0001 m (0.1 mm),
probabilities to 0.0001, times ("t") to 0.1 ms, latencies to 1 us. Every line is strict
JSON: a value that is not finite (a diverging model) is written as null, never NaN.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import math

import numpy as np

RESULTS_SCHEMA = "fhtp-results"
RESULTS_VERSION = 1
PIXEL_DECIMALS, METRE_DECIMALS, PROB_DECIMALS = 2, 4, 4


def rounded(value: float, decimals: int) -> float | None:
    """A float rounded to `decimals` (as the shortest decimal, not float32 noise), None if not finite."""
    value = float(value)
    return round(value, decimals) if math.isfinite(value) else None


def rounded_list(array: np.ndarray, decimals: int) -> list:
    """An array as nested lists of rounded floats; non-finite entries become None."""
    a = np.round(np.asarray(array, dtype=np.float64), decimals)  # float64 first: 339.64, not 339.6400146484375
    if np.isfinite(a).all():
        return a.tolist()
    return np.where(np.isfinite(a), a, None).tolist()


@dataclass(frozen=True)
class Prediction:
    name: str
    prob: float

    def to_json(self) -> dict:
        return {"name": self.name, "prob": rounded(self.prob, PROB_DECIMALS)}


def top_predictions(prob: np.ndarray, names: list[str], n: int) -> list[Prediction]:
    """The n most probable classes of prob (C,), most probable first."""
    n = min(n, len(prob))
    order = np.argsort(-prob, kind="stable")[:n]
    return [Prediction(names[i], float(prob[i])) for i in order]


@dataclass
class HandResult:
    """One hand in one frame. joints2d_px (21, 2) source pixels; joints3d_m (21, 3)
    camera space in metres; hand_type None when the model does not type this hand."""

    hand: str
    joints2d_px: np.ndarray
    joints3d_m: np.ndarray
    hand_type: Prediction | None = None
    hand_type_top3: list[Prediction] = field(default_factory=list)

    def to_json(self) -> dict:
        ht = None if self.hand_type is None else {**self.hand_type.to_json(),
                                                  "top3": [p.to_json() for p in self.hand_type_top3]}
        return {"hand": self.hand, "joints2d_px": rounded_list(self.joints2d_px, PIXEL_DECIMALS),
                "joints3d_m": rounded_list(self.joints3d_m, METRE_DECIMALS), "hand_type": ht}


@dataclass
class FrameResult:
    """Per sampled frame. The raw graph outputs are kept for programs that embed the
    engine: joints2d_input (J, 2) input pixels, object_prob (O,), hand_type_prob (Hn, T)
    or None, token (D,)."""

    frame_index: int
    timestamp_s: float
    hands: list[HandResult]
    object: Prediction
    latency_ms: float
    joints2d_input: np.ndarray
    object_prob: np.ndarray
    hand_type_prob: np.ndarray | None
    token: np.ndarray

    def to_json(self) -> dict:
        return {"type": "frame", "frame": self.frame_index, "t": rounded(self.timestamp_s, 4),
                "latency_ms": rounded(self.latency_ms, 3), "object": self.object.to_json(),
                "hands": [h.to_json() for h in self.hands]}


@dataclass
class ActionResult:
    """Per action update (after every local step). action_prob (A,) is the global
    graph's output over the window of the last K sampled frames; label is smoothed."""

    frame_index: int
    timestamp_s: float
    first_frame_index: int
    window_frames: int
    top5: list[Prediction]
    label: Prediction
    label_changed: bool
    latency_ms: float
    action_prob: np.ndarray

    def to_json(self) -> dict:
        return {"type": "action", "frame": self.frame_index, "t": rounded(self.timestamp_s, 4),
                "latency_ms": rounded(self.latency_ms, 3),
                "window": {"first_frame": self.first_frame_index, "last_frame": self.frame_index,
                           "frames": self.window_frames},
                "top5": [p.to_json() for p in self.top5],
                "label": {**self.label.to_json(), "changed": self.label_changed}}


Result = FrameResult | ActionResult
