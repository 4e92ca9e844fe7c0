"""Fresh inputs for checking exported graphs: clips of frames with padding masks and intrinsics.

Parity, INT8 calibration and INT8 agreement all run on inputs other than the trace
inputs (export/graphs.py): random frames, and generated frames (fhtp.train.synth) when
the generator is importable.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fhtp.models.config import FHTPConfig

from .manifest import intrinsics_at_input


@dataclass
class ClipBatch:
    """frames uint8 (B, K, H, W, 3) in the model's colour order; valid bool (B, K), padding only
    at the end; intrinsics float32 (B, 3, 3) at the input size; joints3d_m float32 (B, K, J, 3)
    ground truth when the frames are generated (None for random frames)."""

    frames: np.ndarray
    valid: np.ndarray
    intrinsics: np.ndarray
    source: str
    joints3d_m: np.ndarray | None = None
    joints_valid: np.ndarray | None = None  # bool (B, K, num_hands), with joints3d_m

    def __len__(self) -> int:
        return len(self.frames)

    def select(self, index) -> "ClipBatch":
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return ClipBatch(self.frames[index], self.valid[index], self.intrinsics[index], self.source,
                         pick(self.joints3d_m), pick(self.joints_valid))

    @staticmethod
    def concat(batches: list["ClipBatch"]) -> "ClipBatch":
        with_truth = all(b.joints3d_m is not None for b in batches)
        cat = lambda name: np.concatenate([getattr(b, name) for b in batches])  # noqa: E731
        return ClipBatch(cat("frames"), cat("valid"), cat("intrinsics"), "+".join(dict.fromkeys(b.source for b in batches)),
                         cat("joints3d_m") if with_truth else None, cat("joints_valid") if with_truth else None)


def padded_valid(lengths: list[int], clip_length: int) -> np.ndarray:
    """(len(lengths), clip_length) bool: the first `length` frames of each clip are real."""
    return np.arange(clip_length)[None, :] < np.asarray(lengths)[:, None]


def jittered_intrinsics(cfg: FHTPConfig, camera: dict, batch: int, rng: np.random.Generator) -> np.ndarray:
    """(batch, 3, 3) float32: `camera` scaled to the input size, focal length and principal point
    jittered by a few per cent so the decoding is checked away from one fixed camera."""
    base = np.asarray(intrinsics_at_input(camera, cfg.input_width, cfg.input_height), dtype=np.float64)
    out = np.repeat(base[None], batch, axis=0)
    out[:, 0, 0] *= rng.uniform(0.9, 1.1, batch)
    out[:, 1, 1] = out[:, 0, 0] * rng.uniform(0.99, 1.01, batch)
    out[:, 0, 2] += rng.uniform(-0.03, 0.03, batch) * cfg.input_width
    out[:, 1, 2] += rng.uniform(-0.03, 0.03, batch) * cfg.input_height
    return out.astype(np.float32)


def random_clips(cfg: FHTPConfig, camera: dict, lengths: list[int], seed: int) -> ClipBatch:
    """Clips of uniform random frames (zeros after each clip's valid length)."""
    rng = np.random.default_rng(seed)
    B, K = len(lengths), cfg.clip_length
    frames = rng.integers(0, 256, (B, K, cfg.input_height, cfg.input_width, 3), dtype=np.uint8)
    valid = padded_valid(lengths, K)
    frames[~valid] = 0
    return ClipBatch(frames, valid, jittered_intrinsics(cfg, camera, B, rng), "random")


def parity_lengths(cfg: FHTPConfig) -> list[int]:
    """Valid lengths of the parity clips: one full clip and one that ends inside a segment
    (so it has a partly padded segment, and fully padded ones when K > 2k)."""
    K, k = cfg.clip_length, cfg.segment_length
    partial = max(1, K - k - k // 2 - 1) if K > k else max(1, k // 2 + 1)
    return [K, partial]


def parity_clips(cfg: FHTPConfig, camera: dict, seed: int) -> ClipBatch:
    """The clips parity runs on: a full clip and a partly padded one (see parity_lengths)."""
    return random_clips(cfg, camera, parity_lengths(cfg), seed)
