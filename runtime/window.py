"""The last L rows of a stream as one contiguous, time-ordered array, without copying.

Each row is written twice, at slot i and i + L of a (2L, width) store, so the newest L
rows are always the contiguous slice store[s:s + L] (oldest first) and can go straight
into a graph. Before L rows have arrived the view is store[0:L], real rows first and
padding (valid False) at the end: exactly the layout of an offline clip that short.
Each row may carry an object (a frame's metadata), kept the same way, so that `metas()`
lines up with `rows()`. Used for the ring of K tokens (global graph) and, in sliding pose
mode, for the last k features (local graph).
"""
from __future__ import annotations

import numpy as np


class SlidingWindow:
    def __init__(self, length: int, width: int, dtype=np.float32):
        if length < 1:
            raise ValueError("window length must be at least 1")
        self.length = length
        self._rows = np.zeros((2 * length, width), dtype=dtype)
        self._valid = np.zeros(2 * length, dtype=bool)
        self._index = np.full(2 * length, -1, dtype=np.int64)  # source frame index per row
        self._meta: list = [None] * (2 * length)  # what each row carries (None for padding)
        self.count = 0  # rows pushed so far

    def push(self, row: np.ndarray, valid: bool = True, frame_index: int = -1, meta=None) -> None:
        """Append one row (width,) and what it carries."""
        i = self.count % self.length
        for j in (i, i + self.length):
            self._rows[j] = row
            self._valid[j] = valid
            self._index[j] = frame_index
            self._meta[j] = meta
        self.count += 1

    def push_many(self, rows: np.ndarray, valid: np.ndarray, frame_index: np.ndarray) -> None:
        """Append rows (n, width) with their valid flags (n,) and frame indices (n,)."""
        for r in range(rows.shape[0]):
            self.push(rows[r], bool(valid[r]), int(frame_index[r]))

    def _start(self) -> int:
        return 0 if self.count <= self.length else self.count % self.length

    def rows(self) -> np.ndarray:
        """(L, width) view, oldest first."""
        s = self._start()
        return self._rows[s:s + self.length]

    def valid(self) -> np.ndarray:
        """(L,) bool view: True where a real row is."""
        s = self._start()
        return self._valid[s:s + self.length]

    def frame_indices(self) -> np.ndarray:
        """(L,) int64 view: source frame index of each row, -1 for padding."""
        s = self._start()
        return self._index[s:s + self.length]

    def metas(self) -> list:
        """(L,) what each row carries, oldest first, as rows() (a copy of the list)."""
        s = self._start()
        return self._meta[s:s + self.length]

    @property
    def filled(self) -> int:
        """Number of rows currently in the window (at most L)."""
        return min(self.count, self.length)

    def newest_position(self) -> int:
        """Position of the newest row in the view."""
        return self.filled - 1

    def reset(self) -> None:
        self._valid[:] = False
        self._index[:] = -1
        self._meta = [None] * (2 * self.length)
        self.count = 0
