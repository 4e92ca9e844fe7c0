"""Fresh inputs for checking exported graphs: clips of frames with padding masks and intrinsics.

Parity, INT8 calibration and INT8 agreement all run on inputs other than the trace
inputs (export/graph_export.py): random frames, and generated frames (fhtp.train.data.synth) when
the generator is importable.
"""
from __future__ import annotations

import atexit
import shutil
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path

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
    """The clips parity runs on: a full clip (generated frames when the generator is importable,
    else random ones) and a partly padded clip of random frames (see parity_lengths)."""
    full, partial = parity_lengths(cfg)
    random = random_clips(cfg, camera, [full, partial], seed)
    generated, why = generated_clips(cfg, "test", GeneratedSet(actions=2, duration_scale=0.2, seed=seed % 1000))
    if generated is None:
        random.source = f"random ({why})"
        return random
    return ClipBatch.concat([fill_clip(generated, cfg.clip_length), random.select(slice(1, 2))])


def validation_clips(cfg: FHTPConfig, camera: dict, count: int, seed: int) -> ClipBatch:
    """Clips for INT8 agreement: the held-out subject's generated clips (up to `count`), else
    `count` random clips of assorted lengths."""
    generated, why = generated_clips(cfg, "test", INT8_SET)
    if generated is not None:
        return generated.select(slice(0, count))
    K, k = cfg.clip_length, cfg.segment_length
    lengths = [K if i % 2 == 0 else max(1, K - (i * k) // 2 - 1) for i in range(count)]
    clips = random_clips(cfg, camera, lengths, seed)
    clips.source = f"random ({why})"
    return clips


def generated_frames(cfg: FHTPConfig, count: int, seed: int) -> tuple[np.ndarray, str]:
    """Up to `count` real frames of the generated training subjects (calibration), and what they are;
    random frames when no generated clips are available."""
    generated, why = generated_clips(cfg, "train", INT8_SET)
    if generated is None:
        clips = random_clips(cfg, {"fx": cfg.input_width, "fy": cfg.input_width, "cx": cfg.input_width / 2,
                                   "cy": cfg.input_height / 2, "width": cfg.input_width,
                                   "height": cfg.input_height}, [count], seed)
        return clips.frames[0], f"random frames ({why})"
    frames = generated.frames[generated.valid]
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.permutation(len(frames))[:count])
    return frames[pick], "generated frames (fhtp-synth, training subject)"


# ---------------------------------------------------------------------- generated clips
@dataclass(frozen=True)
class GeneratedSet:
    """A small fhtp-synth tree: 2 subjects (one held out as "test"), the first `actions` actions,
    one sequence each, rendered at the model's input size."""

    actions: int
    duration_scale: float
    seed: int


INT8_SET = GeneratedSet(actions=9, duration_scale=0.35, seed=11)
_TREES: dict[tuple, Path] = {}


def generated_clips(cfg: FHTPConfig, split: str, which: GeneratedSet) -> tuple[ClipBatch | None, str]:
    """Every evaluation clip of `split` ("train" or "test") of a generated tree (made once per
    process; its frames in cfg.color_order, as the data layer gives them), or (None, why not)
    when fhtp.train.data.synth is not importable or its data layer refuses what it generated
    (its own SynthError / DataError; the caller falls back to random frames and records why)."""
    try:
        from fhtp.train.data.dataset import collate_clips, open_dataset
        from fhtp.train.data.sequences import DataError
        from fhtp.train.data.synth import SynthConfig, SynthError, generate
        from fhtp.train.data.synth.actions import ACTIONS
    except ImportError as e:
        return None, f"fhtp.train.data.synth not importable: {e}"
    key = (cfg.num_hands, cfg.input_width, cfg.input_height, which)
    try:
        tree = _TREES.get(key)
        if tree is None or not tree.is_dir():
            root = Path(tempfile.mkdtemp(prefix="fhtp-export-synth-"))
            atexit.register(shutil.rmtree, root, True)
            tree = root / "tree"
            generate(SynthConfig(format="fpha" if cfg.num_hands == 1 else "h2o", out=str(tree), subjects=2,
                                 sequences_per_action=1, frame_size=(cfg.input_width, cfg.input_height),
                                 duration_scale=which.duration_scale, seed=which.seed,
                                 actions=tuple(a.name for a in ACTIONS[:which.actions])))
            _TREES[key] = tree
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the generator's masked (unannotated) frames are expected here
            ds = open_dataset("synth", tree, split, cfg, training=False)
            batch = collate_clips([ds[i] for i in range(len(ds))])
    except (SynthError, DataError) as e:
        return None, f"generated clips unavailable: {str(e).splitlines()[0][:200]}"
    return ClipBatch(batch["frames"].numpy(), batch["valid"].numpy(), batch["intrinsics"].numpy().astype(np.float32),
                     f"generated (fhtp-synth, {split} subject)",
                     batch["joints3d"].numpy().astype(np.float32), batch["joints_valid"].numpy()), ""


def fill_clip(clips: ClipBatch, clip_length: int) -> ClipBatch:
    """One fully valid clip from the real frames of `clips`, in order, repeated as needed."""
    frames = clips.frames[clips.valid]
    index = np.arange(clip_length) % len(frames)
    truth = None if clips.joints3d_m is None else clips.joints3d_m[clips.valid][index][None]
    hands = None if clips.joints_valid is None else clips.joints_valid[clips.valid][index][None]
    return ClipBatch(frames[index][None], np.ones((1, clip_length), bool), clips.intrinsics[:1], clips.source, truth, hands)
