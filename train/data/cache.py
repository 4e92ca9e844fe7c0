"""Decoding frames at the model's input size, with an optional on-disk cache.

Frames become the input as the runtime makes them (fhtp.runtime.geometry.FrameGeometry):
a centre crop to the input's aspect ratio, then a resize, so that a model trains on the
pixels it will see. Without a cache every clip decodes its K frames from the dataset's images.
With `cache_dir`, the first use of a sequence decodes all its frames once and stores them as
one uint8 array (T, H, W, 3) RGB in `<cache_dir>/<W>x<H>/<key>.npy`; later clips read their
frames from it. The key hashes the frame paths and the first and last files' sizes and
mtimes, so a changed dataset is decoded again (by a later run: a FrameSource hashes each record
once, and remembers where each cache file's frames start), and any crop, so that cropped frames
never read the files of the stretched frames an earlier version cached. Files are written to a temporary name and
renamed, so parallel workers never read half a file.

Frames are read with one positioned read each, after the file's .npy header has been checked
once: no memory map (each would hold a file descriptor), no header parsing per frame.
"""
from __future__ import annotations

import hashlib
import multiprocessing
import os
from pathlib import Path

import cv2
import numpy as np

from fhtp.runtime.geometry import FrameGeometry

from .sequences import DataError, SequenceRecord


def decode_prepared(path: str, size: tuple[int, int]) -> np.ndarray:
    """One image file -> (H, W, 3) uint8 RGB at the input size (W, H), cropped and resized
    as the runtime does."""
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: missing or unreadable frame")
    geometry = FrameGeometry.plan(img.shape[1], img.shape[0], *size)
    return geometry.prepare(img, np.empty((size[1], size[0], 3), np.uint8), "RGB")


class FrameSource:
    """Frames of SequenceRecords at one input size (W, H), through the cache when given."""

    def __init__(self, size: tuple[int, int], cache_dir: str | Path | None = None):
        self.size = (int(size[0]), int(size[1]))
        self.cache_dir = Path(cache_dir) / f"{self.size[0]}x{self.size[1]}" if cache_dir is not None else None
        # Per record its cache path, per cache file where its frames start. The single-frame
        # stage reads one frame at a time in random order: hashing a record's ~160 paths and
        # opening a memory map for every frame cost about as much as the augmentation.
        self._paths: dict[int, tuple[SequenceRecord, Path]] = {}
        self._data_offset: dict[Path, int] = {}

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
        crop = FrameGeometry.plan(*rec.image_size, *self.size).crop
        if crop[2:] != tuple(rec.image_size):  # frames of the input's aspect keep the keys of before the crop
            h.update(f"crop:{crop}".encode())
        return h.hexdigest()[:24]

    def cache_path(self, rec: SequenceRecord) -> Path | None:
        if self.cache_dir is None:
            return None
        known = self._paths.get(id(rec))  # the record is held beside its path, so its id is not reused
        if known is None:
            known = self._paths[id(rec)] = (rec, self.cache_dir / f"{self.key(rec)}.npy")
        return known[1]

    def ensure(self, rec: SequenceRecord) -> Path | None:
        """Build the sequence's cache file if it is missing; return its path (None without a cache)."""
        path = self.cache_path(rec)
        if path is None or path.is_file():
            return path
        path.parent.mkdir(parents=True, exist_ok=True)
        W, H = self.size
        arr = np.empty((rec.num_frames, H, W, 3), np.uint8)
        for i, p in enumerate(rec.frame_paths):
            arr[i] = decode_prepared(p, self.size)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npy")
        np.save(tmp, arr)
        os.replace(tmp, path)
        return path

    def ensure_all(self, records: list[SequenceRecord], processes: int = 1) -> int:
        """Build the missing cache files of `records`, shared out over `processes` forked
        processes when more than one; returns how many were built (0 without a cache).

        A training run's first epoch would otherwise build them in its loader worker, one
        sequence at a time while the training step waits (14 % of a core for the trainer
        while the tiny preset's one worker decoded the demo benchmark)."""
        if self.cache_dir is None:
            return 0
        missing = [r for r in records if not self.cache_path(r).is_file()]
        if processes > 1 and len(missing) > 1:
            global _ENSURING
            _ENSURING = (self, missing)  # forked children read it: the records keep their ids
            try:
                with multiprocessing.get_context("fork").Pool(min(processes, len(missing))) as pool:
                    for _ in pool.imap_unordered(_ensure_nth, range(len(missing))):
                        pass
            finally:
                _ENSURING = None
        else:
            for r in missing:
                self.ensure(r)
        return len(missing)

    def frames(self, rec: SequenceRecord, positions: np.ndarray) -> np.ndarray:
        """(n, H, W, 3) uint8 RGB for frame positions (all >= 0) of rec."""
        path = self.cache_path(rec)
        if path is None:
            return np.stack([decode_prepared(rec.frame_paths[i], self.size) for i in positions]) if len(positions) else \
                np.zeros((0, self.size[1], self.size[0], 3), np.uint8)
        W, H = self.size
        offset = self._data_offset.get(path)
        if offset is None:
            self.ensure(rec)
            offset = self._data_offset[path] = self._check_header(path, (rec.num_frames, H, W, 3))
        out = np.empty((len(positions), H, W, 3), np.uint8)
        frame_bytes = H * W * 3
        with open(path, "rb", buffering=0) as f:
            for j, i in enumerate(positions):
                f.seek(offset + int(i) * frame_bytes)
                if f.readinto(out[j]) != frame_bytes:
                    raise DataError(f"{path}: cache file ends before frame {int(i)}; delete it")
        return out

    @staticmethod
    def _check_header(path: Path, shape: tuple[int, ...]) -> int:
        """Where the frames start in the cache file; its header must say uint8, C order, `shape`."""
        with open(path, "rb") as f:
            try:
                version = np.lib.format.read_magic(f)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                found, fortran, dtype = read(f)
            except ValueError as e:
                raise DataError(f"{path}: not a cache file ({e}); delete it") from None
            if tuple(found) != shape or fortran or dtype != np.uint8:
                raise DataError(f"{path}: cache file has shape {tuple(found)} ({dtype}), expected {shape} (uint8); delete it")
            return f.tell()


_ENSURING: tuple[FrameSource, list[SequenceRecord]] | None = None


def _ensure_nth(i: int) -> None:
    source, records = _ENSURING
    source.ensure(records[i])
