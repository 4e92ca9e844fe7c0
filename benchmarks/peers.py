"""Peers: other hand trackers timed on the same clip, for scale.

MediaPipe Hands (palm detector + hand landmarks, its own bundled models) runs where the
`mediapipe` package is importable; it is not a dependency of fhtp. It produces 2.5D hand
landmarks only (21 points in image coordinates plus a relative depth), no 3D joints in
metres, object, hand type or action, so its per-frame time is a peer figure, not a
like-for-like one.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

NOTE = ("MediaPipe Hands produces 2.5D landmarks only (21 image points + relative depth per hand): "
        "no metric 3D joints, object, hand type or action")


def mediapipe_hands(clip: Path, threads: int, quick: bool = False, max_frames: int = 150) -> dict:
    """Per-frame time of MediaPipe Hands (lite and full landmark models) on `clip`, every
    frame in video mode; {"skipped": why} when mediapipe cannot be imported or run here."""
    try:
        import mediapipe as mp
    except ImportError:
        return {"skipped": "mediapipe is not installed (pip install mediapipe to add the peer row)"}
    import cv2

    solutions = getattr(mp, "solutions", None)
    hands_api = getattr(solutions, "hands", None) if solutions is not None else None
    if hands_api is None:
        return {"skipped": f"mediapipe {getattr(mp, '__version__', '?')} has no bundled Hands solution (mp.solutions.hands)"}
    frames = []
    cap = cv2.VideoCapture(str(clip))
    while len(frames) < (30 if quick else max_frames):
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
    cap.release()
    if not frames:
        return {"skipped": f"{clip}: no frames to run MediaPipe on"}
    rows = []
    for complexity, name in ((0, "lite"), (1, "full")):
        with hands_api.Hands(static_image_mode=False, max_num_hands=2, model_complexity=complexity,
                             min_detection_confidence=0.5) as hands:
            for f in frames[:3]:  # warm-up (graph start, first detection)
                hands.process(f)
            times = []
            for f in frames:
                t0 = time.perf_counter()
                hands.process(f)
                times.append((time.perf_counter() - t0) * 1e3)
        s = np.asarray(times)
        rows.append({"model": f"MediaPipe Hands {name} (model_complexity={complexity})", "frames": int(s.size),
                     "median_ms": round(float(np.median(s)), 3), "p95_ms": round(float(np.percentile(s, 95)), 3)})
    return {"version": getattr(mp, "__version__", None), "clip": str(clip),
            "frame_size": [int(frames[0].shape[1]), int(frames[0].shape[0])], "rows": rows, "note": NOTE,
            "threads": f"MediaPipe's own (TFLite/XNNPACK); fhtp's runs used {threads}"}
