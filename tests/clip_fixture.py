"""A small in-memory dataset that follows the clip-batch contract exactly (random clips).

For loop, resume and metrics tests that need no files; training=True draws its window and
its frame noise from the global numpy / python / torch generators (as a data loader worker
would), so a resume that failed to restore them would show.
"""
from __future__ import annotations

import random

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from fhtp.models.checkpoint import Labels


class RandomClips(Dataset):
    def __init__(self, cfg, sequences: int = 4, frames_per_sequence: int = 12, training: bool = True, seed: int = 0):
        self.cfg, self.training, self.seed = cfg, training, seed
        self.labels = Labels.generic(cfg)
        self.num_hands = cfg.num_hands
        self.sequences = [f"seq_{i}" for i in range(sequences)]
        self.length = frames_per_sequence
        W, H = cfg.input_size
        self.default_intrinsics = {"fx": 1395.7, "fy": 1395.7, "cx": 935.7, "cy": 540.7, "width": 1920, "height": 1080}
        self.intrinsics = np.array([[W * 0.73, 0, W / 2], [0, W * 0.73, H / 2], [0, 0, 1]], dtype=np.float32)
        # One fixed "video" per sequence: images whose brightness encodes the action.
        g = np.random.default_rng(seed)
        self.actions = [i % cfg.num_actions for i in range(sequences)]
        self.videos = [np.clip(g.normal(40 + 30 * a, 20, size=(frames_per_sequence, H, W, 3)), 0, 255).astype(np.uint8)
                       for a in self.actions]
        self.joints3d = [np.stack([g.uniform(-0.05, 0.05, (frames_per_sequence, cfg.num_joints)),
                                   g.uniform(-0.05, 0.05, (frames_per_sequence, cfg.num_joints)),
                                   g.uniform(0.35, 0.5, (frames_per_sequence, cfg.num_joints))], -1).astype(np.float32)
                         for _ in range(sequences)]
        K = cfg.clip_length
        # Evaluation: deterministic covering windows, one item each.
        self.windows = [(s, start) for s in range(sequences) for start in range(0, frames_per_sequence, K * cfg.spacing)]

    def __len__(self) -> int:
        return len(self.sequences) if self.training else len(self.windows)

    def __getitem__(self, i: int) -> dict:
        cfg = self.cfg
        K = cfg.clip_length
        if self.training:
            s = i
            start = random.randrange(0, max(1, self.length - K * cfg.spacing + 1))
        else:
            s, start = self.windows[i]
        index = np.arange(start, start + K * cfg.spacing, cfg.spacing)
        valid = index < self.length
        index = np.where(valid, index, -1)
        take = np.where(valid, index, 0)
        frames = self.videos[s][take].copy()
        frames[~valid] = 0
        if self.training:
            frames = np.clip(frames.astype(np.int16) + np.random.randint(-5, 6, size=frames.shape), 0, 255).astype(np.uint8)
            frames = frames + (torch.rand(()) < 0.0).to(torch.uint8).item()  # a torch draw too
        j3 = self.joints3d[s][take]
        fx, cx, cy = self.intrinsics[0, 0], self.intrinsics[0, 2], self.intrinsics[1, 2]
        j2 = np.stack([j3[..., 0] * fx / j3[..., 2] + cx, j3[..., 1] * fx / j3[..., 2] + cy], -1)
        hand_type = np.tile((np.arange(K) % cfg.num_hand_types)[:, None], (1, cfg.num_hands))
        obj = np.full(K, self.actions[s] % cfg.num_objects)
        return {
            "frames": torch.from_numpy(frames), "valid": torch.from_numpy(valid),
            "intrinsics": torch.from_numpy(self.intrinsics.copy()),
            "joints2d": torch.from_numpy(j2.astype(np.float32)), "joints3d": torch.from_numpy(j3),
            "joints_valid": torch.from_numpy(np.tile(valid[:, None], (1, cfg.num_hands))),
            "object": torch.from_numpy(np.where(valid, obj, -1)).long(),
            "hand_type": torch.from_numpy(np.where(valid[:, None], hand_type, -1)).long(),
            "action": torch.tensor(self.actions[s], dtype=torch.long),
            "frame_index": torch.from_numpy(index).long(), "sequence": self.sequences[s],
        }


def collate(items: list[dict]) -> dict:
    out = {k: torch.stack([it[k] for it in items]) for k in items[0] if k != "sequence"}
    out["sequence"] = [it["sequence"] for it in items]
    return out


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Import into a test module to run its models on one intra-op thread: on two shared
    cores a second spinning thread makes small models several times slower, not faster."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
