"""Clip sampling: which frames of a sequence make one clip of K frames at a spacing.

A clip takes every `spacing`-th frame from a start position: positions start,
start + spacing, ..., start + (K - 1) * spacing. Positions past the end of the sequence
are padding (valid False), so padding is only ever at the end of a clip. The model cuts
the clip into segments of k frames itself.

Evaluation uses covering windows: starts 0, stride, 2 * stride, ... (stride defaults to
the clip's span K * spacing) while the start is inside the sequence, so every sampled
frame of the video is in exactly one window. Training draws a random start per item
such that the clip fits in the sequence when it can.
"""
from __future__ import annotations

import numpy as np


def clip_span(clip_length: int, spacing: int) -> int:
    """Frames of video one clip covers."""
    return clip_length * spacing


def covering_starts(num_frames: int, clip_length: int, spacing: int, stride: int | None = None) -> list[int]:
    stride = stride or clip_span(clip_length, spacing)
    if stride < 1:
        raise ValueError("window stride must be at least 1")
    return list(range(0, max(1, num_frames), stride))


def random_start(num_frames: int, clip_length: int, spacing: int, rng: np.random.Generator) -> int:
    """A uniformly random start with the whole clip inside the sequence (0 if it cannot fit)."""
    last = max(0, num_frames - (clip_length - 1) * spacing - 1)
    return int(rng.integers(0, last + 1))


def clip_positions(start: int, num_frames: int, clip_length: int, spacing: int) -> tuple[np.ndarray, np.ndarray]:
    """(K,) frame positions (-1 for padding) and (K,) valid flags."""
    pos = start + spacing * np.arange(clip_length)
    valid = pos < num_frames
    return np.where(valid, pos, -1), valid
