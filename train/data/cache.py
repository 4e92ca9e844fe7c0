"""Decoding frames at the model's input size, with an optional on-disk cache.

Without a cache every clip decodes its K frames from the dataset's images and resizes
them. With `cache_dir`, the first use of a sequence decodes all its frames once, resizes
them to the input size and stores them as one uint8 array (T, H, W, 3) RGB in
`<cache_dir>/<W>x<H>/<key>.npy`; later clips read their frames from it memory-mapped.
The key hashes the frame paths and the first and last files' sizes and mtimes, so a
changed dataset is decoded again. Files are written to a temporary name and renamed,
so parallel workers never read half a file.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import cv2
import numpy as np

from .sequences import DataError, SequenceRecord


def decode_resized(path: str, size: tuple[int, int]) -> np.ndarray:
    """One image file -> (H, W, 3) uint8 RGB at size (W, H)."""
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: missing or unreadable frame")
    if (img.shape[1], img.shape[0]) != tuple(size):
        interp = cv2.INTER_AREA if img.shape[1] > size[0] else cv2.INTER_LINEAR
        img = cv2.resize(img, tuple(size), interpolation=interp)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


class FrameSource:
    """Frames of SequenceRecords at one input size (W, H), through the cache when given."""

    def __init__(self, size: tuple[int, int], cache_dir: str | Path | None = None):
        self.size = (int(size[0]), int(size[1]))
        self.cache_dir = Path(cache_dir) / f"{self.size[0]}x{self.size[1]}" if cache_dir is not None else None
        self._open: dict[str, np.ndarray] = {}

    def key(self, rec: SequenceRecord) -> str:
        h = hashlib.sha1()
        for p in rec.frame_paths:
            h.update(os.path.abspath(p).encode())
        for p in (rec.frame_paths[0], rec.frame_paths[-1]):
            try:
                st = os.stat(p)
            except OSError:
                raise DataError(f"{p}: missing frame") from None
            h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
        return h.hexdigest()[:24]

    def cache_path(self, rec: SequenceRecord) -> Path | None:
        return None if self.cache_dir is None else self.cache_dir / f"{self.key(rec)}.npy"

    def ensure(self, rec: SequenceRecord) -> Path | None:
        """Build the sequence's cache file if it is missing; return its path (None without a cache)."""
        path = self.cache_path(rec)
        if path is None or path.is_file():
            return path
        path.parent.mkdir(parents=True, exist_ok=True)
        W, H = self.size
        arr = np.empty((rec.num_frames, H, W, 3), np.uint8)
        for i, p in enumerate(rec.frame_paths):
            arr[i] = decode_resized(p, self.size)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npy")
        np.save(tmp, arr)
        os.replace(tmp, path)
        return path

    def frames(self, rec: SequenceRecord, positions: np.ndarray) -> np.ndarray:
        """(n, H, W, 3) uint8 RGB for frame positions (all >= 0) of rec."""
        path = self.ensure(rec)
        if path is None:
            return np.stack([decode_resized(rec.frame_paths[i], self.size) for i in positions]) if len(positions) else \
                np.zeros((0, self.size[1], self.size[0], 3), np.uint8)
        arr = self._open.get(str(path))
        if arr is None:
            arr = np.load(path, mmap_mode="r")
            if arr.shape != (rec.num_frames, self.size[1], self.size[0], 3):
                raise DataError(f"{path}: cache file has shape {arr.shape}, expected {(rec.num_frames, self.size[1], self.size[0], 3)}; delete it")
            if len(self._open) > 64:
                self._open.clear()
            self._open[str(path)] = arr
        return np.ascontiguousarray(arr[np.asarray(positions)])
